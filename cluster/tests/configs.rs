//! Every config file shipped in configs/ (the paper's preset and the experiments the docs cite)
//! loads over the defaults and passes the run's checks, so every command the docs give with
//! `--config configs/...` starts.

use rally_cluster::RunConfig;
use std::path::{Path, PathBuf};

/// The `.toml` files under `dir`, at any depth, sorted.
fn toml_files(dir: &Path) -> Vec<PathBuf> {
    let mut files = Vec::new();
    let entries =
        std::fs::read_dir(dir).unwrap_or_else(|err| panic!("cannot read {}: {err}", dir.display()));
    for entry in entries {
        let path = entry.expect("a directory entry").path();
        if path.is_dir() {
            files.extend(toml_files(&path));
        } else if path.extension().is_some_and(|ext| ext == "toml") {
            files.push(path);
        }
    }
    files.sort();
    files
}

fn configs_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs")
}

#[test]
fn every_shipped_config_loads_and_validates() {
    let files = toml_files(&configs_dir());
    assert!(
        files.len() >= 12,
        "expected configs/defaults.toml, configs/paper.toml and the experiments, found {files:?}"
    );
    let failures: Vec<String> = files
        .iter()
        .filter_map(|path| {
            let checked = RunConfig::load(Some(path)).and_then(|config| config.validate());
            checked
                .err()
                .map(|err| format!("{}: {err}", path.display()))
        })
        .collect();
    assert!(
        failures.is_empty(),
        "configs that do not load:\n{}",
        failures.join("\n")
    );
}

#[test]
fn defaults_toml_is_rally_trains_defaults() {
    let path = configs_dir().join("defaults.toml");
    let loaded = RunConfig::load(Some(&path)).expect("defaults.toml");
    assert_eq!(
        loaded,
        RunConfig::default(),
        "{} names a value that is not rally train's default",
        path.display()
    );
}

#[test]
fn the_paper_preset_is_the_papers_plain_a3c() {
    let paper = RunConfig::load(Some(&configs_dir().join("paper.toml"))).expect("paper.toml");
    assert_eq!(paper.model.encoder, rally_agent::EncoderKind::Paper);
    assert_eq!(paper.a3c.t_max, 5);
    assert_eq!(paper.a3c.value_loss_coef, 0.5);
    assert_eq!(paper.optimizer.eps, 0.1);
    let linear = rally_agent::LrSchedule::new(vec![[0.0, 1.0], [1.0, 0.0]]).unwrap();
    assert_eq!(paper.optimizer.lr_schedule, linear);
}
