//! Renderer speed on the synthetic stage (a curving, hilly, banked road with barriers and side
//! objects): one frame at 84x84 (the agent's view) and at 320x240 (people's view).
//!
//! `cargo bench -p rally-sim --bench render`. Each iteration renders one frame from a camera
//! that moves along the stage (cycling over 64 positions, some of them drifting), so the figure
//! is an average over straights, bends, crests and barriers.

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use rally_sim::render::synthetic::SyntheticStage;
use rally_sim::render::Renderer;
use rally_sim::world::{Camera, Lighting, Theme};

fn cameras(stage: &SyntheticStage) -> Vec<(Camera, f64)> {
    (0..64)
        .map(|i| {
            let s = 40.0 + i as f64 * 23.0;
            // Every fourth frame the car is sliding.
            let slip = if i % 4 == 3 { 0.5 } else { 0.0 };
            (stage.camera(s, -1.5, slip, 50.0), s)
        })
        .collect()
}

fn bench_render(c: &mut Criterion) {
    let light = Lighting::default();
    for theme in [Theme::Mountain, Theme::Forest] {
        let stage = SyntheticStage::new(theme, 2000);
        let scene = stage.scene();
        let cams = cameras(&stage);
        for (w, h) in [(84u32, 84u32), (320, 240)] {
            let mut renderer = Renderer::new(w, h);
            let mut rgb = vec![0u8; (w * h * 3) as usize];
            let mut k = 0;
            c.bench_function(&format!("render_{theme:?}_{w}x{h}").to_lowercase(), |b| {
                b.iter(|| {
                    let (cam, s) = &cams[k % cams.len()];
                    k += 1;
                    let lit = Lighting {
                        time_s: k as f32 / 30.0,
                        ..light
                    };
                    renderer.render(&scene, cam, &lit, *s, &mut rgb);
                    black_box(&rgb);
                })
            });
        }
    }
}

criterion_group!(benches, bench_render);
criterion_main!(benches);
