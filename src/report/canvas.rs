//! The drawing surface of the report: an RGB buffer that plotters draws into, the embedded
//! font, the viridis colour map, and the PNG encoding written atomically.

use crate::error::{Error, Result};
use crate::io::AtomicFile;
use plotters::prelude::*;
use plotters::style::FontStyle;
use std::path::Path;

/// The family name the embedded DejaVu Sans is registered under.
const FONT: &str = "patchdict-sans";

/// Registers the embedded font with plotters, once per process.
pub(super) fn font_once() -> Result<()> {
    static DONE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    let ok = *DONE.get_or_init(|| {
        plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular()).is_ok()
    });
    if ok {
        Ok(())
    } else {
        Err(Error::Internal("the embedded font does not load".into()))
    }
}

/// Viridis control points (Smith & van der Walt), blue → green → yellow.
const VIRIDIS: [(f64, f64, f64); 9] = [
    (0.267, 0.005, 0.329),
    (0.283, 0.141, 0.458),
    (0.254, 0.265, 0.530),
    (0.207, 0.372, 0.553),
    (0.164, 0.471, 0.558),
    (0.128, 0.567, 0.551),
    (0.135, 0.659, 0.518),
    (0.478, 0.821, 0.319),
    (0.993, 0.906, 0.144),
];

/// The colour of `t` in [0, 1].
pub fn viridis(t: f64) -> RGBColor {
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let x = t * (VIRIDIS.len() - 1) as f64;
    let i = (x.floor() as usize).min(VIRIDIS.len() - 2);
    let f = x - i as f64;
    let (a, b) = (VIRIDIS[i], VIRIDIS[i + 1]);
    let c = |p: f64, q: f64| ((p + (q - p) * f) * 255.0).round() as u8;
    RGBColor(c(a.0, b.0), c(a.1, b.1), c(a.2, b.2))
}

/// The error for a chart at `path` that plotters or png failed to draw or encode.
pub(super) fn draw_err(path: &Path, e: impl std::fmt::Display) -> Error {
    Error::Internal(format!("{}: drawing failed: {e}", path.display()))
}

/// An RGB canvas that becomes a PNG written atomically.
pub(super) struct Canvas {
    w: u32,
    h: u32,
    buf: Vec<u8>,
}

impl Canvas {
    /// A white `w`×`h` canvas.
    pub(super) fn new(w: u32, h: u32) -> Canvas {
        Canvas {
            w,
            h,
            buf: vec![255; (w * h * 3) as usize],
        }
    }

    /// The whole canvas as a plotters drawing area.
    pub(super) fn area(&mut self) -> DrawingArea<BitMapBackend<'_>, plotters::coord::Shift> {
        BitMapBackend::with_buffer(&mut self.buf, (self.w, self.h)).into_drawing_area()
    }

    /// Encodes the canvas as an 8-bit RGB PNG and writes it to `path` atomically.
    pub(super) fn save(self, path: &Path) -> Result<()> {
        let file = AtomicFile::create(path)?;
        let h = file.handle()?;
        let mut enc = png::Encoder::new(std::io::BufWriter::new(h), self.w, self.h);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc.write_header().map_err(|e| draw_err(path, e))?;
        w.write_image_data(&self.buf)
            .map_err(|e| draw_err(path, e))?;
        w.finish().map_err(|e| draw_err(path, e))?;
        file.commit()
    }
}

/// Black text of `size` pixels in the embedded font.
pub(super) fn text_style(size: u32) -> TextStyle<'static> {
    (FONT, size).into_font().color(&BLACK)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn viridis_end_points_and_clamping() {
        assert_eq!(viridis(0.0), RGBColor(68, 1, 84));
        assert_eq!(viridis(1.0), RGBColor(253, 231, 37));
        // Out of range clamps; NaN and infinities read as 0.
        assert_eq!(viridis(-3.0), viridis(0.0));
        assert_eq!(viridis(7.0), viridis(1.0));
        assert_eq!(viridis(f64::NAN), viridis(0.0));
        assert_eq!(viridis(f64::INFINITY), viridis(0.0));
        // A control point is hit exactly.
        assert_eq!(viridis(0.5), RGBColor(42, 120, 142));
    }

    #[test]
    fn a_saved_canvas_decodes_to_its_pixels() {
        font_once().unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.png");
        let mut c = Canvas::new(5, 3);
        c.area().draw_pixel((1, 2), &RGBColor(10, 20, 30)).unwrap();
        c.save(&path).unwrap();
        let dec = png::Decoder::new(std::fs::File::open(&path).unwrap());
        let mut r = dec.read_info().unwrap();
        let mut buf = vec![0; r.output_buffer_size()];
        let info = r.next_frame(&mut buf).unwrap();
        assert_eq!((info.width, info.height), (5, 3));
        assert_eq!(info.color_type, png::ColorType::Rgb);
        let px = |x: usize, y: usize| &buf[(y * 5 + x) * 3..(y * 5 + x) * 3 + 3];
        assert_eq!(px(1, 2), &[10, 20, 30]);
        assert_eq!(px(0, 0), &[255, 255, 255]);
        // Only the PNG is left: the temporary was renamed over it.
        let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
        assert_eq!(names.len(), 1);
    }
}
