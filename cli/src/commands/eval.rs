//! `rally eval`: drives a trained (or untrained) policy on any stage and prints the paper's
//! figures; writes every run (runs.csv) and the whole report with its crash map (summary.json).

use super::drive::Respawn;
use anyhow::{bail, Context, Result};
use clap::Args as ClapArgs;
use indicatif::{ProgressBar, ProgressStyle};
use rally_agent::{checkpoint, ActorCritic, Sampling};
use rally_eval::{evaluate, EvalConfig, EvalReport, EvalStart, SpeedLimit};
use rally_sim::Stage;
use std::path::{Path, PathBuf};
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
    #[arg(long, value_enum, default_value = "start")]
    pub respawn: Respawn,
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
    let (model, version, path) = load_policy(&args.checkpoint, args.untrained, args.seed)?;
    let config = EvalConfig {
        action_repeat: match args.action_repeat {
            Some(frames) => frames,
            None => trained_action_repeat(&path)?,
        },
        runs: args.runs,
        start: match args.respawn {
            Respawn::Start => EvalStart::Start,
            Respawn::Random => EvalStart::Random,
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
        format!("v{version}")
    };
    println!(
        "evaluating {} ({label}, {}, action repeat {}) on {} ({:.2} km): {} runs, start {:?}, speed limit {}",
        path.display(),
        model.id(),
        config.action_repeat,
        stage.name(),
        stage.length_m() / 1000.0,
        config.runs,
        args.respawn,
        config.speed_limit
    );
    let report = evaluate_with_progress(&model, stage, &config)?;
    print!("{}", report.table());
    let out = args.out.unwrap_or_else(|| {
        run_folder_of(&path)
            .join("eval")
            .join(format!("{}-{label}", report.stage))
    });
    report.write(&out)?;
    println!("wrote {0}/summary.json and {0}/runs.csv", out.display());
    Ok(())
}

/// Evaluates with a progress bar over the runs.
pub fn evaluate_with_progress(
    model: &ActorCritic,
    stage: Arc<Stage>,
    config: &EvalConfig,
) -> Result<EvalReport> {
    let bar = ProgressBar::new(config.runs as u64);
    if let Ok(style) =
        ProgressStyle::with_template("[{elapsed_precise}] {bar:25} {pos}/{len} runs | {msg}")
    {
        bar.set_style(style);
    }
    let mut total_m = 0.0;
    let report = evaluate(model, stage, config, |run| {
        total_m += run.distance_m;
        bar.inc(1);
        bar.set_message(format!(
            "last: {:.0} m, {:.1} km/h, {} ({:.2} km in all)",
            run.distance_m,
            run.avg_speed_kmh,
            run.end_reason,
            total_m / 1000.0
        ));
    });
    bar.finish_and_clear();
    Ok(report?)
}

/// The network of a checkpoint (or a run folder's latest), its version and the file used.
/// With `untrained`, a fresh network of the same architecture instead.
pub fn load_policy(path: &Path, untrained: bool, seed: u64) -> Result<(ActorCritic, u64, PathBuf)> {
    let file = if path.is_dir() {
        match rally_learner::latest_checkpoint(path) {
            Some((_, file)) => file,
            None => bail!("{} holds no checkpoint", path.display()),
        }
    } else {
        path.to_path_buf()
    };
    let info = checkpoint::info(&file)
        .with_context(|| format!("cannot read the checkpoint {}", file.display()))?;
    tch::manual_seed(seed as i64);
    let mut model = ActorCritic::try_new(&info.config, tch::Device::Cpu)?;
    if untrained {
        return Ok((model, 0, file));
    }
    let counters = checkpoint::load(&file, &mut model, None)
        .with_context(|| format!("cannot load the checkpoint {}", file.display()))?;
    Ok((model, counters.version, file))
}

/// The action repeat the checkpoint was trained with: its run folder's config.toml, else the
/// default.
pub fn trained_action_repeat(checkpoint: &Path) -> Result<u32> {
    let config = run_folder_of(checkpoint).join("config.toml");
    if !config.is_file() {
        return Ok(rally_actor::ActorConfig::default().action_repeat);
    }
    Ok(super::run_config::RunConfig::load(Some(&config))?
        .actor
        .action_repeat)
}

/// `<run>/checkpoints/x.safetensors` -> `<run>`; any other file: its own folder.
pub fn run_folder_of(checkpoint: &Path) -> PathBuf {
    let dir = checkpoint.parent().unwrap_or(Path::new("."));
    if dir.file_name().is_some_and(|name| name == "checkpoints") {
        dir.parent().unwrap_or(dir).to_path_buf()
    } else {
        dir.to_path_buf()
    }
}
