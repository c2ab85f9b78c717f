//! `rally train`: the embedded local cluster. One process runs a learner, an actor with N
//! workers and N game servers, over loopback TCP and zenoh, and writes a run folder.

use super::actor::start_local_games;
use super::run_config::{shutdown_on_signals, utc_timestamp, CommonArgs, RunConfig};
use anyhow::{bail, Context, Result};
use clap::Args as ClapArgs;
use indicatif::{ProgressBar, ProgressStyle};
use rally_actor::ActorCounters;
use rally_bus::zenoh::handlers::RingChannel;
use rally_bus::zenoh::Wait;
use rally_bus::{BusConfig, Status};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};

#[derive(ClapArgs, Debug)]
pub struct Args {
    #[command(flatten)]
    pub common: CommonArgs,
    /// Run folder name under --runs-dir (default: <track>-<UTC timestamp>); also the bus run name.
    #[arg(long)]
    pub name: Option<String>,
    /// Where run folders go.
    #[arg(long, default_value = "runs", value_name = "DIR")]
    pub runs_dir: PathBuf,
    /// Continue the run --name (default: the newest run folder) from its latest checkpoint.
    #[arg(long)]
    pub resume: bool,
    /// Stop after this many environment steps in total (also the learning-rate horizon).
    #[arg(long)]
    pub steps: Option<u64>,
    /// Stop after this many minutes.
    #[arg(long)]
    pub minutes: Option<f64>,
    /// Workers (and local game servers).
    #[arg(long)]
    pub workers: Option<usize>,
    /// No progress bar; a status line every 10 s instead.
    #[arg(long)]
    pub no_progress: bool,
}

pub fn run(args: Args) -> Result<()> {
    let (run_dir, mut config) = prepare_run(&args)?;
    config.validate()?;
    let keys = config.keys()?;
    config.save(&run_dir.join("config.toml"))?;
    let log_path = run_dir.join("train.log");
    let mut log = RunLog::open(&log_path)?;
    crate::logging::also_to_file(&log_path)
        .with_context(|| format!("cannot open {}", log_path.display()))?;
    log.line(&format!(
        "start: run {} model {} workers {} track {:?} steps {:?} minutes {:?}",
        config.run,
        config.model.id(),
        config.actor.workers,
        config.actor.stage,
        config.train.steps,
        config.train.minutes
    ));

    let games = start_local_games(config.actor.workers, &config.actor.stage)?;
    config.actor.games = games.iter().map(|g| g.local_addr().to_string()).collect();

    // The learner listens on a loopback port (plus any --listen, so remote actors can join);
    // the embedded actor connects to it: the same path over TCP as across machines.
    let port = free_port()?;
    let loopback = format!("tcp/127.0.0.1:{port}");
    let mut learner_bus = config.bus.clone();
    learner_bus.listen.push(loopback.clone());
    let actor_bus = BusConfig {
        listen: vec!["tcp/127.0.0.1:0".into()],
        connect: vec![loopback.clone()],
        ..config.bus.clone()
    };
    let learner_session = learner_bus
        .open()
        .context("cannot open the learner's zenoh session")?;
    let actor_session = actor_bus
        .open()
        .context("cannot open the actor's zenoh session")?;

    let shutdown = shutdown_on_signals()?;
    let learner_thread = {
        let (keys, config, run_dir, shutdown) = (
            keys.clone(),
            config.clone(),
            run_dir.clone(),
            shutdown.clone(),
        );
        let session = learner_session.clone();
        std::thread::Builder::new()
            .name("learner".into())
            .spawn(move || {
                let result = rally_learner::run(
                    &session,
                    &keys,
                    &config.model,
                    &config.optimizer,
                    &config.learner,
                    &run_dir,
                    &shutdown,
                );
                // Whatever ended the learner ends the whole run.
                shutdown.cancel();
                result
            })?
    };
    let counters = Arc::new(ActorCounters::default());
    let actor_thread = {
        let (keys, config, shutdown) = (keys.clone(), config.clone(), shutdown.clone());
        let (session, counters) = (actor_session.clone(), counters.clone());
        std::thread::Builder::new()
            .name("actor".into())
            .spawn(move || {
                let result = rally_actor::run(
                    &session,
                    &keys,
                    &config.model,
                    &config.a3c,
                    &config.actor,
                    counters,
                    &shutdown,
                );
                shutdown.cancel();
                result
            })?
    };

    println!("training; run folder {}", run_dir.display());
    println!(
        "bus: learner at {loopback}; watch it with `rally monitor --run {} --connect {loopback}`",
        config.run
    );
    let status_sub = actor_session
        .declare_subscriber(keys.status())
        .with(RingChannel::new(1))
        .wait()
        .map_err(|err| anyhow::anyhow!("cannot subscribe to {}: {err}", keys.status()))?;
    let bar = progress_bar(config.train.steps, args.no_progress);
    let started = Instant::now();
    let deadline = config
        .train
        .minutes
        .map(|minutes| started + Duration::from_secs_f64(minutes.max(0.0) * 60.0));
    let mut last_status: Option<Status> = None;
    let mut last_line = Instant::now();
    while !shutdown.is_cancelled() {
        if let Ok(Some(sample)) = status_sub.recv_timeout(Duration::from_millis(200)) {
            if let Some(status) = Status::from_json(&sample.payload().to_bytes()) {
                bar.set_position(status.env_steps);
                bar.set_message(summary(&status));
                log.line(&summary(&status));
                if bar.is_hidden() && last_line.elapsed() >= Duration::from_secs(10) {
                    eprintln!("{} steps | {}", status.env_steps, summary(&status));
                    last_line = Instant::now();
                }
                let budget_spent = config
                    .train
                    .steps
                    .is_some_and(|steps| status.env_steps >= steps);
                last_status = Some(status);
                if budget_spent {
                    log.line("step budget reached");
                    break;
                }
            }
        }
        if deadline.is_some_and(|at| Instant::now() >= at) {
            log.line("time budget reached");
            break;
        }
    }
    shutdown.cancel();
    bar.finish_and_clear();

    let actor_result = actor_thread.join();
    let learner_result = learner_thread.join();
    drop(games);
    for session in [actor_session, learner_session] {
        if let Err(err) = session.close().wait() {
            tracing::warn!("closing a zenoh session: {err}");
        }
    }
    let actor = match actor_result {
        Ok(result) => result.context("the actor failed")?,
        Err(_) => bail!("the actor thread panicked"),
    };
    let learner = match learner_result {
        Ok(result) => result.context("the learner failed")?,
        Err(_) => bail!("the learner thread panicked"),
    };
    let checkpoint = learner
        .checkpoint
        .as_deref()
        .map(|p| p.display().to_string())
        .unwrap_or_default();
    let end = format!(
        "stopped after {:.1} min: version {}, {} env steps in this session ({} runs), dropped {:?}; checkpoint {checkpoint}",
        started.elapsed().as_secs_f64() / 60.0,
        learner.version,
        actor.env_steps,
        actor.runs,
        learner.dropped
    );
    log.line(&end);
    println!("{end}");
    let bus = format!(
        "bus: {} gradients received, {} applied; {} weights messages taken by the workers, delivery latency mean {} ms, max {:.1} ms",
        learner.gradients_received,
        learner.updates_applied,
        counters.weights_received.load(Ordering::Relaxed),
        counters
            .mean_weights_latency_ms()
            .map_or_else(|| "n/a".to_string(), |ms| format!("{ms:.1}")),
        counters.weights_latency_us_max.load(Ordering::Relaxed) as f64 / 1000.0
    );
    log.line(&bus);
    println!("{bus}");
    if let Some(status) = last_status {
        println!("last status: {}", summary(&status));
    }
    println!(
        "run folder {} (config.toml, checkpoints/, metrics.csv, tensorboard/, train.log); continue with: rally train --resume --name {}",
        run_dir.display(),
        config.run
    );
    Ok(())
}

/// The run folder and the configuration: fresh, or the one saved in the folder for --resume.
fn prepare_run(args: &Args) -> Result<(PathBuf, RunConfig)> {
    let mut common = args.common.clone();
    let (name, mut config) = if args.resume {
        let name = match &args.name {
            Some(name) => name.clone(),
            None => newest_run(&args.runs_dir)?,
        };
        let saved = args.runs_dir.join(&name).join("config.toml");
        if common.config.is_none() {
            common.config = Some(saved.clone());
        }
        let config = common
            .resolve()
            .with_context(|| format!("cannot resume {name}: its config.toml"))?;
        (name, config)
    } else {
        let config = common.resolve()?;
        let track = Path::new(&config.actor.stage)
            .file_stem()
            .and_then(|s| s.to_str())
            .filter(|s| rally_bus::is_key_chunk(s))
            .unwrap_or("run")
            .to_string();
        let name = args
            .name
            .clone()
            .unwrap_or_else(|| format!("{track}-{}", utc_timestamp()));
        (name, config)
    };
    if !rally_bus::is_key_chunk(&name) {
        bail!("run name {name:?} must be one path and key chunk (no '/', '*', spaces...)");
    }
    let run_dir = args.runs_dir.join(&name);
    if !args.resume && rally_learner::latest_checkpoint(&run_dir).is_some() {
        bail!(
            "{} already holds a run; continue it with --resume --name {name}, or pick another --name",
            run_dir.display()
        );
    }
    std::fs::create_dir_all(&run_dir)
        .with_context(|| format!("cannot create the run folder {}", run_dir.display()))?;
    config.run = name;
    if let Some(workers) = args.workers {
        config.actor.workers = workers;
    }
    if let Some(steps) = args.steps {
        config.train.steps = Some(steps);
    }
    if let Some(minutes) = args.minutes {
        config.train.minutes = Some(minutes);
    }
    // The learning rate falls linearly to 0 over the budget (A3C's schedule): over the env
    // steps of --steps, and over the minutes of --minutes, whichever ends first.
    config.optimizer.anneal_env_steps = config.train.steps.unwrap_or(0);
    config.learner.anneal_minutes = config.train.minutes.unwrap_or(0.0);
    // The game servers are this process's; addresses from an earlier session mean nothing.
    config.actor.games.clear();
    Ok((run_dir, config))
}

/// The most recently modified run folder holding a config.toml.
fn newest_run(runs_dir: &Path) -> Result<String> {
    let entries = std::fs::read_dir(runs_dir)
        .with_context(|| format!("no run to resume in {}", runs_dir.display()))?;
    entries
        .filter_map(|entry| {
            let entry = entry.ok()?;
            let modified = entry
                .path()
                .join("config.toml")
                .metadata()
                .ok()?
                .modified()
                .ok()?;
            Some((modified, entry.file_name().to_str()?.to_string()))
        })
        .max()
        .map(|(_, name)| name)
        .with_context(|| format!("no run folder with a config.toml in {}", runs_dir.display()))
}

fn progress_bar(steps: Option<u64>, hidden: bool) -> ProgressBar {
    if hidden {
        return ProgressBar::hidden();
    }
    let (bar, template) = match steps {
        Some(steps) => (
            ProgressBar::new(steps),
            "[{elapsed_precise}] {bar:25} {human_pos}/{human_len} steps | {msg}",
        ),
        None => (
            ProgressBar::new_spinner(),
            "[{elapsed_precise}] {spinner} {human_pos} steps | {msg}",
        ),
    };
    if let Ok(style) = ProgressStyle::with_template(template) {
        bar.set_style(style);
    }
    bar.enable_steady_tick(Duration::from_millis(250));
    bar.set_message("waiting for the first status...");
    bar
}

fn summary(status: &Status) -> String {
    let r = &status.recent;
    format!(
        "{:.0} steps/s | v{} ({:.1} upd/s) | last {} runs: {:.0} m/run {:.1} km/h {:.1} hits/km",
        status.env_steps_per_s,
        status.version,
        status.updates_per_s,
        r.runs,
        r.mean_distance_m,
        r.mean_speed_kmh,
        r.hits_per_km
    )
}

fn free_port() -> Result<u16> {
    let listener =
        std::net::TcpListener::bind("127.0.0.1:0").context("cannot find a free loopback port")?;
    Ok(listener.local_addr()?.port())
}

/// The run's own log: what started, each status, how it ended (one line each, timestamped).
struct RunLog {
    file: std::fs::File,
    started: Instant,
}

impl RunLog {
    fn open(path: &Path) -> Result<RunLog> {
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .with_context(|| format!("cannot open {}", path.display()))?;
        Ok(RunLog {
            file,
            started: Instant::now(),
        })
    }

    fn line(&mut self, text: &str) {
        let _ = writeln!(
            self.file,
            "{} +{:.1}s {text}",
            utc_timestamp(),
            self.started.elapsed().as_secs_f64()
        );
    }
}
