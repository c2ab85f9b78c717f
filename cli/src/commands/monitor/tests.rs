//! The monitor's lines: whose run, how wide, what the abbreviations mean.

use super::run_of;
use rally_bus::Status;
use rally_cluster::local::{status_line, status_lines, STATUS_LEGEND};

#[test]
fn the_status_line_fits_80_columns_and_its_abbreviations_are_explained() {
    let mut status = Status {
        version: 9_999_999,
        env_steps_per_s: 99_999.0,
        ..Status::default()
    };
    status.recent.runs = 1000;
    status.recent.mean_distance_m = 99_999.0;
    status.recent.mean_speed_kmh = 999.9;
    status.recent.hits_per_km = 99.99;
    status.recent.mean_reward = -9999.9;
    let line = status_line(&status);
    let legend = STATUS_LEGEND.to_string();
    assert!(line.chars().count() <= 80, "{} columns: {line}", line.len());
    assert!(!line.contains("Some(") && !line.contains("None"), "{line}");
    for abbreviation in [
        "v = ",
        "steps/s = ",
        "ret = ",
        "H = ",
        "EV = ",
        "|g| = ",
        "stale = ",
    ] {
        assert!(legend.contains(abbreviation), "{abbreviation}");
    }
    for legend_line in legend.lines() {
        assert!(legend_line.chars().count() <= 80, "{legend_line}");
    }
    let lines = status_lines(&status);
    assert_eq!(lines[0], line);
    assert!(lines[1].contains("no gradient dropped"), "{lines:?}");
    status.dropped.insert("stale".into(), 3);
    assert!(status_lines(&status)[1].contains("3 gradients dropped (stale 3)"));
}

#[test]
fn a_status_key_names_its_run() {
    assert_eq!(run_of("rally/coast-20261224/status"), "coast-20261224");
    assert_eq!(run_of("other/key"), "other/key");
}
