//! `rally eval`: drives a trained (or untrained) policy, or the expert driver, on any stages and
//! prints the paper's figures; writes every run (runs.csv) and the whole report with its crash
//! map (summary.json) before printing them. With `--game HOST:PORT` the runs are driven on that
//! game server (any game of the protocol), and with `--reward` each run's return and their
//! mean are reported. The defaults are the docs' protocol ([`EvalConfig::default`]).

mod game;
mod lines;
mod stages;

use super::printer::Printer;
use super::shared::RespawnArg;
use super::values::{at_least_one, at_least_one_u32, zero_or_more_u32};
use crate::say;
use anyhow::{bail, Context, Result};
use clap::{Args as ClapArgs, ValueEnum};
use lines::{checkpoint_line, describe};
use rally_agent::{RewardSource, Sampling};
use rally_eval::{EvalConfig, SpeedLimit};
use rally_records::eval::{ends_line, TABLE_HEADER};
use rally_sim::Stage;
use rally_studies::experiment::{evaluate_driver, Driver};
use rally_studies::policy::Which;
use rally_studies::policy::{load_policy, pick_checkpoint, run_folder_of, trained_action_repeat};
use std::path::PathBuf;
use std::sync::Arc;

#[derive(ClapArgs, Debug)]
pub struct Args {
    /// A checkpoint file, or a run folder (its best checkpoint, else its newest; see --which).
    #[arg(long, value_name = "PATH", required_unless_present = "expert")]
    pub checkpoint: Option<PathBuf>,
    /// Which checkpoint of a run folder: best (checkpoints/best.safetensors, the evaluator's
    /// best held-out mean; the default where it exists) or newest (the default otherwise).
    #[arg(long, value_enum, conflicts_with = "expert")]
    pub which: Option<WhichArg>,
    /// Evaluate the expert driver instead of a network: the ceiling policies are measured
    /// against (it decides every frame; --greedy and --action-repeat do not apply).
    #[arg(long, conflicts_with_all = ["checkpoint", "untrained"])]
    pub expert: bool,
    /// Stages to evaluate on, one table row each: a built-in name (see `rally track list`),
    /// `generated:SEED`, a stage file, or a comma list of them; `training`, `held-out` and
    /// `all` name the built-in groups, and `generated:A..B` the generated stages A to B-1.
    /// Default: coast; with --game, the server's default stage (a comma list of the names the
    /// server knows, otherwise).
    #[arg(long, value_name = "SPEC")]
    pub track: Option<String>,
    /// Evaluate on this game server instead of rally's game in this process (repeatable: one
    /// evaluation each): any server of the rally.game.v1 protocol, e.g. `python -m
    /// rally_gym.serve`. --speed-limit and --expert need rally's own game.
    #[arg(long = "game", value_name = "HOST:PORT", conflicts_with = "expert")]
    pub games: Vec<String>,
    /// With --game: sum each run's rewards into its return and report their mean: game (the
    /// game's own reward) or one of the paper's formulas (mnih, ours, ours-margin, ours-sigmoid).
    #[arg(long, value_name = "NAME", requires = "games")]
    pub reward: Option<RewardSource>,
    /// Runs per stage.
    #[arg(long, default_value = "20", value_parser = at_least_one, allow_negative_numbers = true)]
    pub runs: usize,
    /// Where each run starts: random-checkpoint (seeded; the docs' protocol, the whole stage
    /// in short runs) or start (the start line, a driver's view of the stage).
    #[arg(long, value_enum, default_value = "random-checkpoint")]
    pub respawn: RespawnArg,
    /// Cap the speed: km/h, `design` (each section's design speed) or `none`.
    #[arg(long, default_value = "none", value_name = "KMH|design|none")]
    pub speed_limit: String,
    /// Pick the likeliest action instead of sampling from the policy (the default samples,
    /// as in training).
    #[arg(long)]
    pub greedy: bool,
    /// End a run (`step_limit`, not a crash) after this many game frames (30 a second);
    /// 0: only the game's 20-minute limit.
    #[arg(long, alias = "max-steps", default_value = "3000", value_name = "FRAMES",
          value_parser = zero_or_more_u32, allow_negative_numbers = true)]
    pub max_frames: u32,
    /// Seed of the random starts, the game and the policy's sampling.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Evaluate a fresh, untrained network of the checkpoint's architecture (seeded by --seed):
    /// the baseline that training must beat.
    #[arg(long)]
    pub untrained: bool,
    /// Game frames each action is held for (default: the run's config.toml, else 4).
    #[arg(long, value_name = "FRAMES", value_parser = at_least_one_u32, allow_negative_numbers = true)]
    pub action_repeat: Option<u32>,
    /// Where summary.json and runs.csv go (default: <run folder>/eval/<track>-v<version>, for
    /// the expert eval/<track>-expert; with several stages, one folder per stage under it).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// `--which`'s spellings.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum WhichArg {
    Best,
    Newest,
}

pub fn run(args: Args) -> Result<()> {
    let speed_limit = args.speed_limit.parse::<SpeedLimit>()?;
    let picked = match &args.checkpoint {
        Some(path) if !args.expert => {
            let which = args.which.map(|w| match w {
                WhichArg::Best => Which::Best,
                WhichArg::Newest => Which::Newest,
            });
            Some(pick_checkpoint(path, which)?)
        }
        _ => None,
    };
    let policy = match &picked {
        Some(picked) => Some(load_policy(&picked.file, args.untrained, args.seed)?),
        None => None,
    };
    let config = EvalConfig {
        action_repeat: match (args.action_repeat, &policy) {
            (Some(frames), _) => frames,
            (None, Some(policy)) => trained_action_repeat(&policy.file)?,
            (None, None) => 1,
        },
        runs: args.runs,
        start: args.respawn.eval_start(),
        seed: args.seed,
        speed_limit,
        sampling: if args.greedy {
            Sampling::Greedy
        } else {
            Sampling::Sample
        },
        max_frames_per_run: args.max_frames,
    };
    let label = match &policy {
        None => "expert".to_string(),
        Some(_) if args.untrained => "untrained".to_string(),
        Some(policy) => format!("v{}", policy.version),
    };
    if let (Some(picked), Some(policy)) = (&picked, &policy) {
        say!("{}", checkpoint_line(picked, policy, args.untrained));
    }
    say!(
        "protocol: {} (--runs, --respawn, --max-frames, --seed, --greedy)",
        config.protocol()
    );
    if !args.games.is_empty() {
        let Some(policy) = &policy else {
            bail!("--game evaluates a network: give --checkpoint");
        };
        return game::on_game_servers(&args, policy, &label, &config);
    }
    let stages = stages::eval_stages(args.track.as_deref().unwrap_or("coast"))?;
    let mut rows = String::new();
    for name in &stages {
        let stage =
            Arc::new(Stage::load(name).with_context(|| format!("cannot load stage {name:?}"))?);
        let driver = match &policy {
            Some(policy) => describe(policy, &label, args.untrained, config.action_repeat),
            None => "the expert driver".to_string(),
        };
        say!(
            "evaluating {driver} on {} ({:.2} km)",
            stage.name(),
            stage.length_m() / 1000.0
        );
        let driver = match &policy {
            Some(policy) => Driver::Policy(&policy.model),
            None => Driver::Expert,
        };
        let report = evaluate_driver(&mut Printer::default(), driver, stage, &config)?;
        let folder = format!("{}-{label}", stages::file_part(&report.stage));
        let out = match (&args.out, stages.len()) {
            (Some(out), 1) => out.clone(),
            (Some(out), _) => out.join(folder),
            (None, _) => match &policy {
                Some(policy) => run_folder_of(&policy.file).join("eval").join(folder),
                None => PathBuf::from("eval").join(folder),
            },
        };
        // The files first: a reader that stops early (`| head`) must not lose them.
        report.write(&out)?;
        say!("wrote {0}/summary.json and {0}/runs.csv", out.display());
        say!("{}", report.table().trim_end());
        say!("{}", ends_line(&report.runs));
        rows.push_str(&report.table_row());
    }
    if stages.len() > 1 {
        say!("\nall stages ({label}):\n{TABLE_HEADER}{}", rows.trim_end());
    }
    Ok(())
}
