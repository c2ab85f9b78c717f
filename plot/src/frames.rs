//! Pictures made of frames: a guided-backpropagation panel (the frame, the saliency over it and
//! a text panel) and a contact sheet of frames with their predicted controls.

use std::path::Path;

use plotters::prelude::*;

use crate::canvas::{draw_err, png_with, text};
use crate::charts::wrap;
use crate::{colour, PlotError};

/// An RGB8 image, row-major, top row first.
#[derive(Clone, Debug, PartialEq)]
pub struct RgbFrame {
    pub width: u32,
    pub height: u32,
    pub pixels: Vec<u8>,
}

impl RgbFrame {
    fn check(&self, path: &Path) -> Result<(), PlotError> {
        let expected = self.width as usize * self.height as usize * 3;
        if self.width == 0 || self.height == 0 || self.pixels.len() != expected {
            return Err(PlotError::Data {
                path: path.to_path_buf(),
                message: format!(
                    "frame of {}x{} with {} bytes (expected {expected})",
                    self.width,
                    self.height,
                    self.pixels.len()
                ),
            });
        }
        Ok(())
    }

    fn pixel(&self, x: u32, y: u32) -> [u8; 3] {
        let i = (y as usize * self.width as usize + x as usize) * 3;
        [self.pixels[i], self.pixels[i + 1], self.pixels[i + 2]]
    }
}

/// Writes `frame` scaled `scale` times (nearest neighbour) into the canvas at (x0, y0), each
/// pixel through `shade`.
fn blit(
    canvas: &mut [u8],
    canvas_width: u32,
    frame: &RgbFrame,
    (x0, y0): (u32, u32),
    scale: u32,
    shade: impl Fn(u32, u32, [u8; 3]) -> [u8; 3],
) {
    for y in 0..frame.height * scale {
        for x in 0..frame.width * scale {
            let (fx, fy) = (x / scale, y / scale);
            let rgb = shade(fx, fy, frame.pixel(fx, fy));
            let i = (((y0 + y) * canvas_width + x0 + x) * 3) as usize;
            canvas[i..i + 3].copy_from_slice(&rgb);
        }
    }
}

/// The value under which `q` of the positive entries lie (0 when none is positive).
fn positive_quantile(values: &[f32], q: f64) -> f32 {
    let mut positive: Vec<f32> = values
        .iter()
        .copied()
        .filter(|v| v.is_finite() && *v > 0.0)
        .collect();
    if positive.is_empty() {
        return 0.0;
    }
    positive.sort_by(f32::total_cmp);
    let k = ((positive.len() - 1) as f64 * q).round() as usize;
    positive[k]
}

/// Draws a guided-backpropagation panel: `frame` scaled `scale` times, the same frame in grey
/// with `saliency` (width x height values, larger = more influence; negatives are not shown)
/// laid over it black to yellow, a colour bar, and `lines` of text on the right.
pub fn saliency_picture(
    path: &Path,
    title: &str,
    frame: &RgbFrame,
    saliency: &[f32],
    scale: u32,
    lines: &[String],
) -> Result<(), PlotError> {
    frame.check(path)?;
    if saliency.len() != (frame.width * frame.height) as usize {
        return Err(PlotError::Data {
            path: path.to_path_buf(),
            message: format!(
                "saliency of {} values for a {}x{} frame",
                saliency.len(),
                frame.width,
                frame.height
            ),
        });
    }
    let scale = scale.max(1);
    let (fw, fh) = (frame.width * scale, frame.height * scale);
    let (top, gap, panel) = (48, 20, 400);
    let size = (fw * 2 + gap * 3 + panel, top + fh + 90);
    // Normalised to the 99.5th percentile so that a few extreme pixels do not hide the rest.
    let norm = positive_quantile(saliency, 0.995);
    let strength = |x: u32, y: u32| -> f64 {
        let s = saliency[(y * frame.width + x) as usize];
        if norm > 0.0 && s.is_finite() && s > 0.0 {
            f64::from((s / norm).min(1.0))
        } else {
            0.0
        }
    };
    let overlay_x = gap * 2 + fw;
    png_with(
        path,
        size,
        |canvas| {
            blit(canvas, size.0, frame, (gap, top), scale, |_, _, rgb| rgb);
            blit(
                canvas,
                size.0,
                frame,
                (overlay_x, top),
                scale,
                |x, y, [r, g, b]| {
                    let grey =
                        (0.3 * f64::from(r) + 0.59 * f64::from(g) + 0.11 * f64::from(b)) * 0.45;
                    let t = strength(x, y);
                    let RGBColor(hr, hg, hb) = colour::heat(t);
                    let a = t.powf(0.6);
                    let mix = |h: u8| (grey * (1.0 - a) + f64::from(h) * a).round() as u8;
                    [mix(hr), mix(hg), mix(hb)]
                },
            );
        },
        |root| {
            let err = draw_err(path);
            root.draw_text(title, &text(22.0), (gap as i32, 12))
                .map_err(|e| err(&e))?;
            let below = (top + fh + 8) as i32;
            root.draw_text(
                &format!(
                    "input frame ({}x{}, shown {scale}x)",
                    frame.width, frame.height
                ),
                &text(15.0),
                (gap as i32, below),
            )
            .map_err(|e| err(&e))?;
            root.draw_text(
                "guided backpropagation, positive part",
                &text(15.0),
                (overlay_x as i32, below),
            )
            .map_err(|e| err(&e))?;
            // Colour bar under the overlay.
            let (bx, by, bw) = (overlay_x as i32, below + 26, fw as i32 - 90);
            for i in 0..bw {
                let c = colour::heat(f64::from(i) / f64::from(bw.max(1)));
                root.draw(&Rectangle::new(
                    [(bx + i, by), (bx + i + 1, by + 14)],
                    c.filled(),
                ))
                .map_err(|e| err(&e))?;
            }
            root.draw_text("0", &text(14.0), (bx, by + 18))
                .map_err(|e| err(&e))?;
            root.draw_text("max", &text(14.0), (bx + bw - 24, by + 18))
                .map_err(|e| err(&e))?;
            root.draw_text("influence", &text(14.0), (bx + bw + 8, by))
                .map_err(|e| err(&e))?;
            let px = (overlay_x + fw + gap) as i32;
            let mut y = top as i32;
            for line in lines {
                for part in wrap(line, 40) {
                    root.draw_text(&part, &text(16.0), (px, y))
                        .map_err(|e| err(&e))?;
                    y += 22;
                }
                y += 4;
            }
            Ok(())
        },
    )
}

/// One frame of a [`contact_sheet`] with what the policy made of it.
#[derive(Clone, Debug, PartialEq)]
pub struct SheetCell {
    pub frame: RgbFrame,
    /// First caption line, e.g. the file name.
    pub caption: String,
    /// Second caption line, e.g. the class and its probability.
    pub detail: String,
    /// -1 (full right) to 1 (full left), the game's convention.
    pub steering: f32,
    /// 0 to 1.
    pub gas: f32,
    /// 0 to 1: drawn as a red bar when positive.
    pub brake: f32,
}

const TILE: u32 = 200;
const CELL_TEXT: u32 = 110;
const FOOTER: u32 = 40;

/// Draws `cells` in rows of `columns`: each frame (scaled to fit 200 px), its captions, a
/// steering bar from the centre towards the side it steers and a gas bar.
pub fn contact_sheet(
    path: &Path,
    title: &str,
    cells: &[SheetCell],
    columns: usize,
) -> Result<(), PlotError> {
    if cells.is_empty() {
        return Err(PlotError::Data {
            path: path.to_path_buf(),
            message: format!("{title:?}: no frames"),
        });
    }
    for c in cells {
        c.frame.check(path)?;
    }
    let columns = columns.clamp(1, cells.len()) as u32;
    let rows = (cells.len() as u32).div_ceil(columns);
    let (pad, top) = (16u32, 50u32);
    let cell_w = TILE + pad;
    let cell_h = TILE + CELL_TEXT;
    let size = (
        (pad + columns * cell_w).max(700),
        top + rows * cell_h + FOOTER,
    );
    let origin = |i: usize| {
        let (col, row) = (i as u32 % columns, i as u32 / columns);
        (pad + col * cell_w, top + row * cell_h)
    };
    let scale_of = |f: &RgbFrame| (TILE / f.width.max(f.height)).max(1);
    png_with(
        path,
        size,
        |canvas| {
            for (i, c) in cells.iter().enumerate() {
                let s = scale_of(&c.frame);
                if c.frame.width * s <= TILE && c.frame.height * s <= TILE {
                    blit(canvas, size.0, &c.frame, origin(i), s, |_, _, rgb| rgb);
                }
            }
        },
        |root| {
            let err = draw_err(path);
            root.draw_text(title, &text(22.0), (pad as i32, 14))
                .map_err(|e| err(&e))?;
            for (i, c) in cells.iter().enumerate() {
                let (x, y) = origin(i);
                let s = scale_of(&c.frame);
                let (x, y, w) = (x as i32, (y + c.frame.height * s) as i32, TILE as i32);
                if c.frame.width * s > TILE || c.frame.height * s > TILE {
                    root.draw_text("(frame larger than a tile)", &text(13.0), (x, y - 20))
                        .map_err(|e| err(&e))?;
                }
                let short = |s: &str| {
                    if s.chars().count() > 30 {
                        format!("{}…", s.chars().take(29).collect::<String>())
                    } else {
                        s.to_string()
                    }
                };
                root.draw_text(&short(&c.caption), &text(14.0), (x, y + 4))
                    .map_err(|e| err(&e))?;
                root.draw_text(&short(&c.detail), &text(14.0), (x, y + 22))
                    .map_err(|e| err(&e))?;
                // Steering: a track with a centre tick; the bar grows left for positive values.
                let (ty, mid) = (y + 46, x + 50 + (w - 50) / 2);
                root.draw_text("steer", &text(13.0), (x, ty))
                    .map_err(|e| err(&e))?;
                root.draw(&Rectangle::new(
                    [(x + 50, ty), (x + w, ty + 12)],
                    RGBColor(225, 225, 225).filled(),
                ))
                .map_err(|e| err(&e))?;
                let half = f64::from((w - 50) / 2);
                let end = mid - (f64::from(c.steering.clamp(-1.0, 1.0)) * half).round() as i32;
                root.draw(&Rectangle::new(
                    [(mid.min(end), ty), (mid.max(end), ty + 12)],
                    colour::series(0).filled(),
                ))
                .map_err(|e| err(&e))?;
                root.draw(&PathElement::new(
                    vec![(mid, ty - 3), (mid, ty + 15)],
                    BLACK,
                ))
                .map_err(|e| err(&e))?;
                root.draw_text("L", &text(12.0), (x + 52, ty))
                    .map_err(|e| err(&e))?;
                root.draw_text("R", &text(12.0), (x + w - 10, ty))
                    .map_err(|e| err(&e))?;
                // Gas, then brake when pressed.
                for (k, (name, value, fill)) in [
                    ("gas", c.gas, colour::series(2)),
                    ("brake", c.brake, colour::series(3)),
                ]
                .into_iter()
                .enumerate()
                {
                    let by = ty + 20 + 20 * k as i32;
                    root.draw_text(name, &text(13.0), (x, by))
                        .map_err(|e| err(&e))?;
                    root.draw(&Rectangle::new(
                        [(x + 50, by), (x + w, by + 12)],
                        RGBColor(225, 225, 225).filled(),
                    ))
                    .map_err(|e| err(&e))?;
                    let len = (f64::from(value.clamp(0.0, 1.0)) * f64::from(w - 50)).round() as i32;
                    if len > 0 {
                        root.draw(&Rectangle::new(
                            [(x + 50, by), (x + 50 + len, by + 12)],
                            fill.filled(),
                        ))
                        .map_err(|e| err(&e))?;
                    }
                }
            }
            let note = "steer: blue bar from the centre tick towards the side the car steers \
                        (L left, R right; full length = full lock); gas and brake: 0 to 1";
            let chars = (size.0 as usize - 2 * pad as usize) / 8;
            for (k, line) in wrap(note, chars).iter().enumerate() {
                let y = (size.1 - FOOTER + 4) as i32 + 18 * k as i32;
                root.draw_text(line, &text(14.0), (pad as i32, y))
                    .map_err(|e| err(&e))?;
            }
            Ok(())
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantile_ignores_non_positive_values() {
        let v = [-5.0, 0.0, 1.0, 2.0, 3.0, f32::NAN];
        assert_eq!(positive_quantile(&v, 1.0), 3.0);
        assert_eq!(positive_quantile(&v, 0.0), 1.0);
        assert_eq!(positive_quantile(&[-1.0, 0.0], 0.5), 0.0);
    }
}
