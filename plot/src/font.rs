//! The embedded font (DejaVu Sans, see `plot/fonts/README.md`), registered with plotters as
//! [`FAMILY`] the first time a picture is drawn.

use std::sync::OnceLock;

use plotters::style::{register_font, FontStyle};

/// The family name every picture's text uses.
pub const FAMILY: &str = "sans-serif";

static DEJAVU_SANS: &[u8] = include_bytes!("../fonts/DejaVuSans.ttf");
static REGISTERED: OnceLock<bool> = OnceLock::new();

/// Registers the font (once per process); false if plotters refused it.
pub fn ensure_registered() -> bool {
    *REGISTERED.get_or_init(|| {
        // Bold text falls back to the normal face, which is registered under both.
        register_font(FAMILY, FontStyle::Normal, DEJAVU_SANS).is_ok()
            && register_font(FAMILY, FontStyle::Bold, DEJAVU_SANS).is_ok()
    })
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_embedded_font_registers() {
        assert!(super::ensure_registered());
    }
}
