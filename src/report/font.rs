//! The embedded font (DejaVu Sans, licence in `fonts/LICENSE-DejaVu.txt`), registered with
//! plotters' `ab_glyph` text renderer so figures need no system fonts or fontconfig.

use std::sync::OnceLock;

use plotters::style::FontStyle;

/// The family name figures use; registered as the only font.
pub(crate) const FAMILY: &str = "sans-serif";

static DEJAVU_SANS: &[u8] = include_bytes!("fonts/DejaVuSans.ttf");

/// Registers the font once per process; false if the embedded bytes were rejected.
pub(crate) fn register() -> bool {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    *REGISTERED.get_or_init(|| {
        plotters::style::register_font(FAMILY, FontStyle::Normal, DEJAVU_SANS).is_ok()
    })
}

#[cfg(test)]
mod tests {
    #[test]
    fn embedded_font_registers() {
        assert!(super::register());
        assert!(super::register(), "idempotent");
    }
}
