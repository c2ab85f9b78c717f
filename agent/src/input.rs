//! Pictures from outside the game as network input (`rally predict`, the paper's Fig. 8 on
//! real video frames): centre-cropped to the network's aspect ratio, resized to its input.

use crate::ModelConfig;
use image::imageops::FilterType;
use image::RgbImage;
use std::path::Path;

/// `image` centre-cropped to the aspect ratio of the network's input and resized to it.
pub fn network_input(image: &RgbImage, config: &ModelConfig) -> RgbImage {
    let (w, h) = (config.image_width as u32, config.image_height as u32);
    let (x, y, cw, ch) = centre_crop(image.width(), image.height(), w, h);
    let cropped = image::imageops::crop_imm(image, x, y, cw, ch).to_image();
    image::imageops::resize(&cropped, w, h, FilterType::Triangle)
}

/// The image file at `path` (PNG or JPEG) as network input ([`network_input`]).
pub fn load_network_input(path: &Path, config: &ModelConfig) -> image::ImageResult<RgbImage> {
    Ok(network_input(&image::open(path)?.to_rgb8(), config))
}

/// The largest centred (x, y, width, height) of a `width x height` image with the aspect
/// ratio of `target_w x target_h`.
pub fn centre_crop(width: u32, height: u32, target_w: u32, target_h: u32) -> (u32, u32, u32, u32) {
    let (w, h, tw, th) = (
        u64::from(width),
        u64::from(height),
        u64::from(target_w),
        u64::from(target_h),
    );
    let (cw, ch) = if w * th > h * tw {
        ((h * tw / th).max(1), h)
    } else {
        (w, (w * th / tw).max(1))
    };
    (
        ((w - cw) / 2) as u32,
        ((h - ch) / 2) as u32,
        cw as u32,
        ch as u32,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crops_keep_the_centre_and_the_aspect() {
        assert_eq!(centre_crop(1920, 1080, 84, 84), (420, 0, 1080, 1080));
        assert_eq!(centre_crop(100, 300, 84, 84), (0, 100, 100, 100));
        assert_eq!(centre_crop(200, 100, 100, 50), (0, 0, 200, 100));
        assert_eq!(centre_crop(1, 1, 84, 84), (0, 0, 1, 1));
    }
}
