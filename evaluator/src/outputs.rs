//! Where an evaluation goes in the run folder: `eval.csv`, TensorBoard `eval/<stage>/...`
//! (under `tensorboard/eval/`), `checkpoints/best.safetensors` with `best.json`, and a GIF
//! of the recorded run in `videos/`.

use crate::config::StageGroup;
use crate::round::{RoundResult, StageResult};
use crate::EvaluatorError;
use rally_agent::checkpoint::{self, Counters};
use rally_agent::ActorCritic;
use rally_learner::tensorboard::EventWriter;
use rally_records::{EvalCsv, EvalRow, RunEnd};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

/// The best checkpoint's file, beside the learner's newest ones.
pub const BEST_CHECKPOINT: &str = "checkpoints/best.safetensors";
/// What the best checkpoint scored, beside it.
pub const BEST_JSON: &str = "checkpoints/best.json";
/// One GIF per evaluation.
pub const VIDEOS: &str = "videos";

/// The version the best checkpoint holds and what chose it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Best {
    pub version: u64,
    pub env_steps: u64,
    /// The mean over the held-out stages of their mean distance per run (the training stages'
    /// when there are no held-out ones), m.
    pub score_m: f64,
    pub unix_s: f64,
}

/// The run folder's evaluation records.
pub struct Outputs {
    run_dir: PathBuf,
    csv: EvalCsv,
    events: EventWriter,
    best: Option<Best>,
}

fn now_s() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

impl Outputs {
    /// Opens (or continues) the records of `run_dir`; a best checkpoint kept before a resume
    /// is kept until a better one comes.
    pub fn open(run_dir: &Path) -> Result<Outputs, EvaluatorError> {
        let io = |what: &str, path: &Path| {
            let path = path.display().to_string();
            let what = what.to_string();
            move |err: std::io::Error| EvaluatorError::Io { what, path, err }
        };
        let csv = EvalCsv::open(run_dir).map_err(|err| EvaluatorError::Records(err.to_string()))?;
        let tb = run_dir.join("tensorboard").join("eval");
        let events = EventWriter::create(&tb).map_err(io("cannot create", &tb))?;
        let best = std::fs::read(run_dir.join(BEST_JSON))
            .ok()
            .and_then(|bytes| serde_json::from_slice::<Best>(&bytes).ok())
            .filter(|_| run_dir.join(BEST_CHECKPOINT).is_file());
        Ok(Outputs {
            run_dir: run_dir.to_path_buf(),
            csv,
            events,
            best,
        })
    }

    pub fn best(&self) -> Option<&Best> {
        self.best.as_ref()
    }

    /// Records one evaluation of `model` (weights `version`, trained `env_steps`); returns
    /// whether it became the best.
    pub fn record(
        &mut self,
        model: &ActorCritic,
        version: u64,
        env_steps: u64,
        round: &RoundResult,
    ) -> Result<bool, EvaluatorError> {
        let unix_s = now_s();
        let rows: Vec<EvalRow> = round
            .stages
            .iter()
            .map(|s| row(s, version, env_steps, unix_s))
            .collect();
        self.csv
            .append(&rows)
            .map_err(|err| EvaluatorError::Records(err.to_string()))?;
        self.tensorboard(env_steps, round)?;

        let score_m = round.score_m();
        let better = self.best.as_ref().is_none_or(|best| score_m > best.score_m);
        if better {
            let path = self.run_dir.join(BEST_CHECKPOINT);
            let counters = Counters {
                version,
                env_steps,
                updates: version,
                train_ms: 0,
            };
            checkpoint::save(&path, model, None, counters)?;
            let best = Best {
                version,
                env_steps,
                score_m,
                unix_s,
            };
            let json = serde_json::to_vec_pretty(&best).expect("plain numbers serialise");
            let json_path = self.run_dir.join(BEST_JSON);
            std::fs::write(&json_path, json).map_err(|err| EvaluatorError::Io {
                what: "cannot write".into(),
                path: json_path.display().to_string(),
                err,
            })?;
            self.best = Some(best);
        }
        if !round.video.is_empty() {
            let (w, h) = {
                let c = model.config();
                (c.image_width as u32, c.image_height as u32)
            };
            let stage = round.stages.first().map_or("", |s| s.stage.as_str());
            let delay_cs = (100.0 * f64::from(round.action_repeat) / 30.0).round() as u16;
            let gif = encode_gif(&round.video, w, h, delay_cs)?;
            let dir = self.run_dir.join(VIDEOS);
            let path = dir.join(format!("v{version:08}-{}.gif", file_part(stage)));
            std::fs::create_dir_all(&dir)
                .and_then(|()| std::fs::write(&path, &gif))
                .map_err(|err| EvaluatorError::Io {
                    what: "cannot write".into(),
                    path: path.display().to_string(),
                    err,
                })?;
            self.events
                .image(env_steps, &format!("eval/{stage}/video"), (w, h), gif)
                .map_err(|err| self.tb_error(err))?;
        }
        Ok(better)
    }

    fn tb_error(&self, err: std::io::Error) -> EvaluatorError {
        EvaluatorError::Io {
            what: "cannot write TensorBoard events to".into(),
            path: self.events.path().display().to_string(),
            err,
        }
    }

    fn tensorboard(&mut self, env_steps: u64, round: &RoundResult) -> Result<(), EvaluatorError> {
        let mut tags: Vec<(String, f64)> = Vec::new();
        for s in &round.stages {
            let f = &s.figures;
            let tag = |name: &str| format!("eval/{}/{name}", s.stage);
            tags.push((tag("distance_m"), f.mean_distance_m));
            tags.push((tag("speed_kmh"), f.mean_speed_kmh));
            if let Some(hits) = f.hits_per_km {
                tags.push((tag("hits_per_km"), hits));
            }
            for (end, name) in [
                (RunEnd::Stuck, "stuck"),
                (RunEnd::OffRoad, "off_road"),
                (RunEnd::WrongWay, "wrong_way"),
                (RunEnd::Finished, "finished"),
            ] {
                tags.push((tag(&format!("ends/{name}")), s.share(end)));
            }
        }
        for group in [StageGroup::HeldOut, StageGroup::Training] {
            if let Some(m) = round.group_distance_m(group) {
                tags.push((format!("eval/{}/distance_m", group.name()), m));
            }
        }
        tags.push(("eval/seconds".into(), round.seconds));
        let scalars: Vec<(&str, f64)> = tags.iter().map(|(t, v)| (t.as_str(), *v)).collect();
        self.events
            .scalars(env_steps, &scalars)
            .map_err(|err| self.tb_error(err))
    }
}

/// One stage's `eval.csv` row.
fn row(s: &StageResult, version: u64, env_steps: u64, unix_s: f64) -> EvalRow {
    let f = &s.figures;
    let clock: usize = s
        .ends
        .iter()
        .filter(|(end, _)| end.parse::<RunEnd>().is_ok_and(RunEnd::is_truncation))
        .map(|(_, n)| n)
        .sum();
    EvalRow {
        unix_s: (unix_s * 10.0).round() / 10.0,
        version,
        env_steps,
        stage: s.stage.clone(),
        group: s.group.name().to_string(),
        runs: f.runs,
        distance_m: round2(f.mean_distance_m),
        speed_kmh: round2(f.mean_speed_kmh),
        hits_per_km: f.hits_per_km.map(round2),
        stuck: round2(s.share(RunEnd::Stuck)),
        off_road: round2(s.share(RunEnd::OffRoad)),
        wrong_way: round2(s.share(RunEnd::WrongWay)),
        finished: round2(s.share(RunEnd::Finished)),
        cut_by_clock: round2(clock as f64 / f.runs.max(1) as f64),
        exploration: round2(f.exploration),
    }
}

fn round2(x: f64) -> f64 {
    (x * 100.0).round() / 100.0
}

/// A stage name as a file name part: `generated:12` -> `generated-12`, a path -> its stem.
fn file_part(stage: &str) -> String {
    Path::new(stage)
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or(stage)
        .replace(':', "-")
}

/// The frames (RGB8, `w` x `h`) as a looping GIF, each shown `delay_cs` hundredths of a
/// second: one decision's game frames at the game's pace (4 frames at 30 Hz: 13 cs).
fn encode_gif(
    frames: &[Vec<u8>],
    w: u32,
    h: u32,
    delay_cs: u16,
) -> Result<Vec<u8>, EvaluatorError> {
    let gif_error = |err: gif::EncodingError| EvaluatorError::Video(err.to_string());
    let side = |x: u32| {
        u16::try_from(x).map_err(|_| EvaluatorError::Video(format!("a GIF side of {x} pixels")))
    };
    let (gw, gh) = (side(w)?, side(h)?);
    let mut bytes = Vec::new();
    {
        let mut encoder = gif::Encoder::new(&mut bytes, gw, gh, &[]).map_err(gif_error)?;
        encoder
            .set_repeat(gif::Repeat::Infinite)
            .map_err(gif_error)?;
        for image in frames {
            if image.len() != (w * h * 3) as usize {
                continue;
            }
            let mut frame = gif::Frame::from_rgb_speed(gw, gh, image, 10);
            frame.delay = delay_cs;
            encoder.write_frame(&frame).map_err(gif_error)?;
        }
    }
    Ok(bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_gif_holds_every_frame_of_the_stated_size() {
        let (w, h) = (6u32, 4u32);
        let frames: Vec<Vec<u8>> = (0..5u8)
            .map(|i| vec![i * 40; (w * h * 3) as usize])
            .collect();
        let bytes = encode_gif(&frames, w, h, 13).unwrap();
        let mut options = gif::DecodeOptions::new();
        options.set_color_output(gif::ColorOutput::RGBA);
        let mut decoder = options.read_info(bytes.as_slice()).unwrap();
        assert_eq!((decoder.width(), decoder.height()), (6, 4));
        let mut count = 0;
        while let Some(frame) = decoder.read_next_frame().unwrap() {
            assert_eq!(frame.delay, 13);
            count += 1;
        }
        assert_eq!(count, 5);
        assert_eq!(file_part("generated:12"), "generated-12");
        assert_eq!(file_part("stages/my.toml"), "my");
    }
}
