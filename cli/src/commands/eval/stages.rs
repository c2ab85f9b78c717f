//! The stages `rally eval --track` names, and their folder names.

use anyhow::{bail, Result};
use rally_sim::{Stage, TrackPart, TrackSpec};

/// The stages `--track` names, in order (see its help).
pub fn eval_stages(spec: &str) -> Result<Vec<String>> {
    let mut stages = Vec::new();
    for item in spec.split(',').map(str::trim) {
        match item {
            "training" => stages.extend(Stage::TRAINING.map(String::from)),
            "held-out" => stages.extend(Stage::HELD_OUT.map(String::from)),
            "all" => stages.extend(Stage::built_in_names().into_iter().map(String::from)),
            _ => match TrackSpec::parse(item)?.parts() {
                [TrackPart::GeneratedPool(pool)] if pool.end - pool.start <= MAX_EVAL_POOL => {
                    stages.extend(pool.clone().map(|seed| format!("generated:{seed}")))
                }
                [TrackPart::GeneratedPool(pool)] => bail!(
                    "--track {item}: {} generated stages; evaluate at most {MAX_EVAL_POOL} at once",
                    pool.end - pool.start
                ),
                _ => stages.push(item.to_string()),
            },
        }
    }
    Ok(stages)
}

/// The most generated stages one `rally eval` drives (each is a full evaluation).
const MAX_EVAL_POOL: u64 = 50;

/// A stage name as a folder name: `generated:12` -> `generated-12`, a file path -> its stem.
pub fn file_part(stage: &str) -> String {
    std::path::Path::new(stage)
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or(stage)
        .replace(':', "-")
}
