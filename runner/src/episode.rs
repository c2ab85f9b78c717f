//! One game driven by a policy ([`Episode`]), and one decision of several at once
//! ([`decide_batch`]).

use crate::figures::{end_of, FinishedRun, RunFigures};
use rally_agent::augment::Shift;
use rally_agent::{
    Action, ActorCritic, AgentError, Augment, LstmState, PolicyInput, RewardSource, Sampling,
};
use rally_game_bridge::{EnvError, Environment, GameFrame, ResetTo, StepAction, Stepped};
use rally_records::RunEnd;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// What stops a drive.
#[derive(Debug, thiserror::Error)]
pub enum RunnerError {
    #[error("policy: {0}")]
    Agent(#[from] AgentError),
    #[error("game: {0}")]
    Env(#[from] EnvError),
    #[error("runner: {0}")]
    Config(String),
    /// `--reward game` on a game that defines no reward of its own: a setting to change, not a
    /// connection to retry.
    #[error(
        "the game at {game} sends no reward of its own (Observation.reward), but the reward is \
         the game's (--reward game, actor.reward = \"game\"): use a reward computed from the \
         telemetry (--reward ours, mnih, ours-margin or ours-sigmoid), or a game server that \
         sends its rewards"
    )]
    NoGameReward {
        /// The game server's address (`in-process` for a local game).
        game: String,
    },
}

impl RunnerError {
    /// Whether a new connection to the game may succeed where this failed (the game's own
    /// failures may pass; a policy error or a setting the game does not support do not).
    pub fn is_retryable(&self) -> bool {
        match self {
            RunnerError::Env(err) => err.is_retryable(),
            _ => false,
        }
    }
}

/// How episodes are driven.
#[derive(Clone, Debug, PartialEq)]
pub struct RunnerConfig {
    /// Game frames each decision is held for (Mnih et al.'s action repeat); the game runs them
    /// and renders only the last.
    pub action_repeat: u32,
    /// Where each decision's reward comes from: a formula on every frame's telemetry, or the
    /// game's own reward; `None` computes none (evaluation without `--reward`).
    pub reward: Option<RewardSource>,
    /// A run stops (`step_limit`, not a crash) after this many frames; 0: only the game's limits.
    pub max_frames_per_run: u32,
    /// Who holds the action for the repeated frames.
    pub repeat_on: RepeatOn,
    /// Subtracted from the reward of the decision that ends a run in a crash (stuck, wrong way,
    /// off the road), in the reward's units (1 = one frame on the centre line at 100 km/h).
    /// The paper's rewards alone make a crash cost nothing beyond the rewards it forgoes: a
    /// policy whose driving still earns less than 0 learns to stop and be ended as stuck
    /// (docs/training.md, "Learning, diagnosed"). 0: none. Not in the run's `total_reward`.
    pub crash_penalty: f32,
    /// How the images the policy sees are changed: for training only (evaluation and
    /// explanations leave it [`Augment::None`]). It changes the observation itself, so that
    /// acting and the gradient see the same image (changing it only in the gradient's pass would
    /// make the on-policy A3C gradient off-policy). One shift per decision, drawn when the frame
    /// arrives; the rollout's bootstrap observation of that frame has the same one.
    pub augment: Augment,
    /// Seeds the augmentation's draws (workers pass the game's seed, so a game's shifts repeat).
    pub augment_seed: u64,
}

/// Who runs a decision's repeated frames.
#[derive(
    Clone,
    Copy,
    Debug,
    Default,
    PartialEq,
    Eq,
    serde::Serialize,
    serde::Deserialize,
    strum::Display,
    strum::EnumString,
)]
#[serde(rename_all = "lowercase")]
#[strum(serialize_all = "lowercase")]
pub enum RepeatOn {
    /// One `Step` with the repeat: the game runs the frames and renders only the last.
    #[default]
    Game,
    /// One single-frame `Step` per frame, each rendered and answered (for game servers that
    /// predate `Step.repeat`, and as the baseline of the throughput benchmark).
    Client,
}

impl Default for RunnerConfig {
    fn default() -> Self {
        Self {
            action_repeat: 4,
            reward: None,
            max_frames_per_run: 0,
            repeat_on: RepeatOn::Game,
            crash_penalty: 0.0,
            augment: Augment::None,
            augment_seed: 0,
        }
    }
}

/// One decision of one episode: what the policy saw and chose, and what it earned.
#[derive(Debug)]
pub struct Decision {
    pub observation: PolicyInput,
    pub action: Action,
    /// The value of `observation`.
    pub value: f32,
    /// The rewards of the frames the action was held for, summed.
    pub reward: f32,
    /// Frames the game ran for it (fewer than the action repeat when the run ended).
    pub frames: u32,
    /// The run ended at this decision; the episode waits for [`Episode::reset`].
    pub finished: Option<FinishedRun>,
}

/// One game and the policy's side of its current run: the frame it sees, its LSTM state, its
/// previous action and the run's figures so far.
pub struct Episode<E> {
    env: E,
    config: RunnerConfig,
    frame: GameFrame,
    state: LstmState,
    prev_action: Option<Action>,
    figures: RunFigures,
    ended: bool,
    /// Draws the augmentation's shifts (nothing is drawn without one).
    augment_rng: StdRng,
    /// The shift of the current frame's image as the policy sees it.
    shift: Shift,
}

impl<E: Environment> Episode<E> {
    /// Resets `env` to `to` and starts a run with `model`'s initial state.
    pub fn start(
        mut env: E,
        config: RunnerConfig,
        model: &ActorCritic,
        to: ResetTo,
    ) -> Result<Self, RunnerError> {
        if config.action_repeat == 0 {
            return Err(RunnerError::Config(
                "action_repeat must be at least 1".into(),
            ));
        }
        let frame = env.reset(to)?;
        check_game_reward(&env, &config, &frame)?;
        let mut augment_rng = StdRng::seed_from_u64(config.augment_seed);
        let shift = config.augment.draw(&mut augment_rng);
        Ok(Self {
            figures: RunFigures::new(&frame.telemetry),
            env,
            config,
            frame,
            state: model.initial_state(),
            prev_action: None,
            ended: false,
            augment_rng,
            shift,
        })
    }

    /// Starts the next run (after one ended, or to abandon the current one).
    pub fn reset(&mut self, to: ResetTo) -> Result<(), RunnerError> {
        self.frame = self.env.reset(to)?;
        check_game_reward(&self.env, &self.config, &self.frame)?;
        self.figures = RunFigures::new(&self.frame.telemetry);
        self.state = LstmState {
            h: self.state.h.zeros_like(),
            c: self.state.c.zeros_like(),
        };
        self.prev_action = None;
        self.ended = false;
        self.shift = self.config.augment.draw(&mut self.augment_rng);
        Ok(())
    }

    /// What the policy sees now (a copy: e.g. a rollout's bootstrap observation), augmented as
    /// the next decision's will be.
    pub fn observation(&self) -> PolicyInput {
        PolicyInput {
            image: self.seen(self.frame.image.clone()),
            speed_mps: self.frame.telemetry.speed_mps,
            prev_action: self.prev_action,
        }
    }

    /// The LSTM state the next decision starts from.
    pub fn state(&self) -> &LstmState {
        &self.state
    }

    /// The frame the policy sees now, as the game rendered it (before any augmentation).
    pub fn frame(&self) -> &GameFrame {
        &self.frame
    }

    /// The run so far.
    pub fn figures(&self) -> &RunFigures {
        &self.figures
    }

    pub fn env(&self) -> &E {
        &self.env
    }

    pub fn into_env(self) -> E {
        self.env
    }

    /// One decision of this game alone (see [`decide_batch`]).
    pub fn decide<R: Rng + ?Sized>(
        &mut self,
        model: &ActorCritic,
        sampling: Sampling,
        rng: &mut R,
    ) -> Result<Decision, RunnerError> {
        let mut one = decide_batch(model, std::slice::from_mut(self), sampling, rng)?;
        one.remove(0)
    }

    /// `image` (the current frame's) as the policy sees it: shifted when augmenting.
    fn seen(&self, image: Vec<u8>) -> Vec<u8> {
        let welcome = self.env.welcome();
        let (width, height) = (welcome.image_width as usize, welcome.image_height as usize);
        self.shift.apply(image, width, height)
    }

    /// Frames the next decision holds its action for.
    fn repeat(&self) -> u32 {
        let limit = self.config.max_frames_per_run;
        if limit == 0 {
            return self.config.action_repeat;
        }
        let left = limit.saturating_sub(self.figures.frames()).max(1);
        self.config.action_repeat.min(left)
    }

    /// Takes in what the game answered to `action`; `next` is the LSTM state after it. Returns
    /// the decision's reward and the frames it ran.
    fn apply(
        &mut self,
        stepped: Stepped,
        action: Action,
        next: LstmState,
    ) -> Result<(f32, u32), RunnerError> {
        check_game_reward(&self.env, &self.config, &stepped.frame)?;
        let formula = self.config.reward.and_then(RewardSource::formula);
        let mut reward = 0.0;
        for t in &stepped.frames {
            let frame_reward = formula.map_or(0.0, |kind| {
                kind.reward(
                    t.speed_mps,
                    t.heading_error_rad,
                    t.lateral_offset_m,
                    t.road_width_m,
                )
            });
            self.figures.add_frame(t, frame_reward);
            reward += frame_reward;
        }
        if self.config.reward == Some(RewardSource::Game) {
            // Checked above: the game's reward for all the frames the step ran, summed.
            let game_reward = stepped.frame.reward.unwrap_or(0.0);
            // A NaN or infinite reward never reaches the returns (as the formulas' inputs).
            reward = if game_reward.is_finite() {
                game_reward
            } else {
                0.0
            };
            self.figures.add_reward(reward);
        }
        self.frame = stepped.frame;
        self.shift = self.config.augment.draw(&mut self.augment_rng);
        self.state = next;
        self.prev_action = Some(action);
        Ok((reward, stepped.frames.len() as u32))
    }

    /// With [`RepeatOn::Client`], the rest of the decision's frames one Step at a time after
    /// the `first`, ending early with the run; with [`RepeatOn::Game`], `first` is all of them.
    fn repeat_on_the_client(
        &mut self,
        first: Stepped,
        action: Action,
    ) -> Result<Stepped, EnvError> {
        if self.config.repeat_on == RepeatOn::Game {
            return Ok(first);
        }
        let repeat = self.repeat() as usize;
        let mut stepped = first;
        while stepped.frames.len() < repeat && !stepped.frame.done {
            let next = self.env.step(step_action(action), 1)?;
            stepped.frames.extend(next.frames);
            // The game's rewards of the single-frame steps, summed as one Step would have; a
            // step without one leaves the sum without one.
            let reward = stepped
                .frame
                .reward
                .zip(next.frame.reward)
                .map(|(a, b)| a + b);
            stepped.frame = next.frame;
            stepped.frame.reward = reward;
        }
        Ok(stepped)
    }

    /// How the run ended at the current frame, if it did.
    fn end(&self) -> Option<RunEnd> {
        if self.frame.done {
            // A game that ends a run without a reason: counted as a clock, not a crash.
            return Some(end_of(self.frame.end_reason).unwrap_or(RunEnd::TimeLimit));
        }
        let limit = self.config.max_frames_per_run;
        (limit > 0 && self.figures.frames() >= limit).then_some(RunEnd::StepLimit)
    }
}

/// With the game's reward chosen, `frame` must carry one.
fn check_game_reward<E: Environment>(
    env: &E,
    config: &RunnerConfig,
    frame: &GameFrame,
) -> Result<(), RunnerError> {
    if config.reward == Some(RewardSource::Game) && frame.reward.is_none() {
        let game = env
            .address()
            .map_or_else(|| "in-process".to_string(), |addr| addr.to_string());
        return Err(RunnerError::NoGameReward { game });
    }
    Ok(())
}

/// One decision for every episode: one forward pass over all their current observations, then
/// every game's step started before any is waited for. A failed game fails only its own entry
/// (reconnect it and start a new episode, unless [`RunnerError::NoGameReward`] says the
/// game cannot serve this run); a policy error fails the whole call.
pub fn decide_batch<E: Environment, R: Rng + ?Sized>(
    model: &ActorCritic,
    episodes: &mut [Episode<E>],
    sampling: Sampling,
    rng: &mut R,
) -> Result<Vec<Result<Decision, RunnerError>>, AgentError> {
    if let Some(i) = episodes.iter().position(|e| e.ended) {
        return Err(AgentError::Input(format!(
            "episode {i} has ended: reset it before deciding"
        )));
    }
    if episodes.is_empty() {
        return Ok(Vec::new());
    }
    let observations: Vec<PolicyInput> = episodes
        .iter_mut()
        .map(|e| {
            // The step's answer replaces the frame; the image moves into the observation.
            let image = std::mem::take(&mut e.frame.image);
            PolicyInput {
                image: e.seen(image),
                speed_mps: e.frame.telemetry.speed_mps,
                prev_action: e.prev_action,
            }
        })
        .collect();
    let states: Vec<&LstmState> = episodes.iter().map(|e| &e.state).collect();
    let inputs: Vec<&PolicyInput> = observations.iter().collect();
    let (actions, values, next) =
        model.act_batch(&inputs, &LstmState::cat(&states), sampling, rng)?;
    let started: Vec<Result<(), EnvError>> = episodes
        .iter_mut()
        .zip(&actions)
        .map(|(e, &action)| {
            let repeat = match e.config.repeat_on {
                RepeatOn::Game => e.repeat(),
                RepeatOn::Client => 1,
            };
            e.env.start_step(step_action(action), repeat)
        })
        .collect();
    let mut decisions = Vec::with_capacity(episodes.len());
    for (i, ((episode, started), observation)) in episodes
        .iter_mut()
        .zip(started)
        .zip(observations)
        .enumerate()
    {
        let stepped = started
            .and_then(|()| episode.env.finish_step())
            .and_then(|first| episode.repeat_on_the_client(first, actions[i]))
            .map_err(RunnerError::from)
            .and_then(|stepped| episode.apply(stepped, actions[i], next.row(i)));
        decisions.push(stepped.map(|(mut reward, frames)| {
            episode.figures.add_decision(actions[i], values[i], frames);
            let finished = episode.end().map(|end| {
                if end.is_crash() && episode.config.reward.is_some() {
                    reward -= episode.config.crash_penalty;
                }
                episode.ended = true;
                let frame_rate = episode.env.welcome().frame_rate_hz;
                episode
                    .figures
                    .finish(&episode.frame.telemetry, end, frame_rate)
            });
            Decision {
                observation,
                action: actions[i],
                value: values[i],
                reward,
                frames,
                finished,
            }
        }));
    }
    Ok(decisions)
}

/// The game's form of an action.
fn step_action(action: Action) -> StepAction {
    match action {
        Action::Class(class) => StepAction::Class(class),
        Action::Continuous(controls) => StepAction::Controls(controls),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rally_agent::{EncoderKind, HeadKind, ModelConfig, RewardKind};
    use rally_game_bridge::{LocalGame, LocalOptions};
    use rand::SeedableRng;
    use std::sync::Arc;

    fn small_model() -> ActorCritic {
        tch::manual_seed(3);
        let config = ModelConfig {
            image_width: 32,
            image_height: 32,
            ..ModelConfig::new(EncoderKind::Mnih, HeadKind::Discrete)
        };
        ActorCritic::new(&config, tch::Device::Cpu)
    }

    fn game(seed: u64) -> LocalGame {
        let stage = Arc::new(rally_sim::Stage::load("coast").unwrap());
        let options = LocalOptions {
            image_width: 32,
            image_height: 32,
            seed,
            ..LocalOptions::default()
        };
        LocalGame::new(stage, &options).unwrap()
    }

    /// Decisions of `episodes` games for `steps` steps, one batch per step: (reward, frames,
    /// first image byte sum) per decision.
    fn drive(config: RunnerConfig, games: u64, steps: usize) -> Vec<(f32, u32, u64)> {
        let model = small_model();
        let mut episodes: Vec<Episode<LocalGame>> = (0..games)
            .map(|g| Episode::start(game(g), config.clone(), &model, ResetTo::Start).unwrap())
            .collect();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let mut seen = Vec::new();
        for _ in 0..steps {
            for (i, d) in decide_batch(&model, &mut episodes, Sampling::Sample, &mut rng)
                .unwrap()
                .into_iter()
                .enumerate()
            {
                let d = d.unwrap();
                let image: u64 = d.observation.image.iter().map(|&b| u64::from(b)).sum();
                seen.push((d.reward, d.frames, image));
                if d.finished.is_some() {
                    episodes[i].reset(ResetTo::Start).unwrap();
                }
            }
        }
        seen
    }

    #[test]
    fn repeating_on_the_client_gives_what_the_game_gives() {
        let on = |repeat_on| RunnerConfig {
            action_repeat: 4,
            reward: Some(RewardKind::default().into()),
            repeat_on,
            ..RunnerConfig::default()
        };
        let game_side = drive(on(RepeatOn::Game), 2, 12);
        assert_eq!(game_side, drive(on(RepeatOn::Client), 2, 12));
        assert!(game_side.iter().all(|&(_, frames, _)| frames == 4));
        assert!(game_side.iter().any(|&(reward, _, _)| reward != 0.0));
    }

    /// The shift (at most `SHIFT_PAD` px, edges replicated) that makes `seen` out of `rendered`.
    fn shift_between(rendered: &[u8], seen: &[u8]) -> Option<Shift> {
        let pad = rally_agent::augment::SHIFT_PAD;
        (-pad..=pad)
            .flat_map(|dy| (-pad..=pad).map(move |dx| Shift { dx, dy }))
            .find(|shift| shift.apply(rendered.to_vec(), 32, 32) == seen)
    }

    /// (image rendered, image the decision saw) of 24 decisions of one game.
    fn seen_images(augment: Augment) -> Vec<(Vec<u8>, Vec<u8>)> {
        let model = small_model();
        let config = RunnerConfig {
            augment,
            augment_seed: 11,
            ..RunnerConfig::default()
        };
        let mut episode = Episode::start(game(0), config, &model, ResetTo::Start).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        let mut seen = Vec::new();
        for _ in 0..24 {
            let rendered = episode.frame().image.clone();
            let bootstrap = episode.observation().image;
            let d = episode.decide(&model, Sampling::Sample, &mut rng).unwrap();
            // A rollout's bootstrap observation is the image its next decision acts on.
            assert_eq!(bootstrap, d.observation.image);
            if d.finished.is_some() {
                episode.reset(ResetTo::Start).unwrap();
            }
            seen.push((rendered, d.observation.image));
        }
        seen
    }

    #[test]
    fn random_shifts_move_what_the_policy_sees_and_none_leaves_it_as_rendered() {
        for (rendered, seen) in seen_images(Augment::None) {
            assert_eq!(rendered, seen);
        }
        let shifted = seen_images(Augment::RandomShift);
        for (i, (rendered, seen)) in shifted.iter().enumerate() {
            assert!(
                shift_between(rendered, seen).is_some(),
                "decision {i}: not a shift of the rendered image by at most 4 px"
            );
        }
        let moved = shifted.iter().filter(|(r, s)| r != s).count();
        assert!(
            moved > shifted.len() / 2,
            "{moved} of {} moved",
            shifted.len()
        );
        assert_eq!(shifted, seen_images(Augment::RandomShift), "seeded");
    }

    #[test]
    fn runs_are_not_augmented_unless_asked() {
        // Evaluation and explanations build their RunnerConfig from the default.
        assert_eq!(RunnerConfig::default().augment, Augment::None);
    }

    #[test]
    fn a_frame_cap_ends_the_run_exactly_and_an_ended_episode_must_be_reset() {
        let model = small_model();
        let config = RunnerConfig {
            action_repeat: 4,
            max_frames_per_run: 10,
            ..RunnerConfig::default()
        };
        let mut episode = Episode::start(game(0), config, &model, ResetTo::Start).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let frames: Vec<u32> = (0..3)
            .map(|_| episode.decide(&model, Sampling::Greedy, &mut rng).unwrap())
            .map(|d| {
                if let Some(run) = &d.finished {
                    assert_eq!((run.frames, run.end), (10, RunEnd::StepLimit));
                }
                d.frames
            })
            .collect();
        assert_eq!(frames, [4, 4, 2]);
        let err = episode
            .decide(&model, Sampling::Greedy, &mut rng)
            .unwrap_err();
        assert!(err.to_string().contains("reset it"), "{err}");
        episode.reset(ResetTo::Start).unwrap();
        assert_eq!(episode.figures().frames(), 0);
        assert!(episode.decide(&model, Sampling::Greedy, &mut rng).is_ok());
    }

    #[test]
    fn only_a_crash_costs_the_crash_penalty() {
        // Two games of an untrained policy, runs capped at 400 frames: some end in crashes,
        // some at the cap (a clock, not a crash). (reward, how the run ended) per decision.
        let drive = |crash_penalty| {
            let config = RunnerConfig {
                reward: Some(RewardKind::default().into()),
                max_frames_per_run: 400,
                crash_penalty,
                ..RunnerConfig::default()
            };
            let model = small_model();
            let mut episodes: Vec<Episode<LocalGame>> = (0..2)
                .map(|g| Episode::start(game(g), config.clone(), &model, ResetTo::Start).unwrap())
                .collect();
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
            let mut seen = Vec::new();
            for _ in 0..400 {
                let decisions = decide_batch(&model, &mut episodes, Sampling::Sample, &mut rng);
                for (i, d) in decisions.unwrap().into_iter().enumerate() {
                    let d = d.unwrap();
                    let end = d.finished.as_ref().map(|run| run.end);
                    seen.push((d.reward, end));
                    if end.is_some() {
                        episodes[i].reset(ResetTo::Start).unwrap();
                    }
                }
            }
            seen
        };
        let (plain, penalised) = (drive(0.0), drive(50.0));
        let ends: Vec<_> = plain.iter().filter_map(|&(_, end)| end).collect();
        assert!(ends.iter().any(|e| e.is_crash()), "{ends:?}");
        assert!(ends.contains(&RunEnd::StepLimit), "{ends:?}");
        // The same seeds drive the same frames: only the crashing decisions differ, by 50.
        assert_eq!(plain.len(), penalised.len());
        for (&(a, end), &(b, end_b)) in plain.iter().zip(&penalised) {
            assert_eq!(end, end_b);
            let expected = if end.is_some_and(RunEnd::is_crash) {
                a - 50.0
            } else {
                a
            };
            assert_eq!(b, expected, "{end:?}");
        }
    }
}
