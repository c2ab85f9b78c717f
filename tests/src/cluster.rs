//! Starting the parts of a cluster as real `rally` processes: game servers, a learner and
//! actors on loopback, or an actor "host" in a network namespace.

use crate::Service;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// Small images and the small encoder keep the networks fast.
pub const SMALL_MODEL: [&str; 4] = ["--encoder", "mnih", "--image-size", "32"];

/// A run on loopback: its bus endpoint (the learner listens there), game addresses, run folder
/// and the folder of the processes' logs. Ports come from the OS: the first learner and each
/// game server's first process listen on port 0 and report the port they got; a restart takes
/// the same one again (what the actors connect to), as a restarted service would.
pub struct LoopbackRun {
    pub run: String,
    /// The learner's zenoh link protocol: `tcp` unless a test sets another (`quic`).
    pub bus_protocol: &'static str,
    endpoint: OnceLock<String>,
    games: Vec<OnceLock<String>>,
    pub run_dir: PathBuf,
    pub logs: PathBuf,
}

impl LoopbackRun {
    /// A run with `games` game servers (none started yet); logs and the run folder in `dir`.
    pub fn new(dir: &Path, run: &str, games: usize) -> LoopbackRun {
        LoopbackRun {
            run: run.into(),
            bus_protocol: "tcp",
            endpoint: OnceLock::new(),
            games: (0..games).map(|_| OnceLock::new()).collect(),
            run_dir: dir.join("run"),
            logs: dir.to_path_buf(),
        }
    }

    /// The learner's endpoint; panics before the first learner started.
    pub fn endpoint(&self) -> &str {
        self.endpoint
            .get()
            .expect("start the learner first: its port comes from the OS")
    }

    /// The address of game `index`; panics before that server first started.
    pub fn game(&self, index: usize) -> &str {
        self.games[index]
            .get()
            .expect("start the game server first: its port comes from the OS")
    }

    /// `rally game` on game address `index` (track coast); `name` names its log.
    pub fn start_game(&self, index: usize, name: &str) -> Service {
        let listen = self.games[index]
            .get()
            .map_or("127.0.0.1:0", String::as_str)
            .to_string();
        let mut game = Service::start(
            name,
            &self.logs,
            &["game", "--listen", &listen, "--track", "coast"],
        );
        if self.games[index].get().is_none() {
            let addr = game.game_addr();
            let _ = self.games[index].set(addr);
        }
        game
    }

    /// Every game server, named game-0, game-1, ...
    pub fn start_games(&self) -> Vec<Service> {
        (0..self.games.len())
            .map(|index| self.start_game(index, &format!("game-{index}")))
            .collect()
    }

    /// `rally learner` listening on the run's endpoint, with the small model and `extra` flags.
    pub fn start_learner(&self, name: &str, extra: &[&str]) -> Service {
        let listen = self
            .endpoint
            .get()
            .cloned()
            .unwrap_or_else(|| format!("{}/127.0.0.1:0", self.bus_protocol));
        let mut args = vec![
            "learner",
            "--run",
            &self.run,
            "--run-dir",
            self.run_dir.to_str().expect("a UTF-8 path"),
            "--listen",
            &listen,
        ];
        args.extend(SMALL_MODEL);
        args.extend(extra);
        let mut learner = Service::start(name, &self.logs, &args);
        if self.endpoint.get().is_none() {
            let endpoint = learner.bus_endpoint(self.bus_protocol);
            let _ = self.endpoint.set(endpoint);
        }
        learner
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
            self.endpoint(),
            "--name",
            actor,
            "--workers",
            &workers,
            "--track",
            "coast",
            "--seed",
            "7",
        ];
        for index in 0..self.games.len() {
            args.extend(["--game", self.game(index)]);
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
