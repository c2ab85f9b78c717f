//! `rally plot`: draws a run folder's pictures: training curves (distance per run, speed, hits
//! per km, with mean ± std bands), crash maps and exploration of the training runs per stage,
//! the four rewards against lateral position, and the crash map of each evaluation found.

use anyhow::{Context, Result};
use clap::Args as ClapArgs;
use rally_agent::RewardKind;
use rally_plot::run::{read_metrics, read_runs, MetricsRow, RunRow};
use rally_plot::segments::{crash_counts, exploration_curve, stages, SEGMENT_M};
use rally_plot::summary::{read_eval_summary, EvalSummary};
use rally_plot::{Chart, Series};
use rally_sim::Stage;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

#[derive(ClapArgs, Debug)]
pub struct Args {
    /// A run folder (holding metrics.csv and runs.csv, from `rally train`).
    pub run: PathBuf,
    /// Where the pictures go (default: RUN/plots).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

pub fn run(args: Args) -> Result<()> {
    let out = args.out.unwrap_or_else(|| args.run.join("plots"));
    let written = plot_run(&args.run, &out)?;
    for path in &written {
        println!("{}", path.display());
    }
    println!("{} files in {}", written.len(), out.display());
    Ok(())
}

/// Draws every picture the run folder has data for into `out`; returns the files written.
pub fn plot_run(run: &Path, out: &Path) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let mut written = Vec::new();
    let config_stage = config_stage(run);
    let runs_path = run.join("runs.csv");
    let runs = if runs_path.exists() {
        read_runs(&runs_path)?
    } else {
        eprintln!(
            "{}: absent, no crash maps or exploration",
            runs_path.display()
        );
        Vec::new()
    };
    let metrics_path = run.join("metrics.csv");
    if metrics_path.exists() {
        let stage = config_stage
            .clone()
            .or_else(|| runs.first().map(|r| r.stage.clone()))
            .unwrap_or_else(|| "unknown stage".into());
        written.extend(training_curves(&read_metrics(&metrics_path)?, &stage, out)?);
    } else {
        eprintln!("{}: absent, no training curves", metrics_path.display());
    }
    if !runs.is_empty() {
        written.extend(training_runs(&runs, config_stage.as_deref(), out)?);
    }
    let rewards = out.join("rewards.png");
    rally_plot::line_chart(&rewards, &reward_shapes())?;
    written.push(rewards);
    written.extend(evaluations(run, out)?);
    Ok(written)
}

/// `[actor] stage` of the run's config.toml, if it says.
fn config_stage(run: &Path) -> Option<String> {
    let text = std::fs::read_to_string(run.join("config.toml")).ok()?;
    let value: toml::Value = toml::from_str(&text).ok()?;
    Some(value.get("actor")?.get("stage")?.as_str()?.to_string())
}

fn training_curves(rows: &[MetricsRow], stage: &str, out: &Path) -> Result<Vec<PathBuf>> {
    let with_runs: Vec<&MetricsRow> = rows.iter().filter(|r| r.runs_total > 0.0).collect();
    if with_runs.is_empty() {
        eprintln!("metrics.csv: no finished training run yet, no training curves");
        return Ok(Vec::new());
    }
    let rolling: Vec<(f64, rally_plot::run::Rolling)> = rows
        .iter()
        .filter_map(|r| r.rolling.filter(|x| x.runs > 0.0).map(|x| (r.env_steps, x)))
        .collect();
    let last50 = |value: fn(&MetricsRow) -> f64| Series {
        label: "mean of the last 50 training runs".into(),
        points: with_runs.iter().map(|r| (r.env_steps, value(r))).collect(),
        band: None,
    };
    let banded = |mean: fn(&rally_plot::run::Rolling) -> f64,
                  std: fn(&rally_plot::run::Rolling) -> f64| Series {
        label: "runs of the last 1000 env steps: mean (line) ± std (band)".into(),
        points: rolling.iter().map(|(x, r)| (*x, mean(r))).collect(),
        band: Some(
            rolling
                .iter()
                // Distances and speeds are never negative: the band stops at 0.
                .map(|(x, r)| (*x, (mean(r) - std(r)).max(0.0), mean(r) + std(r)))
                .collect(),
        ),
    };
    let mut charts = vec![
        (
            "distance.png",
            Chart {
                title: format!("Distance per training run, {stage}"),
                x_label: "env steps".into(),
                y_label: "distance per run (m)".into(),
                series: vec![last50(|r| r.mean_distance_m)],
            },
        ),
        (
            "speed.png",
            Chart {
                title: format!("Mean speed of the training runs, {stage}"),
                x_label: "env steps".into(),
                y_label: "speed (km/h)".into(),
                series: vec![last50(|r| r.mean_speed_kmh)],
            },
        ),
        (
            "hits.png",
            Chart {
                title: format!("Hits per km of the training runs, {stage}"),
                x_label: "env steps".into(),
                y_label: "hits per km".into(),
                series: vec![last50(|r| r.hits_per_km)],
            },
        ),
    ];
    if !rolling.is_empty() {
        charts[0]
            .1
            .series
            .push(banded(|r| r.distance_mean_m, |r| r.distance_std_m));
        charts[1]
            .1
            .series
            .push(banded(|r| r.speed_mean_kmh, |r| r.speed_std_kmh));
    }
    let mut written = Vec::new();
    for (name, chart) in charts {
        let path = out.join(name);
        rally_plot::line_chart(&path, &chart)?;
        written.push(path);
    }
    Ok(written)
}

/// The stage a runs.csv name stands for: a built-in name, or the config's stage file.
fn load_stage(name: &str, config_stage: Option<&str>) -> Result<Stage> {
    match Stage::load(name) {
        Ok(stage) => Ok(stage),
        Err(err) => match config_stage.map(Stage::load) {
            Some(Ok(stage)) if stage.name() == name => Ok(stage),
            _ => Err(err).with_context(|| format!("cannot load stage {name:?} of runs.csv")),
        },
    }
}

/// The centre line, one point per metre or so.
fn centre_line(stage: &Stage) -> Vec<(f64, f64)> {
    let n = (stage.length_m().ceil() as usize).max(1);
    (0..=n)
        .map(|i| {
            let p = stage
                .sample_at(stage.length_m() * i as f64 / n as f64)
                .centre;
            (p.x, p.y)
        })
        .collect()
}

/// Writes a crash map and its CSV (segment, start_m, x_m, y_m, crashes) for per-segment
/// `counts` of `stage`; returns both files.
fn crash_map_files(
    stage: &Stage,
    counts: &[u32],
    segment_m: f64,
    title: &str,
    png: PathBuf,
) -> Result<Vec<PathBuf>> {
    let mut crashes = Vec::new();
    let mut csv = String::from("segment,start_m,x_m,y_m,crashes\n");
    for (i, &n) in counts.iter().enumerate().filter(|(_, &n)| n > 0) {
        let centre_m = ((i as f64 + 0.5) * segment_m).min(stage.length_m());
        let p = stage.sample_at(centre_m).centre;
        crashes.push((p.x, p.y, n));
        writeln!(
            csv,
            "{i},{:.1},{:.2},{:.2},{n}",
            i as f64 * segment_m,
            p.x,
            p.y
        )?;
    }
    rally_plot::crash_map(&png, title, &centre_line(stage), &crashes)?;
    let csv_path = png.with_extension("csv");
    std::fs::write(&csv_path, csv)
        .with_context(|| format!("cannot write {}", csv_path.display()))?;
    Ok(vec![png, csv_path])
}

fn training_runs(runs: &[RunRow], config_stage: Option<&str>, out: &Path) -> Result<Vec<PathBuf>> {
    let mut written = Vec::new();
    let mut exploration = Vec::new();
    for (name, length_in_csv) in stages(runs) {
        let stage = load_stage(&name, config_stage)?;
        let length = stage.length_m();
        if (length - length_in_csv).abs() > 1.0 {
            eprintln!(
                "runs.csv: stage {name} is {length_in_csv:.1} m long there, {length:.1} m here; \
                 using {length:.1} m"
            );
        }
        let counts = crash_counts(runs, &name, length);
        let of_stage = runs.iter().filter(|r| r.stage == name).count();
        let total: u32 = counts.iter().sum();
        let title =
            format!("Crashes of the training runs, {name} ({of_stage} runs, {total} crashes)");
        let png = out.join(format!("crashes-{}.png", file_part(&name)));
        written.extend(crash_map_files(&stage, &counts, SEGMENT_M, &title, png)?);
        let curve = exploration_curve(runs, &name, length);
        exploration.push(Series {
            label: name.clone(),
            points: curve.into_iter().map(|(x, s)| (x, 100.0 * s)).collect(),
            band: None,
        });
    }
    let path = out.join("exploration.png");
    rally_plot::line_chart(
        &path,
        &Chart {
            title: "Stage exploration during training (union of the runs' spans)".into(),
            x_label: "env steps".into(),
            y_label: "share of the stage driven (%)".into(),
            series: exploration,
        },
    )?;
    written.push(path);
    Ok(written)
}

/// Speed, heading error and road width of the reward-shape chart.
pub const REWARD_SPEED_KMH: f32 = 60.0;
pub const REWARD_ROAD_WIDTH_M: f32 = 8.0;

/// The four rewards per frame against the lateral offset, at 60 km/h along the road on a road
/// 8 m wide (the paper's Fig. 4b right).
pub fn reward_shapes() -> Chart {
    let offsets: Vec<f32> = (0..=320).map(|i| -8.0 + i as f32 * 0.05).collect();
    Chart {
        title: format!(
            "Rewards against lateral position ({REWARD_SPEED_KMH} km/h along a road \
             {REWARD_ROAD_WIDTH_M} m wide)"
        ),
        x_label: "lateral offset from the centre line (m; road edges at ±4 m)".into(),
        y_label: "reward per frame".into(),
        series: RewardKind::ALL
            .iter()
            .map(|k| Series {
                label: k.name().to_string(),
                points: offsets
                    .iter()
                    .map(|&d| {
                        let r = k.reward(REWARD_SPEED_KMH / 3.6, 0.0, d, REWARD_ROAD_WIDTH_M);
                        (f64::from(d), f64::from(r))
                    })
                    .collect(),
                band: None,
            })
            .collect(),
    }
}

fn evaluations(run: &Path, out: &Path) -> Result<Vec<PathBuf>> {
    let Ok(entries) = std::fs::read_dir(run.join("eval")) else {
        return Ok(Vec::new());
    };
    let mut dirs: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join("summary.json").is_file())
        .collect();
    dirs.sort();
    let mut written = Vec::new();
    for dir in dirs {
        let summary: EvalSummary = read_eval_summary(&dir.join("summary.json"))?;
        let stage = Stage::load(&summary.stage)
            .with_context(|| format!("{}: cannot load stage {:?}", dir.display(), summary.stage))?;
        let label = dir
            .file_name()
            .map(|n| n.to_string_lossy().to_string())
            .unwrap_or_default();
        let title = format!(
            "Crashes in evaluation {label}, {} ({} runs, {} crashes, {:.1} km driven)",
            summary.stage, summary.figures.runs, summary.figures.crashes, summary.figures.total_km
        );
        let png = out.join(format!("eval-{}-crashes.png", file_part(&label)));
        written.extend(crash_map_files(
            &stage,
            &summary.segments.crashes,
            summary.segments.segment_m,
            &title,
            png,
        )?);
    }
    Ok(written)
}

/// A name safe in a file name.
fn file_part(name: &str) -> String {
    name.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect()
}
