//! The character of each theme's roads: widths, corner radii, how often hairpins come, grades,
//! surfaces and what stands beside the road. One [`Style`] per [`Theme`]; the layout drawer
//! (`layout`) reads it.

use crate::world::Theme;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// How one theme's layouts are drawn. Ranges are (low, high), drawn uniformly.
pub(super) struct Style {
    /// Road width, m.
    pub width: (f64, f64),
    /// Straight length between corners, m.
    pub straight: (f64, f64),
    /// Radius of ordinary corners, m.
    pub radius: (f64, f64),
    /// Chance that the next corner starts a block of hairpins (switchbacks).
    pub hairpin_chance: f64,
    pub hairpins_per_block: (u32, u32),
    /// Steepest grade, percent.
    pub max_grade: f64,
    /// Mean grade, percent (climbing stages are positive).
    pub grade_bias: f64,
    /// Superelevation of arcs, percent.
    pub bank: f64,
    pub main_surface: &'static str,
    /// Another surface laid in patches, and the chance a section gets it.
    pub patch_surface: &'static str,
    pub patch_chance: f64,
    /// The left and right side tables of a new piece of road (`corner`: it is a corner).
    pub sides: fn(&mut ChaCha8Rng, bool) -> (String, String),
    /// One line on what the theme's roads are like, for generated stages' descriptions.
    pub character: &'static str,
}

impl Style {
    pub fn of(theme: Theme) -> &'static Style {
        match theme {
            Theme::Coast => &COAST,
            Theme::Mountain => &MOUNTAIN,
            Theme::Snow => &SNOW,
            Theme::Desert => &DESERT,
            Theme::Forest => &FOREST,
        }
    }
}

/// Draws one of `options` with probability proportional to its weight.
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

// The values are those the shipped stages were drawn with (sim/stages/*.toml): changing one
// changes what `cargo run -p rally-sim --example generate_stages` writes.

static COAST: Style = Style {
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
    character: "wide tarmac along the sea, fast sweeping curves, a few hairpins, gentle hills",
};

static MOUNTAIN: Style = Style {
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
    character: "a narrow gravel and tarmac climb with switchback hairpins, steep grades, rock \
                walls and guard rails",
};

static SNOW: Style = Style {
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
    character: "packed snow with icy patches between snow banks and trees, hairpins and long \
                slopes",
};

static DESERT: Style = Style {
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
    character: "fast open gravel through red earth and scrub, long straights into tight \
                corners, crests and dips",
};

static FOREST: Style = Style {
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
    character: "a narrow twisty road through dark woods, trees close to the edge, gravel and \
                tarmac, hairpins",
};
