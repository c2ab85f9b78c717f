//! A policy evaluated on a game server (`rally eval --game HOST:PORT`): any game of the
//! rally.game.v1 protocol, a rally server or a foreign one (e.g. a Gymnasium env served by
//! `rally_gym.serve`), whose stage rally need not know. The same runs and figures as
//! [`crate::evaluate`]; with a reward chosen, every run's return (`total_reward`) and their
//! mean (`mean_return`) too. The stage's geometry is only what the Welcome says: a game that
//! gives no stage length has no exploration (`n/a`) and its crash map is left out.

use crate::{check, EvalConfig, EvalError, EvalReport, EvalStart, RunLog, SpeedLimit};
use rally_agent::{ActorCritic, RewardSource};
use rally_game_bridge::{Backoff, EnvError, GameClient, ResetTo, SessionOptions};
use rally_runner::{Episode, RunnerConfig, RunnerError};
use std::time::Duration;

/// Which game server to evaluate on, and how.
#[derive(Debug, Clone, PartialEq)]
pub struct GameEval {
    /// `host:port`.
    pub addr: String,
    /// The Hello's stage: a name the server knows; empty for its default stage.
    pub stage: String,
    /// The reward each run sums into its return; `None` computes none (the figures alone).
    pub reward: Option<RewardSource>,
    /// Bounds the connect and every request.
    pub timeout: Duration,
}

/// Drives `config.runs` runs on `game`'s server with `model`; `on_run` sees each run as it
/// ends. The speed limit acts on an in-process game's frames only: it is refused here.
pub fn evaluate_on_game(
    model: &ActorCritic,
    game: &GameEval,
    config: &EvalConfig,
    mut on_run: impl FnMut(&rally_records::EvalRun),
) -> Result<EvalReport, EvalError> {
    check(config)?;
    if config.speed_limit != SpeedLimit::None {
        return Err(EvalError::Config(
            "a speed limit needs rally's own game in this process; evaluating on a game \
             server (--game) takes none"
                .into(),
        ));
    }
    let failed = |source: RunnerError| EvalError::GameServer {
        addr: game.addr.clone(),
        source,
    };
    let model_cfg = model.config();
    let options = SessionOptions {
        stage: game.stage.clone(),
        image_width: model_cfg.image_width as u32,
        image_height: model_cfg.image_height as u32,
        seed: config.seed,
        client_name: "rally eval".into(),
        ..SessionOptions::default()
    };
    let (client, welcome) = GameClient::connect_with_backoff(
        game.addr.as_str(),
        &options,
        game.timeout,
        &Backoff::default(),
    )
    .map_err(|err| failed(EnvError::from(err).into()))?;
    let runner = RunnerConfig {
        action_repeat: config.action_repeat,
        reward: game.reward,
        max_frames_per_run: config.max_frames_per_run,
        ..RunnerConfig::default()
    };
    let at = match config.start {
        EvalStart::Start => ResetTo::Start,
        EvalStart::Random => ResetTo::RandomCheckpoint,
    };
    let mut episode = Episode::start(client, runner, model, at).map_err(failed)?;
    let mut log = RunLog::new(welcome.stage_length_m, config.runs);
    let returns = game.reward.is_some();
    log.drive(&mut episode, model, config, at, returns, &mut on_run)
        .map_err(|err| match err {
            RunnerError::Agent(err) => err.into(),
            err => failed(err),
        })?;
    let _ = episode.into_env().close();
    let stage = match (welcome.stage.as_str(), game.stage.as_str()) {
        ("", "") => game.addr.clone(),
        ("", asked) => asked.to_string(),
        (named, _) => named.to_string(),
    };
    Ok(log.into_report(&stage, model.id(), config))
}
