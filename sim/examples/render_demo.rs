//! Renders frames of the synthetic stage to PNG files, to look at the renderer.
//!
//! `cargo run -p rally-sim --release --example render_demo -- [OUT_DIR] [WIDTH HEIGHT]` writes
//! one picture per theme (`render_<theme>.png`) plus a drift, a crest and a banked view of the
//! mountain stage, at 320x240 unless told otherwise.

use rally_sim::render::synthetic::SyntheticStage;
use rally_sim::render::Renderer;
use rally_sim::world::{Lighting, Theme};

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let dir = std::path::PathBuf::from(args.first().map(String::as_str).unwrap_or("."));
    let width: u32 = args.get(1).and_then(|a| a.parse().ok()).unwrap_or(320);
    let height: u32 = args.get(2).and_then(|a| a.parse().ok()).unwrap_or(240);
    std::fs::create_dir_all(&dir).expect("create the output folder");
    let mut renderer = Renderer::new(width, height);
    let mut rgb = vec![0u8; (width * height * 3) as usize];
    let light = Lighting {
        time_s: 2.0,
        ..Lighting::default()
    };
    let save = |name: &str, rgb: &[u8]| {
        let path = dir.join(format!("render_{name}.png"));
        image::save_buffer(&path, rgb, width, height, image::ExtendedColorType::Rgb8)
            .expect("write the PNG");
        println!("wrote {}", path.display());
    };
    let themes = [
        ("coast", Theme::Coast),
        ("mountain", Theme::Mountain),
        ("snow", Theme::Snow),
        ("desert", Theme::Desert),
        ("forest", Theme::Forest),
    ];
    for (name, theme) in themes {
        let stage = SyntheticStage::new(theme, 2000);
        let s = 225.0;
        let cam = stage.camera(s, -1.5, 0.0, 50.0);
        renderer.render(&stage.scene(), &cam, &light, s, &mut rgb);
        save(name, &rgb);
    }
    let stage = SyntheticStage::new(Theme::Mountain, 2000);
    let views = [
        ("drift", 470.0, 0.0, 0.6),
        ("crest", 150.0, -1.5, 0.0),
        ("hairpin", 450.0, -1.5, 0.0),
        ("behind", 600.0, 0.0, 2.6),
    ];
    for (name, s, lateral, slip) in views {
        let cam = stage.camera(s, lateral, slip, 50.0);
        renderer.render(&stage.scene(), &cam, &light, s, &mut rgb);
        save(name, &rgb);
    }
}
