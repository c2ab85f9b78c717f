//! What a policy looks at along one run (`rally explain`): drives one run of a stage with a
//! checkpoint's policy and, for frames spread along it, draws guided backpropagation of the
//! chosen action's logit to the input image (the paper's Fig. 6), one PNG per frame plus an
//! index.

use crate::policy::{load_policy, run_folder_of, trained_action_repeat};
use crate::StudyError;
use rally_agent::saliency::{explained_output, guided_backprop};
use rally_agent::{Action, ActorCritic, HeadKind, LstmState, PolicyInput, Sampling};
use rally_cluster::ClusterError;
use rally_game_bridge::{LocalGame, LocalOptions, ResetTo};
use rally_plot::RgbFrame;
use rally_runner::{Episode, RunnerConfig, RunnerError};
use rally_sim::Stage;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// What to explain.
#[derive(Debug, Clone)]
pub struct ExplainOptions {
    /// A checkpoint file, or a run folder (its latest checkpoint).
    pub checkpoint: PathBuf,
    pub track: String,
    /// How many frames to explain, spread evenly along the run.
    pub frames: usize,
    /// End the run (`step_limit`) after this many game frames; 0: the game's 20-minute limit.
    pub max_frames: u32,
    pub greedy: bool,
    pub seed: u64,
    /// Scale of the frames in the pictures.
    pub scale: u32,
    /// Where the pictures go (default: `<run folder>/explain/<track>-v<version>`).
    pub out: Option<PathBuf>,
}

/// One step kept for explaining: what the policy saw and did.
struct Kept {
    step: u32,
    observation: PolicyInput,
    state: LstmState,
    action: Action,
    probability: Option<f32>,
    value: f32,
    distance_m: f64,
    /// Game time at this step, s.
    time_s: f64,
}

/// Keeps every `every`-th step, halving what it holds (and doubling `every`) whenever it holds
/// more than `4 * wanted`: memory stays bounded and the kept steps stay evenly spread.
struct Spread {
    wanted: usize,
    every: u32,
    kept: Vec<Kept>,
}

impl Spread {
    fn new(wanted: usize) -> Spread {
        Spread {
            wanted,
            every: 1,
            kept: Vec::new(),
        }
    }

    fn wants(&self, step: u32) -> bool {
        step % self.every == 0
    }

    fn push(&mut self, kept: Kept) {
        self.kept.push(kept);
        if self.kept.len() > 4 * self.wanted {
            self.every *= 2;
            let every = self.every;
            self.kept.retain(|k| k.step % every == 0);
        }
    }

    /// `wanted` of the kept steps (all of them if fewer), evenly spread, first and last included.
    fn pick(mut self) -> Vec<Kept> {
        let n = self.kept.len();
        if n <= self.wanted {
            return self.kept;
        }
        let indices: Vec<usize> = (0..self.wanted)
            .map(|i| {
                if self.wanted == 1 {
                    0
                } else {
                    (i * (n - 1) + (self.wanted - 1) / 2) / (self.wanted - 1)
                }
            })
            .collect();
        let mut picked = Vec::with_capacity(self.wanted);
        for (k, item) in self.kept.drain(..).enumerate() {
            if indices.contains(&k) {
                picked.push(item);
            }
        }
        picked
    }
}

/// Explains one run of `options.checkpoint` on `options.track`: drives it and writes a picture
/// per explained frame plus `index.csv` and `index.md`; `on_line` hears what it is doing.
pub fn explain(
    options: &ExplainOptions,
    on_line: &mut dyn FnMut(&str),
) -> Result<Vec<PathBuf>, StudyError> {
    if options.frames == 0 {
        return Err(StudyError::Config("--frames must be at least 1".into()));
    }
    let policy = load_policy(&options.checkpoint, false, options.seed)?;
    let (model, version) = (&policy.model, policy.version);
    let stage =
        Arc::new(Stage::load(&options.track).map_err(|e| ClusterError::stage(&options.track, e))?);
    let out = options.out.clone().unwrap_or_else(|| {
        run_folder_of(&policy.file)
            .join("explain")
            .join(format!("{}-v{version}", stage.name()))
    });
    std::fs::create_dir_all(&out).map_err(ClusterError::io("cannot create", &out))?;
    remove_old_frames(&out)?;
    on_line(&format!(
        "explaining {} (v{version}, {}) on {}: one run, {} frames",
        policy.file.display(),
        model.id(),
        stage.name(),
        options.frames
    ));
    // Drive as the policy was trained: each decision held for the run's action repeat.
    let action_repeat = trained_action_repeat(&policy.file)?;
    let (picked, steps, end) = drive(model, stage.clone(), options, action_repeat)?;
    on_line(&format!(
        "the run ended after {steps} decisions ({} frames): {end}",
        u64::from(steps) * u64::from(action_repeat)
    ));
    explain_frames(model, &picked, options, stage.name(), &out)
}

/// Drives one run from the start line and keeps about `options.frames` steps spread along it.
fn drive(
    model: &ActorCritic,
    stage: Arc<Stage>,
    options: &ExplainOptions,
    action_repeat: u32,
) -> Result<(Vec<Kept>, u32, String), StudyError> {
    let cfg = model.config();
    let game = LocalGame::new(
        stage,
        &LocalOptions {
            image_width: cfg.image_width as u32,
            image_height: cfg.image_height as u32,
            seed: options.seed,
            ..LocalOptions::default()
        },
    )
    .map_err(RunnerError::from)?;
    let runner = RunnerConfig {
        action_repeat,
        reward: None,
        // The runner's cap, as in `rally eval`: the same frames, the same `step_limit`.
        max_frames_per_run: options.max_frames,
        ..RunnerConfig::default()
    };
    let sampling = if options.greedy {
        Sampling::Greedy
    } else {
        Sampling::Sample
    };
    let mut rng = ChaCha8Rng::seed_from_u64(options.seed);
    let mut episode = Episode::start(game, runner, model, ResetTo::Start)?;
    let mut spread = Spread::new(options.frames);
    let mut step = 0u32;
    let end = loop {
        // What the kept step is explained with: the state and the place before the decision.
        let before = spread.wants(step).then(|| {
            let t = &episode.frame().telemetry;
            (episode.state().clone(), t.distance_m, f64::from(t.time_s))
        });
        let decision = episode.decide(model, sampling, &mut rng)?;
        if let Some((state, distance_m, time_s)) = before {
            let probability = match model.config().head {
                HeadKind::Discrete => {
                    let (p, _, _) = model.policy_and_value(&decision.observation, &state)?;
                    p.get(decision.action.class() as usize).copied()
                }
                HeadKind::Continuous => None,
            };
            spread.push(Kept {
                step,
                observation: decision.observation,
                state,
                action: decision.action,
                probability,
                value: decision.value,
                distance_m,
                time_s,
            });
        }
        step += 1;
        if let Some(finished) = decision.finished {
            break finished.end.to_string();
        }
    };
    Ok((spread.pick(), step, end))
}

fn explain_frames(
    model: &ActorCritic,
    picked: &[Kept],
    options: &ExplainOptions,
    stage: &str,
    out: &Path,
) -> Result<Vec<PathBuf>, StudyError> {
    let cfg = model.config();
    let head = cfg.head;
    let what = match head {
        HeadKind::Discrete => "the logit of the chosen class",
        HeadKind::Continuous => "the steering mean",
    };
    let mut csv = String::from(
        "index,file,step,time_s,distance_m,speed_kmh,class,steering,gas,brake,hand_brake,probability,value\n",
    );
    let mut md = format!(
        "# Guided backpropagation, {stage}\n\n\
         Checkpoint `{}` ({}). Each picture: the input frame, and the positive part of the \
         gradient of {what} with respect to the input (guided backpropagation) over it.\n\n\
         | # | file | step | time (s) | distance (m) | speed (km/h) | class | controls | probability | value |\n\
         | ---: | --- | ---: | ---: | ---: | ---: | ---: | --- | ---: | ---: |\n",
        options.checkpoint.display(),
        model.id()
    );
    let mut written = Vec::new();
    for (i, k) in picked.iter().enumerate() {
        let class = k.action.class();
        let controls = k.action.controls();
        let saliency = guided_backprop(
            model,
            &k.observation,
            &k.state,
            explained_output(head, class),
        )?;
        let name = format!("frame-{i:02}-step{:05}-class{class:02}.png", k.step);
        let path = out.join(&name);
        let time_s = k.time_s;
        let speed_kmh = f64::from(k.observation.speed_mps) * 3.6;
        let probability = k
            .probability
            .map_or_else(|| "n/a".to_string(), |p| format!("{p:.3}"));
        let lines = vec![
            format!("frame {} of {}, step {} ({time_s:.1} s)", i + 1, picked.len(), k.step),
            format!("distance {:.1} m, speed {speed_kmh:.1} km/h", k.distance_m),
            format!("chosen action: class {class}"),
            format!("{controls}"),
            format!("probability {probability}, value {:.3}", k.value),
            format!("explained: {what}"),
            "bright: pixels where a small increase raises it (positive gradients through positive ReLUs only)".to_string(),
        ];
        let frame = RgbFrame {
            width: cfg.image_width as u32,
            height: cfg.image_height as u32,
            pixels: k.observation.image.clone(),
        };
        rally_plot::saliency_picture(
            &path,
            &format!("Guided backpropagation, {stage}, step {}", k.step),
            &frame,
            &saliency.positive_map(),
            options.scale,
            &lines,
        )?;
        let _ = writeln!(
            csv,
            "{i},{name},{},{time_s:.2},{:.2},{speed_kmh:.2},{class},{},{},{},{},{probability},{:.4}",
            k.step,
            k.distance_m,
            controls.steering,
            controls.gas,
            controls.brake,
            controls.hand_brake,
            k.value
        );
        let _ = writeln!(
            md,
            "| {i} | [{name}]({name}) | {} | {time_s:.1} | {:.1} | {speed_kmh:.1} | {class} | {controls} | {probability} | {:.3} |",
            k.step, k.distance_m, k.value
        );
        written.push(path);
    }
    for (name, text) in [("index.csv", csv), ("index.md", md)] {
        let path = out.join(name);
        std::fs::write(&path, &text).map_err(ClusterError::io("cannot write", &path))?;
        written.push(path);
    }
    Ok(written)
}

/// Removes the frame pictures of an earlier explanation in `out` (so that the folder matches its
/// index); nothing else.
fn remove_old_frames(out: &Path) -> Result<(), StudyError> {
    let entries = std::fs::read_dir(out).map_err(ClusterError::io("cannot read", out))?;
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().to_string();
        if name.starts_with("frame-") && name.contains("-step") && name.ends_with(".png") {
            let path = entry.path();
            std::fs::remove_file(&path)
                .map_err(ClusterError::io("cannot remove the old", &path))?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spread_keeps_evenly_spaced_steps_in_bounded_memory() {
        let mut spread = Spread::new(4);
        for step in 0..1000u32 {
            if spread.wants(step) {
                spread.push(Kept {
                    step,
                    observation: PolicyInput {
                        image: Vec::new(),
                        speed_mps: 0.0,
                        prev_action: None,
                    },
                    state: LstmState::zeros(1, tch::Device::Cpu),
                    action: Action::Class(0),
                    probability: None,
                    value: 0.0,
                    distance_m: 0.0,
                    time_s: 0.0,
                });
            }
            assert!(spread.kept.len() <= 16);
        }
        let steps: Vec<u32> = spread.pick().iter().map(|k| k.step).collect();
        // At the end every 64th step is kept (0..=960); the four picked split that in three.
        assert_eq!(steps, [0, 320, 640, 960]);
    }
}
