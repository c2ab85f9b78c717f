//! `rally bench compute`: the compute limit of training on this machine
//! (`rally_studies::bench`): what acting and the A3C update of one env step cost one core.

use crate::say;
use anyhow::Result;
use clap::{Args as ClapArgs, Subcommand};
use rally_agent::{DeviceChoice, EncoderKind};

#[derive(ClapArgs, Debug)]
pub struct Args {
    #[command(subcommand)]
    pub what: What,
}

#[derive(Subcommand, Debug)]
pub enum What {
    /// Acting (batched over --batch games) and the update over their t_max-step rollouts, one
    /// libtorch thread, per env step.
    Compute(ComputeArgs),
}

#[derive(ClapArgs, Debug)]
pub struct ComputeArgs {
    #[arg(long, default_value = "mnih")]
    pub encoder: EncoderKind,
    /// Steps per update (the A3C rollout length; rally train's default is 20).
    #[arg(long, default_value_t = 20)]
    pub t_max: usize,
    /// Games per forward pass and rollouts per update (a worker's --envs-per-worker).
    #[arg(long, default_value_t = 1)]
    pub batch: usize,
    /// Where the network runs: auto, cpu or cuda.
    #[arg(long, default_value = "cpu")]
    pub device: DeviceChoice,
    /// Updates timed (after 3 untimed).
    #[arg(long, default_value_t = 30)]
    pub updates: usize,
}

pub fn run(args: Args) -> Result<()> {
    let What::Compute(args) = args.what;
    let limit = rally_studies::bench::compute_limit(
        args.encoder,
        args.t_max,
        args.batch,
        args.updates,
        args.device,
    )?;
    let per_step_ms = limit.act_ms + limit.update_ms;
    say!(
        "compute limit ({} on {}, t_max {}, batch {}, one thread): act {:.3} ms + update {:.3} ms = {per_step_ms:.3} ms per env step",
        limit.model, limit.device, limit.t_max, limit.batch, limit.act_ms, limit.update_ms
    );
    say!(
        "= {:.1} env steps/s per core, {:.1} on all {} cores (games, bridge, bus and learner not counted)",
        limit.steps_per_s_per_core(),
        limit.steps_per_s_per_core() * limit.cores as f64,
        limit.cores
    );
    Ok(())
}
