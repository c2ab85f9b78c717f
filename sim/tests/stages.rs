//! The shipped stages and the stage file format: lengths, checkpoints, validation errors that
//! name the file and the field.

mod common;

use rally_sim::world::Theme;
use rally_sim::{Stage, StageError};

#[test]
fn training_stages_total_29_6_km_like_the_paper() {
    let total: f64 = Stage::TRAINING
        .iter()
        .map(|name| Stage::load(name).unwrap().length_m())
        .sum();
    assert!((total - 29_600.0).abs() <= 500.0, "{total} m");
}

#[test]
fn every_built_in_stage_loads_with_checkpoints_every_100_m() {
    let mut themes = Vec::new();
    for name in Stage::built_in_names() {
        let stage = Stage::load(name).unwrap();
        assert_eq!(stage.name(), name);
        let cps = stage.checkpoints_m();
        assert_eq!(cps[0], 0.0);
        assert!(cps.windows(2).all(|w| (w[1] - w[0] - 100.0).abs() < 1e-9));
        assert!(stage.length_m() - cps[cps.len() - 1] < 150.0);
        // Sampled every metre, continuous.
        let road = stage.road();
        assert!(road.windows(2).all(|w| {
            let step = (w[1].centre - w[0].centre).length();
            (0.95..1.05).contains(&step)
        }));
        assert!(
            !stage.objects().is_empty(),
            "{name} has nothing beside the road"
        );
        themes.push(stage.theme());
    }
    // The held-out stages look different from the training ones.
    for name in Stage::HELD_OUT {
        let theme = Stage::load(name).unwrap().theme();
        assert!(!matches!(
            theme,
            Theme::Coast | Theme::Mountain | Theme::Snow
        ));
        assert!(!Stage::TRAINING.contains(&name));
    }
    themes.dedup();
    assert_eq!(themes.len(), 5);
}

#[test]
fn training_stages_have_hairpins_and_slopes_and_snow_is_slippery() {
    for name in Stage::TRAINING {
        let stage = Stage::load(name).unwrap();
        let tightest = stage
            .road()
            .iter()
            .map(|r| r.curvature.abs())
            .fold(0.0, f64::max);
        assert!(
            tightest > 1.0 / 16.0,
            "{name}: tightest radius {} m",
            1.0 / tightest
        );
        let steepest = stage
            .road()
            .iter()
            .map(|r| stage.grade_at(r.s).abs())
            .fold(0.0, f64::max);
        assert!(steepest > 0.04, "{name}: steepest grade {steepest}");
    }
    let slippery = |name: &str| {
        let stage = Stage::load(name).unwrap();
        let road = stage.road();
        road.iter()
            .map(|r| rally_sim::physics::grip(r.surface).mu)
            .sum::<f64>()
            / road.len() as f64
    };
    assert!(slippery("snow") < slippery("mountain") && slippery("mountain") < slippery("coast"));
}

#[test]
fn locate_finds_the_right_leg_of_a_hairpin() {
    let stage = common::short_stage();
    // A point on the road well after the hairpin, searched from a hint there and globally.
    let sample = stage.sample_at(stage.length_m() - 50.0);
    let p = sample.centre.xy() + rally_sim::math::Vec2::from_angle(sample.heading).perp() * 1.5;
    let near = stage.locate(p, Some(sample.s - 5.0));
    assert!(
        (near.s - sample.s).abs() < 0.5 && (near.lateral_m - 1.5).abs() < 0.05,
        "{near:?}"
    );
    let global = stage.locate(p, None);
    assert!((global.s - sample.s).abs() < 0.5, "{global:?}");
}

fn error_of(text: &str) -> String {
    match Stage::from_toml_str(text, "my_stage.toml") {
        Ok(_) => panic!("accepted:\n{text}"),
        Err(err) => err.to_string(),
    }
}

const HEAD: &str = "name = \"bad\"\ntheme = \"coast\"\n";

#[test]
fn malformed_stage_files_name_the_file_and_the_field() {
    let cases = [
        // An arc without its radius.
        (
            "[[section]]\nkind = \"straight\"\nlength = 300\n[[section]]\nkind = \"arc\"\nturn = \"left\"\nangle_deg = 10\n",
            "section[1].radius",
        ),
        ("[[section]]\nkind = \"straight\"\nlength = 300\nwidth = 50\n", "section[0].width"),
        ("[[section]]\nkind = \"straight\"\nlength = 300\ngrade = 40\n", "section[0].grade"),
        // A crest too steep for its length.
        ("[[section]]\nkind = \"straight\"\nlength = 300\n[[section]]\nkind = \"straight\"\nlength = 30\nhump = 6\n", "section[1].grade"),
        ("[[section]]\nkind = \"straight\"\nlength = -5\n", "section[0].length"),
        ("[[section]]\nkind = \"straight\"\nlength = 300\nradius = 50\n", "section[0].radius"),
        // A sharp arc straight after a straight, with no transition.
        (
            "[[section]]\nkind = \"straight\"\nlength = 300\n[[section]]\nkind = \"arc\"\nradius = 10\nturn = \"left\"\nangle_deg = 90\n",
            "section[1]",
        ),
        ("[[section]]\nkind = \"straight\"\nlength = 300\nsurface = \"lava\"\n", "lava"),
        ("[[section]]\nkind = \"straight\"\nlenght = 300\n", "lenght"),
        ("[defaults]\nwidth = 1\n[[section]]\nkind = \"straight\"\nlength = 300\n", "defaults.width"),
        ("[[section]]\nkind = \"straight\"\nlength = 300\nleft = { spacing = 5 }\n", "section[0].left.objects"),
        ("", "section"),
    ];
    for (body, field) in cases {
        let err = error_of(&format!("{HEAD}{body}"));
        assert!(err.contains("my_stage.toml"), "no file name in: {err}");
        assert!(err.contains(field), "no {field:?} in: {err}");
    }
}

#[test]
fn a_road_that_crosses_itself_is_refused() {
    // Two arcs making a full loop: the exit runs over the entry.
    let text = format!(
        "{HEAD}[[section]]\nkind = \"straight\"\nlength = 100\n[[section]]\nkind = \"transition\"\nlength = 20\n\
         [[section]]\nkind = \"arc\"\nradius = 40\nturn = \"left\"\nangle_deg = 330\n\
         [[section]]\nkind = \"transition\"\nlength = 20\n[[section]]\nkind = \"straight\"\nlength = 200\n"
    );
    let err = error_of(&text);
    assert!(err.contains("crosses or touches itself"), "{err}");
    assert!(err.contains("my_stage.toml: section["), "{err}");
}

#[test]
fn a_missing_file_says_what_stages_exist() {
    let err = Stage::load("/no/such/stage.toml").unwrap_err();
    assert!(matches!(err, StageError::NotFound { .. }));
    let text = err.to_string();
    assert!(
        text.contains("/no/such/stage.toml") && text.contains("coast"),
        "{text}"
    );
}

#[test]
fn a_stage_file_on_disk_loads_by_path() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("short.toml");
    std::fs::write(&path, common::SHORT_STAGE).unwrap();
    let stage = Stage::load(path.to_str().unwrap()).unwrap();
    assert_eq!(stage.name(), "short");
    std::fs::write(&path, "name = 3").unwrap();
    let err = Stage::load(path.to_str().unwrap()).unwrap_err().to_string();
    assert!(err.contains("short.toml") && err.contains("name"), "{err}");
}

#[test]
fn design_speed_is_lower_in_tight_and_slippery_corners() {
    let stage = common::short_stage();
    // The hairpin (radius 12 m, tarmac, 6% bank) against the straight start.
    let hairpin = stage
        .road()
        .iter()
        .filter(|r| r.curvature.abs() > 0.08)
        .map(|r| stage.design_speed_at(r.s))
        .fold(f64::MAX, f64::min);
    // sqrt(127 * 12 * (0.06 + 0.15)) = 17.9 km/h, less smoothing of the bank.
    assert!((14.0..19.0).contains(&hairpin), "{hairpin}");
    assert_eq!(
        stage.design_speed_at(10.0),
        rally_sim::stage::MAX_DESIGN_SPEED_KMH
    );
}
