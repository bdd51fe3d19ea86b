//! The shipped TrueType font (DejaVu Sans, Bitstream Vera license in
//! `assets/LICENSE-DejaVu.txt`), registered with plotters' `ab_glyph` text engine so plots
//! and GIF captions never depend on fonts installed on the machine.

use std::sync::OnceLock;

use plotters::style::FontStyle;

use crate::error::{ReportError, Result};

/// The font file, embedded in the binary.
pub static DEJAVU_SANS: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

/// The family name every drawing in this crate uses (plotters' default sans-serif family,
/// so axis labels with default styles use the shipped font too).
pub const FAMILY: &str = "sans-serif";

/// Register the shipped font (once per process; later calls return the first outcome).
pub fn ensure_font() -> Result<()> {
    static DONE: OnceLock<bool> = OnceLock::new();
    let ok = *DONE.get_or_init(|| {
        let normal = plotters::style::register_font(FAMILY, FontStyle::Normal, DEJAVU_SANS);
        let bold = plotters::style::register_font(FAMILY, FontStyle::Bold, DEJAVU_SANS);
        normal.is_ok() && bold.is_ok()
    });
    if ok {
        Ok(())
    } else {
        Err(ReportError::Font)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_font_registers() {
        ensure_font().unwrap();
        ensure_font().unwrap();
    }
}
