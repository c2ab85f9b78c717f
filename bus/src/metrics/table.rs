//! The table itself. Its order is `metrics.csv`'s column order: new figures go at the end, so
//! an older file's columns stay a prefix of the new header (the upgrade on resume keeps its
//! rows by name either way).

use super::line::{Line, Shown};
use super::{Metric, Precision};
use Precision::{Decimals, Significant};

/// Every figure the learner records, in `metrics.csv`'s column order.
pub const METRICS: &[Metric] = &[
    Metric::new("uptime_s", "s", Decimals(1), |s| Some(s.status.uptime_s))
        .status("uptime_s")
        .zero_when_absent(),
    Metric::new("version", "count", Decimals(0), |s| {
        Some(s.status.version as f64)
    })
    .status("version")
    .shown(
        Shown::new(Line::First, 1, "v{}", Decimals(0))
            .legend("v = weights version (updates applied)"),
    ),
    Metric::new("env_steps", "count", Decimals(0), |s| {
        Some(s.status.env_steps as f64)
    })
    .status("env_steps")
    .shown(Shown::new(Line::Second, 8, " | {} env steps", Decimals(0))),
    Metric::new("updates_per_s", "1/s", Decimals(2), |s| {
        Some(s.status.updates_per_s)
    })
    .status("updates_per_s")
    .tensorboard("learner/updates_per_s"),
    Metric::new("env_steps_per_s", "1/s", Decimals(1), |s| {
        Some(s.status.env_steps_per_s)
    })
    .status("env_steps_per_s")
    .tensorboard("learner/env_steps_per_s")
    .shown(
        Shown::new(Line::First, 2, " {} steps/s", Decimals(0))
            .legend("steps/s = decisions (env steps) a second"),
    ),
    Metric::new("bytes_per_update", "bytes", Decimals(0), |s| {
        Some(s.status.bytes_per_update)
    })
    .status("bytes_per_update")
    .tensorboard("learner/bytes_per_update"),
    Metric::new("mean_staleness", "versions", Decimals(2), |s| {
        Some(s.status.mean_staleness)
    })
    .status("mean_staleness")
    .tensorboard("learner/mean_staleness")
    .shown(
        Shown::new(Line::Second, 6, " | stale {}", Decimals(1))
            .legend("stale = mean versions a gradient is behind"),
    ),
    Metric::new("actors_alive", "count", Decimals(0), |s| {
        Some(s.status.actors_alive.len() as f64)
    })
    .status("actors_alive")
    .shown(Shown::new(Line::Second, 7, " | {} actors", Decimals(0)).one(" | 1 actor")),
    Metric::new("dropped_total", "count", Decimals(0), |s| {
        Some(s.status.dropped_total() as f64)
    })
    .status("dropped")
    .tensorboard("learner/dropped_total"),
    Metric::new("runs_total", "count", Decimals(0), |s| {
        Some(s.status.recent.runs_total as f64)
    })
    .status("recent.runs_total"),
    // The recent runs' figures: 0 in metrics.csv until a run finishes, as always.
    Metric::new("mean_distance_m", "m", Decimals(1), |s| {
        s.driving(|r| r.mean_distance_m)
    })
    .status("recent.mean_distance_m")
    .tensorboard("driving/mean_distance_m")
    .zero_when_absent()
    .shown(Shown::new(Line::First, 4, " {} m", Decimals(0))),
    Metric::new("mean_speed_kmh", "km/h", Decimals(2), |s| {
        s.driving(|r| r.mean_speed_kmh)
    })
    .status("recent.mean_speed_kmh")
    .tensorboard("driving/mean_speed_kmh")
    .zero_when_absent()
    .shown(Shown::new(Line::First, 5, " {} km/h", Decimals(1))),
    Metric::new("hits_per_km", "1/km", Decimals(3), |s| {
        s.driving(|r| r.hits_per_km)
    })
    .status("recent.hits_per_km")
    .tensorboard("driving/hits_per_km")
    .zero_when_absent()
    .shown(Shown::new(Line::First, 6, " {} hits/km", Decimals(2))),
    // The one figure a foreign game (`--game`, `--reward game`) has: its telemetry is 0.
    Metric::new("mean_reward", "reward", Decimals(3), |s| {
        s.driving(|r| r.mean_reward)
    })
    .status("recent.mean_reward")
    .tensorboard("driving/mean_reward")
    .zero_when_absent()
    .shown(Shown::new(Line::First, 7, " ret {}", Decimals(1))),
    Metric::new("gradients_received", "count", Decimals(0), |s| {
        Some(s.status.gradients_received as f64)
    })
    .status("gradients_received"),
    Metric::new("updates_applied", "count", Decimals(0), |s| {
        Some(s.status.updates_applied as f64)
    })
    .status("updates_applied"),
    // The rolling figures: over the runs of the last env steps, from the run folder.
    Metric::new("rolling_runs", "count", Decimals(0), |s| {
        s.rolling.map(|r| r.runs as f64)
    })
    .zero_when_absent(),
    Metric::new("rolling_speed_mean_kmh", "km/h", Decimals(2), |s| {
        s.rolling(|r| r.speed_mean_kmh)
    })
    .tensorboard("rolling/speed_mean_kmh")
    .zero_when_absent(),
    Metric::new("rolling_speed_std_kmh", "km/h", Decimals(2), |s| {
        s.rolling(|r| r.speed_std_kmh)
    })
    .tensorboard("rolling/speed_std_kmh")
    .zero_when_absent(),
    Metric::new("rolling_distance_mean_m", "m", Decimals(1), |s| {
        s.rolling(|r| r.distance_mean_m)
    })
    .tensorboard("rolling/distance_mean_m")
    .zero_when_absent(),
    Metric::new("rolling_distance_std_m", "m", Decimals(1), |s| {
        s.rolling(|r| r.distance_std_m)
    })
    .tensorboard("rolling/distance_std_m")
    .zero_when_absent(),
    // TensorBoard has it by stage (`exploration/<stage>`), written beside the table.
    Metric::new("exploration", "share", Decimals(4), |s| s.exploration),
    // The learning diagnostics (`rally_records::learning` has the formulas).
    Metric::new("policy_loss", "loss", Significant(4), |s| {
        s.learning(|l| Some(l.policy_loss))
    })
    .status("learning.policy_loss")
    .tensorboard("losses/policy_loss"),
    Metric::new("value_loss", "loss", Significant(4), |s| {
        s.learning(|l| Some(l.value_loss))
    })
    .status("learning.value_loss")
    .tensorboard("losses/value_loss"),
    Metric::new("entropy", "nats", Significant(4), |s| {
        s.learning(|l| Some(l.entropy))
    })
    .status("learning.entropy")
    .tensorboard("losses/entropy"),
    Metric::new("entropy_rel", "share", Decimals(4), |s| {
        s.learning(|l| l.entropy_rel)
    })
    .status("learning.entropy_rel")
    .tensorboard("losses/entropy_rel")
    .shown(
        Shown::new(Line::Second, 1, " | H {}", Decimals(2))
            .legend("H = policy entropy relative to a uniform policy's"),
    ),
    Metric::new("grad_norm_mean", "norm", Significant(4), |s| {
        s.learning(|l| Some(l.grad_norm_mean))
    })
    .status("learning.grad_norm_mean")
    .tensorboard("losses/grad_norm_mean")
    .shown(
        Shown::new(Line::Second, 3, " | |g| {}", Significant(3))
            .legend("|g| = mean gradient norm before clipping"),
    ),
    Metric::new("grad_norm_max", "norm", Significant(4), |s| {
        s.learning(|l| Some(l.grad_norm_max))
    })
    .status("learning.grad_norm_max")
    .tensorboard("losses/grad_norm_max"),
    Metric::new("clipped_share", "share", Decimals(4), |s| {
        s.learning(|l| Some(l.clipped_share))
    })
    .status("learning.clipped_share")
    .tensorboard("losses/clipped_share")
    .shown(Shown::new(Line::Second, 4, " ({} clipped)", Decimals(0)).percent()),
    Metric::new("return_mean", "return", Significant(4), |s| {
        s.learning(|l| Some(l.return_mean))
    })
    .status("learning.return_mean")
    .tensorboard("values/return_mean"),
    Metric::new("value_mean", "return", Significant(4), |s| {
        s.learning(|l| Some(l.value_mean))
    })
    .status("learning.value_mean")
    .tensorboard("values/value_mean"),
    Metric::new("advantage_mean", "return", Significant(4), |s| {
        s.learning(|l| Some(l.advantage_mean))
    })
    .status("learning.advantage_mean")
    .tensorboard("values/advantage_mean"),
    Metric::new("advantage_std", "return", Significant(4), |s| {
        s.learning(|l| Some(l.advantage_std))
    })
    .status("learning.advantage_std")
    .tensorboard("values/advantage_std"),
    Metric::new("explained_variance", "share", Decimals(4), |s| {
        s.learning(|l| l.explained_variance)
    })
    .status("learning.explained_variance")
    .tensorboard("values/explained_variance")
    .shown(
        Shown::new(Line::Second, 2, " | EV {}", Decimals(2))
            .legend("EV = the critic's explained variance (1 is perfect)"),
    ),
    Metric::new("learning_rate", "rate", Significant(4), |s| {
        Some(s.status.learning_rate)
    })
    .status("learning_rate")
    .tensorboard("charts/learning_rate")
    .shown(
        Shown::new(Line::Second, 5, " | lr {}", Significant(3))
            .legend("lr = the learning rate in force"),
    ),
    Metric::new("max_staleness", "versions", Decimals(0), |s| {
        Some(s.status.max_staleness as f64)
    })
    .status("max_staleness")
    .tensorboard("learner/max_staleness"),
    Metric::new("features_zero_share", "share", Decimals(4), |s| {
        s.learning(|l| Some(l.features_zero_share))
    })
    .status("learning.features_zero_share")
    .tensorboard("features/zero_share"),
    Metric::new("lstm_saturated_share", "share", Decimals(4), |s| {
        s.learning(|l| Some(l.lstm_saturated_share))
    })
    .status("learning.lstm_saturated_share")
    .tensorboard("features/lstm_saturated_share"),
    Metric::new("update_norm_mean", "norm", Significant(4), |s| {
        s.applying(|s| s.update_norm_mean)
    })
    .status("update_norm_mean")
    .tensorboard("optimizer/update_norm_mean"),
    Metric::new("update_norm_max", "norm", Significant(4), |s| {
        s.applying(|s| s.update_norm_max)
    })
    .status("update_norm_max")
    .tensorboard("optimizer/update_norm_max"),
    Metric::new("update_capped_share", "share", Decimals(4), |s| {
        s.applying(|s| s.update_capped_share)
    })
    .status("update_capped_share")
    .tensorboard("optimizer/update_capped_share"),
    Metric::new("features_abs_mean", "|x|", Significant(4), |s| {
        s.learning(|l| Some(l.features_abs_mean))
    })
    .status("learning.features_abs_mean")
    .tensorboard("features/encoder_abs_mean"),
    Metric::new("hidden_abs_mean", "|h|", Decimals(4), |s| {
        s.learning(|l| Some(l.hidden_abs_mean))
    })
    .status("learning.hidden_abs_mean")
    .tensorboard("features/lstm_abs_mean"),
    Metric::new("probe_entropy_rel", "share", Decimals(4), |s| {
        s.learning(|l| l.probe_entropy_rel)
    })
    .status("learning.probe_entropy_rel")
    .tensorboard("probe/entropy_rel"),
    Metric::new("probe_value_mean", "return", Significant(4), |s| {
        s.learning(|l| l.probe_value_mean)
    })
    .status("learning.probe_value_mean")
    .tensorboard("probe/value_mean"),
    Metric::new("probe_hidden_abs_mean", "|h|", Decimals(4), |s| {
        s.learning(|l| l.probe_hidden_abs_mean)
    })
    .status("learning.probe_hidden_abs_mean")
    .tensorboard("probe/lstm_abs_mean"),
    Metric::new("probe_kl_mean", "nats", Significant(4), |s| {
        s.learning(|l| l.probe_kl_mean)
    })
    .status("learning.probe_kl_mean")
    .tensorboard("probe/kl_mean"),
    // The runs the recent figures average (the status line's `N runs`); absent until one
    // finished.
    Metric::new("recent_runs", "count", Decimals(0), |s| {
        let runs = s.status.recent.runs;
        (runs > 0).then_some(runs as f64)
    })
    .status("recent.runs")
    .zero_when_absent()
    .shown(
        Shown::new(Line::First, 3, " | {} runs:", Decimals(0))
            .one(" | 1 run:")
            .legend(
                "N runs: m, km/h, hits/km, ret = mean distance, speed, hits per km and return \
                 of the last N runs",
            ),
    ),
    Metric::new("gradients_missing", "count", Decimals(0), |s| {
        Some(s.status.gradients_missing as f64)
    })
    .status("gradients_missing")
    .tensorboard("learner/gradients_missing"),
];

/// The status JSON's numbers that are not figures of the table, by path (a prefix covers
/// everything under it), each with why.
pub const NOT_METRICS: &[(&str, &str)] = &[
    (
        "started_unix_ns",
        "when the learner process started: its identity, not a figure",
    ),
    ("applied_by_worker", "by worker: names that are data"),
    (
        "learning_by_worker",
        "by worker: TensorBoard's workers/* beside the table",
    ),
    (
        "sequences_by_worker",
        "by worker: the gaps that add up to gradients_missing",
    ),
    (
        "by_stage",
        "by stage: stages.csv and TensorBoard's stages/*",
    ),
    (
        "learning.updates",
        "how many messages the learning figures average",
    ),
    (
        "learning.steps",
        "how many env steps the learning figures average",
    ),
];
