//! The compute limit of training on this machine (`rally bench compute`): what acting (batched
//! over a worker's games) and the A3C update of one env step cost one core, so that `rally train`'s env steps/s can be read
//! as a share of it (scripts/bench-throughput.sh puts both in one run).

use crate::StudyError;
use rally_agent::{
    compute_batch_gradients, A3cConfig, Action, ActorCritic, DeviceChoice, EncoderKind, HeadKind,
    LstmState, ModelConfig, PolicyInput, Rollout, RolloutStep, Sampling,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::time::Instant;

/// The cost of one env step on one libtorch thread, acting for `batch` games at once.
#[derive(Debug, Clone, PartialEq)]
pub struct ComputeLimit {
    pub model: String,
    pub device: String,
    pub t_max: usize,
    /// Games per forward pass (a worker's `envs_per_worker`).
    pub batch: usize,
    /// Acting (one forward pass for `batch` games), ms per env step.
    pub act_ms: f64,
    /// The update over `batch` rollouts of t_max steps, ms per env step.
    pub update_ms: f64,
    pub cores: usize,
}

impl ComputeLimit {
    /// Env steps per second one core can act and learn.
    pub fn steps_per_s_per_core(&self) -> f64 {
        1e3 / (self.act_ms + self.update_ms)
    }
}

/// Times `updates` updates (after 3 untimed), each over `batch` rollouts of `t_max` steps acted
/// `batch` games at a time, on random images.
pub fn compute_limit(
    encoder: EncoderKind,
    t_max: usize,
    batch: usize,
    updates: usize,
    device: DeviceChoice,
) -> Result<ComputeLimit, StudyError> {
    let device = device.resolve()?;
    if t_max == 0 || updates == 0 || batch == 0 {
        return Err(StudyError::Config(
            "--t-max, --batch and --updates must be at least 1".into(),
        ));
    }
    tch::set_num_threads(1);
    tch::manual_seed(0);
    let config = ModelConfig::new(encoder, HeadKind::Discrete);
    let mut model = ActorCritic::try_new(&config, device)?;
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let observation = |rng: &mut ChaCha8Rng, prev| PolicyInput {
        image: (0..config.image_bytes()).map(|_| rng.random()).collect(),
        speed_mps: 15.0,
        prev_action: prev,
    };
    let a3c = A3cConfig {
        t_max,
        ..A3cConfig::default()
    };
    let (mut act_s, mut update_s) = (0.0, 0.0);
    for round in 0..updates + 3 {
        let initial = LstmState::cat(&vec![&model.initial_state(); batch]);
        let mut state = initial.detached();
        let mut steps: Vec<Vec<RolloutStep>> = (0..batch).map(|_| Vec::new()).collect();
        let mut prev: Vec<Option<Action>> = vec![None; batch];
        for _ in 0..t_max {
            let obs: Vec<PolicyInput> = prev.iter().map(|&p| observation(&mut rng, p)).collect();
            let refs: Vec<&PolicyInput> = obs.iter().collect();
            let started = Instant::now();
            let (actions, _, next) = model.act_batch(&refs, &state, Sampling::Sample, &mut rng)?;
            if round >= 3 {
                act_s += started.elapsed().as_secs_f64();
            }
            state = next;
            for (game, (observation, action)) in obs.into_iter().zip(actions).enumerate() {
                prev[game] = Some(action);
                steps[game].push(RolloutStep {
                    observation,
                    action,
                    reward: 0.5,
                });
            }
        }
        let rollouts: Vec<Rollout> = steps
            .into_iter()
            .enumerate()
            .map(|(game, steps)| Rollout {
                initial_state: initial.row(game),
                steps,
                bootstrap: Some(observation(&mut rng, prev[game])),
            })
            .collect();
        let started = Instant::now();
        compute_batch_gradients(&mut model, &rollouts, &a3c)?;
        if round >= 3 {
            update_s += started.elapsed().as_secs_f64();
        }
    }
    let steps = (updates * t_max * batch) as f64;
    Ok(ComputeLimit {
        model: model.id(),
        device: format!("{device:?}").to_lowercase(),
        t_max,
        batch,
        act_ms: act_s / steps * 1e3,
        update_ms: update_s / steps * 1e3,
        cores: std::thread::available_parallelism().map_or(1, |n| n.get()),
    })
}
