//! Open-loop predictions (`rally predict`): a policy run on a folder of images (e.g. frames of
//! a real video, as in the paper's Fig. 8), each cropped and resized to the network's input
//! (`rally_agent::input`), in file-name order, carrying the LSTM state and the previous action.
//! Writes `predictions.csv` and a contact sheet of the frames with their controls.

use crate::policy::load_policy;
use crate::StudyError;
use image::RgbImage;
use rally_agent::{HeadKind, PolicyInput, Sampling};
use rally_cluster::ClusterError;
use rally_plot::{RgbFrame, SheetCell};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize, Serializer};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// What to predict on.
#[derive(Debug, Clone)]
pub struct PredictOptions {
    pub checkpoint: PathBuf,
    /// A folder of .png / .jpg / .jpeg images; an optional `speeds.csv` there (`file,speed_kmh`)
    /// gives the speed input of each frame (0 km/h for frames it does not list).
    pub frames: PathBuf,
    /// Where predictions.csv and predictions.png go (default: `<frames>/predictions`).
    pub out: Option<PathBuf>,
    /// At most this many frames on the contact sheet, spread evenly.
    pub sheet_frames: usize,
}

/// One frame's prediction, a row of `predictions.csv`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Prediction {
    pub file: String,
    pub class: u32,
    pub steering: f32,
    pub gas: f32,
    pub brake: f32,
    pub hand_brake: f32,
    #[serde(serialize_with = "four_decimals")]
    pub value: f32,
    /// The class's probability (discrete head only).
    #[serde(serialize_with = "four_decimals_or_empty")]
    pub probability: Option<f32>,
}

fn four_decimals<S: Serializer>(value: &f32, s: S) -> Result<S::Ok, S::Error> {
    s.collect_str(&format_args!("{value:.4}"))
}

fn four_decimals_or_empty<S: Serializer>(value: &Option<f32>, s: S) -> Result<S::Ok, S::Error> {
    match value {
        Some(value) => four_decimals(value, s),
        None => s.serialize_none(),
    }
}

/// A row of `speeds.csv`.
#[derive(Deserialize)]
struct Speed {
    file: String,
    speed_kmh: f32,
}

/// What [`predict`] wrote.
pub struct Predicted {
    pub predictions: Vec<Prediction>,
    pub csv: PathBuf,
    pub sheet: PathBuf,
}

/// Runs the policy over the frames; `on_line` hears what it is doing.
pub fn predict(
    options: &PredictOptions,
    on_line: &mut dyn FnMut(&str),
) -> Result<Predicted, StudyError> {
    let policy = load_policy(&options.checkpoint, false, 0)?;
    let model = &policy.model;
    let files = image_files(&options.frames)?;
    let speeds = read_speeds(&options.frames)?;
    let out = options
        .out
        .clone()
        .unwrap_or_else(|| options.frames.join("predictions"));
    std::fs::create_dir_all(&out).map_err(ClusterError::io("cannot create", &out))?;
    on_line(&format!(
        "predicting with {} (v{}, {}) on {} frames of {}",
        policy.file.display(),
        policy.version,
        model.id(),
        files.len(),
        options.frames.display()
    ));
    let mut predictions = Vec::with_capacity(files.len());
    let mut inputs: Vec<RgbImage> = Vec::with_capacity(files.len());
    let mut state = model.initial_state();
    let mut prev_action = None;
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    for file in &files {
        let name = file_name(file);
        let image =
            rally_agent::input::load_network_input(file, model.config()).map_err(|err| {
                StudyError::Process(format!("cannot read the image {}: {err}", file.display()))
            })?;
        let speed_kmh = speeds.get(&name).copied().unwrap_or(0.0);
        let observation = PolicyInput {
            image: image.as_raw().clone(),
            speed_mps: speed_kmh / 3.6,
            prev_action,
        };
        let (probabilities, value, _) = model.policy_and_value(&observation, &state)?;
        // Greedy: the rng is never drawn from.
        let (action, _, next) = model.act(&observation, &state, Sampling::Greedy, &mut rng)?;
        let controls = action.controls();
        let class = action.class();
        predictions.push(Prediction {
            file: name.replace(',', "_"),
            class,
            steering: controls.steering,
            gas: controls.gas,
            brake: controls.brake,
            hand_brake: controls.hand_brake,
            value,
            probability: match model.config().head {
                HeadKind::Discrete => probabilities.get(class as usize).copied(),
                HeadKind::Continuous => None,
            },
        });
        inputs.push(image);
        state = next;
        prev_action = Some(action);
    }
    let csv = out.join("predictions.csv");
    write_predictions(&csv, &predictions)?;
    let sheet = out.join("predictions.png");
    let shown = spread_indices(predictions.len(), options.sheet_frames.max(1));
    let cells: Vec<SheetCell> = shown
        .iter()
        .map(|&i| sheet_cell(i, &predictions[i], &inputs[i]))
        .collect();
    rally_plot::contact_sheet(
        &sheet,
        &format!(
            "Open-loop predictions of {} on {} ({} of {} frames)",
            model.id(),
            options.frames.display(),
            cells.len(),
            predictions.len()
        ),
        &cells,
        6,
    )?;
    Ok(Predicted {
        predictions,
        csv,
        sheet,
    })
}

fn sheet_cell(i: usize, p: &Prediction, img: &RgbImage) -> SheetCell {
    SheetCell {
        frame: RgbFrame {
            width: img.width(),
            height: img.height(),
            pixels: img.as_raw().clone(),
        },
        caption: format!("{}. {}", i + 1, p.file),
        detail: match p.probability {
            Some(pr) => format!("class {}, p {pr:.2}, value {:.1}", p.class, p.value),
            None => format!("near class {}, value {:.1}", p.class, p.value),
        },
        steering: p.steering,
        gas: p.gas,
        brake: p.brake.max(p.hand_brake),
    }
}

fn write_predictions(path: &Path, predictions: &[Prediction]) -> Result<(), StudyError> {
    let error = |err: csv::Error| StudyError::Process(format!("{}: {err}", path.display()));
    let mut writer = csv::Writer::from_path(path).map_err(error)?;
    for p in predictions {
        writer.serialize(p).map_err(error)?;
    }
    Ok(writer
        .flush()
        .map_err(ClusterError::io("cannot write", path))?)
}

/// The .png, .jpg and .jpeg files of `dir` (not its sub-folders), sorted by file name.
pub fn image_files(dir: &Path) -> Result<Vec<PathBuf>, StudyError> {
    let entries =
        std::fs::read_dir(dir).map_err(ClusterError::io("cannot read the folder", dir))?;
    let mut files = Vec::new();
    for entry in entries {
        let path = entry.map_err(ClusterError::io("cannot read", dir))?.path();
        let ext = path
            .extension()
            .map(|e| e.to_string_lossy().to_ascii_lowercase())
            .unwrap_or_default();
        if path.is_file() && matches!(ext.as_str(), "png" | "jpg" | "jpeg") {
            files.push(path);
        }
    }
    files.sort_by_key(|p| file_name(p));
    if files.is_empty() {
        return Err(StudyError::Config(format!(
            "{} holds no .png, .jpg or .jpeg image",
            dir.display()
        )));
    }
    Ok(files)
}

fn file_name(path: &Path) -> String {
    path.file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_default()
}

/// `speeds.csv` of the folder (file,speed_kmh), or nothing when there is none.
pub fn read_speeds(dir: &Path) -> Result<HashMap<String, f32>, StudyError> {
    let path = dir.join("speeds.csv");
    if !path.exists() {
        return Ok(HashMap::new());
    }
    let rows: Vec<Speed> = rally_records::read_csv(&path)?;
    if let Some(bad) = rows.iter().find(|r| !r.speed_kmh.is_finite()) {
        return Err(StudyError::Config(format!(
            "{}: the speed of {} is {}, not a number",
            path.display(),
            bad.file,
            bad.speed_kmh
        )));
    }
    Ok(rows.into_iter().map(|r| (r.file, r.speed_kmh)).collect())
}

/// `count` indices of `0..n` spread evenly, first and last included (all of them if fewer).
fn spread_indices(n: usize, count: usize) -> Vec<usize> {
    if n <= count {
        return (0..n).collect();
    }
    if count == 1 {
        return vec![0];
    }
    (0..count).map(|i| i * (n - 1) / (count - 1)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sheets_spread_their_frames() {
        assert_eq!(spread_indices(10, 4), vec![0, 3, 6, 9]);
        assert_eq!(spread_indices(3, 4), vec![0, 1, 2]);
        assert_eq!(spread_indices(5, 1), vec![0]);
    }
}
