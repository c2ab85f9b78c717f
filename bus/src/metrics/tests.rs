//! The table against its outputs: metrics.csv's header and precisions, TensorBoard's tags, the
//! status JSON and the status lines.

use super::line::legend_of;
use super::*;
use crate::WorkerLearning;
use std::collections::BTreeSet;

/// The header `metrics.csv` has had, then the figures added since at its end.
const HEADER: &str = "uptime_s,version,env_steps,updates_per_s,env_steps_per_s,\
bytes_per_update,mean_staleness,actors_alive,dropped_total,runs_total,mean_distance_m,\
mean_speed_kmh,hits_per_km,mean_reward,gradients_received,updates_applied,rolling_runs,\
rolling_speed_mean_kmh,rolling_speed_std_kmh,rolling_distance_mean_m,rolling_distance_std_m,\
exploration,policy_loss,value_loss,entropy,entropy_rel,grad_norm_mean,grad_norm_max,\
clipped_share,return_mean,value_mean,advantage_mean,advantage_std,explained_variance,\
learning_rate,max_staleness,features_zero_share,lstm_saturated_share,update_norm_mean,\
update_norm_max,update_capped_share,features_abs_mean,hidden_abs_mean,probe_entropy_rel,\
probe_value_mean,probe_hidden_abs_mean,probe_kl_mean,recent_runs,gradients_missing";

/// A status with every figure there: learning stats, finished runs, a map entry in each map.
fn full_status() -> Status {
    let mut status = Status {
        version: 3,
        env_steps: 15,
        uptime_s: 2.0,
        updates_per_s: 1.5,
        env_steps_per_s: 20.26,
        learning_rate: 7e-4,
        max_staleness: 2,
        update_norm_mean: 0.5,
        learning: Some(LearningFigures {
            updates: 2,
            steps: 10,
            policy_loss: -0.0123456,
            value_loss: 1234.4,
            entropy_rel: Some(0.5),
            grad_norm_mean: 85.04,
            clipped_share: 0.97,
            explained_variance: Some(0.41),
            probe_entropy_rel: Some(0.25),
            probe_value_mean: Some(1.0),
            probe_hidden_abs_mean: Some(0.5),
            probe_kl_mean: Some(1e-3),
            ..Default::default()
        }),
        ..Default::default()
    };
    status.recent = DrivingFigures {
        runs: 2,
        runs_total: 5,
        mean_distance_m: 120.26,
        mean_speed_kmh: 12.346,
        hits_per_km: 1.5,
        mean_reward: -3.26,
    };
    status
        .by_stage
        .insert("coast".into(), status.recent.clone());
    status.actors_alive = vec!["a".into()];
    status.dropped.insert("stale".into(), 2);
    status.applied_by_worker.insert("a/0".into(), 4);
    status
        .learning_by_worker
        .insert("a/0".into(), WorkerLearning::default());
    status
        .sequences_by_worker
        .insert("a/0".into(), Default::default());
    status
}

#[test]
fn the_header_keeps_metrics_csv_s_columns_in_their_order() {
    assert_eq!(csv_header(METRICS).join(","), HEADER);
}

#[test]
fn names_tags_and_places_in_the_lines_are_unique() {
    let unique = |items: Vec<String>| {
        let set: BTreeSet<&String> = items.iter().collect();
        assert_eq!(set.len(), items.len(), "repeated in {items:?}");
    };
    unique(METRICS.iter().map(|m| m.name.to_string()).collect());
    unique(
        METRICS
            .iter()
            .filter_map(|m| m.tensorboard)
            .map(String::from)
            .collect(),
    );
    unique(
        METRICS
            .iter()
            .filter_map(|m| m.status)
            .map(String::from)
            .collect(),
    );
    let places = METRICS.iter().filter_map(|m| m.shown);
    unique(
        places
            .map(|s| format!("{:?} {}", s.line, s.order))
            .collect(),
    );
    for m in METRICS {
        assert!(!m.unit.is_empty(), "{} has no unit", m.name);
        let shown = m.shown.map_or("{}", |s| s.text);
        assert_eq!(shown.matches("{}").count(), 1, "{}: {shown}", m.name);
    }
}

#[test]
fn a_row_has_each_column_s_precision_and_absent_figures_empty_or_0() {
    let status = full_status();
    let snapshot = Snapshot {
        status: &status,
        rolling: Some(Rolling {
            runs: 2,
            speed_mean_kmh: 10.0,
            ..Default::default()
        }),
        exploration: Some(0.5),
    };
    assert_eq!(
        csv_cells(METRICS, &snapshot).join(","),
        "2.0,3,15,1.50,20.3,0,0.00,1,2,5,120.3,12.35,1.500,-3.260,0,0,2,10.00,0.00,0.0,0.0,\
0.5000,-0.01235,1234,0,0.5000,85.04,0,0.9700,0,0,0,0,0.4100,7.000e-4,2,0.0000,0.0000,0.5000,\
0,0.0000,0,0.0000,0.2500,1.000,0.5000,0.001000,2,0"
    );
    // Before any run, gradient or rolling window: the driving and rolling columns 0, the
    // learning ones empty.
    let quiet = Status::default();
    let cells = csv_cells(METRICS, &Snapshot::of_status(&quiet)).join(",");
    assert_eq!(
        cells,
        "0.0,0,0,0.00,0.0,0,0.00,0,0,0,0.0,0.00,0.000,0.000,0,0,0,0.00,0.00,0.0,0.0,\
,,,,,,,,,,,,,0,0,,,,,,,,,,,,0,0"
    );
}

#[test]
fn tensorboard_gets_the_figures_there_are() {
    let status = full_status();
    let tags = |snapshot: &Snapshot| -> Vec<&str> {
        let scalars = tensorboard_scalars(METRICS, snapshot);
        scalars.into_iter().map(|(tag, _)| tag).collect()
    };
    let full = tags(&Snapshot::of_status(&status));
    for tag in [
        "driving/mean_distance_m",
        "losses/entropy_rel",
        "probe/kl_mean",
    ] {
        assert!(full.contains(&tag), "{tag} in {full:?}");
    }
    let scalars = tensorboard_scalars(METRICS, &Snapshot::of_status(&status));
    assert!(scalars.contains(&("learner/dropped_total", 2.0)));
    // No run finished, no learning stats, no update applied: those curves get no point.
    let quiet = tags(&Snapshot::of_status(&Status::default()));
    assert!(quiet.contains(&"learner/updates_per_s"), "{quiet:?}");
    assert!(!quiet.iter().any(|t| t.starts_with("driving/")
        || t.starts_with("losses/")
        || t.starts_with("rolling/")
        || t.starts_with("optimizer/")));
}

/// The numbers of a JSON value by dotted path (`learning.entropy`, `dropped.stale`).
fn numbers(value: &serde_json::Value, path: &str, out: &mut Vec<String>) {
    let child = |key: &str| match path {
        "" => key.to_string(),
        _ => format!("{path}.{key}"),
    };
    match value {
        serde_json::Value::Number(_) => out.push(path.to_string()),
        serde_json::Value::Object(map) => {
            for (key, v) in map {
                numbers(v, &child(key), out);
            }
        }
        serde_json::Value::Array(items) => {
            for (i, v) in items.iter().enumerate() {
                numbers(v, &child(&i.to_string()), out);
            }
        }
        _ => {}
    }
}

#[test]
fn the_table_and_the_status_json_agree() {
    let json = serde_json::to_value(full_status()).unwrap();
    for m in METRICS {
        let Some(path) = m.status else { continue };
        let found = path.split('.').try_fold(&json, |v, key| v.get(key));
        assert!(found.is_some(), "{}: no {path} in the status JSON", m.name);
    }
    let covers =
        |prefix: &str, path: &str| path == prefix || path.starts_with(&format!("{prefix}."));
    let mut paths = Vec::new();
    numbers(&json, "", &mut paths);
    for path in paths {
        let in_table = METRICS
            .iter()
            .filter_map(|m| m.status)
            .any(|p| covers(p, &path));
        let excused = NOT_METRICS.iter().any(|(p, _)| covers(p, &path));
        assert!(
            in_table || excused,
            "the status JSON's {path} is neither in METRICS nor in NOT_METRICS"
        );
    }
}

#[test]
fn metrics_row_reads_only_columns_the_table_writes() {
    let row = serde_json::to_value(rally_records::MetricsRow::default()).unwrap();
    let names = csv_header(METRICS);
    for field in row.as_object().unwrap().keys() {
        assert!(names.contains(&field.as_str()), "{field} is not written");
    }
}

#[test]
fn the_lines_leave_out_absent_figures_and_the_legend_fits_80_columns() {
    let status = full_status();
    let lines = status_lines(&status);
    assert_eq!(
        lines,
        [
            "v3 20 steps/s | 2 runs: 120 m 12.3 km/h 1.50 hits/km ret -3.3",
            "  H 0.50 | EV 0.41 | |g| 85.0 (97% clipped) | lr 7.00e-4 | stale 0.0 | 1 actor \
             | 15 env steps | 2 gradients dropped (stale 2)",
        ]
    );
    let quiet = status_lines(&Status::default());
    assert_eq!(
        quiet,
        [
            "v0 0 steps/s",
            "  lr 0 | stale 0.0 | 0 actors | 0 env steps | no gradient dropped"
        ]
    );
    for line in STATUS_LEGEND.to_string().lines() {
        assert!(line.chars().count() <= line::WIDTH, "{line}");
    }
}

#[test]
fn a_figure_added_to_the_table_reaches_every_output() {
    let added = Metric::new("weights_mb", "MB", Precision::Decimals(1), |s| {
        Some(s.status.bytes_per_update / 1e6)
    })
    .status("bytes_per_update")
    .tensorboard("learner/weights_mb")
    .shown(Shown::new(Line::First, 9, " {} MB", Precision::Decimals(0)).legend("MB = megabytes"));
    let table: Vec<Metric> = METRICS.iter().copied().chain([added]).collect();
    let status = Status {
        bytes_per_update: 2.4e6,
        ..Default::default()
    };
    let snapshot = Snapshot::of_status(&status);
    assert_eq!(csv_header(&table).last(), Some(&"weights_mb"));
    assert_eq!(
        csv_cells(&table, &snapshot).last().map(String::as_str),
        Some("2.4")
    );
    assert!(tensorboard_scalars(&table, &snapshot).contains(&("learner/weights_mb", 2.4)));
    assert!(line::line_of(&table, Line::First, &snapshot).ends_with(" 2 MB"));
    assert!(legend_of(&table).contains("MB = megabytes"));
}
