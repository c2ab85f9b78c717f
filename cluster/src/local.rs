//! The embedded local cluster of `rally train`: one process runs a learner, an actor with N
//! workers and N game servers, over loopback TCP and zenoh, and writes a run folder. Given
//! game servers ([`TrainRequest::games`], `--game HOST:PORT`), it starts none and the actor
//! drives those: any game that speaks rally.game.v1, whose stages rally need not know.
//!
//! [`prepare_run`] checks everything it can before it creates the folder, and a fresh folder
//! is removed again when the run fails before its services start, so `--resume` never picks
//! the leftovers of a failed start.

use crate::time::utc_timestamp;
use crate::{ClusterError, Overrides, RunConfig};
use rally_actor::{ActorCounters, ActorReport};
use rally_bus::zenoh::handlers::RingChannel;
use rally_bus::zenoh::Wait;
use rally_bus::{BusConfig, Status};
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
    let (name, mut config) = if request.resume {
        let name = match &request.name {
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
        let name = request
            .name
            .clone()
            .unwrap_or_else(|| format!("{track}-{}", utc_timestamp()));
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
    if let Some(steps) = request.steps {
        config.train.steps = Some(steps);
    }
    if let Some(minutes) = request.minutes {
        config.train.minutes = Some(minutes);
    }
    // The learning rate falls linearly to 0 over the budget (A3C's schedule): over the env
    // steps of --steps, and over the minutes of --minutes, whichever ends first.
    config.optimizer.anneal_env_steps = config.train.steps.unwrap_or(0);
    config.learner.anneal_minutes = config.train.minutes.unwrap_or(0.0);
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

    let fresh = !run_dir.exists();
    std::fs::create_dir_all(&run_dir)
        .map_err(ClusterError::io("cannot create the run folder", &run_dir))?;
    let prepared = PreparedRun {
        run_dir,
        config,
        fresh,
    };
    prepared
        .config
        .save(&prepared.run_dir.join("config.toml"))?;
    Ok(prepared)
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
        format!(
            "stopped after {:.1} min: version {}, {} env steps in this session ({} runs), dropped {:?}; checkpoint {checkpoint}",
            self.minutes,
            self.learner.version,
            self.actor.env_steps,
            self.actor.runs,
            self.learner.dropped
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

/// A status in one line (the progress bar's message and train.log's lines).
pub fn status_line(status: &Status) -> String {
    let r = &status.recent;
    format!(
        "{:.0} steps/s | v{} ({:.1} upd/s) | last {} runs: {:.0} m/run {:.1} km/h {:.1} hits/km return {:.1}",
        status.env_steps_per_s,
        status.version,
        status.updates_per_s,
        r.runs,
        r.mean_distance_m,
        r.mean_speed_kmh,
        r.hits_per_km,
        // The one figure a foreign game (`--game`, `--reward game`) has: its telemetry is 0.
        r.mean_reward
    ) + &stages_part(status)
        + &status
            .learning
            .as_ref()
            .map(|l| format!(" | {l}"))
            .unwrap_or_default()
}

/// ` | coast 120 m 31 km/h, snow 60 m 20 km/h` where the runs drive several stages.
pub fn stages_part(status: &Status) -> String {
    if status.by_stage.len() < 2 {
        return String::new();
    }
    let stages: Vec<String> = status
        .by_stage
        .iter()
        .map(|(stage, f)| {
            format!(
                "{stage} {:.0} m {:.0} km/h",
                f.mean_distance_m, f.mean_speed_kmh
            )
        })
        .collect();
    format!(" | {}", stages.join(", "))
}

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
        "start: run {} model {} workers {} x {} games track {:?} steps {:?} minutes {:?}",
        config.run,
        config.model.id(),
        config.actor.workers,
        config.actor.envs_per_worker,
        config.actor.stage,
        config.train.steps,
        config.train.minutes
    ));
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
    let loopback = format!("tcp/127.0.0.1:{}", free_port()?);
    let mut learner_bus = config.bus.clone();
    learner_bus.listen.push(loopback.clone());
    let actor_bus = BusConfig {
        listen: vec!["tcp/127.0.0.1:0".into()],
        connect: vec![loopback.clone()],
        ..config.bus.clone()
    };
    let learner_session = learner_bus.open()?;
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
    observer.started(&Started {
        run_dir: run_dir.clone(),
        run: config.run.clone(),
        learner_endpoint: loopback,
    });

    let started = Instant::now();
    let deadline = config
        .train
        .minutes
        .map(|minutes| started + Duration::from_secs_f64(minutes.max(0.0) * 60.0));
    let mut last_status: Option<Status> = None;
    while !shutdown.is_cancelled() {
        if let Ok(Some(sample)) = status_sub.recv_timeout(Duration::from_millis(200)) {
            if let Some(status) = Status::from_json(&sample.payload().to_bytes()) {
                observer.status(&status);
                log.line(&status_line(&status));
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

    let actor_result = actor_thread.join();
    let learner_result = learner_thread.join();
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
    };
    log.line(&report.end_line());
    log.line(&report.bus_line());
    Ok(report)
}

fn free_port() -> Result<u16, ClusterError> {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|listener| listener.local_addr())
        .map(|addr| addr.port())
        .map_err(ClusterError::io("cannot find a free port on", "127.0.0.1"))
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
        let games = TrainRequest {
            name: None,
            games: vec!["127.0.0.1:7001".into(), "localhost:7002".into()],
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
            games: vec!["127.0.0.1:7001".into()],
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
