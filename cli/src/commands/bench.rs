//! `rally bench compute`: the compute limit of training on this machine
//! (`rally_cluster::bench`): what acting and the A3C update of one env step cost one core.

use anyhow::Result;
use clap::{Args as ClapArgs, Subcommand};
use rally_agent::EncoderKind;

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
    let What::Compute(args) = args.what;
    let limit = rally_cluster::bench::compute_limit(args.encoder, args.t_max, args.updates)?;
    let per_step_ms = limit.act_ms + limit.update_ms;
    println!(
        "compute limit ({}, t_max {}, one thread): act {:.3} ms + update {:.3} ms = {per_step_ms:.3} ms per env step",
        limit.model, limit.t_max, limit.act_ms, limit.update_ms
    );
    println!(
        "= {:.1} env steps/s per core, {:.1} on all {} cores (games, bridge, bus and learner not counted)",
        limit.steps_per_s_per_core(),
        limit.steps_per_s_per_core() * limit.cores as f64,
        limit.cores
    );
    Ok(())
}
