//! Writes the shipped stage files (sim/stages/*.toml) from a seeded layout generator, so their
//! long section lists need not be typed by hand: `cargo run -p rally-sim --example
//! generate_stages -- sim/stages`. Each layout is validated by the real loader; a layout that
//! fails (the road touching itself) is drawn again with the next seed.

use rally_sim::Stage;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::fmt::Write as _;

/// How one stage's layout is drawn.
struct Recipe {
    name: &'static str,
    theme: &'static str,
    description: &'static str,
    length_m: f64,
    seed: u64,
    width: (f64, f64),
    straight: (f64, f64),
    radius: (f64, f64),
    /// Chance that the next corner starts a block of hairpins (switchbacks).
    hairpin_chance: f64,
    hairpins_per_block: (u32, u32),
    max_grade: f64,
    /// Mean grade, percent (climbing stages are positive).
    grade_bias: f64,
    bank: f64,
    main_surface: &'static str,
    /// Another surface laid in patches, and the chance a section gets it.
    patch_surface: &'static str,
    patch_chance: f64,
    sides: fn(&mut ChaCha8Rng, bool) -> (String, String),
}

fn pick<'a>(rng: &mut ChaCha8Rng, options: &[(&'a str, f64)]) -> &'a str {
    let total: f64 = options.iter().map(|o| o.1).sum();
    let mut x = rng.random_range(0.0..total);
    for (name, weight) in options {
        if x < *weight {
            return name;
        }
        x -= weight;
    }
    options[options.len() - 1].0
}

fn side_table(spec: &str) -> String {
    if spec.is_empty() {
        String::new()
    } else {
        format!("{{ {spec} }}")
    }
}

fn coast_sides(rng: &mut ChaCha8Rng, corner: bool) -> (String, String) {
    // The sea is on the right: rails on corners, poles elsewhere; bushes or cliffs on the left.
    let right = if corner && rng.random_bool(0.6) {
        "barrier = \"guard_rail\"".to_string()
    } else {
        "objects = \"pole\", spacing = 25, offset = 1.0".to_string()
    };
    let left = pick(
        rng,
        &[
            ("objects = \"bush\", spacing = 12, offset = 3", 0.5),
            ("barrier = \"rock_wall\", barrier_offset = 1.5", 0.3),
            ("objects = \"rock\", spacing = 18, offset = 4", 0.2),
        ],
    )
    .to_string();
    (left, right)
}

fn mountain_sides(rng: &mut ChaCha8Rng, corner: bool) -> (String, String) {
    let cliff = "barrier = \"rock_wall\", barrier_offset = 1.2";
    let drop = if corner && rng.random_bool(0.6) {
        "barrier = \"guard_rail\""
    } else {
        "objects = \"tree\", spacing = 9, offset = 3"
    };
    let other = pick(
        rng,
        &[
            (cliff, 0.45),
            ("objects = \"tree\", spacing = 8, offset = 2.5", 0.35),
            ("objects = \"rock\", spacing = 14, offset = 2", 0.2),
        ],
    );
    if rng.random_bool(0.5) {
        (other.to_string(), drop.to_string())
    } else {
        (drop.to_string(), other.to_string())
    }
}

fn snow_sides(rng: &mut ChaCha8Rng, _corner: bool) -> (String, String) {
    let side = |rng: &mut ChaCha8Rng| {
        pick(
            rng,
            &[
                ("barrier = \"snow_bank\", barrier_offset = 0.5", 0.55),
                ("objects = \"tree\", spacing = 9, offset = 3.5", 0.3),
                ("objects = \"pole\", spacing = 20, offset = 0.8", 0.15),
            ],
        )
        .to_string()
    };
    (side(rng), side(rng))
}

fn desert_sides(rng: &mut ChaCha8Rng, corner: bool) -> (String, String) {
    let side = |rng: &mut ChaCha8Rng| {
        pick(
            rng,
            &[
                ("objects = \"rock\", spacing = 16, offset = 3", 0.4),
                ("objects = \"bush\", spacing = 14, offset = 5", 0.4),
                ("objects = \"pole\", spacing = 30, offset = 1.5", 0.2),
            ],
        )
        .to_string()
    };
    let left = side(rng);
    let right = if corner && rng.random_bool(0.2) {
        "barrier = \"rock_wall\", barrier_offset = 2.0".to_string()
    } else {
        side(rng)
    };
    (left, right)
}

fn forest_sides(rng: &mut ChaCha8Rng, corner: bool) -> (String, String) {
    let trees = "objects = \"tree\", spacing = 6, offset = 2";
    let right = if corner && rng.random_bool(0.3) {
        "barrier = \"guard_rail\"".to_string()
    } else {
        trees.to_string()
    };
    (trees.to_string(), right)
}

const RECIPES: [Recipe; 5] = [
    Recipe {
        name: "coast",
        theme: "coast",
        description: "Training stage 1, the easiest: a wide tarmac road along the sea, fast \
                      sweeping curves, four hairpins, gentle hills.",
        length_m: 8_000.0,
        seed: 11,
        width: (7.5, 9.0),
        straight: (40.0, 220.0),
        radius: (30.0, 260.0),
        hairpin_chance: 0.12,
        hairpins_per_block: (1, 2),
        max_grade: 6.0,
        grade_bias: 0.0,
        bank: 5.0,
        main_surface: "tarmac",
        patch_surface: "gravel",
        patch_chance: 0.08,
        sides: coast_sides,
    },
    Recipe {
        name: "mountain",
        theme: "mountain",
        description: "Training stage 2: a narrow gravel and tarmac climb with switchback \
                      hairpins, steep grades, rock walls and guard rails.",
        length_m: 10_600.0,
        seed: 23,
        width: (6.0, 7.5),
        straight: (30.0, 200.0),
        radius: (22.0, 160.0),
        hairpin_chance: 0.14,
        hairpins_per_block: (2, 4),
        max_grade: 11.0,
        grade_bias: 3.0,
        bank: 4.0,
        main_surface: "gravel",
        patch_surface: "tarmac",
        patch_chance: 0.3,
        sides: mountain_sides,
    },
    Recipe {
        name: "snow",
        theme: "snow",
        description: "Training stage 3, the slipperiest: packed snow with icy patches between \
                      snow banks and trees, hairpins and long slopes.",
        length_m: 11_000.0,
        seed: 37,
        width: (6.0, 7.0),
        straight: (40.0, 220.0),
        radius: (28.0, 180.0),
        hairpin_chance: 0.1,
        hairpins_per_block: (2, 3),
        max_grade: 9.0,
        grade_bias: 1.0,
        bank: 3.0,
        main_surface: "snow",
        patch_surface: "ice",
        patch_chance: 0.12,
        sides: snow_sides,
    },
    Recipe {
        name: "desert",
        theme: "desert",
        description: "Held-out stage 1: fast open gravel through red earth and scrub, long \
                      straights into tight corners, crests and dips.",
        length_m: 6_500.0,
        seed: 41,
        width: (7.0, 9.0),
        straight: (80.0, 400.0),
        radius: (35.0, 400.0),
        hairpin_chance: 0.1,
        hairpins_per_block: (1, 2),
        max_grade: 8.0,
        grade_bias: 0.0,
        bank: 3.0,
        main_surface: "gravel",
        patch_surface: "tarmac",
        patch_chance: 0.1,
        sides: desert_sides,
    },
    Recipe {
        name: "forest",
        theme: "forest",
        description: "Held-out stage 2: a narrow twisty road through dark woods, trees close to \
                      the edge, gravel and tarmac, hairpins.",
        length_m: 6_000.0,
        seed: 53,
        width: (5.5, 6.5),
        straight: (20.0, 130.0),
        radius: (15.0, 90.0),
        hairpin_chance: 0.15,
        hairpins_per_block: (1, 3),
        max_grade: 10.0,
        grade_bias: -1.0,
        bank: 4.0,
        main_surface: "gravel",
        patch_surface: "tarmac",
        patch_chance: 0.35,
        sides: forest_sides,
    },
];

/// The layout drawn so far.
struct Writer<'r> {
    recipe: &'r Recipe,
    rng: ChaCha8Rng,
    out: String,
    length: f64,
    /// Heading relative to the start, degrees.
    heading: f64,
    /// The direction the stage progresses in, relative to the start, degrees; wanders slowly.
    base: f64,
    grade: f64,
    surface: &'static str,
    /// Off for the final straight: the finish is on the main surface.
    patch_allowed: bool,
}

impl Writer<'_> {
    fn round(x: f64) -> f64 {
        (x * 10.0).round() / 10.0
    }

    /// Grade line and the other shared lines (width, surface, sides) of a new piece of road.
    fn common(&mut self, corner: bool, hairpin: bool) -> (String, String) {
        let r = self.recipe;
        let mut text = String::new();
        // Surface patches last a section or two.
        if self.surface == r.patch_surface {
            if self.rng.random_bool(0.6) {
                self.surface = r.main_surface;
            }
        } else if self.patch_allowed && self.rng.random_bool(r.patch_chance) {
            self.surface = r.patch_surface;
        }
        let limit = if hairpin {
            r.max_grade.min(6.0)
        } else {
            r.max_grade
        };
        let grade =
            (self.grade + self.rng.random_range(-3.0..3.0) + 0.15 * (r.grade_bias - self.grade))
                .clamp(-limit, limit);
        self.grade = Self::round(grade);
        let width = Self::round(self.rng.random_range(r.width.0..r.width.1));
        let (left, right) = (r.sides)(&mut self.rng, corner);
        let grade_line = format!("grade = {}\n", self.grade);
        let _ = writeln!(text, "width = {width}");
        let _ = writeln!(text, "surface = \"{}\"", self.surface);
        let _ = writeln!(text, "left = {}", side_table(&left));
        let _ = writeln!(text, "right = {}", side_table(&right));
        (grade_line, text)
    }

    fn straight(&mut self, length: f64) {
        let length = Self::round(length);
        let (grade, common) = self.common(false, false);
        let _ = writeln!(
            self.out,
            "[[section]]\nkind = \"straight\"\nlength = {length}"
        );
        self.out.push_str(&grade);
        if length > 60.0 && self.rng.random_bool(0.3) {
            // Crests and dips, gentle enough for the grade limit.
            let hump = Self::round(self.rng.random_range(-1.0..1.0) * (length * 0.02).min(2.5));
            if hump.abs() >= 0.3 {
                let _ = writeln!(self.out, "hump = {hump}");
            }
        }
        self.out.push_str(&common);
        self.out.push('\n');
        self.length += length;
    }

    /// A corner turning `angle` degrees (signed, positive left) at `radius`, with clothoid
    /// transitions in and out.
    fn corner(&mut self, angle: f64, radius: f64, hairpin: bool) {
        let radius = Self::round(radius);
        let transition = Self::round((radius * 0.5).clamp(10.0, 40.0));
        // Each transition turns half as much as an arc of its length.
        let transition_turn = (transition / radius).to_degrees();
        let arc_angle = Self::round(angle.abs() - transition_turn).max(5.0);
        let turn = if angle > 0.0 { "left" } else { "right" };
        let label = if hairpin { "hairpin" } else { "corner" };
        let (grade, common) = self.common(true, hairpin);
        let _ = writeln!(
            self.out,
            "# {label}: {turn} {:.0} degrees\n[[section]]\nkind = \"transition\"\nlength = {transition}\n{common}",
            angle.abs()
        );
        let _ = writeln!(
            self.out,
            "[[section]]\nkind = \"arc\"\nradius = {radius}\nturn = \"{turn}\"\nangle_deg = {arc_angle}"
        );
        if hairpin {
            let _ = writeln!(self.out, "bank = 6");
        }
        self.out.push_str(&grade);
        self.out.push_str(&common);
        let _ = writeln!(
            self.out,
            "\n[[section]]\nkind = \"transition\"\nlength = {transition}\n{common}"
        );
        let turned = (arc_angle + transition_turn) * angle.signum();
        self.heading += turned;
        self.length += 2.0 * transition + arc_angle.to_radians() * radius;
    }

    fn hairpin_block(&mut self) {
        let r = self.recipe;
        let count = self
            .rng
            .random_range(r.hairpins_per_block.0..=r.hairpins_per_block.1);
        // Turn across the direction of progress first, then zig-zag up the slope.
        let mut side = if self.rng.random_bool(0.5) { 1.0 } else { -1.0 };
        let across = self.base + 85.0 * side;
        let first = across - self.heading;
        let radius = self.rng.random_range(r.radius.0..r.radius.1).max(25.0);
        self.corner(first, radius, false);
        for _ in 0..count {
            let length = self.rng.random_range(70.0..150.0);
            self.straight(length);
            side = -side;
            let target = self.base + 85.0 * side;
            let radius = self.rng.random_range(10.0..15.0);
            self.corner(target - self.heading, radius, true);
        }
        let length = self.rng.random_range(60.0..120.0);
        self.straight(length);
        let back = self.base - self.heading;
        let radius = self.rng.random_range(r.radius.0..r.radius.1).max(25.0);
        self.corner(back, radius, false);
    }

    fn draw(&mut self) {
        let r = self.recipe;
        while self.length < r.length_m - 400.0 {
            let length = self.rng.random_range(r.straight.0..r.straight.1);
            self.straight(length);
            if self.length < r.length_m - 1500.0 && self.rng.random_bool(r.hairpin_chance) {
                self.hairpin_block();
                continue;
            }
            self.base = (self.base + self.rng.random_range(-15.0..15.0)).clamp(-50.0, 50.0);
            let radius = self.rng.random_range(r.radius.0..r.radius.1);
            let mut angle = self.rng.random_range(20.0..110.0)
                * if self.rng.random_bool(0.5) { 1.0 } else { -1.0 };
            // Keep heading within 70 degrees of the direction of progress.
            if (self.heading + angle - self.base).abs() > 70.0 {
                angle = -angle;
            }
            if (self.heading + angle - self.base).abs() > 70.0 {
                angle = self.base - self.heading;
            }
            if angle.abs() < 10.0 {
                continue;
            }
            self.corner(angle, radius, false);
        }
        let rest = (r.length_m - self.length).max(20.0);
        self.surface = r.main_surface;
        self.patch_allowed = false;
        self.straight(rest);
    }
}

fn generate(recipe: &Recipe, seed: u64) -> String {
    let mut writer = Writer {
        recipe,
        rng: ChaCha8Rng::seed_from_u64(seed),
        out: String::new(),
        length: 0.0,
        heading: 0.0,
        base: 0.0,
        grade: 0.0,
        surface: recipe.main_surface,
        patch_allowed: true,
    };
    writer.draw();
    let mut text = String::new();
    let _ = writeln!(
        text,
        "# Generated by `cargo run -p rally-sim --example generate_stages` (seed {seed}); the\n\
         # format is described in docs/stages.md.\n"
    );
    let _ = writeln!(text, "name = \"{}\"", recipe.name);
    let _ = writeln!(text, "theme = \"{}\"", recipe.theme);
    let _ = writeln!(text, "description = \"{}\"\n", recipe.description);
    let _ = writeln!(
        text,
        "[start]\nx = 0.0\ny = 0.0\nz = 100.0\nheading_deg = 90.0\n"
    );
    let _ = writeln!(
        text,
        "[defaults]\nwidth = {}\nsurface = \"{}\"\nbank = {}\n",
        recipe.width.0, recipe.main_surface, recipe.bank
    );
    text.push_str(&writer.out);
    text
}

fn main() {
    let dir = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "sim/stages".into());
    for recipe in &RECIPES {
        let mut seed = recipe.seed;
        loop {
            let text = generate(recipe, seed);
            match Stage::from_toml_str(&text, recipe.name) {
                Ok(stage) if (stage.length_m() - recipe.length_m).abs() > 20.0 => {
                    eprintln!(
                        "{} seed {seed}: {:.0} m long, drawing again",
                        recipe.name,
                        stage.length_m()
                    );
                    seed += 1000;
                }
                Ok(stage) => {
                    let path = format!("{dir}/{}.toml", recipe.name);
                    std::fs::write(&path, &text).expect("write the stage file");
                    println!(
                        "{path}: {:.0} m, {} objects, {} barriers (seed {seed})",
                        stage.length_m(),
                        stage.objects().len(),
                        stage.barriers().len()
                    );
                    break;
                }
                Err(err) => {
                    eprintln!("{} seed {seed}: {err}", recipe.name);
                    seed += 1000;
                }
            }
        }
    }
}
