//! `rally plot`, `rally explain` and `rally predict` on tiny inputs, run as a user runs them:
//! the real binary, its files checked for sane values.

use rally_agent::checkpoint::{self, Counters};
use rally_agent::{ActorCritic, EncoderKind, HeadKind, ModelConfig};
use rally_sim::Stage;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;

/// Runs `rally <args>` to completion; panics with its output unless it succeeds.
fn rally(args: &[&str]) -> String {
    let output = Command::new(env!("CARGO_BIN_EXE_rally"))
        .args(args)
        .env("RUST_LOG", "warn")
        .output()
        .expect("rally runs");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    );
    assert!(output.status.success(), "rally {args:?} failed:\n{text}");
    text
}

/// The rows of a CSV file as maps from column name to value.
fn csv_rows(path: &Path) -> Vec<std::collections::HashMap<String, String>> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    lines
        .map(|l| {
            header
                .iter()
                .zip(l.split(','))
                .map(|(h, v)| (h.to_string(), v.to_string()))
                .collect()
        })
        .collect()
}

fn png_size(path: &Path) -> (u32, u32) {
    image::image_dimensions(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn untrained_checkpoint(dir: &Path) -> PathBuf {
    tch::manual_seed(7);
    let model = ActorCritic::new(
        &ModelConfig::new(EncoderKind::Mnih, HeadKind::Discrete),
        tch::Device::Cpu,
    );
    let path = dir.join("checkpoints").join("v0.safetensors");
    checkpoint::save(&path, &model, None, Counters::default()).unwrap();
    path
}

/// A run folder as `rally train` leaves it: metrics, 40 training runs on coast (every third a
/// crash), the config, and one evaluation.
fn fake_run(dir: &Path) -> (PathBuf, usize) {
    let run = dir.join("run");
    std::fs::create_dir_all(run.join("eval/coast-v3")).unwrap();
    std::fs::write(
        run.join("config.toml"),
        "[actor]\nstage = \"coast\"\nworkers = 1\n",
    )
    .unwrap();
    let mut metrics = String::from(
        "uptime_s,version,env_steps,updates_per_s,env_steps_per_s,bytes_per_update,mean_staleness,actors_alive,dropped_total,runs_total,mean_distance_m,mean_speed_kmh,hits_per_km,mean_reward,gradients_received,updates_applied,rolling_runs,rolling_speed_mean_kmh,rolling_speed_std_kmh,rolling_distance_mean_m,rolling_distance_std_m,exploration\n",
    );
    for i in 0..30 {
        let runs = i / 3;
        writeln!(
            metrics,
            "{i}.0,{},{},2.0,100.0,1000,0.5,1,0,{runs},{},{},{},0.1,{},{},{},{},{},{},{},{}",
            i * 3,
            i * 100,
            10.0 + i as f64,
            5.0 + i as f64 / 2.0,
            1.0,
            i * 3,
            i * 3,
            runs.min(4),
            5.0 + i as f64 / 2.0,
            1.5,
            10.0 + i as f64,
            4.0,
            i as f64 / 60.0
        )
        .unwrap();
    }
    std::fs::write(run.join("metrics.csv"), metrics).unwrap();
    let length = Stage::load("coast").unwrap().length_m();
    let mut runs = String::from(
        "uptime_s,version,env_steps,actor,worker,stage,stage_length_m,start_m,end_m,distance_m,avg_speed_kmh,hits,end_reason,end_x_m,end_y_m,steps,weights_version,total_reward\n",
    );
    let reasons = [
        "stuck",
        "time_limit",
        "finished",
        "off_road",
        "wrong_way",
        "time_limit",
    ];
    let mut crashed = 0;
    for i in 0..40usize {
        let start = (i as f64 * 97.0) % (length - 200.0);
        let end = start + 20.0 + (i % 7) as f64 * 11.0;
        let reason = reasons[i % reasons.len()];
        crashed += usize::from(matches!(reason, "stuck" | "off_road" | "wrong_way"));
        writeln!(
            runs,
            "{i}.0,{i},{},a,0,coast,{length:.1},{start:.2},{end:.2},{:.2},30.0,0,{reason},0.0,0.0,40,{i},1.0",
            i * 75,
            end - start
        )
        .unwrap();
    }
    std::fs::write(run.join("runs.csv"), runs).unwrap();
    let n = (length / 5.0).ceil() as usize;
    let mut crashes = vec![0u32; n];
    crashes[3] = 2;
    crashes[n / 2] = 1;
    let summary = serde_json::json!({
        "stage": "coast", "model": "mnih/discrete", "config": {},
        "figures": {"runs": 3, "total_km": 0.3, "mean_distance_m": 100.0, "std_distance_m": 5.0,
                    "mean_speed_kmh": 30.0, "hits": 0, "hits_per_km": 0.0, "crashes": 3,
                    "finished": 0, "exploration": 0.05},
        "runs": [],
        "segments": {"stage_length_m": length, "segment_m": 5.0, "crashes": crashes,
                     "driven": vec![false; n]}
    });
    std::fs::write(run.join("eval/coast-v3/summary.json"), summary.to_string()).unwrap();
    (run, crashed)
}

#[test]
fn plot_draws_every_picture_and_crash_counts_add_up() {
    let dir = tempfile::tempdir().unwrap();
    let (run, crashed) = fake_run(dir.path());
    let out = dir.path().join("plots");
    let printed = rally(&[
        "plot",
        run.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    for name in [
        "distance.png",
        "speed.png",
        "hits.png",
        "exploration.png",
        "rewards.png",
    ] {
        assert!(printed.contains(name), "{name} not printed:\n{printed}");
        assert_eq!(png_size(&out.join(name)), (1200, 700), "{name}");
    }
    assert_eq!(png_size(&out.join("crashes-coast.png")), (1200, 900));
    assert_eq!(
        png_size(&out.join("eval-coast-v3-crashes.png")),
        (1200, 900)
    );

    let sum = |name: &str| -> u32 {
        csv_rows(&out.join(name))
            .iter()
            .map(|r| r["crashes"].parse::<u32>().unwrap())
            .sum()
    };
    assert_eq!(sum("crashes-coast.csv") as usize, crashed);
    assert_eq!(sum("eval-coast-v3-crashes.csv"), 3);
    // Segment positions lie on the stage.
    let stage = Stage::load("coast").unwrap();
    for r in csv_rows(&out.join("crashes-coast.csv")) {
        let s: f64 = r["start_m"].parse().unwrap();
        let p = stage.sample_at(s + 2.5).centre;
        let x: f64 = r["x_m"].parse().unwrap();
        assert!((p.x - x).abs() < 0.01, "{r:?}");
    }
    // The default folder is RUN/plots.
    rally(&["plot", run.to_str().unwrap()]);
    assert!(run.join("plots/rewards.png").is_file());

    // Several runs: their curves compared, one picture per figure, in the --out folder only.
    let compared = dir.path().join("compared");
    let printed = rally(&[
        "plot",
        run.to_str().unwrap(),
        run.to_str().unwrap(),
        "--out",
        compared.to_str().unwrap(),
    ]);
    for name in ["compare-distance.png", "compare-speed.png"] {
        assert!(printed.contains(name), "{name} not printed:\n{printed}");
        assert_eq!(png_size(&compared.join(name)), (1200, 700), "{name}");
    }
    let refused = Command::new(env!("CARGO_BIN_EXE_rally"))
        .args(["plot", run.to_str().unwrap(), run.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(!refused.status.success());
    assert!(String::from_utf8_lossy(&refused.stderr).contains("--out"));
}

#[test]
fn explain_writes_guided_backprop_pictures_along_one_run() {
    let dir = tempfile::tempdir().unwrap();
    let checkpoint = untrained_checkpoint(dir.path());
    let out = dir.path().join("explain");
    let printed = rally(&[
        "explain",
        "--checkpoint",
        checkpoint.to_str().unwrap(),
        "--track",
        "coast",
        "--frames",
        "3",
        "--max-frames",
        "160",
        "--out",
        out.to_str().unwrap(),
    ]);
    let rows = csv_rows(&out.join("index.csv"));
    assert_eq!(rows.len(), 3, "{printed}");
    let mut last_step = None;
    for r in &rows {
        let step: u32 = r["step"].parse().unwrap();
        assert!(last_step.is_none_or(|l| step > l), "steps not increasing");
        last_step = Some(step);
        let class: u32 = r["class"].parse().unwrap();
        assert!(class < 32);
        let p: f64 = r["probability"].parse().unwrap();
        assert!(p > 0.0 && p <= 1.0);
        let file = out.join(&r["file"]);
        let (w, h) = png_size(&file);
        assert!(w > 2 * 84 * 4 && h > 84 * 4, "{}: {w}x{h}", file.display());
        assert!(printed.contains(&r["file"]));
    }
    assert_eq!(rows[0]["step"], "0");
    assert!(std::fs::read_to_string(out.join("index.md"))
        .unwrap()
        .contains("| 2 |"));

    // Again with fewer frames into the same folder: only the new pictures are left.
    rally(&[
        "explain",
        "--checkpoint",
        checkpoint.to_str().unwrap(),
        "--frames",
        "2",
        "--max-frames",
        "160",
        "--out",
        out.to_str().unwrap(),
    ]);
    let pictures = std::fs::read_dir(&out)
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .path()
                .extension()
                .is_some_and(|x| x == "png")
        })
        .count();
    assert_eq!(pictures, 2);
    assert_eq!(csv_rows(&out.join("index.csv")).len(), 2);
}

#[test]
fn predict_runs_open_loop_on_images_of_any_size() {
    let dir = tempfile::tempdir().unwrap();
    let checkpoint = untrained_checkpoint(dir.path());
    let frames = dir.path().join("frames");
    std::fs::create_dir_all(&frames).unwrap();
    let picture = |w: u32, h: u32| {
        image::RgbImage::from_fn(w, h, |x, y| image::Rgb([(x * 3) as u8, (y * 5) as u8, 100]))
    };
    picture(160, 90).save(frames.join("b.png")).unwrap();
    picture(160, 90).save(frames.join("c.png")).unwrap();
    picture(50, 120).save(frames.join("a.png")).unwrap();
    picture(200, 100).save(frames.join("d.JPG")).unwrap();
    std::fs::write(frames.join("notes.txt"), "not an image").unwrap();
    std::fs::write(
        frames.join("speeds.csv"),
        "file,speed_kmh\nb.png,40\nc.png,40\n",
    )
    .unwrap();
    let printed = rally(&[
        "predict",
        "--checkpoint",
        checkpoint.to_str().unwrap(),
        "--frames",
        frames.to_str().unwrap(),
    ]);
    let out = frames.join("predictions");
    let rows = csv_rows(&out.join("predictions.csv"));
    let files: Vec<&str> = rows.iter().map(|r| r["file"].as_str()).collect();
    assert_eq!(files, ["a.png", "b.png", "c.png", "d.JPG"], "{printed}");
    for r in &rows {
        let class: u32 = r["class"].parse().unwrap();
        let controls = rally_sim::controls::control_class(class).unwrap();
        let steering: f32 = r["steering"].parse().unwrap();
        assert_eq!(steering, controls.steering);
        let p: f64 = r["probability"].parse().unwrap();
        assert!(p > 0.0 && p <= 1.0);
        assert!(r["value"].parse::<f64>().unwrap().is_finite());
    }
    // b and c are the same picture at the same speed: only the carried state tells them apart.
    assert_ne!(rows[1]["value"], rows[2]["value"]);
    let (w, h) = png_size(&out.join("predictions.png"));
    assert!(w >= 4 * 216 && h > 200, "{w}x{h}");

    std::fs::write(frames.join("speeds.csv"), "file,speed_kmh\nb.png,fast\n").unwrap();
    let output = Command::new(env!("CARGO_BIN_EXE_rally"))
        .args(["predict", "--checkpoint", checkpoint.to_str().unwrap()])
        .args(["--frames", frames.to_str().unwrap()])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success());
    assert!(
        err.contains("speeds.csv") && err.contains("line 2") && err.contains("fast"),
        "{err}"
    );
}
