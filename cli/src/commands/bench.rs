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
    /// The real learner against K simulated workers on hosts of W, through a zenoh router,
    /// and N weights subscribers: updates/s, the learner's time per update, weights delivery,
    /// staleness (docs/scaling.md).
    Learner(LearnerArgs),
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
    let args = match args.what {
        What::Compute(args) => args,
        What::Learner(args) => return learner(args),
    };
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

#[derive(ClapArgs, Debug)]
pub struct LearnerArgs {
    /// Workers (K) of the cases that measure updates/s and staleness, comma-separated.
    #[arg(long, value_delimiter = ',', default_values_t = [2u32, 8, 32])]
    pub workers: Vec<u32>,
    /// Workers per simulated host (W; K above W is spread over hosts of W).
    #[arg(long, default_value_t = 16)]
    pub workers_per_host: u32,
    /// Weights subscribers (N) of the delivery cases, comma-separated (none: no such case).
    #[arg(long, value_delimiter = ',', default_values_t = [1u32, 8, 32, 128])]
    pub subscribers: Vec<u32>,
    /// Workers putting gradients during the delivery cases.
    #[arg(long, default_value_t = 2)]
    pub subscriber_workers: u32,
    /// Gradients messages per second per worker (0: as fast as the learner's receipts allow).
    #[arg(long, default_value_t = 0.0)]
    pub rate: f64,
    /// Sum each host's workers' messages into one per round (no, yes, or both: each K twice).
    #[arg(long, default_value = "no")]
    pub reduce: String,
    /// What the messages are: loss (gradients the learner's RMSProp steps with) or change
    /// (hosts' weights changes, `local_steps`, which the learner adds).
    #[arg(long, default_value = "loss")]
    pub messages: String,
    /// Decisions (env steps) behind one worker's message: E games x t_max (6 x 20 by default).
    #[arg(long, default_value_t = 120)]
    pub decisions: u32,
    #[arg(long, default_value = "mnih")]
    pub encoder: EncoderKind,
    /// The learner's weights_interval_ms.
    #[arg(long, default_value_t = 100)]
    pub weights_interval_ms: u64,
    /// The learner's weights_dtype: f32 or bf16.
    #[arg(long, default_value = "f32", value_parser = crate::commands::values::serde_name::<rally_learner::WeightsDtype>)]
    pub weights_dtype: rally_learner::WeightsDtype,
    /// The learner's max_staleness: versions a message's weights may be behind.
    #[arg(long, default_value_t = rally_learner::LearnerConfig::default().max_staleness)]
    pub max_staleness: u64,
    /// Each sender's messages on their way without a receipt (the actors' gradients_in_flight).
    #[arg(long, default_value_t = 2)]
    pub in_flight: u64,
    /// router (everyone connects to a zenoh router) or direct (to the learner).
    #[arg(long, default_value = "router")]
    pub topology: rally_scale::Topology,
    /// Seconds measured per case, after --warmup seconds.
    #[arg(long, default_value_t = 8.0)]
    pub seconds: f64,
    #[arg(long, default_value_t = 3.0)]
    pub warmup: f64,
    /// libtorch threads (the learner's optimizer; 0: libtorch's default).
    #[arg(long, default_value_t = 0)]
    pub threads: i32,
    /// The figures as JSON lines, one per case, instead of the tables.
    #[arg(long)]
    pub json: bool,
}

fn learner(args: LearnerArgs) -> Result<()> {
    use rally_scale::bench::{run_sweep, Sweep};
    anyhow::ensure!(args.seconds > 0.0, "--seconds must be above 0");
    let reduce = match args.reduce.as_str() {
        "no" => vec![false],
        "yes" => vec![true],
        "both" => vec![false, true],
        other => anyhow::bail!("--reduce {other:?}: no, yes or both"),
    };
    let message_kind = match args.messages.as_str() {
        "loss" => rally_bus::GradientsKind::Loss,
        "change" => rally_bus::GradientsKind::WeightsChange,
        other => anyhow::bail!("--messages {other:?}: loss or change"),
    };
    if args.threads > 0 {
        tch::set_num_threads(args.threads);
    }
    let setup = rally_scale::Setup {
        message_kind,
        model: rally_agent::ModelConfig::new(args.encoder, rally_agent::HeadKind::Discrete),
        optimizer: rally_agent::RmsPropConfig::default(),
        warmup: std::time::Duration::from_secs_f64(args.warmup.max(0.0)),
        window: std::time::Duration::from_secs_f64(args.seconds),
        decisions_per_message: args.decisions,
        in_flight: args.in_flight,
        weights_interval_ms: args.weights_interval_ms,
        weights_dtype: args.weights_dtype,
        max_staleness: args.max_staleness,
    };
    let cases = Sweep {
        workers: args.workers,
        workers_per_host: args.workers_per_host,
        subscribers: args.subscribers,
        subscriber_workers: args.subscriber_workers,
        rate_per_worker: args.rate,
        reduce,
    }
    .cases();
    let json = args.json;
    let figures = run_sweep(args.topology, &setup, &cases, |measured| {
        if json {
            say!("{}", measured.to_json());
        }
    })?;
    if !json {
        say!("{}", rally_scale::report::tables(&figures));
    }
    Ok(())
}
