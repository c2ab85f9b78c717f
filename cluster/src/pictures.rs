//! The pictures of a run folder (`rally plot`): what `rally_plot` draws from its records, plus
//! the reward shapes of the agent's four rewards.

use crate::ClusterError;
use rally_agent::RewardKind;
use rally_plot::{Chart, Drawn, Series};
use std::path::Path;

/// Speed and road width of the reward-shape chart.
pub const REWARD_SPEED_KMH: f32 = 60.0;
pub const REWARD_ROAD_WIDTH_M: f32 = 8.0;

/// Draws every picture of the run folder `run` into `out`. A `run` that is not a folder is an
/// error before anything is created.
pub fn plot_run(run: &Path, out: &Path) -> Result<Drawn, ClusterError> {
    if !run.is_dir() {
        return Err(ClusterError::Config(format!(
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
    Some(value.get("actor")?.get("stage")?.as_str()?.to_string())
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
