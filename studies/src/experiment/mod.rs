//! The paper's comparative evaluations: [`compare`] trains each variant of one factor
//! (encoder, reward, respawn, control, gradient precision) with everything else equal, as
//! `rally train` child processes, evaluates them the same way and writes a report (markdown
//! table and plots); [`generalisation`] does the same for the stages trained on, with the
//! untrained network and the expert driver as references; [`speed_limit`] sweeps speed caps
//! over one trained policy (Fig. 7a).

pub mod generalisation;
mod generalisation_report;
mod report;
pub mod speed_limit;

use crate::policy::{load_policy, trained_action_repeat};
use crate::StudyError;
use rally_agent::ActorCritic;
use rally_cluster::time::utc_timestamp;
use rally_cluster::ClusterError;
use rally_eval::{EvalConfig, EvalReport, EvalStart};
use rally_records::metrics::read_metrics;
use rally_records::EvalRun;
use rally_sim::Stage;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;

/// What a study shows while it runs (the command line prints it and draws progress bars).
pub trait Console {
    /// One line of progress (`== training encoder-mnih`, a table, a file written).
    fn line(&mut self, text: &str);
    /// An evaluation of `runs` runs begins.
    fn eval_started(&mut self, runs: usize);
    fn eval_run(&mut self, run: &EvalRun);
    fn eval_finished(&mut self);
}

/// Who drives an evaluation's runs.
#[derive(Clone, Copy)]
pub enum Driver<'a> {
    /// A network, trained or not.
    Policy(&'a ActorCritic),
    /// The expert driver (`rally_eval::evaluate_expert`).
    Expert,
}

/// Evaluates with the console showing each run.
pub fn evaluate_shown(
    console: &mut dyn Console,
    model: &ActorCritic,
    stage: Arc<Stage>,
    config: &EvalConfig,
) -> Result<EvalReport, StudyError> {
    evaluate_driver(console, Driver::Policy(model), stage, config)
}

/// Evaluates `driver` with the console showing each run.
pub fn evaluate_driver(
    console: &mut dyn Console,
    driver: Driver,
    stage: Arc<Stage>,
    config: &EvalConfig,
) -> Result<EvalReport, StudyError> {
    console.eval_started(config.runs);
    let on_run = |run: &EvalRun| console.eval_run(run);
    let report = match driver {
        Driver::Policy(model) => rally_eval::evaluate(model, stage, config, on_run),
        Driver::Expert => rally_eval::evaluate_expert(stage, config, on_run),
    };
    console.eval_finished();
    Ok(report?)
}

/// Evaluates `driver` (called `name` in the console) on each of `tracks`, printing each
/// table and writing each report into `out(track)`.
fn evaluate_on_tracks(
    console: &mut dyn Console,
    driver: Driver,
    name: &str,
    tracks: &[String],
    config: &EvalConfig,
    out: impl Fn(&str) -> PathBuf,
) -> Result<Vec<EvalReport>, StudyError> {
    let mut evals = Vec::with_capacity(tracks.len());
    for track in tracks {
        let stage = Arc::new(Stage::load(track).map_err(|err| ClusterError::stage(track, err))?);
        console.line(&format!("== evaluating {name} on {track}"));
        let report = evaluate_driver(console, driver, stage, config)?;
        console.line(report.table().trim_end());
        report.write(&out(track))?;
        evals.push(report);
    }
    Ok(evals)
}

/// The factor a comparison varies; each variant is one `rally train` flag value.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Factor {
    /// State encoder: paper vs mnih.
    Encoder,
    /// Reward shape: mnih, ours, ours-margin, ours-sigmoid.
    Reward,
    /// Where runs restart: start vs random-checkpoint.
    Respawn,
    /// Policy head: discrete (32 classes) vs continuous.
    Control,
    /// Gradient precision on the bus: bf16 vs f32.
    GradDtype,
    /// The stages trained on (the generalisation study): coast only, the paper's three
    /// training stages, a pool of generated stages. Every variant is evaluated on the same
    /// stages, `CompareOptions::eval_tracks`.
    Track,
}

impl Factor {
    /// The `rally train` flag that sets it.
    pub fn flag(self) -> &'static str {
        match self {
            Factor::Encoder => "--encoder",
            Factor::Reward => "--reward",
            Factor::Respawn => "--respawn",
            Factor::Control => "--head",
            Factor::GradDtype => "--grad-dtype",
            Factor::Track => "--track",
        }
    }

    /// The flag's values compared, in report order.
    pub fn variants(self) -> &'static [&'static str] {
        match self {
            Factor::Encoder => &["paper", "mnih"],
            Factor::Reward => &["mnih", "ours", "ours-margin", "ours-sigmoid"],
            Factor::Respawn => &["start", "random-checkpoint"],
            Factor::Control => &["discrete", "continuous"],
            Factor::GradDtype => &["bf16", "f32"],
            Factor::Track => &["coast", "training", "generated"],
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Factor::Encoder => "encoder",
            Factor::Reward => "reward",
            Factor::Respawn => "respawn",
            Factor::Control => "control",
            Factor::GradDtype => "grad-dtype",
            Factor::Track => "generalisation",
        }
    }
}

/// How to run a comparison.
#[derive(Debug, Clone)]
pub struct CompareOptions {
    /// The `rally` executable whose `train` trains each variant (a child process each).
    pub rally_binary: PathBuf,
    /// Training budget of each variant, minutes; or env steps, whichever comes first.
    pub minutes: f64,
    pub steps: Option<u64>,
    /// Stage trained and evaluated on, and further stages evaluated on. With
    /// [`Factor::Track`] the variant is what is trained on, `track` is not used and every
    /// variant is evaluated on `eval_tracks` alone.
    pub track: String,
    pub eval_tracks: Vec<String>,
    pub seed: u64,
    pub eval_runs: usize,
    pub eval_max_frames: u32,
    /// Where evaluation runs start.
    pub eval_start: EvalStart,
    /// Only these variants (empty: all).
    pub variants: Vec<String>,
    /// Where the experiment folder goes.
    pub out: PathBuf,
    /// More flags for every `rally train`.
    pub train_args: Vec<String>,
}

/// One trained variant and what it scored.
struct Outcome {
    variant: String,
    run_dir: PathBuf,
    /// metrics.csv rows with finished runs as (env steps, mean speed km/h, mean distance m).
    curve: Vec<(f64, f64, f64)>,
    evals: Vec<EvalReport>,
}

/// Trains, evaluates and compares the variants of `factor`; returns the report's path.
pub fn compare(
    factor: Factor,
    options: &CompareOptions,
    console: &mut dyn Console,
) -> Result<PathBuf, StudyError> {
    let study = Study::start(factor, options, console)?;
    let outcomes = study.train_and_evaluate(options, console)?;
    report::write_report(factor, options, &study.dir, &outcomes)
}

/// A comparison under way: its folder, the variants it trains and the stages it evaluates on.
struct Study {
    factor: Factor,
    /// `<out>/<factor>-<time>`, with the run folders under `runs/`.
    dir: PathBuf,
    runs_dir: PathBuf,
    variants: Vec<String>,
    eval_tracks: Vec<String>,
    eval_config: EvalConfig,
}

impl Study {
    /// Checks the options, creates the study's folder and says what it will do.
    fn start(
        factor: Factor,
        options: &CompareOptions,
        console: &mut dyn Console,
    ) -> Result<Study, StudyError> {
        let variants = chosen_variants(factor, options)?;
        let mut eval_tracks = Vec::new();
        if factor != Factor::Track {
            eval_tracks.push(options.track.clone());
        }
        eval_tracks.extend(options.eval_tracks.iter().cloned());
        if eval_tracks.is_empty() {
            return Err(StudyError::Config(
                "no stage to evaluate on: give --eval-tracks".into(),
            ));
        }
        let dir = options
            .out
            .join(format!("{}-{}", factor.name(), utc_timestamp()));
        let runs_dir = dir.join("runs");
        std::fs::create_dir_all(&runs_dir).map_err(ClusterError::io("cannot create", &runs_dir))?;
        let trained_on = if factor == Factor::Track {
            String::new()
        } else {
            format!(" on {}", options.track)
        };
        console.line(&format!(
            "experiment {}: {} variants x {} min{trained_on}, evaluated on {}; folder {}",
            factor.name(),
            variants.len(),
            options.minutes,
            eval_tracks.join(", "),
            dir.display()
        ));
        let eval_config = EvalConfig {
            runs: options.eval_runs,
            start: options.eval_start,
            seed: options.seed,
            max_frames_per_run: options.eval_max_frames,
            ..EvalConfig::default()
        };
        Ok(Study {
            factor,
            dir,
            runs_dir,
            variants,
            eval_tracks,
            eval_config,
        })
    }

    /// Trains every variant, then evaluates its final checkpoint on every stage.
    fn train_and_evaluate(
        &self,
        options: &CompareOptions,
        console: &mut dyn Console,
    ) -> Result<Vec<Outcome>, StudyError> {
        let mut outcomes = Vec::new();
        for variant in &self.variants {
            let name = format!("{}-{variant}", self.factor.name());
            console.line(&format!("== training {name}"));
            train_variant(self.factor, options, &self.runs_dir, &name, variant)?;
            let run_dir = self.runs_dir.join(&name);
            let policy = load_policy(&run_dir, false, options.seed)?;
            let eval_config = EvalConfig {
                action_repeat: trained_action_repeat(&policy.file)?,
                ..self.eval_config.clone()
            };
            let evals = evaluate_on_tracks(
                console,
                Driver::Policy(&policy.model),
                &format!("{name} (v{})", policy.version),
                &self.eval_tracks,
                &eval_config,
                |track| {
                    run_dir
                        .join("eval")
                        .join(format!("{track}-v{}", policy.version))
                },
            )?;
            outcomes.push(Outcome {
                variant: variant.to_string(),
                curve: training_curve(&run_dir)?,
                run_dir,
                evals,
            });
        }
        Ok(outcomes)
    }
}

/// A run folder's metrics.csv rows with finished runs as (env steps, mean speed km/h, mean
/// distance m).
fn training_curve(run_dir: &Path) -> Result<Vec<(f64, f64, f64)>, StudyError> {
    Ok(read_metrics(&run_dir.join(rally_records::files::METRICS))?
        .into_iter()
        .filter(|row| row.runs_total > 0)
        .map(|row| {
            (
                row.env_steps as f64,
                row.mean_speed_kmh,
                row.mean_distance_m,
            )
        })
        .collect())
}

fn chosen_variants(factor: Factor, options: &CompareOptions) -> Result<Vec<String>, StudyError> {
    for v in &options.variants {
        if !factor.variants().contains(&v.as_str()) {
            return Err(StudyError::Config(format!(
                "{} has no variant {v:?} (choose from {})",
                factor.name(),
                factor.variants().join(", ")
            )));
        }
    }
    let flag = factor.flag();
    if options
        .train_args
        .iter()
        .any(|a| a == flag || a.starts_with(&format!("{flag}=")))
    {
        return Err(StudyError::Config(format!(
            "{flag} is the factor under study; do not pass it to rally train"
        )));
    }
    Ok(if options.variants.is_empty() {
        factor.variants().iter().map(|v| v.to_string()).collect()
    } else {
        options.variants.clone()
    })
}

/// Runs `rally train` for one variant as a child process (its own run folder, log and bus).
fn train_variant(
    factor: Factor,
    options: &CompareOptions,
    runs_dir: &Path,
    name: &str,
    variant: &str,
) -> Result<(), StudyError> {
    let mut cmd = Command::new(&options.rally_binary);
    cmd.arg("train");
    if factor != Factor::Track {
        cmd.args(["--track", &options.track]);
    }
    cmd.args(["--name", name])
        .arg("--runs-dir")
        .arg(runs_dir)
        .args(["--minutes", &options.minutes.to_string()])
        .args(["--seed", &options.seed.to_string()])
        .args([factor.flag(), variant])
        .arg("--no-progress");
    if let Some(steps) = options.steps {
        cmd.args(["--steps", &steps.to_string()]);
    }
    cmd.args(&options.train_args);
    let status = cmd.status().map_err(|err| {
        StudyError::Process(format!(
            "cannot start {} train for {name}: {err}",
            options.rally_binary.display()
        ))
    })?;
    if !status.success() {
        return Err(StudyError::Process(format!(
            "rally train for {name} failed ({status}); see {}/{name}/train.log",
            runs_dir.display()
        )));
    }
    Ok(())
}

/// How a report says where the evaluation runs started.
fn start_text(start: EvalStart) -> &'static str {
    match start {
        EvalStart::Start => "from the start line",
        EvalStart::Random => "from seeded random checkpoints",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn variants_are_checked_and_the_factor_is_not_passed_twice() {
        let options = CompareOptions {
            rally_binary: PathBuf::from("rally"),
            minutes: 1.0,
            steps: None,
            track: "coast".into(),
            eval_tracks: Vec::new(),
            seed: 0,
            eval_runs: 1,
            eval_max_frames: 10,
            eval_start: EvalStart::Start,
            variants: Vec::new(),
            out: PathBuf::from("x"),
            train_args: Vec::new(),
        };
        let all = chosen_variants(Factor::Respawn, &options).unwrap();
        assert_eq!(all, ["start", "random-checkpoint"]);
        let wrong = CompareOptions {
            variants: vec!["random".into()],
            ..options.clone()
        };
        let err = chosen_variants(Factor::Respawn, &wrong)
            .unwrap_err()
            .to_string();
        assert!(err.contains("random-checkpoint"), "{err}");
        let twice = CompareOptions {
            train_args: vec!["--head=continuous".into()],
            ..options.clone()
        };
        assert!(chosen_variants(Factor::Control, &twice).is_err());
        let track = chosen_variants(Factor::Track, &options).unwrap();
        assert_eq!(track, ["coast", "training", "generated"]);
        let track_twice = CompareOptions {
            train_args: vec!["--track".into(), "snow".into()],
            ..options
        };
        let err = chosen_variants(Factor::Track, &track_twice)
            .unwrap_err()
            .to_string();
        assert!(err.contains("--track is the factor"), "{err}");
    }
}
