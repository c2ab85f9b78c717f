//! `rally experiment`: the paper's comparative evaluations as one command. Trains each variant
//! of one factor (encoder, reward, respawn, control) with everything else equal, evaluates
//! them the same way, and writes a report (markdown table and plots); `speed-limit` sweeps
//! speed caps over a trained policy (the paper's Fig. 7a).

use super::eval::{evaluate_with_progress, load_policy, run_folder_of, trained_action_repeat};
use anyhow::{bail, Context, Result};
use clap::{Args as ClapArgs, Subcommand};
use rally_eval::{EvalConfig, EvalReport, EvalStart, SpeedLimit};
use rally_plot::{bar_chart, line_chart, Chart, Series};
use rally_sim::Stage;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;

#[derive(ClapArgs, Debug)]
pub struct Args {
    #[command(subcommand)]
    pub study: Study,
}

#[derive(Subcommand, Debug)]
pub enum Study {
    /// Trains and compares the encoders: paper vs mnih.
    Encoder(CompareArgs),
    /// Trains and compares the rewards: mnih, ours, ours-margin, ours-sigmoid.
    Reward(CompareArgs),
    /// Trains and compares where runs restart: start vs random-checkpoint.
    Respawn(CompareArgs),
    /// Trains and compares the policy heads: discrete (32 classes) vs continuous.
    Control(CompareArgs),
    /// Trains and compares the gradients' precision on the bus: bf16 vs f32.
    GradDtype(CompareArgs),
    /// Hits per km against speed caps (and design speeds) for one trained policy, per stage.
    SpeedLimit(SpeedLimitArgs),
}

/// The factor a comparison varies; each variant is one `rally train` flag value.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Factor {
    /// State encoder: paper vs mnih.
    Encoder,
    /// Reward shape: mnih, ours, ours-margin, ours-sigmoid.
    Reward,
    /// Where runs restart: start vs random-checkpoint.
    Respawn,
    /// Policy head: discrete (32 classes) vs continuous.
    Control,
    /// Gradient precision on the bus: bf16 vs f32.
    GradDtype,
}

impl Factor {
    fn flag(self) -> &'static str {
        match self {
            Factor::Encoder => "--encoder",
            Factor::Reward => "--reward",
            Factor::Respawn => "--respawn",
            Factor::Control => "--head",
            Factor::GradDtype => "--grad-dtype",
        }
    }

    fn variants(self) -> &'static [&'static str] {
        match self {
            Factor::Encoder => &["paper", "mnih"],
            Factor::Reward => &["mnih", "ours", "ours-margin", "ours-sigmoid"],
            Factor::Respawn => &["start", "random-checkpoint"],
            Factor::Control => &["discrete", "continuous"],
            Factor::GradDtype => &["bf16", "f32"],
        }
    }

    fn name(self) -> &'static str {
        match self {
            Factor::Encoder => "encoder",
            Factor::Reward => "reward",
            Factor::Respawn => "respawn",
            Factor::Control => "control",
            Factor::GradDtype => "grad-dtype",
        }
    }
}

#[derive(ClapArgs, Debug)]
pub struct CompareArgs {
    /// Training budget of each variant, minutes.
    #[arg(long, default_value_t = 10.0)]
    pub minutes: f64,
    /// Or a budget in env steps (whichever comes first).
    #[arg(long)]
    pub steps: Option<u64>,
    /// Stage trained and evaluated on.
    #[arg(long, default_value = "coast")]
    pub track: String,
    /// Also evaluate on these stages (e.g. held-out ones), comma-separated.
    #[arg(long, value_delimiter = ',')]
    pub eval_tracks: Vec<String>,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Evaluation runs per variant and stage.
    #[arg(long, default_value_t = 10)]
    pub eval_runs: usize,
    /// Evaluation runs end after this many steps (0: the game's own limit).
    #[arg(long, default_value_t = 3000)]
    pub eval_max_steps: u32,
    /// Only these variants (comma-separated), e.g. `ours,mnih`.
    #[arg(long, value_delimiter = ',')]
    pub variants: Vec<String>,
    /// Where the experiment folder goes.
    #[arg(long, default_value = "experiments")]
    pub out: PathBuf,
    /// More flags for every `rally train` (after `--`), e.g. `-- --workers 3 --encoder mnih`.
    #[arg(last = true)]
    pub train_args: Vec<String>,
}

pub fn run(args: Args) -> Result<()> {
    match args.study {
        Study::Encoder(compare) => run_compare(Factor::Encoder, compare),
        Study::Reward(compare) => run_compare(Factor::Reward, compare),
        Study::Respawn(compare) => run_compare(Factor::Respawn, compare),
        Study::Control(compare) => run_compare(Factor::Control, compare),
        Study::GradDtype(compare) => run_compare(Factor::GradDtype, compare),
        Study::SpeedLimit(study) => run_speed_limit(study),
    }
}

/// One trained variant and what it scored.
struct Outcome {
    variant: String,
    run_dir: PathBuf,
    /// metrics.csv rows as (env steps, mean speed km/h, mean distance m).
    curve: Vec<(f64, f64, f64)>,
    evals: Vec<EvalReport>,
}

fn run_compare(factor: Factor, args: CompareArgs) -> Result<()> {
    let variants: Vec<&str> = if args.variants.is_empty() {
        factor.variants().to_vec()
    } else {
        for v in &args.variants {
            if !factor.variants().contains(&v.as_str()) {
                bail!(
                    "{} has no variant {v:?} (choose from {})",
                    factor.name(),
                    factor.variants().join(", ")
                );
            }
        }
        args.variants.iter().map(String::as_str).collect()
    };
    if args
        .train_args
        .iter()
        .any(|a| a == factor.flag() || a.starts_with(&format!("{}=", factor.flag())))
    {
        bail!(
            "{} is the factor under study; do not pass it to rally train",
            factor.flag()
        );
    }
    let dir = args.out.join(format!(
        "{}-{}",
        factor.name(),
        super::run_config::utc_timestamp()
    ));
    let runs_dir = dir.join("runs");
    std::fs::create_dir_all(&runs_dir)
        .with_context(|| format!("cannot create {}", runs_dir.display()))?;
    println!(
        "experiment {}: {} variants x {} min on {}; folder {}",
        factor.name(),
        variants.len(),
        args.minutes,
        args.track,
        dir.display()
    );
    let mut eval_tracks = vec![args.track.clone()];
    eval_tracks.extend(args.eval_tracks.iter().cloned());
    let eval_config = EvalConfig {
        runs: args.eval_runs,
        start: EvalStart::Start,
        seed: args.seed,
        max_steps_per_run: args.eval_max_steps,
        ..EvalConfig::default()
    };

    let mut outcomes = Vec::new();
    for variant in &variants {
        let name = format!("{}-{variant}", factor.name());
        println!("== training {name}");
        train_variant(factor, &args, &runs_dir, &name, variant)?;
        let run_dir = runs_dir.join(&name);
        let mut evals = Vec::new();
        for track in &eval_tracks {
            let (model, version, file) = load_policy(&run_dir, false, args.seed)?;
            let eval_config = EvalConfig {
                action_repeat: trained_action_repeat(&file)?,
                ..eval_config.clone()
            };
            let stage = Arc::new(Stage::load(track).with_context(|| format!("stage {track:?}"))?);
            println!("== evaluating {name} (v{version}) on {track}");
            let report = evaluate_with_progress(&model, stage, &eval_config)?;
            print!("{}", report.table());
            report.write(&run_dir.join("eval").join(format!("{track}-v{version}")))?;
            evals.push(report);
        }
        outcomes.push(Outcome {
            variant: variant.to_string(),
            curve: read_curve(&run_dir.join("metrics.csv"))?,
            run_dir,
            evals,
        });
    }
    let report = write_report(factor, &args, &dir, &outcomes)?;
    println!("report {}", report.display());
    Ok(())
}

/// Runs `rally train` for one variant as a child process (its own run folder, log and bus).
fn train_variant(
    factor: Factor,
    args: &CompareArgs,
    runs_dir: &Path,
    name: &str,
    variant: &str,
) -> Result<()> {
    let exe = std::env::current_exe().context("cannot find the rally executable")?;
    let mut cmd = Command::new(exe);
    cmd.arg("train")
        .args(["--track", &args.track, "--name", name])
        .arg("--runs-dir")
        .arg(runs_dir)
        .args(["--minutes", &args.minutes.to_string()])
        .args(["--seed", &args.seed.to_string()])
        .args([factor.flag(), variant])
        .arg("--no-progress");
    if let Some(steps) = args.steps {
        cmd.args(["--steps", &steps.to_string()]);
    }
    cmd.args(&args.train_args);
    let status = cmd
        .status()
        .with_context(|| format!("cannot start rally train for {name}"))?;
    if !status.success() {
        bail!(
            "rally train for {name} failed ({status}); see {}/{name}/train.log",
            runs_dir.display()
        );
    }
    Ok(())
}

/// (env steps, mean speed, mean distance) per metrics.csv row that has finished runs.
fn read_curve(path: &Path) -> Result<Vec<(f64, f64, f64)>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
    let column = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .with_context(|| format!("{}: no column {name}", path.display()))
    };
    let (steps, speed, distance, runs) = (
        column("env_steps")?,
        column("mean_speed_kmh")?,
        column("mean_distance_m")?,
        column("runs_total")?,
    );
    let mut curve = Vec::new();
    for (number, line) in lines.enumerate() {
        let fields: Vec<&str> = line.split(',').collect();
        let value = |i: usize| -> Result<f64> {
            fields
                .get(i)
                .and_then(|f| f.parse::<f64>().ok())
                .with_context(|| format!("{} line {}: bad column {i}", path.display(), number + 2))
        };
        if value(runs)? > 0.0 {
            curve.push((value(steps)?, value(speed)?, value(distance)?));
        }
    }
    Ok(curve)
}

fn write_report(
    factor_kind: Factor,
    args: &CompareArgs,
    dir: &Path,
    outcomes: &[Outcome],
) -> Result<PathBuf> {
    let factor = factor_kind.name();
    let mut md = String::new();
    writeln!(md, "# Experiment: {factor}\n")?;
    writeln!(
        md,
        "Each variant trained for {} min{} on `{}` with seed {} and the same settings otherwise \
         (extra train flags: `{}`); evaluated over {} runs from the start line, sampling from the \
         policy, runs capped at {} steps.\n",
        args.minutes,
        args.steps
            .map_or(String::new(), |s| format!(" or {s} env steps")),
        args.track,
        args.seed,
        args.train_args.join(" "),
        args.eval_runs,
        args.eval_max_steps
    )?;
    writeln!(
        md,
        "| {factor} | stage | env steps trained | mean distance/run (m) | mean speed (km/h) | hits/km | crashes | exploration |"
    )?;
    writeln!(
        md,
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |"
    )?;
    for o in outcomes {
        let trained = o.curve.last().map_or(0.0, |c| c.0);
        for e in &o.evals {
            let f = &e.figures;
            writeln!(
                md,
                "| {} | {} | {trained:.0} | {:.1} | {:.1} | {} | {} | {:.1}% |",
                o.variant,
                e.stage,
                f.mean_distance_m,
                f.mean_speed_kmh,
                f.hits_per_km
                    .map_or_else(|| "n/a".into(), |h| format!("{h:.2}")),
                f.crashes,
                f.exploration * 100.0
            )?;
        }
    }
    let curves = |y_label: &str, pick: fn(&(f64, f64, f64)) -> f64| Chart {
        title: format!("{factor}: {y_label} during training (last 50 runs)"),
        x_label: "env steps".into(),
        y_label: y_label.into(),
        series: outcomes
            .iter()
            .map(|o| Series {
                label: o.variant.clone(),
                points: o.curve.iter().map(|c| (c.0, pick(c))).collect(),
                band: None,
            })
            .collect(),
    };
    // A variant too short to finish a run has no curve: say so rather than draw nothing.
    let with_runs = outcomes.iter().filter(|o| !o.curve.is_empty()).count();
    if with_runs > 0 {
        line_chart(
            &dir.join("training-speed.png"),
            &curves("mean speed (km/h)", |c| c.1),
        )?;
        line_chart(
            &dir.join("training-distance.png"),
            &curves("mean distance per run (m)", |c| c.2),
        )?;
    }
    let bars: Vec<(String, f64)> = outcomes
        .iter()
        .filter_map(|o| {
            let e = o.evals.first()?;
            Some((o.variant.clone(), e.figures.mean_distance_m))
        })
        .collect();
    let eval_png = dir.join("eval-distance.png");
    bar_chart(
        &eval_png,
        &format!("{factor}: evaluation on {}", args.track),
        factor,
        "mean distance per run (m)",
        &bars,
    )?;
    if with_runs > 0 {
        writeln!(md, "\n![training speed](training-speed.png)\n")?;
        writeln!(md, "![training distance](training-distance.png)\n")?;
    } else {
        writeln!(
            md,
            "\nNo variant finished a training run: no training curves.\n"
        )?;
    }
    writeln!(md, "![evaluation distance](eval-distance.png)\n")?;
    writeln!(md, "Run folders:")?;
    for o in outcomes {
        writeln!(md, "- {}: `{}`", o.variant, o.run_dir.display())?;
    }
    let path = dir.join("report.md");
    std::fs::write(&path, md).with_context(|| format!("cannot write {}", path.display()))?;
    Ok(path)
}

#[derive(ClapArgs, Debug)]
pub struct SpeedLimitArgs {
    /// A checkpoint file or a run folder.
    #[arg(long, value_name = "PATH")]
    pub checkpoint: PathBuf,
    /// Stages, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "coast,mountain,snow")]
    pub tracks: Vec<String>,
    /// Speed caps, km/h, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "30,50,70,90,110")]
    pub limits: Vec<f32>,
    #[arg(long, default_value_t = 5)]
    pub runs: usize,
    #[arg(long, default_value_t = 3000)]
    pub max_steps: u32,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Where the study's CSV, plot and table go (default: <run folder>/speed-limit).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

fn run_speed_limit(args: SpeedLimitArgs) -> Result<()> {
    anyhow::ensure!(!args.limits.is_empty(), "--limits is empty");
    if let Some(bad) = args.limits.iter().find(|l| !(l.is_finite() && **l > 0.0)) {
        bail!("--limits: {bad} is not a positive speed in km/h");
    }
    let (model, version, file) = load_policy(&args.checkpoint, false, args.seed)?;
    let action_repeat = trained_action_repeat(&file)?;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| run_folder_of(&file).join("speed-limit"));
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let mut csv = String::from("stage,limit,runs,km,hits,hits_per_km,mean_speed_kmh,crashes\n");
    let mut series = Vec::new();
    let mut design_bars = Vec::new();
    for track in &args.tracks {
        let stage = Arc::new(Stage::load(track).with_context(|| format!("stage {track:?}"))?);
        let mut points = Vec::new();
        let limits = args
            .limits
            .iter()
            .map(|&kmh| SpeedLimit::Kmh(kmh))
            .chain([SpeedLimit::Design]);
        for limit in limits {
            let config = EvalConfig {
                runs: args.runs,
                start: EvalStart::Start,
                seed: args.seed,
                speed_limit: limit,
                max_steps_per_run: args.max_steps,
                action_repeat,
                ..EvalConfig::default()
            };
            println!("== {track}, speed limit {limit}");
            let report = evaluate_with_progress(&model, stage.clone(), &config)?;
            let f = &report.figures;
            writeln!(
                csv,
                "{track},{limit},{},{:.3},{},{},{:.2},{}",
                f.runs,
                f.total_km,
                f.hits,
                f.hits_per_km
                    .map_or_else(String::new, |h| format!("{h:.3}")),
                f.mean_speed_kmh,
                f.crashes
            )?;
            match (limit, f.hits_per_km) {
                (SpeedLimit::Kmh(kmh), Some(h)) => points.push((f64::from(kmh), h)),
                (SpeedLimit::Design, Some(h)) => design_bars.push((track.clone(), h)),
                _ => {}
            }
        }
        series.push(Series {
            label: track.clone(),
            points,
            band: None,
        });
    }
    let csv_path = out.join("speed-limit.csv");
    std::fs::write(&csv_path, &csv)
        .with_context(|| format!("cannot write {}", csv_path.display()))?;
    let chart = Chart {
        title: format!("Hits per km against the speed cap (checkpoint v{version})"),
        x_label: "speed cap (km/h)".into(),
        y_label: "hits per km".into(),
        series,
    };
    print!("{csv}");
    println!("wrote {}", csv_path.display());
    // Hits per km needs distance: a policy that never moved has no point to draw.
    if chart.series.iter().any(|series| !series.points.is_empty()) {
        let plot = out.join("speed-limit.png");
        line_chart(&plot, &chart)?;
        println!("wrote {}", plot.display());
    }
    if !design_bars.is_empty() {
        let design = out.join("design-speed.png");
        bar_chart(
            &design,
            "Hits per km with each section capped at its design speed",
            "stage",
            "hits per km",
            &design_bars,
        )?;
        println!("wrote {}", design.display());
    }
    Ok(())
}
