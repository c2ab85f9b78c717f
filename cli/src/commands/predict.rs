//! `rally predict`: runs a checkpoint's policy open-loop on a folder of images (e.g. frames of a
//! real video, as in the paper's Fig. 8): each centre-cropped to the network's aspect ratio and
//! resized to its input, in file-name order, carrying the LSTM state and the previous action.
//! Writes `predictions.csv` and a contact sheet of the frames with their controls.

use anyhow::{bail, Context, Result};
use clap::Args as ClapArgs;
use image::imageops::FilterType;
use image::RgbImage;
use rally_agent::{ActorCritic, HeadKind, PolicyInput, Sampling};
use rally_plot::{RgbFrame, SheetCell};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

#[derive(ClapArgs, Debug)]
pub struct Args {
    /// A checkpoint file, or a run folder (its latest checkpoint).
    #[arg(long, value_name = "PATH")]
    pub checkpoint: PathBuf,
    /// A folder of .png / .jpg / .jpeg images, taken in file-name order. An optional
    /// `speeds.csv` there (header `file,speed_kmh`) gives the speed input of each frame (0 km/h
    /// for frames it does not list).
    #[arg(long, value_name = "DIR")]
    pub frames: PathBuf,
    /// Where predictions.csv and predictions.png go (default: DIR/predictions).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// At most this many frames on the contact sheet, spread evenly (the CSV has them all).
    #[arg(long, default_value_t = 24)]
    pub sheet_frames: usize,
}

/// One frame's prediction.
#[derive(Clone, Debug, PartialEq)]
pub struct Prediction {
    pub file: String,
    pub class: u32,
    pub steering: f32,
    pub gas: f32,
    pub brake: f32,
    pub hand_brake: f32,
    pub value: f32,
    /// The class's probability (discrete head only).
    pub probability: Option<f32>,
}

pub fn run(args: Args) -> Result<()> {
    let (model, version, path) = super::eval::load_policy(&args.checkpoint, false, 0)?;
    let files = image_files(&args.frames)?;
    let speeds = read_speeds(&args.frames)?;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| args.frames.join("predictions"));
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    println!(
        "predicting with {} (v{version}, {}) on {} frames of {}",
        path.display(),
        model.id(),
        files.len(),
        args.frames.display()
    );
    let mut predictions = Vec::with_capacity(files.len());
    let mut inputs = Vec::with_capacity(files.len());
    let mut state = model.initial_state();
    let mut prev_action = None;
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    for file in &files {
        let name = file_name(file);
        let image = network_input(file, &model)?;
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
            file: name,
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
    std::fs::write(&csv, predictions_csv(&predictions))
        .with_context(|| format!("cannot write {}", csv.display()))?;
    let sheet = out.join("predictions.png");
    let shown = spread_indices(predictions.len(), args.sheet_frames.max(1));
    let cells: Vec<SheetCell> = shown
        .iter()
        .map(|&i| {
            let p = &predictions[i];
            let img = &inputs[i];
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
        })
        .collect();
    rally_plot::contact_sheet(
        &sheet,
        &format!(
            "Open-loop predictions of {} on {} ({} of {} frames)",
            model.id(),
            args.frames.display(),
            cells.len(),
            predictions.len()
        ),
        &cells,
        6,
    )?;
    println!("{}", csv.display());
    println!("{}", sheet.display());
    Ok(())
}

/// The .png, .jpg and .jpeg files of `dir` (not its sub-folders), sorted by file name.
pub fn image_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let entries = std::fs::read_dir(dir)
        .with_context(|| format!("cannot read the folder {}", dir.display()))?;
    let mut files = Vec::new();
    for entry in entries {
        let path = entry
            .with_context(|| format!("cannot read {}", dir.display()))?
            .path();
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
        bail!("{} holds no .png, .jpg or .jpeg image", dir.display());
    }
    Ok(files)
}

fn file_name(path: &Path) -> String {
    path.file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_default()
}

/// `speeds.csv` of the folder (file,speed_kmh), or nothing when there is none.
pub fn read_speeds(dir: &Path) -> Result<HashMap<String, f32>> {
    let path = dir.join("speeds.csv");
    if !path.exists() {
        return Ok(HashMap::new());
    }
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("cannot read {}", path.display()))?;
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty());
    match lines.next() {
        Some((_, header)) if header.trim() == "file,speed_kmh" => {}
        _ => bail!(
            "{}, line 1: expected the header file,speed_kmh",
            path.display()
        ),
    }
    let mut speeds = HashMap::new();
    for (i, line) in lines {
        let (file, speed) = line.split_once(',').with_context(|| {
            format!(
                "{}, line {}: expected file,speed_kmh",
                path.display(),
                i + 1
            )
        })?;
        let kmh: f32 = speed
            .trim()
            .parse()
            .ok()
            .filter(|v: &f32| v.is_finite())
            .with_context(|| {
                format!(
                    "{}, line {}, column speed_kmh: {:?} is not a number",
                    path.display(),
                    i + 1,
                    speed.trim()
                )
            })?;
        speeds.insert(file.trim().to_string(), kmh);
    }
    Ok(speeds)
}

/// The image at `path`, centre-cropped to the network's aspect ratio and resized to its input.
pub fn network_input(path: &Path, model: &ActorCritic) -> Result<RgbImage> {
    let img = image::open(path)
        .with_context(|| format!("cannot read the image {}", path.display()))?
        .to_rgb8();
    let cfg = model.config();
    let (w, h) = (cfg.image_width as u32, cfg.image_height as u32);
    let (x, y, cw, ch) = centre_crop(img.width(), img.height(), w, h);
    let cropped = image::imageops::crop_imm(&img, x, y, cw, ch).to_image();
    Ok(image::imageops::resize(
        &cropped,
        w,
        h,
        FilterType::Triangle,
    ))
}

/// The largest centred (x, y, width, height) of a `width x height` image with the aspect
/// ratio of `target_w x target_h`.
pub fn centre_crop(width: u32, height: u32, target_w: u32, target_h: u32) -> (u32, u32, u32, u32) {
    let (w, h, tw, th) = (
        u64::from(width),
        u64::from(height),
        u64::from(target_w),
        u64::from(target_h),
    );
    let (cw, ch) = if w * th > h * tw {
        ((h * tw / th).max(1), h)
    } else {
        (w, (w * th / tw).max(1))
    };
    (
        ((w - cw) / 2) as u32,
        ((h - ch) / 2) as u32,
        cw as u32,
        ch as u32,
    )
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

pub fn predictions_csv(predictions: &[Prediction]) -> String {
    let mut csv = String::from("file,class,steering,gas,brake,hand_brake,value,probability\n");
    for p in predictions {
        let probability = p
            .probability
            .map_or_else(String::new, |v| format!("{v:.4}"));
        let _ = writeln!(
            csv,
            "{},{},{},{},{},{},{:.4},{probability}",
            p.file.replace(',', "_"),
            p.class,
            p.steering,
            p.gas,
            p.brake,
            p.hand_brake,
            p.value
        );
    }
    csv
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crops_keep_the_centre_and_the_aspect() {
        assert_eq!(centre_crop(1920, 1080, 84, 84), (420, 0, 1080, 1080));
        assert_eq!(centre_crop(100, 300, 84, 84), (0, 100, 100, 100));
        assert_eq!(centre_crop(200, 100, 100, 50), (0, 0, 200, 100));
        assert_eq!(centre_crop(1, 1, 84, 84), (0, 0, 1, 1));
        assert_eq!(spread_indices(10, 4), vec![0, 3, 6, 9]);
        assert_eq!(spread_indices(3, 4), vec![0, 1, 2]);
    }
}
