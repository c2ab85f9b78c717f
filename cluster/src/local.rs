//! The embedded local cluster of `rally train`: one process runs a learner, an actor with N
//! workers and N game servers, over loopback TCP and zenoh, and writes a run folder. Given
//! game servers ([`TrainRequest::games`], `--game HOST:PORT`), it starts none and the actor
//! drives those: any game that speaks rally.game.v1, whose stages rally need not know.
//!
//! [`prepare_run`] checks everything it can before it creates the folder, and a fresh folder
//! is removed again when the run fails before its services start, so `--resume` never picks
//! the leftovers of a failed start.

use crate::embedded_eval::EmbeddedEvaluator;
use crate::time::utc_timestamp;
use crate::{ClusterError, Overrides, RunConfig, TrainLimits};
use rally_actor::{ActorCounters, ActorReport};
use rally_agent::checkpoint::Counters;
use rally_bus::zenoh::handlers::RingChannel;
use rally_bus::zenoh::Wait;
use rally_bus::{BusConfig, Status};
use rally_evaluator::EvalStatus;
use rally_game_bridge::{ServerConfig, ServerHandle};
use rally_learner::LearnerReport;
use rally_sim::{Stage, TrackSpec};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio_util::sync::CancellationToken;

/// What `rally train` was asked for.
#[derive(Debug, Clone, Default)]
pub struct TrainRequest {
    /// The config file, if any (for `resume`, default: the run folder's config.toml).
    pub config_file: Option<PathBuf>,
    pub overrides: Overrides,
    /// The run folder's name (default: `<track>-<UTC timestamp>`; with `resume`: the newest).
    pub name: Option<String>,
    pub runs_dir: PathBuf,
    pub resume: bool,
    pub steps: Option<u64>,
    pub minutes: Option<f64>,
    /// No budget: train until Ctrl-C (`--forever`).
    pub forever: bool,
    pub workers: Option<usize>,
    /// Game servers to train on (`host:port`, `--game`); empty: start rally game servers here.
    /// With some, the default track is empty (each server's default stage), and the stages
    /// are not loaded here: each server checks the Hello's.
    pub games: Vec<String>,
}

impl TrainRequest {
    /// The configuration the file and the flags are laid over: `rally train`'s defaults, with
    /// an empty track (the servers' default stage) when training on given game servers,
    /// which need not know rally's `coast`.
    fn base_config(&self) -> RunConfig {
        let mut base = RunConfig::default();
        if !self.games.is_empty() {
            base.actor.stage = String::new();
        }
        base
    }
}

/// Checks that every `--game` is `HOST:PORT` (resolving waits for the actor's connect).
fn check_game_addresses(games: &[String]) -> Result<(), ClusterError> {
    for game in games {
        let port = game
            .rsplit_once(':')
            .map(|(host, port)| (host, port.parse::<u16>()));
        if !matches!(port, Some((host, Ok(port))) if !host.is_empty() && port > 0) {
            return Err(ClusterError::Config(format!(
                "--game {game:?}: expected HOST:PORT, e.g. 127.0.0.1:7000"
            )));
        }
    }
    Ok(())
}

/// A checked configuration and its run folder, created with its config.toml. Dropped before
/// [`train`] started the services, a folder created for it is removed.
pub struct PreparedRun {
    pub run_dir: PathBuf,
    pub config: RunConfig,
    /// Where a resumed run goes on from: its newest checkpoint's counters.
    pub resumed: Option<Counters>,
    /// Whether `run_dir` was made for this run (and is removed if it fails to start).
    fresh: bool,
}

impl Drop for PreparedRun {
    fn drop(&mut self) {
        if self.fresh {
            let _ = std::fs::remove_dir_all(&self.run_dir);
        }
    }
}

/// The run folder and the configuration: fresh, or the one saved in the folder for `resume`.
pub fn prepare_run(request: &TrainRequest) -> Result<PreparedRun, ClusterError> {
    let asked = asked_name(request)?;
    let (name, mut config) = if request.resume {
        let name = match &asked {
            Some(name) => name.clone(),
            None => newest_run(&request.runs_dir)?,
        };
        let saved = request.runs_dir.join(&name).join("config.toml");
        let file = request.config_file.clone().unwrap_or(saved);
        let config =
            RunConfig::resolve_over(request.base_config(), Some(&file), &request.overrides)
                .map_err(|err| ClusterError::Config(format!("cannot resume {name}: {err}")))?;
        (name, config)
    } else {
        let config = RunConfig::resolve_over(
            request.base_config(),
            request.config_file.as_deref(),
            &request.overrides,
        )?;
        let track = match config.actor.track() {
            Ok(None) if !request.games.is_empty() => "game".to_string(),
            _ => track_spec(&config)?.short_name(),
        };
        let track = Some(track)
            .filter(|s| rally_bus::is_key_chunk(s))
            .unwrap_or_else(|| "run".into());
        let name = asked.unwrap_or_else(|| format!("{track}-{}", utc_timestamp()));
        (name, config)
    };
    if !rally_bus::is_key_chunk(&name) {
        return Err(ClusterError::Config(format!(
            "run name {name:?} must be one path and key chunk (no '/', '*', spaces...)"
        )));
    }
    let run_dir = request.runs_dir.join(&name);
    if !request.resume && rally_learner::latest_checkpoint(&run_dir).is_some() {
        return Err(ClusterError::Config(format!(
            "{} already holds a run; continue it with --resume --name {name}, or pick another --name",
            run_dir.display()
        )));
    }
    config.run = name;
    if let Some(workers) = request.workers {
        config.actor.workers = workers;
    }
    if request.steps.is_some() || request.minutes.is_some() || request.forever {
        // A budget given here replaces the file's whole budget: `--steps` alone is not also
        // cut short by a default or saved number of minutes.
        config.train = TrainLimits {
            steps: request.steps,
            minutes: request.minutes,
            forever: request.forever,
        };
    }
    config.apply_budget();
    // The game servers are the ones given, or this process's; addresses from an earlier
    // session mean nothing.
    check_game_addresses(&request.games)?;
    config.actor.games = request.games.clone();
    config.validate()?;
    config.keys()?;
    if config.actor.games.is_empty() {
        // Every stage the games will ask for loads (a pool: its first stage stands for the
        // rest). Given game servers check their own stages, which rally may not know.
        for part in track_spec(&config)?.parts() {
            let stage = part.example_stage();
            Stage::load(&stage).map_err(|err| ClusterError::stage(&stage, err))?;
        }
    }
    if crate::embedded_eval::evaluating(&config, !request.games.is_empty()) {
        crate::embedded_eval::check_stages(&config)?;
    }
    // Before the folder exists: an endpoint nobody answers leaves nothing to `--resume`.
    crate::preflight::check_endpoints(
        &config.bus.connect,
        &config.actor.games,
        crate::preflight::ANSWER_WITHIN,
    )?;

    let resumed = if request.resume {
        Some(resume_point(&run_dir, &config)?)
    } else {
        None
    };

    let fresh = !run_dir.exists();
    std::fs::create_dir_all(&run_dir)
        .map_err(ClusterError::io("cannot create the run folder", &run_dir))?;
    let prepared = PreparedRun {
        run_dir,
        config,
        resumed,
        fresh,
    };
    prepared
        .config
        .save(&prepared.run_dir.join("config.toml"))?;
    Ok(prepared)
}

/// The counters of the newest checkpoint of `run_dir` (zero when it has none yet), checked
/// against the budget: a run whose budget is spent says so instead of stopping at once.
pub fn resume_point(run_dir: &Path, config: &RunConfig) -> Result<Counters, ClusterError> {
    let Some((_, path)) = rally_learner::latest_checkpoint(run_dir) else {
        return Ok(Counters::default());
    };
    let counters = rally_agent::checkpoint::info(&path)
        .map_err(|err| {
            ClusterError::Config(format!("cannot resume from {}: {err}", path.display()))
        })?
        .counters;
    let trained_min = counters.train_ms as f64 / 60_000.0;
    let spent = config.train.minutes.is_some_and(|m| trained_min >= m)
        || config.train.steps.is_some_and(|s| counters.env_steps >= s);
    if spent {
        return Err(ClusterError::Config(format!(
            "{} has spent its budget ({}; it trained {trained_min:.1} min, {} env steps): \
             give a larger --minutes or --steps (the whole run's), or --forever",
            run_dir.display(),
            config.budget_line(),
            counters.env_steps
        )));
    }
    Ok(counters)
}

/// The run name asked for: `--name`, or `--run`, which names the same thing in `rally train`
/// (the run folder is the bus run); both, naming two runs, are an error.
fn asked_name(request: &TrainRequest) -> Result<Option<String>, ClusterError> {
    let flags = RunConfig::resolve_over(request.base_config(), None, &request.overrides)?;
    let run = (flags.run != RunConfig::default().run).then_some(flags.run);
    match (&request.name, run) {
        (Some(name), Some(run)) if *name != run => Err(ClusterError::Config(format!(
            "--name {name} and --run {run} name two runs; in rally train they are the same, give one"
        ))),
        (Some(name), _) => Ok(Some(name.clone())),
        (None, run) => Ok(run),
    }
}

/// The run's track spec (`actor.stage`), which a local run needs non-empty.
pub fn track_spec(config: &RunConfig) -> Result<TrackSpec, ClusterError> {
    config
        .actor
        .track()
        .map_err(|err| ClusterError::Config(err.to_string()))?
        .ok_or_else(|| ClusterError::Config("actor.stage (--track) is empty".into()))
}

/// The most recently modified run folder holding a config.toml.
fn newest_run(runs_dir: &Path) -> Result<String, ClusterError> {
    let entries =
        std::fs::read_dir(runs_dir).map_err(ClusterError::io("no run to resume in", runs_dir))?;
    entries
        .filter_map(|entry| {
            let entry = entry.ok()?;
            let config = entry.path().join("config.toml");
            let modified = config.metadata().ok()?.modified().ok()?;
            Some((modified, entry.file_name().to_str()?.to_string()))
        })
        .max()
        .map(|(_, name)| name)
        .ok_or_else(|| {
            ClusterError::Config(format!(
                "no run folder with a config.toml in {}",
                runs_dir.display()
            ))
        })
}

/// Game servers on loopback ephemeral ports, one per worker, each serving `sessions` games at
/// once (the worker's games, plus one for a reconnect that overlaps the old session's end).
/// Sessions ask for their stages; `track`'s first stage is the servers' default.
pub fn start_local_games(
    count: usize,
    sessions: usize,
    track: &str,
) -> Result<Vec<ServerHandle>, ClusterError> {
    let stage = match track {
        "" => Stage::TRAINING[0].to_string(),
        spec => match TrackSpec::parse(spec) {
            Ok(spec) => spec.parts()[0].example_stage(),
            Err(err) => return Err(ClusterError::Config(err.to_string())),
        },
    };
    (0..count)
        .map(|_| {
            let config = ServerConfig {
                listen: "127.0.0.1:0".parse().expect("a literal address"),
                default_stage: stage.to_string(),
                allow_stage_files: true,
                max_connections: sessions + 1,
                ..ServerConfig::default()
            };
            ServerHandle::spawn(config).map_err(|err| {
                ClusterError::Process(format!("cannot start a game server for {stage:?}: {err}"))
            })
        })
        .collect()
}

/// Where a started run can be watched.
#[derive(Debug, Clone)]
pub struct Started {
    pub run_dir: PathBuf,
    pub run: String,
    /// The learner's loopback endpoint (`rally monitor --connect` it).
    pub learner_endpoint: String,
}

/// What [`train`] tells as it goes (the command line prints it).
pub trait TrainObserver {
    fn started(&mut self, started: &Started);
    fn status(&mut self, status: &Status);
    /// An evaluation on the held-out and training stages ended.
    fn evaluated(&mut self, status: &EvalStatus);
    /// The budget is spent and the last checkpoint is being evaluated.
    fn final_evaluation(&mut self, stages: &str);
}

/// How a run ended.
#[derive(Debug)]
pub struct TrainReport {
    pub run_dir: PathBuf,
    pub run: String,
    pub minutes: f64,
    pub learner: LearnerReport,
    pub actor: ActorReport,
    pub weights_received: u64,
    pub mean_weights_latency_ms: Option<f64>,
    pub max_weights_latency_ms: f64,
    pub last_status: Option<Status>,
    /// The evaluation of the last checkpoint, when the budget was spent.
    pub final_evaluation: Option<EvalStatus>,
}

impl TrainReport {
    /// The run's last line: time, version, steps, drops, checkpoint.
    pub fn end_line(&self) -> String {
        let checkpoint = self
            .learner
            .checkpoint
            .as_deref()
            .map(|p| p.display().to_string())
            .unwrap_or_default();
        let ended = if self.learner.budget_spent {
            "budget spent"
        } else {
            "stopped before the end of its budget"
        };
        format!(
            "{ended} after {:.1} min: version {}, {} env steps in this session ({} runs), {}; checkpoint {checkpoint}",
            self.minutes,
            self.learner.version,
            self.actor.env_steps,
            self.actor.runs,
            dropped_words(&self.learner.dropped)
        )
    }

    /// What went over the bus.
    pub fn bus_line(&self) -> String {
        format!(
            "bus: {} gradients received, {} applied; {} weights messages taken by the workers, delivery latency mean {} ms, max {:.1} ms",
            self.learner.gradients_received,
            self.learner.updates_applied,
            self.weights_received,
            self.mean_weights_latency_ms
                .map_or_else(|| "n/a".to_string(), |ms| format!("{ms:.1}")),
            self.max_weights_latency_ms
        )
    }
}

// The status lines are made from the table of figures, in one place for `rally train` and
// `rally monitor` alike.
pub use rally_bus::metrics::{
    dropped_words, stages_part, status_line, status_lines, STATUS_LEGEND,
};

/// Runs the prepared run until its budget is spent or `shutdown` is cancelled.
pub fn train(
    mut prepared: PreparedRun,
    shutdown: &CancellationToken,
    observer: &mut dyn TrainObserver,
) -> Result<TrainReport, ClusterError> {
    let run_dir = prepared.run_dir.clone();
    let mut config = prepared.config.clone();
    let keys = config.keys()?;
    let mut log = RunLog::open(&run_dir.join("train.log"))?;
    log.line(&format!(
        "start: run {} model {} workers {} x {} games track {}; {}",
        config.run,
        config.model.id(),
        config.actor.workers,
        config.actor.envs_per_worker,
        Some(config.actor.stage.as_str())
            .filter(|s| !s.is_empty())
            .unwrap_or("(the game servers' own)"),
        config.budget_line()
    ));
    let games_given = !config.actor.games.is_empty();
    let games = if config.actor.games.is_empty() {
        let games = start_local_games(
            config.actor.workers,
            config.actor.envs_per_worker,
            &config.actor.stage,
        )?;
        config.actor.games = games.iter().map(|g| g.local_addr().to_string()).collect();
        games
    } else {
        // Given game servers (`--game`): nothing to start here.
        log.line(&format!("games: {}", config.actor.games.join(", ")));
        Vec::new()
    };

    // The learner listens on a loopback port (plus any --listen, so remote actors can join);
    // the embedded actor connects to it: the same path over TCP as across machines.
    // Port 0: the OS picks it as zenoh binds, and the session says which (a port probed free
    // and released first could be taken meanwhile).
    let mut learner_bus = config.bus.clone();
    learner_bus.listen.push("tcp/127.0.0.1:0".into());
    let learner_session = learner_bus.open()?;
    let loopback = rally_bus::listen_locators(&learner_session)
        .into_iter()
        .find(|locator| locator.starts_with("tcp/127.0.0.1:"))
        .ok_or_else(|| {
            ClusterError::Process("the learner's session reports no loopback endpoint".into())
        })?;
    let actor_bus = BusConfig {
        listen: vec!["tcp/127.0.0.1:0".into()],
        connect: vec![loopback.clone()],
        ..config.bus.clone()
    };
    let actor_session = actor_bus.open()?;
    let status_sub = actor_session
        .declare_subscriber(keys.status())
        .with(RingChannel::new(1))
        .wait()
        .map_err(|err| {
            ClusterError::Process(format!("cannot subscribe to {}: {err}", keys.status()))
        })?;

    let spawn_error =
        |err: std::io::Error| ClusterError::Process(format!("cannot start a thread: {err}"));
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
            })
            .map_err(spawn_error)?
    };
    // From here on the folder holds the learner's records: it stays, whatever happens.
    prepared.fresh = false;
    let counters = Arc::new(ActorCounters::default());
    // The learner stops with the actor here: no status would count its last gradients.
    config.actor.drain_s = 0.0;
    // Loopback in one process is never cut off, and nobody here would open a fresh session:
    // a stuck-session verdict could only end the whole run.
    config.actor.link_patience_s = 0.0;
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
            })
            .map_err(spawn_error)?
    };
    let evaluating = crate::embedded_eval::evaluating(&config, games_given);
    let evaluator = if evaluating {
        Some(EmbeddedEvaluator::spawn(
            &config, &keys, &loopback, &run_dir, shutdown,
        )?)
    } else {
        None
    };
    observer.started(&Started {
        run_dir: run_dir.clone(),
        run: config.run.clone(),
        learner_endpoint: loopback,
    });

    // The learner stops itself when the budget is spent (`stop_at_budget`) and its thread
    // then cancels the rest: one clock and one step count, resumed runs included.
    let started = Instant::now();
    let mut last_status: Option<Status> = None;
    while !shutdown.is_cancelled() {
        if let Ok(Some(sample)) = status_sub.recv_timeout(Duration::from_millis(200)) {
            if let Some(status) = Status::from_json(&sample.payload().to_bytes()) {
                observer.status(&status);
                log.line(&status_line(&status));
                last_status = Some(status);
            }
        }
        for evaluated in evaluator.iter().flat_map(EmbeddedEvaluator::evaluated) {
            log.line(&evaluated.line());
            observer.evaluated(&evaluated);
        }
    }
    shutdown.cancel();

    let actor_result = actor_thread.join();
    let learner_result = learner_thread.join();
    if let Some(evaluator) = evaluator {
        for evaluated in evaluator.finish() {
            log.line(&evaluated.line());
            observer.evaluated(&evaluated);
        }
    }
    drop(games);
    for session in [actor_session, learner_session] {
        if let Err(err) = session.close().wait() {
            tracing::warn!("closing a zenoh session: {err}");
        }
    }
    let actor =
        actor_result.map_err(|_| ClusterError::Process("the actor thread panicked".into()))??;
    let learner = learner_result
        .map_err(|_| ClusterError::Process("the learner thread panicked".into()))??;
    // The last checkpoint's figures, once the budget is spent (not after Ctrl-C: whoever
    // stops a run wants it stopped).
    let mut final_status = None;
    if let (true, true, Some(checkpoint)) = (
        evaluating,
        learner.budget_spent,
        learner.checkpoint.as_ref(),
    ) {
        let stages = config
            .evaluator
            .stages(&config.actor.stage)
            .map(|stages| stages.into_iter().map(|(name, _)| name).collect::<Vec<_>>())
            .unwrap_or_default();
        observer.final_evaluation(&stages.join(", "));
        match crate::embedded_eval::final_evaluation(&config, &run_dir, checkpoint) {
            Ok(Some(status)) => {
                log.line(&format!("final {}", status.line()));
                observer.evaluated(&status);
                final_status = Some(status);
            }
            Ok(None) => {}
            Err(err) => tracing::warn!("{err}"),
        }
    }
    let report = TrainReport {
        run_dir,
        run: config.run.clone(),
        minutes: started.elapsed().as_secs_f64() / 60.0,
        learner,
        actor,
        weights_received: counters.weights_received.load(Ordering::Relaxed),
        mean_weights_latency_ms: counters.mean_weights_latency_ms(),
        max_weights_latency_ms: counters.weights_latency_us_max.load(Ordering::Relaxed) as f64
            / 1000.0,
        last_status,
        final_evaluation: final_status,
    };
    log.line(&report.end_line());
    log.line(&report.bus_line());
    Ok(report)
}

/// The run's own log: what started, each status, how it ended (one line each, timestamped).
struct RunLog {
    file: std::fs::File,
    started: Instant,
}

impl RunLog {
    fn open(path: &Path) -> Result<RunLog, ClusterError> {
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .map_err(ClusterError::io("cannot open", path))?;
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

#[cfg(test)]
mod tests {
    use super::*;

    fn request(runs_dir: &Path) -> TrainRequest {
        TrainRequest {
            name: Some("r".into()),
            runs_dir: runs_dir.to_path_buf(),
            ..Default::default()
        }
    }

    #[test]
    fn a_bad_start_leaves_no_run_folder() {
        let dir = tempfile::tempdir().unwrap();
        let mut bad_track = request(dir.path());
        bad_track
            .overrides
            .set("actor.stage", Some("no-such-stage"));
        let err = prepare_run(&bad_track).err().unwrap().to_string();
        assert!(err.contains("no-such-stage"), "{err}");
        let no_workers = TrainRequest {
            workers: Some(0),
            ..request(dir.path())
        };
        assert!(prepare_run(&no_workers).is_err());
        assert!(!dir.path().join("r").exists());

        // Prepared but never started: the fresh folder goes again.
        let prepared = prepare_run(&request(dir.path())).unwrap();
        assert!(prepared.run_dir.join("config.toml").is_file());
        drop(prepared);
        assert!(!dir.path().join("r").exists());
        let resume = TrainRequest {
            resume: true,
            name: None,
            ..request(dir.path())
        };
        assert!(prepare_run(&resume).is_err(), "nothing to resume");
    }

    #[test]
    fn given_game_servers_take_any_stage_name_and_default_to_theirs() {
        let dir = tempfile::tempdir().unwrap();
        // Listening sockets: the endpoints must answer (preflight) before the folder is made.
        let (one, two) = (
            std::net::TcpListener::bind("127.0.0.1:0").unwrap(),
            std::net::TcpListener::bind("127.0.0.1:0").unwrap(),
        );
        let (one, two) = (one.local_addr().unwrap(), two.local_addr().unwrap().port());
        let games = TrainRequest {
            name: None,
            games: vec![one.to_string(), format!("localhost:{two}")],
            ..request(dir.path())
        };
        let prepared = prepare_run(&games).unwrap();
        assert_eq!(
            prepared.config.actor.stage, "",
            "the servers' default stage"
        );
        assert_eq!(prepared.config.actor.games, games.games);
        let name = prepared.run_dir.file_name().unwrap().to_str().unwrap();
        assert!(name.starts_with("game-"), "{name}");
        drop(prepared);

        // A stage rally does not know is the server's business.
        let mut foreign = TrainRequest {
            games: vec![one.to_string()],
            ..request(dir.path())
        };
        foreign.overrides.set("actor.stage", Some("CarRacing-v3"));
        let prepared = prepare_run(&foreign).unwrap();
        assert_eq!(prepared.config.actor.stage, "CarRacing-v3");
        drop(prepared);

        for bad in ["7001", "host:", ":7001", "host:port", "host:0"] {
            let bad_game = TrainRequest {
                games: vec![bad.into()],
                ..request(dir.path())
            };
            let err = prepare_run(&bad_game).err().unwrap().to_string();
            assert!(err.contains("HOST:PORT") && err.contains(bad), "{err}");
        }
        assert!(!dir.path().join("r").exists());
    }
}
