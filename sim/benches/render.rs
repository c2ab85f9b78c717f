//! Renderer speed on the synthetic stage (a curving, hilly, banked road with barriers and side
//! objects): one frame at 84x84 (the agent's view) and at 320x240 (people's view).
//!
//! `cargo bench -p rally-sim --bench render`. Each iteration renders one frame from a camera
//! that moves along the stage (cycling over 64 positions, every fourth one sliding sideways), so
//! the figure is an average over straights, bends, crests and barriers.
//!
//! Two groups: `render` is wall-clock time (criterion's default); `render_cpu` is the CPU time
//! of the benchmarking thread (Linux), which stays meaningful on a machine busy with other work.

use criterion::measurement::{Measurement, ValueFormatter};
use criterion::{black_box, criterion_group, criterion_main, Criterion, Throughput};
use rally_sim::render::synthetic::SyntheticStage;
use rally_sim::render::Renderer;
use rally_sim::world::{Camera, Lighting, Theme};

fn cameras(stage: &SyntheticStage) -> Vec<(Camera, f64)> {
    (0..64)
        .map(|i| {
            let s = 40.0 + i as f64 * 23.0;
            let slip = if i % 4 == 3 { 0.5 } else { 0.0 };
            (stage.camera(s, -1.5, slip, 50.0), s)
        })
        .collect()
}

fn bench_frames<M: Measurement>(c: &mut Criterion<M>, group: &str) {
    let mut g = c.benchmark_group(group);
    for theme in [Theme::Mountain, Theme::Forest] {
        let stage = SyntheticStage::new(theme, 2000);
        let scene = stage.scene();
        let cams = cameras(&stage);
        for (w, h) in [(84u32, 84u32), (320, 240)] {
            let mut renderer = Renderer::new(w, h);
            let mut rgb = vec![0u8; (w * h * 3) as usize];
            let mut k = 0;
            let name = format!("{theme:?}_{w}x{h}").to_lowercase();
            g.bench_function(&name, |b| {
                b.iter(|| {
                    let (cam, s) = &cams[k % cams.len()];
                    k += 1;
                    let light = Lighting {
                        time_s: k as f32 / 30.0,
                        ..Lighting::default()
                    };
                    renderer.render(&scene, cam, &light, *s, &mut rgb);
                    black_box(&rgb);
                })
            });
        }
    }
    g.finish();
}

fn wall(c: &mut Criterion) {
    bench_frames(c, "render");
}

fn cpu(c: &mut Criterion<ThreadCpu>) {
    bench_frames(c, "render_cpu");
}

/// CPU time of the calling thread, ns (wall time where the clock is not available).
fn thread_cpu_ns() -> u64 {
    #[cfg(target_os = "linux")]
    {
        #[repr(C)]
        struct Timespec {
            tv_sec: i64,
            tv_nsec: i64,
        }
        extern "C" {
            fn clock_gettime(clock: i32, ts: *mut Timespec) -> i32;
        }
        const CLOCK_THREAD_CPUTIME_ID: i32 = 3;
        let mut ts = Timespec {
            tv_sec: 0,
            tv_nsec: 0,
        };
        // SAFETY: clock_gettime writes one timespec (two 64-bit fields on 64-bit Linux).
        if unsafe { clock_gettime(CLOCK_THREAD_CPUTIME_ID, &mut ts) } == 0 {
            return ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64;
        }
    }
    use std::sync::OnceLock;
    static START: OnceLock<std::time::Instant> = OnceLock::new();
    START
        .get_or_init(std::time::Instant::now)
        .elapsed()
        .as_nanos() as u64
}

/// Thread CPU time as a criterion measurement.
struct ThreadCpu;

impl Measurement for ThreadCpu {
    type Intermediate = u64;
    type Value = u64;
    fn start(&self) -> u64 {
        thread_cpu_ns()
    }
    fn end(&self, start: u64) -> u64 {
        thread_cpu_ns().saturating_sub(start)
    }
    fn add(&self, a: &u64, b: &u64) -> u64 {
        a + b
    }
    fn zero(&self) -> u64 {
        0
    }
    fn to_f64(&self, v: &u64) -> f64 {
        *v as f64
    }
    fn formatter(&self) -> &dyn ValueFormatter {
        &Nanos
    }
}

struct Nanos;

impl ValueFormatter for Nanos {
    fn scale_values(&self, typical: f64, values: &mut [f64]) -> &'static str {
        let (k, unit) = if typical < 1e3 {
            (1.0, "ns")
        } else if typical < 1e6 {
            (1e-3, "µs")
        } else {
            (1e-6, "ms")
        };
        values.iter_mut().for_each(|v| *v *= k);
        unit
    }
    fn scale_throughputs(&self, _typical: f64, t: &Throughput, values: &mut [f64]) -> &'static str {
        let n = match t {
            Throughput::Elements(n) | Throughput::Bytes(n) | Throughput::BytesDecimal(n) => *n,
        } as f64;
        values.iter_mut().for_each(|v| *v = n * 1e9 / *v);
        "per s"
    }
    fn scale_for_machines(&self, _values: &mut [f64]) -> &'static str {
        "ns"
    }
}

criterion_group!(walls, wall);
criterion_group! {
    name = cpus;
    config = Criterion::default().with_measurement(ThreadCpu);
    targets = cpu
}
criterion_main!(walls, cpus);
