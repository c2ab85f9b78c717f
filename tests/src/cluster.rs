//! Starting the parts of a cluster as real `rally` processes: game servers, a learner and
//! actors on loopback, or an actor "host" in a network namespace.

use crate::{free_port, Service};
use std::path::{Path, PathBuf};

/// Small images and the small encoder keep the networks fast.
pub const SMALL_MODEL: [&str; 4] = ["--encoder", "mnih", "--image-size", "32"];

/// A run on loopback: its bus endpoint (the learner listens there), game addresses, run folder
/// and the folder of the processes' logs.
pub struct LoopbackRun {
    pub run: String,
    pub endpoint: String,
    pub games: Vec<String>,
    pub run_dir: PathBuf,
    pub logs: PathBuf,
}

impl LoopbackRun {
    /// Ports for the bus and `games` game servers (none started yet); logs and the run folder
    /// in `dir`.
    pub fn new(dir: &Path, run: &str, games: usize) -> LoopbackRun {
        LoopbackRun {
            run: run.into(),
            endpoint: format!("tcp/127.0.0.1:{}", free_port()),
            games: (0..games)
                .map(|_| format!("127.0.0.1:{}", free_port()))
                .collect(),
            run_dir: dir.join("run"),
            logs: dir.to_path_buf(),
        }
    }

    /// `rally game` on game address `index` (track coast); `name` names its log.
    pub fn start_game(&self, index: usize, name: &str) -> Service {
        Service::start(
            name,
            &self.logs,
            &["game", "--listen", &self.games[index], "--track", "coast"],
        )
    }

    /// Every game server, named game-0, game-1, ...
    pub fn start_games(&self) -> Vec<Service> {
        (0..self.games.len())
            .map(|index| self.start_game(index, &format!("game-{index}")))
            .collect()
    }

    /// `rally learner` listening on the run's endpoint, with the small model and `extra` flags.
    pub fn start_learner(&self, name: &str, extra: &[&str]) -> Service {
        let mut args = vec![
            "learner",
            "--run",
            &self.run,
            "--run-dir",
            self.run_dir.to_str().expect("a UTF-8 path"),
            "--listen",
            &self.endpoint,
        ];
        args.extend(SMALL_MODEL);
        args.extend(extra);
        Service::start(name, &self.logs, &args)
    }

    /// `rally actor` named `actor` with `workers` workers on all the run's games (worker i on
    /// game i modulo their number), connected to the learner, seed 7; `log` names its log.
    pub fn start_actor(&self, log: &str, actor: &str, workers: usize) -> Service {
        self.start_actor_with(log, actor, workers, &[])
    }

    /// [`LoopbackRun::start_actor`] with `extra` flags.
    pub fn start_actor_with(
        &self,
        log: &str,
        actor: &str,
        workers: usize,
        extra: &[&str],
    ) -> Service {
        let workers = workers.to_string();
        let mut args = vec![
            "actor",
            "--run",
            &self.run,
            "--connect",
            &self.endpoint,
            "--name",
            actor,
            "--workers",
            &workers,
            "--track",
            "coast",
            "--seed",
            "7",
        ];
        for game in &self.games {
            args.extend(["--game", game.as_str()]);
        }
        // One game per worker unless the test says otherwise: the fault tests count games.
        if !extra.contains(&"--envs-per-worker") {
            args.extend(["--envs-per-worker", "1"]);
        }
        args.extend(SMALL_MODEL);
        args.extend(extra);
        Service::start(log, &self.logs, &args)
    }
}

/// An actor "host" in namespace `netns`: a game server on its loopback and an actor named
/// `name` of run `run` with one worker, joining the bus with the flags `bus`.
pub fn start_actor_host(
    netns: &str,
    run: &str,
    bus: &[&str],
    name: &str,
    logs: &Path,
) -> [Service; 2] {
    let game = Service::start_in_netns(
        netns,
        &format!("game-{name}"),
        logs,
        &["game", "--listen", "127.0.0.1:9000", "--track", "coast"],
    );
    let mut args = vec![
        "actor",
        "--run",
        run,
        "--name",
        name,
        "--workers",
        "1",
        "--envs-per-worker",
        "1",
        "--game",
        "127.0.0.1:9000",
        "--track",
        "coast",
    ];
    args.extend(bus);
    args.extend(SMALL_MODEL);
    let actor = Service::start_in_netns(netns, &format!("actor-{name}"), logs, &args);
    [game, actor]
}
