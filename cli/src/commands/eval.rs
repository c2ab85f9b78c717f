//! `rally eval`: drives a trained (or untrained) policy, or the expert driver, on any stages and
//! prints the paper's figures; writes every run (runs.csv) and the whole report with its crash
//! map (summary.json). With `--game HOST:PORT` the runs are driven on that game server (any
//! game of the protocol), and with `--reward` each run's return and their mean are reported.

use super::printer::Printer;
use super::shared::RespawnArg;
use anyhow::{bail, Context, Result};
use clap::Args as ClapArgs;
use rally_agent::{RewardSource, Sampling};
use rally_cluster::experiment::{evaluate_driver, Console, Driver};
use rally_cluster::policy::{load_policy, run_folder_of, trained_action_repeat};
use rally_eval::{EvalConfig, EvalReport, GameEval, SpeedLimit};
use rally_records::eval::TABLE_HEADER;
use rally_sim::{Stage, TrackPart, TrackSpec};
use std::path::PathBuf;
use std::sync::Arc;

#[derive(ClapArgs, Debug)]
pub struct Args {
    /// A checkpoint file, or a run folder (its latest checkpoint).
    #[arg(long, value_name = "PATH", required_unless_present = "expert")]
    pub checkpoint: Option<PathBuf>,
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
    /// Where summary.json and runs.csv go (default: <run folder>/eval/<track>-v<version>, for
    /// the expert eval/<track>-expert; with several stages, one folder per stage under it).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

pub fn run(args: Args) -> Result<()> {
    let policy = match &args.checkpoint {
        Some(path) if !args.expert => Some(load_policy(path, args.untrained, args.seed)?),
        _ => None,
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
        speed_limit: args.speed_limit.parse::<SpeedLimit>()?,
        sampling: if args.greedy {
            Sampling::Greedy
        } else {
            Sampling::Sample
        },
        max_steps_per_run: args.max_steps,
    };
    let label = match &policy {
        None => "expert".to_string(),
        Some(_) if args.untrained => "untrained".to_string(),
        Some(policy) => format!("v{}", policy.version),
    };
    if !args.games.is_empty() {
        let Some(policy) = &policy else {
            bail!("--game evaluates a network: give --checkpoint");
        };
        return on_game_servers(&args, policy, &label, &config);
    }
    let stages = eval_stages(args.track.as_deref().unwrap_or("coast"))?;
    let mut rows = String::new();
    for name in &stages {
        let stage =
            Arc::new(Stage::load(name).with_context(|| format!("cannot load stage {name:?}"))?);
        let driver = match &policy {
            Some(policy) => describe(policy, &label, args.untrained, config.action_repeat),
            None => "the expert driver".to_string(),
        };
        println!(
            "evaluating {driver} on {} ({:.2} km): {} runs, start {:?}, speed limit {}",
            stage.name(),
            stage.length_m() / 1000.0,
            config.runs,
            args.respawn,
            config.speed_limit
        );
        let driver = match &policy {
            Some(policy) => Driver::Policy(&policy.model),
            None => Driver::Expert,
        };
        let report = evaluate_driver(&mut Printer::default(), driver, stage, &config)?;
        print!("{}", report.table());
        rows.push_str(&report.table_row());
        let folder = format!("{}-{label}", file_part(&report.stage));
        let out = match (&args.out, stages.len()) {
            (Some(out), 1) => out.clone(),
            (Some(out), _) => out.join(folder),
            (None, _) => match &policy {
                Some(policy) => run_folder_of(&policy.file).join("eval").join(folder),
                None => PathBuf::from("eval").join(folder),
            },
        };
        report.write(&out)?;
        println!("wrote {0}/summary.json and {0}/runs.csv", out.display());
    }
    if stages.len() > 1 {
        println!("\nall stages ({label}):\n{TABLE_HEADER}{rows}");
    }
    Ok(())
}

/// The network an evaluation drives, as its first line names it: with `--untrained` a fresh
/// network of the checkpoint's architecture, not the checkpoint's weights.
fn describe(
    policy: &rally_cluster::policy::Policy,
    label: &str,
    untrained: bool,
    action_repeat: u32,
) -> String {
    let model = policy.model.id();
    if untrained {
        format!(
            "an untrained network shaped as {} ({model}, action repeat {action_repeat})",
            policy.file.display()
        )
    } else {
        format!(
            "{} ({label}, {model}, action repeat {action_repeat})",
            policy.file.display()
        )
    }
}

/// `rally eval --game`: each server, on each stage the track names (or its default one).
fn on_game_servers(
    args: &Args,
    policy: &rally_cluster::policy::Policy,
    label: &str,
    config: &EvalConfig,
) -> Result<()> {
    let stages: Vec<String> = match args.track.as_deref() {
        None | Some("") => vec![String::new()],
        Some(spec) => spec.split(',').map(|s| s.trim().to_string()).collect(),
    };
    let mut rows = String::new();
    let mut count = 0;
    for addr in &args.games {
        for stage in &stages {
            let shown = if stage.is_empty() {
                "its default stage"
            } else {
                stage
            };
            println!(
                "evaluating {} on the game server {addr}, {shown}: {} runs, start {:?}",
                describe(policy, label, args.untrained, config.action_repeat),
                config.runs,
                args.respawn,
            );
            let game = GameEval {
                addr: addr.clone(),
                stage: stage.clone(),
                reward: args.reward,
                timeout: std::time::Duration::from_secs(30),
            };
            let mut printer = Printer::default();
            printer.eval_started(config.runs);
            let report = rally_eval::evaluate_on_game(&policy.model, &game, config, |run| {
                printer.eval_run(run)
            });
            printer.eval_finished();
            let report = report?;
            print!("{}", report.table());
            print_return(&report, args.reward);
            rows.push_str(&report.table_row());
            let folder = format!("{}-{label}", file_part(&report.stage));
            let out = match &args.out {
                Some(out) if args.games.len() * stages.len() == 1 => out.clone(),
                Some(out) => out.join(folder),
                None => run_folder_of(&policy.file).join("eval").join(folder),
            };
            report.write(&out)?;
            println!("wrote {0}/summary.json and {0}/runs.csv", out.display());
            count += 1;
        }
    }
    if count > 1 {
        println!("\nall evaluations ({label}):\n{TABLE_HEADER}{rows}");
    }
    Ok(())
}

/// The mean return per run, when a reward was summed.
fn print_return(report: &EvalReport, reward: Option<RewardSource>) {
    if let (Some(reward), Some(mean)) = (reward, report.figures.mean_return) {
        let returns: Vec<f64> = report.runs.iter().filter_map(|r| r.total_reward).collect();
        let (low, high) = returns
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &r| {
                (lo.min(r), hi.max(r))
            });
        println!(
            "mean return per run: {mean:.3} (reward {reward}, {} runs, from {low:.3} to {high:.3})",
            returns.len()
        );
    }
}

/// The stages `--track` names, in order (see its help).
fn eval_stages(spec: &str) -> Result<Vec<String>> {
    let mut stages = Vec::new();
    for item in spec.split(',').map(str::trim) {
        match item {
            "training" => stages.extend(Stage::TRAINING.map(String::from)),
            "held-out" => stages.extend(Stage::HELD_OUT.map(String::from)),
            "all" => stages.extend(Stage::built_in_names().into_iter().map(String::from)),
            _ => match TrackSpec::parse(item)?.parts() {
                [TrackPart::GeneratedPool(pool)] if pool.end - pool.start <= MAX_EVAL_POOL => {
                    stages.extend(pool.clone().map(|seed| format!("generated:{seed}")))
                }
                [TrackPart::GeneratedPool(pool)] => bail!(
                    "--track {item}: {} generated stages; evaluate at most {MAX_EVAL_POOL} at once",
                    pool.end - pool.start
                ),
                _ => stages.push(item.to_string()),
            },
        }
    }
    Ok(stages)
}

/// The most generated stages one `rally eval` drives (each is a full evaluation).
const MAX_EVAL_POOL: u64 = 50;

/// A stage name as a folder name: `generated:12` -> `generated-12`, a file path -> its stem.
fn file_part(stage: &str) -> String {
    std::path::Path::new(stage)
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or(stage)
        .replace(':', "-")
}
