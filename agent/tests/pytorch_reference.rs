//! The crucial check of the agent crate: the A3C loss and every parameter's gradient, computed by
//! `compute_gradients`, against an independent PyTorch implementation
//! (`tests/pytorch_reference.py`, run with the project's virtual environment) from the same
//! weights (a checkpoint, loaded by PyTorch by name) and the same rollout.
//!
//! PyTorch computes in float64, so the differences are the Rust side's float32 error. An entry
//! matches when `|rust - torch| <= 1e-4 * |torch| + 1e-4 * rms(torch tensor) / 10`: relative 1e-4,
//! with an absolute floor a thousandth of a percent of the tensor's typical size for the entries
//! that cancel to nearly zero. The deeper IMPALA encoder is held per tensor instead, each
//! gradient's error norm within 1e-3 of its norm (see [`tolerance`]).
//!
//! And the check can fail: for some cases PyTorch also computes the loss with the entropy bonus's
//! sign flipped and without the bootstrap; those results must *not* match.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use rally_agent::a3c::{compute_gradients, A3cConfig, Rollout, RolloutStep, ValueLoss};
use rally_agent::checkpoint::{self, Counters};
use rally_agent::model::{ActorCritic, EncoderKind, HeadKind, LstmState, ModelConfig, PolicyInput};
use rally_agent::{Action, Controls, Gradients, LossStats, NUM_CLASSES};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use tch::{Device, Tensor};

const RTOL: f64 = 1e-4;

/// How a case's results must agree with PyTorch's.
#[derive(Clone, Copy)]
enum Tolerance {
    /// Every entry: `|rust - torch| <= rtol * |torch| + rtol * rms(torch tensor) / 10`.
    Entrywise(f64),
    /// Every tensor as a whole: `||rust - torch|| <= rtol * ||torch||` (L2 norms).
    TensorNorm(f64),
}

/// The paper's and Mnih's encoders are held to [`RTOL`] entry by entry. The IMPALA encoder's 15
/// convolutions (sums of up to 288 products over 42x42 and 21x21 maps, twice through the
/// residual blocks) collect float32 error that depends on the CPU's convolution kernels: its
/// worst entries were 5x the 1e-4 bound on one machine and 50x on an AVX2 EPYC, entries that
/// cancel to near zero, while its losses agreed within 1e-6. So it is held per tensor, which is
/// what a formula error would move: the mutations still mismatch in about 40 tensors.
fn tolerance(encoder: EncoderKind) -> Tolerance {
    match encoder {
        EncoderKind::Impala => Tolerance::TensorNorm(10.0 * RTOL),
        EncoderKind::Paper | EncoderKind::Mnih => Tolerance::Entrywise(RTOL),
    }
}

struct Case {
    name: &'static str,
    encoder: EncoderKind,
    head: HeadKind,
    steps: usize,
    terminal: bool,
    first_prev_none: bool,
    max_grad_norm: f64,
    /// `A3cConfig::reward_scale`, `normalize_advantages` and `gae_lambda`.
    reward_scale: f64,
    normalize_advantages: bool,
    gae_lambda: f64,
    /// `A3cConfig::huber_delta` with `value_loss = huber`; `None`: squared.
    huber_delta: Option<f64>,
    /// `A3cConfig::critic_trains_features`.
    critic_trains_features: bool,
    mutations: &'static [&'static str],
}

/// What a case leaves unsaid: Mnih's encoder, the discrete head, 5 steps bootstrapped, no clip
/// to speak of, the plain A3C loss, no mutation.
const PLAIN: Case = Case {
    name: "",
    encoder: EncoderKind::Mnih,
    head: HeadKind::Discrete,
    steps: 5,
    terminal: false,
    first_prev_none: false,
    max_grad_norm: 1e6,
    reward_scale: 1.0,
    normalize_advantages: false,
    gae_lambda: 1.0,
    huber_delta: None,
    critic_trains_features: true,
    mutations: &[],
};

fn cases() -> Vec<Case> {
    use EncoderKind::*;
    use HeadKind::*;
    let both: &'static [&'static str] = &["flip-entropy", "no-bootstrap"];
    vec![
        Case {
            name: "paper-discrete",
            encoder: Paper,
            first_prev_none: true,
            mutations: both,
            ..PLAIN
        },
        Case {
            name: "paper-discrete-terminal-clipped",
            encoder: Paper,
            steps: 3,
            terminal: true,
            max_grad_norm: 0.5,
            mutations: &["flip-entropy"],
            ..PLAIN
        },
        Case {
            name: "mnih-discrete",
            mutations: both,
            ..PLAIN
        },
        Case {
            name: "mnih-discrete-one-step-clipped",
            steps: 1,
            first_prev_none: true,
            max_grad_norm: 0.5,
            mutations: &["no-bootstrap"],
            ..PLAIN
        },
        Case {
            name: "mnih-continuous",
            head: Continuous,
            mutations: both,
            ..PLAIN
        },
        Case {
            name: "paper-continuous-terminal",
            encoder: Paper,
            head: Continuous,
            steps: 4,
            terminal: true,
            first_prev_none: true,
            max_grad_norm: 40.0,
            ..PLAIN
        },
        Case {
            name: "mnih-discrete-scaled-normalised-gae",
            reward_scale: 0.1,
            normalize_advantages: true,
            gae_lambda: 0.9,
            mutations: both,
            ..PLAIN
        },
        Case {
            name: "mnih-discrete-huber",
            huber_delta: Some(0.05),
            mutations: &["squared-value"],
            ..PLAIN
        },
        Case {
            name: "mnih-discrete-detached-critic",
            critic_trains_features: false,
            mutations: &["attached-critic"],
            ..PLAIN
        },
        Case {
            name: "impala-discrete",
            encoder: Impala,
            first_prev_none: true,
            mutations: both,
            ..PLAIN
        },
        Case {
            name: "impala-continuous-terminal-clipped",
            encoder: Impala,
            head: Continuous,
            steps: 3,
            terminal: true,
            max_grad_norm: 0.5,
            mutations: &["flip-entropy"],
            ..PLAIN
        },
    ]
}

fn python() -> PathBuf {
    if let Some(p) = std::env::var_os("RALLY_PYTHON") {
        return PathBuf::from(p);
    }
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../.venv/bin/python")
}

fn random_action(head: HeadKind, rng: &mut ChaCha8Rng) -> Action {
    match head {
        HeadKind::Discrete => Action::Class(rng.random_range(0..NUM_CLASSES as u32)),
        HeadKind::Continuous => {
            // Mostly interior values, sometimes saturated ones (exercising the clamps).
            let steering = if rng.random_bool(0.2) {
                1.0
            } else {
                rng.random_range(-0.95..0.95)
            };
            let gas = if rng.random_bool(0.2) {
                0.0
            } else {
                rng.random_range(0.05..0.95)
            };
            Action::Continuous(Controls::new(
                steering,
                gas,
                rng.random_bool(0.3) as u8 as f32,
                rng.random_bool(0.3) as u8 as f32,
            ))
        }
    }
}

fn random_state(size: i64, rng: &mut ChaCha8Rng) -> LstmState {
    let mut v = || {
        (0..size)
            .map(|_| rng.random_range(-0.5f32..0.5))
            .collect::<Vec<_>>()
    };
    let (h, c) = (v(), v());
    LstmState::from_vecs(&h, &c, Device::Cpu).unwrap()
}

/// Builds a model and a rollout for `case`, writes both into `dir`.
fn prepare(case: &Case, seed: u64, dir: &Path) -> (ActorCritic, Rollout, A3cConfig) {
    tch::manual_seed(seed as i64);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let cfg = ModelConfig::new(case.encoder, case.head);
    let model = ActorCritic::new(&cfg, Device::Cpu);
    // Undo the small policy initialisation so that the policy is far from uniform and the
    // entropy's gradient is not negligible.
    tch::no_grad(|| {
        let _ = model
            .parameter("policy.weight")
            .unwrap()
            .shallow_clone()
            .g_mul_scalar_(100.0);
        if let Some(l) = model.parameter("policy.log_std") {
            l.shallow_clone()
                .copy_(&Tensor::from_slice(&[-0.3f32, 0.4]));
        }
    });
    let a3c = A3cConfig {
        max_grad_norm: case.max_grad_norm,
        reward_scale: case.reward_scale,
        normalize_advantages: case.normalize_advantages,
        gae_lambda: case.gae_lambda,
        value_loss: match case.huber_delta {
            Some(_) => ValueLoss::Huber,
            None => ValueLoss::Squared,
        },
        huber_delta: case.huber_delta.unwrap_or(10.0),
        critic_trains_features: case.critic_trains_features,
        ..Default::default()
    };

    let observation = |prev: Option<Action>, rng: &mut ChaCha8Rng| PolicyInput {
        image: (0..cfg.image_bytes()).map(|_| rng.random::<u8>()).collect(),
        speed_mps: rng.random_range(0.0..40.0),
        prev_action: prev,
    };
    let mut prev = if case.first_prev_none {
        None
    } else {
        Some(random_action(case.head, &mut rng))
    };
    let mut steps = Vec::new();
    for _ in 0..case.steps {
        let obs = observation(prev, &mut rng);
        let action = random_action(case.head, &mut rng);
        steps.push(RolloutStep {
            observation: obs,
            action,
            reward: rng.random_range(-1.0..2.0),
        });
        prev = Some(action);
    }
    let bootstrap = (!case.terminal).then(|| observation(prev, &mut rng));
    let rollout = Rollout {
        initial_state: random_state(cfg.lstm_size, &mut rng),
        steps,
        bootstrap,
    };

    std::fs::create_dir_all(dir).unwrap();
    checkpoint::save(
        dir.join("weights.safetensors"),
        &model,
        None,
        Counters::default(),
    )
    .unwrap();
    write_rollout(case, &cfg, &rollout, &a3c, &dir.join("rollout.safetensors"));
    (model, rollout, a3c)
}

fn write_rollout(case: &Case, cfg: &ModelConfig, r: &Rollout, a3c: &A3cConfig, path: &Path) {
    let obs: Vec<&PolicyInput> = r
        .steps
        .iter()
        .map(|s| &s.observation)
        .chain(r.bootstrap.as_ref())
        .collect();
    let n = obs.len();
    let f32s = |v: &[f32]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
    let i64s = |v: &[i64]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
    let controls = |a: &Action| {
        let c = a.controls();
        [c.steering, c.gas, c.brake, c.hand_brake]
    };
    let mut t: Vec<(String, Dtype, Vec<usize>, Vec<u8>)> = vec![
        (
            "images".into(),
            Dtype::U8,
            vec![n, cfg.image_height as usize, cfg.image_width as usize, 3],
            obs.iter().flat_map(|o| o.image.clone()).collect(),
        ),
        (
            "speeds".into(),
            Dtype::F32,
            vec![n],
            f32s(&obs.iter().map(|o| o.speed_mps).collect::<Vec<_>>()),
        ),
        (
            "rewards".into(),
            Dtype::F32,
            vec![r.steps.len()],
            f32s(&r.steps.iter().map(|s| s.reward).collect::<Vec<_>>()),
        ),
    ];
    let (h, c) = r.initial_state.to_vecs();
    t.push(("h0".into(), Dtype::F32, vec![1, h.len()], f32s(&h)));
    t.push(("c0".into(), Dtype::F32, vec![1, c.len()], f32s(&c)));
    match case.head {
        HeadKind::Discrete => {
            let prev: Vec<i64> = obs
                .iter()
                .map(|o| o.prev_action.map_or(-1, |a| a.class() as i64))
                .collect();
            let acts: Vec<i64> = r.steps.iter().map(|s| s.action.class() as i64).collect();
            t.push(("prev_class".into(), Dtype::I64, vec![n], i64s(&prev)));
            t.push((
                "action_class".into(),
                Dtype::I64,
                vec![acts.len()],
                i64s(&acts),
            ));
        }
        HeadKind::Continuous => {
            let prev: Vec<f32> = obs
                .iter()
                .flat_map(|o| o.prev_action.map_or([0.0; 4], |a| controls(&a)))
                .collect();
            let acts: Vec<f32> = r.steps.iter().flat_map(|s| controls(&s.action)).collect();
            t.push(("prev_controls".into(), Dtype::F32, vec![n, 4], f32s(&prev)));
            t.push((
                "action_controls".into(),
                Dtype::F32,
                vec![r.steps.len(), 4],
                f32s(&acts),
            ));
        }
    }
    let meta = serde_json::json!({
        "encoder": case.encoder.name(), "head": case.head.name(),
        "gamma": a3c.gamma, "entropy_beta": a3c.entropy_beta,
        "value_loss_coef": a3c.value_loss_coef, "max_grad_norm": a3c.max_grad_norm,
        "terminal": case.terminal, "mutations": case.mutations,
        "reward_scale": a3c.reward_scale, "normalize_advantages": a3c.normalize_advantages,
        "gae_lambda": a3c.gae_lambda, "huber_delta": case.huber_delta,
        "critic_trains_features": a3c.critic_trains_features,
    });
    let views: Vec<(String, TensorView)> = t
        .iter()
        .map(|(n, d, s, b)| (n.clone(), TensorView::new(*d, s.clone(), b).unwrap()))
        .collect();
    let info = HashMap::from([("case".to_string(), meta.to_string())]);
    std::fs::write(path, safetensors::serialize(views, Some(info)).unwrap()).unwrap();
}

/// The reference's tensors, as f64.
fn read_reference(path: &Path) -> HashMap<String, Vec<f64>> {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let st = SafeTensors::deserialize(&bytes).unwrap();
    st.iter()
        .map(|(name, v)| {
            assert_eq!(v.dtype(), Dtype::F64, "{name}");
            let vals = v
                .data()
                .chunks_exact(8)
                .map(|b| f64::from_le_bytes(b.try_into().unwrap()))
                .collect();
            (name.to_string(), vals)
        })
        .collect()
}

fn values(t: &Tensor) -> Vec<f64> {
    Vec::<f32>::try_from(t.flatten(0, -1))
        .unwrap()
        .into_iter()
        .map(f64::from)
        .collect()
}

/// Compares one tensor; returns the worst error (as a share of the tolerance) and a description
/// of the first mismatch, if any.
fn compare(name: &str, rust: &[f64], torch: &[f64], tolerance: Tolerance) -> (f64, Option<String>) {
    if rust.len() != torch.len() {
        return (
            f64::INFINITY,
            Some(format!(
                "{name}: {} values, reference has {}",
                rust.len(),
                torch.len()
            )),
        );
    }
    let norm = |x: &mut dyn Iterator<Item = f64>| x.map(|v| v * v).sum::<f64>().sqrt();
    let torch_norm = norm(&mut torch.iter().copied());
    match tolerance {
        Tolerance::TensorNorm(rtol) => {
            let diff = norm(&mut rust.iter().zip(torch).map(|(a, b)| a - b));
            let tol = rtol * torch_norm;
            let ratio = diff / tol.max(f64::MIN_POSITIVE);
            let within = ratio <= 1.0; // false for NaN too
            let worst = if ratio.is_nan() { f64::INFINITY } else { ratio };
            let message = (!within).then(|| {
                format!("{name}: |rust - torch| {diff:e} over the tolerance {tol:e} (|torch| {torch_norm:e})")
            });
            (worst, message)
        }
        Tolerance::Entrywise(rtol) => {
            let rms = torch_norm / (torch.len().max(1) as f64).sqrt();
            let atol = rtol * rms / 10.0;
            let mut worst = 0.0f64;
            let mut first = None;
            for (i, (&a, &b)) in rust.iter().zip(torch).enumerate() {
                let tol = rtol * b.abs() + atol;
                let ratio = (a - b).abs() / tol.max(f64::MIN_POSITIVE);
                let within = ratio <= 1.0; // false for NaN too
                if !within && first.is_none() {
                    first = Some(format!(
                        "{name}[{i}]: rust {a:e}, torch {b:e} (tolerance {tol:e})"
                    ));
                }
                worst = worst.max(if ratio.is_nan() { f64::INFINITY } else { ratio });
            }
            (worst, first)
        }
    }
}

/// All mismatches between the Rust results and a reference output, and the worst error ratio.
fn mismatches(
    grads: &Gradients,
    stats: &LossStats,
    state: &LstmState,
    reference: &HashMap<String, Vec<f64>>,
    tolerance: Tolerance,
) -> (Vec<String>, f64) {
    let mut out = Vec::new();
    let mut worst = 0.0f64;
    let mut check = |name: &str, rust: Vec<f64>| match reference.get(name) {
        None => out.push(format!("{name}: not in the reference")),
        Some(r) => {
            let (w, m) = compare(name, &rust, r, tolerance);
            worst = worst.max(w);
            out.extend(m);
        }
    };
    check("loss.policy", vec![stats.policy_loss as f64]);
    check("loss.value", vec![stats.value_loss as f64]);
    check("loss.entropy", vec![stats.entropy as f64]);
    check("loss.total", vec![stats.total as f64]);
    check("grad_norm", vec![stats.grad_norm as f64]);
    check("final.h", values(&state.h));
    check("final.c", values(&state.c));
    for (name, g) in grads.iter() {
        check(&format!("grad.{name}"), values(g));
    }
    let expected = grads.len() + 7;
    if reference.len() != expected {
        out.push(format!(
            "reference has {} tensors, expected {expected}",
            reference.len()
        ));
    }
    (out, worst)
}

#[test]
fn loss_and_gradients_match_pytorch() {
    let python = python();
    if std::env::var_os("RALLY_SKIP_PYTORCH").is_some() {
        eprintln!("RALLY_SKIP_PYTORCH set: skipping the PyTorch reference");
        return;
    }
    assert!(
        python.exists(),
        "{} not found: run `make setup` (scripts/setup-torch.sh) or set RALLY_PYTHON",
        python.display()
    );
    tch::set_num_threads(1);
    let tmp = tempfile::tempdir().unwrap();
    let cases = cases();
    let mut prepared = Vec::new();
    for (i, case) in cases.iter().enumerate() {
        let dir = tmp.path().join(case.name);
        let (mut model, rollout, a3c) = prepare(case, 100 + i as u64, &dir);
        let result = compute_gradients(&mut model, &rollout, &a3c).unwrap();
        prepared.push((dir, result));
    }

    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/pytorch_reference.py");
    let status = Command::new(&python)
        .arg(&script)
        .args(prepared.iter().map(|(d, _)| d))
        .status()
        .unwrap_or_else(|e| panic!("running {}: {e}", python.display()));
    assert!(
        status.success(),
        "{} {} failed",
        python.display(),
        script.display()
    );

    let mut failures = Vec::new();
    for (case, (dir, (grads, stats, state))) in cases.iter().zip(&prepared) {
        let reference = read_reference(&dir.join("out.safetensors"));
        let tolerance = tolerance(case.encoder);
        let (bad, worst) = mismatches(grads, stats, state, &reference, tolerance);
        eprintln!(
            "{:34} total {:+.6} (torch {:+.6}), grad norm {:.4}, worst error {:.3} of tolerance",
            case.name, stats.total, reference["loss.total"][0], stats.grad_norm, worst
        );
        if !bad.is_empty() {
            failures.push(format!("{}:\n  {}", case.name, bad.join("\n  ")));
        }
        for mutation in case.mutations {
            let wrong = read_reference(&dir.join(format!("out.{mutation}.safetensors")));
            let (bad, _) = mismatches(grads, stats, state, &wrong, tolerance);
            let grads_bad = bad.iter().filter(|m| m.starts_with("grad.")).count();
            eprintln!(
                "{:34}   with {mutation}: {} mismatching tensors ({grads_bad} gradients)",
                "",
                bad.len()
            );
            if grads_bad == 0 {
                failures.push(format!(
                    "{}: the {mutation} mutation went unnoticed in the gradients",
                    case.name
                ));
            }
        }
    }
    assert!(
        failures.is_empty(),
        "mismatches against PyTorch:\n{}",
        failures.join("\n")
    );
}
