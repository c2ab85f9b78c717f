//! Generated stages (`generated:SEED`): valid for every theme, 2-8 km, deterministic for their
//! seed, different across seeds, never one of the shipped stages, drivable, and named strictly.

mod common;

use rally_sim::stage::generate::{self, GeneratedName, THEMES};
use rally_sim::world::Theme;
use rally_sim::{EndReason, Expert, ResetPosition, Stage, StageError};
use std::sync::{Arc, OnceLock};

const SEEDS_PER_THEME: u64 = 50;

/// 50 seeds of every theme, built once for all the tests of this file.
fn pool() -> &'static [Stage] {
    static POOL: OnceLock<Vec<Stage>> = OnceLock::new();
    POOL.get_or_init(|| {
        THEMES
            .iter()
            .flat_map(|&theme| (0..SEEDS_PER_THEME).map(move |seed| (seed, theme)))
            .map(|(seed, theme)| {
                generate::generate(seed, theme)
                    .unwrap_or_else(|err| panic!("seed {seed} {theme:?}: {err}"))
            })
            .collect()
    })
}

/// Mean distance between two stages' centre lines over their first 2 km, sampled every 10 m:
/// every stage starts at the same place and heading, so equal layouts give 0.
fn layout_distance(a: &Stage, b: &Stage) -> f64 {
    let common = a.length_m().min(b.length_m()).min(2_000.0);
    let points: Vec<f64> = (0..=(common / 10.0) as usize)
        .map(|i| i as f64 * 10.0)
        .collect();
    points
        .iter()
        .map(|&s| (a.centre_at(s) - b.centre_at(s)).length())
        .sum::<f64>()
        / points.len() as f64
}

fn same_road(a: &Stage, b: &Stage) -> bool {
    a.road().len() == b.road().len()
        && a.road().iter().zip(b.road()).all(|(p, q)| {
            p.s == q.s
                && p.centre == q.centre
                && p.heading == q.heading
                && p.bank == q.bank
                && p.half_width == q.half_width
                && p.curvature == q.curvature
                && p.surface == q.surface
        })
}

#[test]
fn every_theme_gives_valid_stages_of_2_to_8_km() {
    for (i, stage) in pool().iter().enumerate() {
        let theme = THEMES[i / SEEDS_PER_THEME as usize];
        let name = stage.name();
        assert_eq!(stage.theme(), theme, "{name}");
        assert!(
            (2_000.0..=8_000.0).contains(&stage.length_m()),
            "{name}: {:.0} m",
            stage.length_m()
        );
        assert_eq!(stage.checkpoints_m()[0], 0.0);
        assert!(!stage.objects().is_empty(), "{name} has nothing beside it");
        // The stage a name gives is the one its name says.
        let parsed = GeneratedName::parse(name).unwrap();
        assert_eq!(parsed.theme, theme, "{name}");
    }
    let lengths: Vec<f64> = pool().iter().map(Stage::length_m).collect();
    let shortest = lengths.iter().copied().fold(f64::MAX, f64::min);
    let longest = lengths.iter().copied().fold(0.0, f64::max);
    // The lengths spread over the range, not bunched at one end.
    assert!(
        shortest < 3_000.0 && longest > 7_000.0,
        "{shortest}..{longest}"
    );
}

#[test]
fn a_seed_always_gives_the_same_stage() {
    for theme in THEMES {
        let a = generate::generate(12_345, theme).unwrap();
        let b = generate::generate(12_345, theme).unwrap();
        assert_eq!(a.name(), b.name());
        assert!(same_road(&a, &b), "{theme:?}");
        assert_eq!(a.objects().len(), b.objects().len());
        assert_eq!(a.barriers().len(), b.barriers().len());
    }
    // And Stage::load by name gives that stage.
    let by_name = Stage::load("generated:12345").unwrap();
    let direct = generate::generate(12_345, generate::default_theme(12_345)).unwrap();
    assert_eq!(by_name.name(), "generated:12345");
    assert!(same_road(&by_name, &direct));
}

#[test]
fn different_seeds_and_themes_give_different_stages() {
    let stages = pool();
    let mut closest = f64::MAX;
    for (i, a) in stages.iter().enumerate() {
        for b in &stages[i + 1..] {
            closest = closest.min(layout_distance(a, b));
        }
    }
    // Equal layouts would be 0 m apart; different ones part within a few hundred metres.
    eprintln!("closest two generated stages: {closest:.1} m apart");
    assert!(closest > 10.0, "two generated stages {closest:.1} m apart");
}

#[test]
fn no_generated_stage_is_a_shipped_one() {
    let mut closest = (f64::MAX, String::new());
    for built_in in Stage::built_in_names() {
        let shipped = Stage::load(built_in).unwrap();
        for stage in pool() {
            let d = layout_distance(stage, &shipped);
            if d < closest.0 {
                closest = (d, format!("{} and {built_in}", stage.name()));
            }
        }
    }
    eprintln!(
        "closest to a shipped stage: {} at {:.1} m",
        closest.1, closest.0
    );
    assert!(
        closest.0 > 10.0,
        "{} are {:.1} m apart",
        closest.1,
        closest.0
    );
    // Nor do they share a name: the held-out stages stay out of any generated pool.
    for name in Stage::HELD_OUT {
        assert!(!generate::is_generated(name));
    }
}

#[test]
fn themes_keep_their_character() {
    let per_theme = |theme: Theme| {
        let i = THEMES.iter().position(|&t| t == theme).unwrap();
        &pool()[i * SEEDS_PER_THEME as usize..(i + 1) * SEEDS_PER_THEME as usize]
    };
    let mean = |stages: &[Stage], f: &dyn Fn(&rally_sim::world::RoadSample) -> f64| {
        let samples: Vec<f64> = stages.iter().flat_map(|s| s.road().iter().map(f)).collect();
        samples.iter().sum::<f64>() / samples.len() as f64
    };
    let grip = |theme| {
        mean(per_theme(theme), &|r| {
            rally_sim::physics::grip(r.surface).mu
        })
    };
    let width = |theme| mean(per_theme(theme), &|r| 2.0 * r.half_width);
    // Snow is the slipperiest, coast the widest, forest the narrowest.
    for theme in [Theme::Coast, Theme::Mountain, Theme::Desert, Theme::Forest] {
        assert!(grip(Theme::Snow) < grip(theme), "snow vs {theme:?}");
    }
    assert!(width(Theme::Coast) > width(Theme::Mountain));
    assert!(width(Theme::Forest) < width(Theme::Desert));
    // Hairpins (radius under 16 m) on most mountain stages.
    let with_hairpins = per_theme(Theme::Mountain)
        .iter()
        .filter(|s| s.road().iter().any(|r| r.curvature.abs() > 1.0 / 16.0))
        .count();
    assert!(
        with_hairpins * 2 > SEEDS_PER_THEME as usize,
        "{with_hairpins}"
    );
}

#[test]
fn the_expert_finishes_most_generated_stages() {
    // The expert is no perfect driver: over 50 seeds of each theme it fails (stuck, or more than
    // 2 hits) on 4 coast, 0 mountain, 13 snow (losing the car on ice), 1 desert and 0 forest
    // stages (docs/stages.md). Here 5 seeds of each, about 3 s in the dev profile.
    let mut failed = Vec::new();
    for theme in THEMES {
        for seed in 0..5 {
            let stage = Arc::new(generate::generate(seed, theme).unwrap());
            let mut game = common::game_without_images(Arc::clone(&stage), 3);
            let expert = Expert::default();
            let mut frame = game.reset(ResetPosition::Start).unwrap();
            while frame.end.is_none() {
                frame = game.step(expert.drive(&stage, &frame.telemetry)).unwrap();
            }
            let t = frame.telemetry;
            if frame.end != Some(EndReason::Finished) || t.hits > 2 {
                failed.push(format!(
                    "{} ({:?} at {:.0} m, {} hits)",
                    stage.name(),
                    frame.end,
                    t.distance_m,
                    t.hits
                ));
            }
        }
    }
    assert!(failed.len() <= 5, "the expert failed on {failed:?}");
}

#[test]
fn names_have_one_spelling_and_bad_ones_say_what_is_wrong() {
    assert_eq!(generate::default_theme(7), Theme::Snow);
    let stage = Stage::load("generated:7:snow").unwrap();
    assert_eq!(
        stage.name(),
        "generated:7",
        "the seed's own theme is not spelled out"
    );
    let name = GeneratedName::parse("generated:7:forest").unwrap();
    assert_eq!(name.canonical(), "generated:7:forest");
    assert_eq!(GeneratedName::parse("generated:007").unwrap().seed, 7);
    assert_eq!(
        GeneratedName::parse(&format!("generated:{}", u64::MAX))
            .unwrap()
            .seed,
        u64::MAX
    );

    for (name, says) in [
        ("generated:", "the seed \"\" is not a whole number"),
        ("generated:abc", "the seed \"abc\" is not a whole number"),
        ("generated:-1", "the seed \"-1\" is not a whole number"),
        ("generated:+1", "the seed \"+1\" is not a whole number"),
        (
            "generated:18446744073709551616",
            "is over 18446744073709551615",
        ),
        (
            "generated:1:lava",
            "no theme \"lava\" (one of coast, mountain, snow, desert, forest)",
        ),
        ("generated:1:", "no theme \"\""),
        ("generated:1:snow:x", "no theme \"snow:x\""),
    ] {
        let err = Stage::load(name).unwrap_err();
        assert!(matches!(err, StageError::BadName { .. }), "{name}: {err:?}");
        let message = err.to_string();
        assert!(message.contains(says), "{name}: {message}");
        assert!(message.contains(&format!("{name:?}")), "{message}");
    }
}
