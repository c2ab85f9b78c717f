//! Generated stages: a seed and a theme give a valid stage, 2 to 8 km long, with the theme's
//! character, named `generated:SEED` (docs/stages.md, "Generated stages"). The same layout
//! drawer made the shipped stages (sim/examples/generate_stages.rs), but from its own seed
//! space, so a generated stage is never one of them.

mod layout;
mod style;

pub use layout::{draw_toml, Plan};

use super::{Stage, StageError};
use crate::world::Theme;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use style::Style;

/// What every generated stage's name starts with.
pub const PREFIX: &str = "generated:";
/// Shortest generated stage, m.
pub const MIN_LENGTH_M: f64 = 2_000.0;
/// Longest generated stage, m.
pub const MAX_LENGTH_M: f64 = 8_000.0;
/// The themes in the order `generated:SEED` picks them: seed 0 coast, 1 mountain, ... 5 coast.
pub const THEMES: [Theme; 5] = [
    Theme::Coast,
    Theme::Mountain,
    Theme::Snow,
    Theme::Desert,
    Theme::Forest,
];

/// How many layouts are drawn for one stage before giving up. About one draw in fifteen fails
/// (the road touching itself, or ending far from its planned length: 1,000 stages took 1,075
/// draws, 5 at most), so 64 failures in a row do not happen; the limit keeps a bug from
/// looping for ever.
const MAX_DRAWS: u32 = 64;

/// Keys the layout stream apart from every other seeded stream in the game: the shipped stages
/// were drawn from `ChaCha8Rng::seed_from_u64(recipe seed)`, which never gives this key.
const DOMAIN_TAG: [u8; 16] = *b"rally-gen-stage1";

/// The theme's name as stage files spell it (`coast`).
pub fn theme_name(theme: Theme) -> &'static str {
    match theme {
        Theme::Coast => "coast",
        Theme::Mountain => "mountain",
        Theme::Snow => "snow",
        Theme::Desert => "desert",
        Theme::Forest => "forest",
    }
}

/// The theme `generated:SEED` gets: [`THEMES`]`[seed % 5]`.
pub fn default_theme(seed: u64) -> Theme {
    THEMES[(seed % THEMES.len() as u64) as usize]
}

/// Whether a stage name is in the generated family (starts with [`PREFIX`]); such a name is
/// never taken for a file path.
pub fn is_generated(name: &str) -> bool {
    name.starts_with(PREFIX)
}

/// A generated stage's identity: its seed and theme.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct GeneratedName {
    pub seed: u64,
    pub theme: Theme,
}

impl GeneratedName {
    /// Parses `generated:SEED` (the theme drawn from the seed, [`default_theme`]) or
    /// `generated:SEED:THEME`.
    pub fn parse(name: &str) -> Result<Self, StageError> {
        let bad = |problem: String| StageError::BadName {
            name: name.to_string(),
            problem,
        };
        let rest = name
            .strip_prefix(PREFIX)
            .ok_or_else(|| bad(format!("it does not start with {PREFIX:?}")))?;
        let (seed_text, theme_text) = match rest.split_once(':') {
            Some((seed, theme)) => (seed, Some(theme)),
            None => (rest, None),
        };
        // u64's parser also takes "+7"; a name should have one spelling per stage.
        if seed_text.is_empty() || !seed_text.bytes().all(|b| b.is_ascii_digit()) {
            return Err(bad(format!(
                "the seed {seed_text:?} is not a whole number 0 to {}",
                u64::MAX
            )));
        }
        let seed: u64 = seed_text
            .parse()
            .map_err(|_| bad(format!("the seed {seed_text} is over {}", u64::MAX)))?;
        let theme = match theme_text {
            None => default_theme(seed),
            Some(text) => THEMES
                .into_iter()
                .find(|&theme| theme_name(theme) == text)
                .ok_or_else(|| {
                    bad(format!(
                        "no theme {text:?} (one of {})",
                        THEMES.map(theme_name).join(", ")
                    ))
                })?,
        };
        Ok(Self { seed, theme })
    }

    /// The one spelling of this stage: `generated:SEED` when the theme is the seed's own,
    /// `generated:SEED:THEME` otherwise. It is the stage's name (and so seeds its side objects'
    /// jitter), so `generated:7:snow` and `generated:7` are the same stage.
    pub fn canonical(&self) -> String {
        if self.theme == default_theme(self.seed) {
            format!("{PREFIX}{}", self.seed)
        } else {
            format!("{PREFIX}{}:{}", self.seed, theme_name(self.theme))
        }
    }
}

/// The generated stage of `seed` and `theme`, named [`GeneratedName::canonical`].
///
/// Layouts are drawn from ChaCha8 keyed by a domain tag, the seed and the theme; one that fails
/// validation or ends more than 20 m from its planned length is followed by the next draw from
/// the same stream, so the result depends on nothing but the seed and the theme.
pub fn generate(seed: u64, theme: Theme) -> Result<Stage, StageError> {
    let name = GeneratedName { seed, theme }.canonical();
    let mut rng = layout_rng(seed, theme);
    let description = format!(
        "Generated from seed {seed}, {} theme: {}.",
        theme_name(theme),
        Style::of(theme).character
    );
    for _ in 0..MAX_DRAWS {
        // A margin inside the bounds, as a layout may end up to 20 m off its plan.
        let length_m = rng
            .random_range(MIN_LENGTH_M + 20.0..MAX_LENGTH_M - 20.0)
            .round();
        let plan = Plan {
            name: &name,
            description: &description,
            theme,
            length_m,
        };
        let text = draw_toml(&plan, &mut rng);
        match Stage::from_toml_str(&text, &name) {
            Ok(stage) if (stage.length_m() - length_m).abs() <= 20.0 => return Ok(stage),
            // Too long or touching itself: draw again.
            Ok(_) | Err(StageError::Invalid { .. }) => continue,
            Err(other) => return Err(other),
        }
    }
    Err(StageError::Invalid {
        file: name,
        field: "layout".into(),
        problem: format!("no valid layout in {MAX_DRAWS} draws"),
    })
}

/// The layout stream of a seed and theme: ChaCha8 keyed by [`DOMAIN_TAG`], the seed and the
/// theme's index, so neighbouring seeds and themes give unrelated streams.
fn layout_rng(seed: u64, theme: Theme) -> ChaCha8Rng {
    let theme_index = THEMES.iter().position(|&t| t == theme).unwrap_or(0) as u64;
    let mut key = [0u8; 32];
    key[..16].copy_from_slice(&DOMAIN_TAG);
    key[16..24].copy_from_slice(&seed.to_le_bytes());
    key[24..].copy_from_slice(&theme_index.to_le_bytes());
    ChaCha8Rng::from_seed(key)
}
