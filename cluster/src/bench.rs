//! The compute limit of training on this machine (`rally bench compute`): what acting and the
//! A3C update of one env step cost one core, so that `rally train`'s env steps/s can be read
//! as a share of it (scripts/bench-throughput.sh puts both in one run).

use crate::ClusterError;
use rally_agent::{
    compute_gradients, A3cConfig, Action, ActorCritic, EncoderKind, HeadKind, ModelConfig,
    PolicyInput, Rollout, RolloutStep, Sampling,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::time::Instant;

/// The cost of one env step on one libtorch thread.
#[derive(Debug, Clone, PartialEq)]
pub struct ComputeLimit {
    pub model: String,
    pub t_max: usize,
    /// Acting (batch 1), ms per env step.
    pub act_ms: f64,
    /// The t_max-step update, ms per env step.
    pub update_ms: f64,
    pub cores: usize,
}

impl ComputeLimit {
    /// Env steps per second one core can act and learn.
    pub fn steps_per_s_per_core(&self) -> f64 {
        1e3 / (self.act_ms + self.update_ms)
    }
}

/// Times `updates` rollouts of `t_max` steps (after 3 untimed) on random images.
pub fn compute_limit(
    encoder: EncoderKind,
    t_max: usize,
    updates: usize,
) -> Result<ComputeLimit, ClusterError> {
    if t_max == 0 || updates == 0 {
        return Err(ClusterError::Config(
            "--t-max and --updates must be at least 1".into(),
        ));
    }
    tch::set_num_threads(1);
    tch::manual_seed(0);
    let config = ModelConfig::new(encoder, HeadKind::Discrete);
    let mut model = ActorCritic::try_new(&config, tch::Device::Cpu)?;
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
        let mut state = model.initial_state();
        let initial_state = state.detached();
        let mut steps = Vec::with_capacity(t_max);
        let mut prev = None;
        for _ in 0..t_max {
            let obs = observation(&mut rng, prev);
            let started = Instant::now();
            let (action, _, next) = model.act(&obs, &state, Sampling::Sample, &mut rng)?;
            if round >= 3 {
                act_s += started.elapsed().as_secs_f64();
            }
            state = next;
            prev = Some(action);
            steps.push(RolloutStep {
                observation: obs,
                action,
                reward: 0.5,
            });
        }
        let rollout = Rollout {
            initial_state,
            steps,
            bootstrap: Some(observation(&mut rng, prev.or(Some(Action::Class(0))))),
        };
        let started = Instant::now();
        compute_gradients(&mut model, &rollout, &a3c)?;
        if round >= 3 {
            update_s += started.elapsed().as_secs_f64();
        }
    }
    let steps = (updates * t_max) as f64;
    Ok(ComputeLimit {
        model: model.id(),
        t_max,
        act_ms: act_s / steps * 1e3,
        update_ms: update_s / steps * 1e3,
        cores: std::thread::available_parallelism().map_or(1, |n| n.get()),
    })
}
