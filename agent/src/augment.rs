//! Image augmentation of what a training policy sees: random shifts (Laskin et al. 2020, RAD;
//! Kostrikov et al. 2020, DrQ). The image is padded by [`SHIFT_PAD`] pixels on every side with its
//! edge pixels repeated and a random window of the original size is cropped out of it, i.e. the
//! image moves by up to [`SHIFT_PAD`] pixels in x and y. The game and its renderer are unchanged;
//! where the shift is drawn and applied is the episode runner's job (`rally_runner`).

use rand::Rng;
use strum::VariantNames;

use crate::error::AgentError;

/// How far a random shift moves the image at most, in pixels, in x and in y (RAD and DrQ pad
/// 84x84 images by 4).
pub const SHIFT_PAD: i32 = 4;

/// Which augmentation. Its name (`none`, `random-shift`) is the same in configs
/// (`[actor] augment`) and on the command line (`--augment`).
#[derive(
    Clone,
    Copy,
    Debug,
    Default,
    PartialEq,
    Eq,
    Hash,
    serde::Serialize,
    serde::Deserialize,
    strum::Display,
    strum::EnumString,
    strum::IntoStaticStr,
    strum::VariantNames,
)]
#[serde(rename_all = "kebab-case")]
#[strum(
    serialize_all = "kebab-case",
    parse_err_ty = AgentError,
    parse_err_fn = Augment::unknown
)]
pub enum Augment {
    /// The image as the game rendered it.
    #[default]
    None,
    /// A translation by up to [`SHIFT_PAD`] pixels in x and y, edges replicated.
    RandomShift,
}

impl Augment {
    pub fn name(self) -> &'static str {
        self.into()
    }

    fn unknown(name: &str) -> AgentError {
        AgentError::UnknownName {
            what: "augmentation",
            value: name.to_string(),
            expected: Self::VARIANTS,
        }
    }

    /// The shift `(dx, dy)` of the next image: `(0, 0)` for [`Augment::None`] (which draws
    /// nothing from `rng`), each uniform in `-SHIFT_PAD..=SHIFT_PAD` for [`Augment::RandomShift`].
    pub fn draw<R: Rng + ?Sized>(self, rng: &mut R) -> Shift {
        match self {
            Augment::None => Shift::default(),
            Augment::RandomShift => Shift {
                dx: rng.random_range(-SHIFT_PAD..=SHIFT_PAD),
                dy: rng.random_range(-SHIFT_PAD..=SHIFT_PAD),
            },
        }
    }
}

/// A translation of an image: pixel `(x, y)` of the result is pixel `(x + dx, y + dy)` of the
/// original, clamped to its edges (the crop at `(SHIFT_PAD + dx, SHIFT_PAD + dy)` of the padded
/// image).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Shift {
    pub dx: i32,
    pub dy: i32,
}

impl Shift {
    /// `image` (RGB8, row-major HWC, `width x height`) moved by this shift; the image itself when
    /// the shift is zero. Returns `image` unchanged when its size is not `width x height x 3`
    /// (the model refuses it with an error that names the sizes).
    pub fn apply(self, image: Vec<u8>, width: usize, height: usize) -> Vec<u8> {
        if self == Shift::default() || image.len() != width * height * 3 || width == 0 {
            return image;
        }
        let row_bytes = width * 3;
        // Per row: `left` copies of the first pixel, a slice of the source row, `right` copies
        // of the last pixel: one copy per row rather than one per pixel, about 7 times faster
        // (5 us per 84x84 image, docs/agent.md).
        let (w, dx) = (width as i64, i64::from(self.dx));
        let left = (-dx).clamp(0, w) as usize;
        let right = dx.clamp(0, w - left as i64) as usize;
        let start = dx.clamp(0, w) as usize;
        let middle = width - left - right;
        let mut out = Vec::with_capacity(image.len());
        for y in 0..height {
            let sy = (y as i64 + i64::from(self.dy)).clamp(0, height as i64 - 1) as usize;
            let row = &image[sy * row_bytes..(sy + 1) * row_bytes];
            for _ in 0..left {
                out.extend_from_slice(&row[..3]);
            }
            out.extend_from_slice(&row[start * 3..(start + middle) * 3]);
            for _ in 0..right {
                out.extend_from_slice(&row[row_bytes - 3..]);
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn random_image(width: usize, height: usize, seed: u64) -> Vec<u8> {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        (0..width * height * 3)
            .map(|_| rng.random::<u8>())
            .collect()
    }

    /// RAD's recipe spelled out: pad by SHIFT_PAD with the edge pixels, crop at an offset.
    fn pad_and_crop(image: &[u8], width: usize, height: usize, ox: usize, oy: usize) -> Vec<u8> {
        let p = SHIFT_PAD as usize;
        let (pw, ph) = (width + 2 * p, height + 2 * p);
        let mut padded = vec![0u8; pw * ph * 3];
        for y in 0..ph {
            for x in 0..pw {
                let sx = x.saturating_sub(p).min(width - 1);
                let sy = y.saturating_sub(p).min(height - 1);
                let (d, s) = ((y * pw + x) * 3, (sy * width + sx) * 3);
                padded[d..d + 3].copy_from_slice(&image[s..s + 3]);
            }
        }
        let mut out = Vec::new();
        for y in oy..oy + height {
            out.extend_from_slice(&padded[(y * pw + ox) * 3..(y * pw + ox + width) * 3]);
        }
        out
    }

    #[test]
    fn a_shift_is_a_crop_of_the_edge_padded_image() {
        let (w, h) = (84, 84);
        let image = random_image(w, h, 1);
        for oy in 0..=8 {
            for ox in 0..=8 {
                let shift = Shift {
                    dx: ox as i32 - SHIFT_PAD,
                    dy: oy as i32 - SHIFT_PAD,
                };
                let shifted = shift.apply(image.clone(), w, h);
                assert_eq!(shifted, pad_and_crop(&image, w, h, ox, oy), "{shift:?}");
            }
        }
        // Inside, a plain translation: pixel (x, y) is the original's (x + 3, y - 2).
        let shifted = Shift { dx: 3, dy: -2 }.apply(image.clone(), w, h);
        let at = |im: &[u8], x: usize, y: usize| im[(y * w + x) * 3..(y * w + x) * 3 + 3].to_vec();
        assert_eq!(at(&shifted, 10, 20), at(&image, 13, 18));
        // At the edges, the edge pixels repeated.
        assert_eq!(at(&shifted, w - 1, 0), at(&image, w - 1, 0));
        assert_eq!(at(&shifted, w - 2, 1), at(&image, w - 1, 0));
    }

    #[test]
    fn shifts_past_a_small_image_repeat_its_edges() {
        let (w, h) = (3, 2);
        let image = random_image(w, h, 4);
        let clamped = |dx: i64, dy: i64| -> Vec<u8> {
            let mut out = Vec::new();
            for y in 0..h as i64 {
                for x in 0..w as i64 {
                    let sx = (x + dx).clamp(0, w as i64 - 1) as usize;
                    let sy = (y + dy).clamp(0, h as i64 - 1) as usize;
                    out.extend_from_slice(&image[(sy * w + sx) * 3..(sy * w + sx) * 3 + 3]);
                }
            }
            out
        };
        for (dx, dy) in [(6, -7), (-5, 1), (2, 0), (-1, -1), (3, 2)] {
            let shifted = Shift { dx, dy }.apply(image.clone(), w, h);
            assert_eq!(shifted, clamped(dx.into(), dy.into()), "({dx}, {dy})");
        }
    }

    #[test]
    fn no_augmentation_is_the_image_itself_and_draws_nothing() {
        let image = random_image(16, 8, 2);
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let mut untouched = rng.clone();
        let shift = Augment::None.draw(&mut rng);
        assert_eq!(shift, Shift::default());
        assert_eq!(shift.apply(image.clone(), 16, 8), image);
        assert_eq!(rng.random::<u64>(), untouched.random::<u64>());
    }

    #[test]
    fn random_shifts_stay_within_the_pad_reach_every_offset_and_repeat_by_seed() {
        let draws = |seed| {
            let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
            (0..2000)
                .map(|_| Augment::RandomShift.draw(&mut rng))
                .collect::<Vec<_>>()
        };
        let shifts = draws(7);
        assert!(shifts
            .iter()
            .all(|s| s.dx.abs() <= SHIFT_PAD && s.dy.abs() <= SHIFT_PAD));
        let distinct: std::collections::HashSet<_> = shifts.iter().map(|s| (s.dx, s.dy)).collect();
        assert_eq!(distinct.len(), 81);
        assert_eq!(shifts, draws(7));
        assert_ne!(shifts, draws(8));
    }

    #[test]
    fn names_parse_and_print_the_same() {
        for a in [Augment::None, Augment::RandomShift] {
            assert_eq!(a.name().parse::<Augment>().unwrap(), a);
        }
        assert_eq!(Augment::RandomShift.to_string(), "random-shift");
        let err = "crop".parse::<Augment>().unwrap_err();
        assert_eq!(
            err.to_string(),
            r#"unknown augmentation "crop" (expected one of none, random-shift)"#
        );
        let back: Augment = serde_json::from_str(r#""random-shift""#).unwrap();
        assert_eq!(back, Augment::RandomShift);
    }
}
