//! Drawing into a memory buffer with plotters and saving it as a PNG with `image` (plotters'
//! own encoder would pull in a second copy of the image crate).

use std::path::Path;

use plotters::coord::Shift;
use plotters::prelude::*;

use crate::{font, PlotError};

pub(crate) type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

/// A plotters error as a [`PlotError::Draw`] naming `path`.
pub(crate) fn draw_err(path: &Path) -> impl Fn(&dyn std::fmt::Display) -> PlotError + '_ {
    move |e| PlotError::Draw {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

/// Fills a `width x height` white canvas, lets `draw` paint on it (after `prepare` painted the
/// raw RGB8 buffer, e.g. with images), and writes it to `path` as a PNG.
pub(crate) fn png_with(
    path: &Path,
    (width, height): (u32, u32),
    prepare: impl FnOnce(&mut [u8]),
    draw: impl FnOnce(&Area) -> Result<(), PlotError>,
) -> Result<(), PlotError> {
    if !font::ensure_registered() {
        return Err(PlotError::Draw {
            path: path.to_path_buf(),
            message: "the embedded font does not load".into(),
        });
    }
    let mut buffer = vec![255u8; width as usize * height as usize * 3];
    prepare(&mut buffer);
    {
        let root = BitMapBackend::with_buffer(&mut buffer, (width, height)).into_drawing_area();
        draw(&root)?;
        root.present().map_err(|e| draw_err(path)(&e))?;
    }
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|source| PlotError::Io {
            path: dir.to_path_buf(),
            source,
        })?;
    }
    let img = image::RgbImage::from_raw(width, height, buffer).ok_or_else(|| PlotError::Draw {
        path: path.to_path_buf(),
        message: "canvas size does not match its buffer".into(),
    })?;
    img.save_with_format(path, image::ImageFormat::Png)
        .map_err(|e| draw_err(path)(&e))
}

/// [`png_with`] on a white canvas.
pub(crate) fn png(
    path: &Path,
    size: (u32, u32),
    draw: impl FnOnce(&Area) -> Result<(), PlotError>,
) -> Result<(), PlotError> {
    png_with(path, size, |_| {}, draw)
}

/// A text style of the embedded font.
pub(crate) fn text(size: f64) -> TextStyle<'static> {
    (font::FAMILY, size).into_font().color(&BLACK)
}
