//! The compute limit of one core: both encoders (discrete head) on the CPU with one libtorch
//! thread, for one step of acting (forward, batch 1, with sampling) and one 5-step A3C update
//! (forward over 5 frames, the bootstrap frame, backward, gradient copies and clipping); then the
//! codecs and RMSProp on the full parameter set (from f32 tensors, and as the learner runs it:
//! a bf16 message checked, then RMSProp reading its values), which sit on the same hot path; and a worker's
//! probe (one measurement of 6 x 20 steps) beside one update over the same 6 x 20 steps.
//!
//! Each benchmark runs twice: with the wall clock (`wall/...`) and with the calling thread's CPU
//! time (`cpu/...`, Linux; libtorch runs on the calling thread with one intra-op thread), which
//! is what one core costs even on a machine shared with other work.
//!
//! `cargo bench -p rally-agent --bench encoders [-- FILTER]`; figures in docs/agent.md.

use criterion::measurement::{Measurement, ValueFormatter, WallTime};
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use rally_agent::a3c::{
    compute_batch_gradients, compute_gradients, A3cConfig, Rollout, RolloutStep,
};
use rally_agent::codec::{
    check_gradients, decode_gradients, encode_gradients, encode_weights, load_weights,
    GradientsMeta,
};
use rally_agent::model::{ActorCritic, EncoderKind, HeadKind, ModelConfig, PolicyInput, Sampling};
use rally_agent::optim::{RmsProp, RmsPropConfig};
use rally_agent::{Action, Dtype, Probe};
use rally_proto::Message;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::time::Duration;
use tch::Device;

fn setup(encoder: EncoderKind) -> (ActorCritic, Rollout, ChaCha8Rng) {
    tch::manual_seed(0);
    let cfg = ModelConfig::new(encoder, HeadKind::Discrete);
    let model = ActorCritic::new(&cfg, Device::Cpu);
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let mut obs = |prev| PolicyInput {
        image: (0..cfg.image_bytes()).map(|_| rng.random()).collect(),
        speed_mps: 15.0,
        prev_action: prev,
    };
    let steps = (0..5)
        .map(|k| RolloutStep {
            observation: obs(Some(Action::Class(k))),
            action: Action::Class(k + 1),
            reward: 0.5,
        })
        .collect();
    let rollout = Rollout {
        initial_state: model.initial_state(),
        steps,
        bootstrap: Some(obs(Some(Action::Class(6)))),
    };
    (model, rollout, ChaCha8Rng::seed_from_u64(1))
}

fn encoders<M: Measurement + 'static>(c: &mut Criterion<M>, clock: &str) {
    tch::set_num_threads(1);
    let mut g = c.benchmark_group(format!("{clock}/encoder"));
    g.sample_size(20)
        .measurement_time(Duration::from_secs(6))
        .warm_up_time(Duration::from_secs(2));
    for encoder in [EncoderKind::Paper, EncoderKind::Mnih] {
        let (mut model, rollout, mut rng) = setup(encoder);
        let obs = &rollout.steps[0].observation;
        let state = model.initial_state();
        g.throughput(Throughput::Elements(1));
        g.bench_function(BenchmarkId::new("act_1_step", encoder.name()), |b| {
            b.iter(|| model.act(obs, &state, Sampling::Sample, &mut rng).unwrap())
        });
        // Throughput in env steps: one update covers 5.
        g.throughput(Throughput::Elements(5));
        let cfg = A3cConfig::default();
        g.bench_function(BenchmarkId::new("update_5_steps", encoder.name()), |b| {
            b.iter(|| compute_gradients(&mut model, &rollout, &cfg).unwrap())
        });
    }
    g.finish();
}

fn codecs<M: Measurement + 'static>(c: &mut Criterion<M>, clock: &str) {
    tch::set_num_threads(1);
    let mut g = c.benchmark_group(format!("{clock}/codec"));
    g.sample_size(30)
        .measurement_time(Duration::from_secs(4))
        .warm_up_time(Duration::from_secs(1));
    for encoder in [EncoderKind::Paper, EncoderKind::Mnih] {
        let (mut model, rollout, _) = setup(encoder);
        let (grads, stats, _) =
            compute_gradients(&mut model, &rollout, &A3cConfig::default()).unwrap();
        let meta = GradientsMeta {
            model: model.id(),
            stats,
            ..Default::default()
        };
        let n = model.num_parameters() as u64;
        g.throughput(Throughput::Elements(n));
        for dtype in [Dtype::F32, Dtype::Bf16] {
            let tag = format!(
                "{}/{}",
                encoder.name(),
                if dtype == Dtype::F32 { "f32" } else { "bf16" }
            );
            g.bench_function(BenchmarkId::new("encode_gradients", &tag), |b| {
                b.iter(|| encode_gradients(&grads, dtype, &meta))
            });
            let msg = encode_gradients(&grads, dtype, &meta);
            g.bench_function(BenchmarkId::new("decode_gradients", &tag), |b| {
                b.iter(|| decode_gradients(&model, &msg).unwrap())
            });
            g.bench_function(BenchmarkId::new("protobuf_encode", &tag), |b| {
                b.iter(|| msg.encode_to_vec())
            });
            let bytes = msg.encode_to_vec();
            g.bench_function(BenchmarkId::new("protobuf_decode", &tag), |b| {
                b.iter(|| rally_proto::bus::Gradients::decode(bytes.as_slice()).unwrap())
            });
            g.bench_function(BenchmarkId::new("encode_weights", &tag), |b| {
                b.iter(|| encode_weights(&model, 1, 0, dtype))
            });
            let w = encode_weights(&model, 1, 0, dtype);
            g.bench_function(BenchmarkId::new("load_weights", &tag), |b| {
                b.iter(|| load_weights(&mut model, &w).unwrap())
            });
        }
        let mut opt = RmsProp::new(
            &model,
            RmsPropConfig {
                anneal_env_steps: 1 << 40,
                ..Default::default()
            },
        );
        g.bench_function(BenchmarkId::new("rmsprop_apply", encoder.name()), |b| {
            b.iter(|| opt.apply(&mut model, &grads, 0).unwrap())
        });
        // The learner's path: the message checked, RMSProp reading its bf16 values.
        let msg = encode_gradients(&grads, Dtype::Bf16, &meta);
        let tag = format!("{}/bf16", encoder.name());
        g.bench_function(BenchmarkId::new("check_and_rmsprop", &tag), |b| {
            b.iter(|| {
                let checked = check_gradients(&model, &msg).unwrap();
                opt.apply_checked(&mut model, &checked, 0).unwrap()
            })
        });
        // The learner taking a host's weights change (`local_steps`): checked, then added.
        g.bench_function(BenchmarkId::new("check_and_add_change", &tag), |b| {
            b.iter(|| {
                let checked = check_gradients(&model, &msg).unwrap();
                rally_agent::optim::add_checked(&mut model, &checked).unwrap()
            })
        });
    }
    g.finish();
}

/// The calling thread's CPU time (CLOCK_THREAD_CPUTIME_ID), in nanoseconds.
struct ThreadCpu;

#[cfg(target_os = "linux")]
fn thread_cpu_ns() -> u64 {
    #[repr(C)]
    struct Timespec {
        sec: i64,
        nsec: i64,
    }
    extern "C" {
        fn clock_gettime(clock: i32, ts: *mut Timespec) -> i32;
    }
    const CLOCK_THREAD_CPUTIME_ID: i32 = 3;
    let mut ts = Timespec { sec: 0, nsec: 0 };
    // SAFETY: clock_gettime writes one timespec (two longs on 64-bit Linux) into `ts`.
    let rc = unsafe { clock_gettime(CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    assert_eq!(rc, 0, "clock_gettime");
    ts.sec as u64 * 1_000_000_000 + ts.nsec as u64
}

#[cfg(not(target_os = "linux"))]
fn thread_cpu_ns() -> u64 {
    use std::sync::OnceLock;
    static START: OnceLock<std::time::Instant> = OnceLock::new();
    START
        .get_or_init(std::time::Instant::now)
        .elapsed()
        .as_nanos() as u64
}

static WALL: WallTime = WallTime;

impl Measurement for ThreadCpu {
    type Intermediate = u64;
    type Value = Duration;
    fn start(&self) -> u64 {
        thread_cpu_ns()
    }
    fn end(&self, start: u64) -> Duration {
        Duration::from_nanos(thread_cpu_ns() - start)
    }
    fn add(&self, a: &Duration, b: &Duration) -> Duration {
        *a + *b
    }
    fn zero(&self) -> Duration {
        Duration::ZERO
    }
    fn to_f64(&self, v: &Duration) -> f64 {
        v.as_nanos() as f64
    }
    fn formatter(&self) -> &dyn ValueFormatter {
        WALL.formatter()
    }
}

/// What a worker's probe costs: one measurement of a probe of 6 rollouts x 20 steps and of the
/// first 10 steps of each (a default worker's probe, measured about once a second) beside one
/// update over the 6 x 20 steps.
fn probe<M: Measurement + 'static>(c: &mut Criterion<M>, clock: &str) {
    tch::set_num_threads(1);
    let mut g = c.benchmark_group(format!("{clock}/probe"));
    g.sample_size(10)
        .measurement_time(Duration::from_secs(6))
        .warm_up_time(Duration::from_secs(2));
    let (mut model, _, mut rng) = setup(EncoderKind::Mnih);
    let cfg = model.config().clone();
    let batch: Vec<Rollout> = (0..6)
        .map(|_| Rollout {
            initial_state: model.initial_state(),
            steps: (0..20)
                .map(|k| RolloutStep {
                    observation: PolicyInput {
                        image: (0..cfg.image_bytes()).map(|_| rng.random()).collect(),
                        speed_mps: 15.0,
                        prev_action: Some(Action::Class(k % 32)),
                    },
                    action: Action::Class((k + 1) % 32),
                    reward: 0.5,
                })
                .collect(),
            bootstrap: None,
        })
        .collect();
    for steps in [20, 10] {
        let mut probe = Probe::new(&batch, steps).unwrap();
        g.throughput(Throughput::Elements(6 * steps as u64));
        g.bench_function(format!("measure_6x{steps}"), |b| {
            b.iter(|| probe.measure(&model).unwrap())
        });
    }
    g.throughput(Throughput::Elements(120));
    let a3c = A3cConfig::default();
    g.bench_function("update_6x20", |b| {
        b.iter(|| compute_batch_gradients(&mut model, &batch, &a3c).unwrap())
    });
    g.finish();
}

fn wall(c: &mut Criterion) {
    encoders(c, "wall");
    codecs(c, "wall");
    probe(c, "wall");
}

fn cpu(c: &mut Criterion<ThreadCpu>) {
    encoders(c, "cpu");
    codecs(c, "cpu");
    probe(c, "cpu");
}

criterion_group!(wall_clock, wall);
criterion_group! {
    name = cpu_time;
    config = Criterion::default().with_measurement(ThreadCpu);
    targets = cpu
}
criterion_main!(wall_clock, cpu_time);
