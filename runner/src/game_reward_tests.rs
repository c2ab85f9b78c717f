//! Tests of the game's own reward (`--reward game`) and end reasons of a foreign game, on a
//! scripted [`Environment`] that answers as a Gymnasium game served over the protocol would.

use crate::{decide_batch, Episode, RepeatOn, RunnerConfig, RunnerError};
use rally_agent::{
    ActorCritic, EncoderKind, HeadKind, ModelConfig, RewardKind, RewardSource, Sampling,
};
use rally_game_bridge::{EnvError, Environment, GameFrame, ResetTo, StepAction, Stepped};
use rally_proto::game::{EndReason, Telemetry, Welcome};
use rally_records::RunEnd;
use rand::SeedableRng;

const SIDE: u32 = 32;
/// What the scripted game earns per frame.
const PER_FRAME: f32 = 0.5;

/// A game whose runs last `length` frames and end with `end`; it earns [`PER_FRAME`] a frame
/// when `rewards` is set and sends no reward otherwise.
struct Scripted {
    welcome: Welcome,
    rewards: bool,
    /// Whether Steps' answers carry the reward too (not only Resets').
    step_rewards: bool,
    length: u64,
    end: EndReason,
    frame: u64,
    in_flight: Option<u32>,
}

impl Scripted {
    fn new(rewards: bool, length: u64, end: EndReason) -> Self {
        Self {
            welcome: Welcome {
                protocol_version: 1,
                stage: "tiny".into(),
                image_width: SIDE,
                image_height: SIDE,
                frame_rate_hz: 30.0,
                action_classes: 32,
                ..Welcome::default()
            },
            rewards,
            step_rewards: rewards,
            length,
            end,
            frame: 0,
            in_flight: None,
        }
    }

    fn frame(&self, reward: Option<f32>) -> GameFrame {
        let done = self.frame >= self.length;
        GameFrame {
            frame: self.frame,
            image: vec![0; (SIDE * SIDE * 3) as usize],
            telemetry: Telemetry {
                time_s: self.frame as f32 / 30.0,
                ..Telemetry::default()
            },
            done,
            end_reason: if done { self.end } else { EndReason::None },
            reward: reward.filter(|_| self.rewards),
        }
    }
}

impl Environment for Scripted {
    fn welcome(&self) -> &Welcome {
        &self.welcome
    }

    fn address(&self) -> Option<std::net::SocketAddr> {
        "127.0.0.1:9".parse().ok()
    }

    fn reset(&mut self, _to: ResetTo) -> Result<GameFrame, EnvError> {
        self.frame = 0;
        Ok(self.frame(Some(0.0)))
    }

    fn start_step(&mut self, _action: StepAction, repeat: u32) -> Result<(), EnvError> {
        self.in_flight = Some(repeat);
        Ok(())
    }

    fn finish_step(&mut self) -> Result<Stepped, EnvError> {
        let repeat = self.in_flight.take().ok_or(EnvError::NoStepInFlight)?;
        let ran = u64::from(repeat).min(self.length - self.frame);
        self.frame += ran;
        let reward = Some(ran as f32 * PER_FRAME).filter(|_| self.step_rewards);
        let frame = self.frame(reward);
        let frames = vec![frame.telemetry; ran as usize];
        Ok(Stepped { frame, frames })
    }
}

fn small_model() -> ActorCritic {
    tch::manual_seed(3);
    let config = ModelConfig {
        image_width: i64::from(SIDE),
        image_height: i64::from(SIDE),
        ..ModelConfig::new(EncoderKind::Mnih, HeadKind::Discrete)
    };
    ActorCritic::new(&config, tch::Device::Cpu)
}

/// The decisions of one run of `game`: (reward, frames) each, and how the run ended.
fn one_run(game: Scripted, config: RunnerConfig) -> (Vec<(f32, u32)>, crate::FinishedRun) {
    let model = small_model();
    let mut episode = Episode::start(game, config, &model, ResetTo::Default).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let mut seen = Vec::new();
    loop {
        let d = episode.decide(&model, Sampling::Sample, &mut rng).unwrap();
        seen.push((d.reward, d.frames));
        if let Some(run) = d.finished {
            return (seen, run);
        }
    }
}

fn game_reward(repeat_on: RepeatOn) -> RunnerConfig {
    RunnerConfig {
        action_repeat: 4,
        reward: Some(RewardSource::Game),
        repeat_on,
        crash_penalty: 50.0,
        ..RunnerConfig::default()
    }
}

#[test]
fn the_games_reward_is_the_decisions_and_game_over_is_terminal_without_a_penalty() {
    for repeat_on in [RepeatOn::Game, RepeatOn::Client] {
        let game = Scripted::new(true, 10, EndReason::GameOver);
        let (decisions, run) = one_run(game, game_reward(repeat_on));
        assert_eq!(decisions, [(2.0, 4), (2.0, 4), (1.0, 2)], "{repeat_on}");
        assert_eq!(run.end, RunEnd::GameOver);
        assert!(!run.end.is_crash() && !run.end.is_truncation());
        assert_eq!(run.total_reward, 5.0);
    }
    // A foreign game's time limit is a clock: the actor bootstraps there.
    let (_, run) = one_run(
        Scripted::new(true, 6, EndReason::TimeLimit),
        game_reward(RepeatOn::Game),
    );
    assert!(run.end.is_truncation(), "{:?}", run.end);
    // A telemetry reward ignores the game's (here: a car standing still earns nothing).
    let telemetry = RunnerConfig {
        reward: Some(RewardKind::Ours.into()),
        ..game_reward(RepeatOn::Game)
    };
    let (decisions, run) = one_run(Scripted::new(true, 8, EndReason::GameOver), telemetry);
    assert!(decisions.iter().all(|&(reward, _)| reward == 0.0));
    assert_eq!(run.total_reward, 0.0);
}

#[test]
fn a_game_without_rewards_under_the_game_reward_is_a_clear_error() {
    let model = small_model();
    let started = Episode::start(
        Scripted::new(false, 10, EndReason::GameOver),
        game_reward(RepeatOn::Game),
        &model,
        ResetTo::Default,
    );
    let err = started.err().expect("refused");
    assert!(matches!(err, RunnerError::NoGameReward { .. }), "{err}");
    assert!(!err.is_retryable());
    let text = err.to_string();
    assert!(
        text.contains("127.0.0.1:9") && text.contains("--reward ours") && text.contains("game"),
        "{text}"
    );
    // Without a reward asked for (evaluation), such a game drives as any other.
    let config = RunnerConfig {
        reward: None,
        ..game_reward(RepeatOn::Game)
    };
    let (_, run) = one_run(Scripted::new(false, 5, EndReason::GameOver), config);
    assert_eq!((run.frames, run.total_reward), (5, 0.0));
}

#[test]
fn rallys_own_game_sends_no_reward_so_the_game_reward_is_refused() {
    let stage = std::sync::Arc::new(rally_sim::Stage::load("coast").unwrap());
    let options = rally_game_bridge::LocalOptions {
        image_width: SIDE,
        image_height: SIDE,
        ..rally_game_bridge::LocalOptions::default()
    };
    let game = rally_game_bridge::LocalGame::new(stage, &options).unwrap();
    let model = small_model();
    let config = game_reward(RepeatOn::Game);
    let err = Episode::start(game, config, &model, ResetTo::Start)
        .err()
        .expect("refused");
    assert!(err.to_string().contains("in-process"), "{err}");
}

#[test]
fn a_step_without_the_games_reward_fails_that_game_alone() {
    let model = small_model();
    let mut reset_only = Scripted::new(true, 10, EndReason::GameOver);
    reset_only.step_rewards = false;
    let games = [reset_only, Scripted::new(true, 10, EndReason::GameOver)];
    let mut episodes: Vec<Episode<Scripted>> = games
        .into_iter()
        .map(|game| {
            Episode::start(game, game_reward(RepeatOn::Game), &model, ResetTo::Default).unwrap()
        })
        .collect();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
    let decisions = decide_batch(&model, &mut episodes, Sampling::Sample, &mut rng).unwrap();
    let err = decisions[0]
        .as_ref()
        .expect_err("no reward in the Step's answer");
    assert!(matches!(err, RunnerError::NoGameReward { .. }), "{err}");
    assert_eq!(decisions[1].as_ref().map(|d| d.reward).ok(), Some(2.0));
}
