//! `rally eval`: drives a trained (or untrained) policy on any stage and prints the paper's
//! figures; writes every run (runs.csv) and the whole report with its crash map (summary.json).

use super::printer::Printer;
use super::shared::RespawnArg;
use anyhow::{Context, Result};
use clap::Args as ClapArgs;
use rally_agent::Sampling;
use rally_cluster::experiment::evaluate_shown;
use rally_cluster::policy::{load_policy, run_folder_of, trained_action_repeat};
use rally_eval::{EvalConfig, EvalStart, SpeedLimit};
use rally_sim::Stage;
use std::path::PathBuf;
use std::sync::Arc;

#[derive(ClapArgs, Debug)]
pub struct Args {
    /// A checkpoint file, or a run folder (its latest checkpoint).
    #[arg(long, value_name = "PATH")]
    pub checkpoint: PathBuf,
    /// A built-in stage name (training or held-out, see `rally track list`) or a stage file.
    #[arg(long, default_value = "coast")]
    pub track: String,
    #[arg(long, default_value_t = 10)]
    pub runs: usize,
    /// Where each run starts.
    #[arg(long, value_enum, default_value = "start")]
    pub respawn: RespawnArg,
    /// Cap the speed: km/h, `design` (each section's design speed) or `none`.
    #[arg(long, default_value = "none", value_name = "KMH|design|none")]
    pub speed_limit: String,
    /// Pick the likeliest action instead of sampling from the policy.
    #[arg(long)]
    pub greedy: bool,
    /// End a run (not as a crash) after this many game frames; 0: the game's 20-minute limit.
    #[arg(long, default_value_t = 0)]
    pub max_steps: u32,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Evaluate a fresh, untrained network of the checkpoint's architecture (seeded by --seed):
    /// the baseline that training must beat.
    #[arg(long)]
    pub untrained: bool,
    /// Game frames each action is held for (default: the run's config.toml, else 4).
    #[arg(long, value_name = "FRAMES")]
    pub action_repeat: Option<u32>,
    /// Where summary.json and runs.csv go (default: <run folder>/eval/<track>-v<version>).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

pub fn run(args: Args) -> Result<()> {
    let policy = load_policy(&args.checkpoint, args.untrained, args.seed)?;
    let config = EvalConfig {
        action_repeat: match args.action_repeat {
            Some(frames) => frames,
            None => trained_action_repeat(&policy.file)?,
        },
        runs: args.runs,
        start: match args.respawn {
            RespawnArg::Start => EvalStart::Start,
            RespawnArg::RandomCheckpoint => EvalStart::Random,
        },
        seed: args.seed,
        speed_limit: args.speed_limit.parse::<SpeedLimit>()?,
        sampling: if args.greedy {
            Sampling::Greedy
        } else {
            Sampling::Sample
        },
        max_steps_per_run: args.max_steps,
    };
    let stage = Arc::new(
        Stage::load(&args.track).with_context(|| format!("cannot load stage {:?}", args.track))?,
    );
    let label = if args.untrained {
        "untrained".to_string()
    } else {
        format!("v{}", policy.version)
    };
    println!(
        "evaluating {} ({label}, {}, action repeat {}) on {} ({:.2} km): {} runs, start {:?}, speed limit {}",
        policy.file.display(),
        policy.model.id(),
        config.action_repeat,
        stage.name(),
        stage.length_m() / 1000.0,
        config.runs,
        args.respawn,
        config.speed_limit
    );
    let report = evaluate_shown(&mut Printer::default(), &policy.model, stage, &config)?;
    print!("{}", report.table());
    let out = args.out.unwrap_or_else(|| {
        run_folder_of(&policy.file)
            .join("eval")
            .join(format!("{}-{label}", report.stage))
    });
    report.write(&out)?;
    println!("wrote {0}/summary.json and {0}/runs.csv", out.display());
    Ok(())
}
