//! `rally bench compute`: the compute limit of training on this machine: what acting and the
//! A3C update of one env step cost one core, so that `rally train`'s env steps/s can be read
//! as a share of it (scripts/bench-throughput.sh puts both in one run).

use anyhow::Result;
use clap::{Args as ClapArgs, Subcommand};
use rally_agent::{
    compute_gradients, A3cConfig, Action, ActorCritic, EncoderKind, HeadKind, ModelConfig,
    PolicyInput, Rollout, RolloutStep, Sampling,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::time::Instant;

#[derive(ClapArgs, Debug)]
pub struct Args {
    #[command(subcommand)]
    pub what: What,
}

#[derive(Subcommand, Debug)]
pub enum What {
    /// Acting (batch 1) and the t_max-step update, one libtorch thread, per env step.
    Compute(ComputeArgs),
}

#[derive(ClapArgs, Debug)]
pub struct ComputeArgs {
    #[arg(long, default_value = "mnih")]
    pub encoder: EncoderKind,
    /// Steps per update (the A3C rollout length; rally train's default is 20).
    #[arg(long, default_value_t = 20)]
    pub t_max: usize,
    /// Updates timed (after 3 untimed).
    #[arg(long, default_value_t = 30)]
    pub updates: usize,
}

pub fn run(args: Args) -> Result<()> {
    match args.what {
        What::Compute(compute) => run_compute(compute),
    }
}

fn run_compute(args: ComputeArgs) -> Result<()> {
    anyhow::ensure!(
        args.t_max > 0 && args.updates > 0,
        "--t-max and --updates must be at least 1"
    );
    tch::set_num_threads(1);
    tch::manual_seed(0);
    let config = ModelConfig::new(args.encoder, HeadKind::Discrete);
    let mut model = ActorCritic::try_new(&config, tch::Device::Cpu)?;
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let observation = |rng: &mut ChaCha8Rng, prev| PolicyInput {
        image: (0..config.image_bytes()).map(|_| rng.random()).collect(),
        speed_mps: 15.0,
        prev_action: prev,
    };
    let a3c = A3cConfig {
        t_max: args.t_max,
        ..A3cConfig::default()
    };
    let (mut act_s, mut update_s) = (0.0, 0.0);
    for round in 0..args.updates + 3 {
        let mut state = model.initial_state();
        let initial_state = state.detached();
        let mut steps = Vec::with_capacity(args.t_max);
        let mut prev = None;
        for _ in 0..args.t_max {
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
    let steps = (args.updates * args.t_max) as f64;
    let act_ms = act_s / steps * 1e3;
    let update_ms = update_s / steps * 1e3;
    let per_step_ms = act_ms + update_ms;
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    println!(
        "compute limit ({}, t_max {}, one thread): act {act_ms:.3} ms + update {update_ms:.3} ms = {per_step_ms:.3} ms per env step",
        model.id(),
        args.t_max
    );
    println!(
        "= {:.1} env steps/s per core, {:.1} on all {cores} cores (games, bridge, bus and learner not counted)",
        1e3 / per_step_ms,
        1e3 / per_step_ms * cores as f64
    );
    Ok(())
}
