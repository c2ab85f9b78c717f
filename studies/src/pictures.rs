//! The pictures of a run folder (`rally plot`): what `rally_plot` draws from its records, plus
//! the reward shapes of the agent's four rewards.

use crate::StudyError;
use rally_agent::RewardKind;
use rally_cluster::ClusterError;
use rally_plot::{Chart, Drawn, Series};
use std::path::Path;

/// Speed and road width of the reward-shape chart.
pub const REWARD_SPEED_KMH: f32 = 60.0;
pub const REWARD_ROAD_WIDTH_M: f32 = 8.0;

/// Draws every picture of the run folder `run` into `out`. A `run` that is not a folder is an
/// error before anything is created.
pub fn plot_run(run: &Path, out: &Path) -> Result<Drawn, StudyError> {
    if !run.is_dir() {
        return Err(StudyError::Config(format!(
            "{}: no such run folder",
            run.display()
        )));
    }
    let mut drawn = rally_plot::draw_run_folder(run, out, config_stage(run).as_deref())?;
    let rewards = out.join("rewards.png");
    rally_plot::line_chart(&rewards, &reward_shapes())?;
    drawn.written.push(rewards);
    Ok(drawn)
}

/// `[actor] stage` of the run's config.toml, if it says (read leniently: any older config).
fn config_stage(run: &Path) -> Option<String> {
    let text = std::fs::read_to_string(run.join("config.toml")).ok()?;
    let value: toml::Value = toml::from_str(&text).ok()?;
    Some(value.get("actor")?.get("stage")?.as_str()?.to_string()).filter(|stage| !stage.is_empty())
}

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

/// One compared figure: file name, title, y axis, and the value of a metrics row.
type Figure = (
    &'static str,
    &'static str,
    &'static str,
    fn(&rally_records::metrics::MetricsRow) -> f64,
);

/// Training curves of several runs on one picture each (`rally plot RUN RUN ...`): the mean
/// distance per run and the mean speed of the learner's window of finished runs, against
/// training minutes, one line per run folder (named by its folder), e.g. the seeds and
/// variants of a benchmark.
pub fn compare_runs(runs: &[std::path::PathBuf], out: &Path) -> Result<Drawn, StudyError> {
    let mut curves = Vec::with_capacity(runs.len());
    for run in runs {
        let metrics = run.join("metrics.csv");
        let rows = rally_records::metrics::read_metrics(&metrics)?;
        let name = run.file_name().map_or_else(
            || run.display().to_string(),
            |n| n.to_string_lossy().into_owned(),
        );
        // Before the first finished run the figures are zeros, not measurements.
        let rows: Vec<_> = rows.into_iter().filter(|r| r.runs_total > 0).collect();
        curves.push((name, rows));
    }
    // Runs of one benchmark share a long prefix (`bench-batching-<time>-`): the legend shows
    // what tells them apart.
    let prefix = common_prefix(curves.iter().map(|(name, _)| name.as_str()));
    if curves.len() > 1 && curves.iter().all(|(name, _)| name.len() > prefix) {
        for (name, _) in &mut curves {
            *name = name[prefix..].to_string();
        }
    }
    std::fs::create_dir_all(out).map_err(ClusterError::io("cannot create", out))?;
    let mut drawn = Drawn::default();
    let figures: [Figure; 2] = [
        (
            "compare-distance.png",
            "Distance per run (learner's window of finished runs)",
            "mean distance per run (m)",
            |r| r.mean_distance_m,
        ),
        (
            "compare-speed.png",
            "Mean speed (learner's window of finished runs)",
            "mean speed (km/h)",
            |r| r.mean_speed_kmh,
        ),
    ];
    for (file, title, y_label, value) in figures {
        let chart = Chart {
            title: title.into(),
            x_label: "training time (minutes)".into(),
            y_label: y_label.into(),
            series: curves
                .iter()
                .map(|(name, rows)| Series {
                    label: name.clone(),
                    points: rows.iter().map(|r| (r.uptime_s / 60.0, value(r))).collect(),
                    band: None,
                })
                .collect(),
        };
        let path = out.join(file);
        rally_plot::line_chart(&path, &chart)?;
        drawn.written.push(path);
    }
    Ok(drawn)
}

/// Bytes the names share at their start, cut back to the end of their last shared word.
fn common_prefix<'a>(mut names: impl Iterator<Item = &'a str>) -> usize {
    let Some(first) = names.next() else {
        return 0;
    };
    let mut len = first.len();
    for name in names {
        len = first
            .bytes()
            .zip(name.bytes())
            .take(len)
            .take_while(|(a, b)| a == b)
            .count();
    }
    while !first.is_char_boundary(len) {
        len -= 1;
    }
    // Whole words only: `e1-seed0`, not `1-seed0`.
    first[..len].rfind(['-', '_', ' ']).map_or(0, |at| at + 1)
}
