//! The four PNG charts: the atom mosaic, the singular values, the principal atoms and the
//! convergence curves, each drawn on a [`Canvas`] and saved atomically.

use super::canvas::{draw_err, text_style, viridis, Canvas};
use super::model::{MetricRow, Model};
use crate::error::Result;
use crate::patches::basis::Basis;
use plotters::prelude::*;
use std::path::Path;

/// Most atoms drawn in `atoms.png`.
const MAX_DRAWN: usize = 1024;

/// How a signal is drawn.
#[derive(Debug, Clone, Copy)]
pub(super) enum Look<'a> {
    /// The surface the coefficients stand for, over the patch's unit disc (nothing outside
    /// it), seen from above: what a geometer reads.
    Surface(&'a Basis),
    /// The G×G coefficient grid itself (row j, column i ↔ index j·G + i, v up).
    Coefficients(usize),
    /// One curve: atoms that are not square grids.
    Profile,
}

impl Look<'_> {
    /// The look for `m`: surfaces when the model says its basis, unless `coefficients`.
    pub(super) fn of(m: &Model, coefficients: bool) -> Look<'_> {
        match (&m.basis, m.grid) {
            (Some(b), _) if !coefficients => Look::Surface(b),
            (_, Some(g)) => Look::Coefficients(g),
            _ => Look::Profile,
        }
    }

    /// What the title says the pictures are.
    pub(super) fn describe(&self, n: usize) -> String {
        match self {
            Look::Surface(b) => format!("{g}×{g} RBF surfaces over the disc", g = b.grid()),
            Look::Coefficients(g) => format!("{g}×{g} coefficients"),
            Look::Profile => format!("profiles of {n}"),
        }
    }

    /// The picture of `v`: `res`×`res` values (row 0 at v = −1), NaN where nothing is
    /// drawn; `None` for profiles.
    fn image(&self, v: &[f32], size: usize) -> Option<(usize, Vec<f64>)> {
        match self {
            Look::Surface(b) => {
                let res = size.clamp(8, 64);
                Some((res, b.render(v, res)))
            }
            Look::Coefficients(_) if v.is_empty() => None,
            Look::Coefficients(g) => Some((*g, v.iter().map(|&x| f64::from(x)).collect())),
            Look::Profile => None,
        }
    }

    /// Whether each picture gets its own colour scale: surfaces do, since the shape is what
    /// a reader compares (atoms are unit vectors, and a shared scale lets one rim spike
    /// wash out every bowl); coefficient grids share one, as before.
    pub(super) fn own_scale(&self) -> bool {
        matches!(self, Look::Surface(_))
    }

    /// The colour scale pictures of `vs` share: `None` when each gets its own
    /// ([`Look::own_scale`]), else the largest magnitude drawn over them.
    pub(super) fn shared_scale<'v>(
        &self,
        vs: impl Iterator<Item = &'v [f32]>,
        size: usize,
    ) -> Option<f64> {
        (!self.own_scale()).then(|| self.scale(vs, size))
    }

    /// The largest magnitude drawn over `vs`.
    fn scale<'v>(&self, vs: impl Iterator<Item = &'v [f32]>, size: usize) -> f64 {
        let mut m = 1e-12f64;
        for v in vs {
            match self.image(v, size) {
                Some((_, img)) => {
                    m = img
                        .iter()
                        .filter(|x| x.is_finite())
                        .fold(m, |m, x| m.max(x.abs()))
                }
                None => m = v.iter().fold(m, |m, &x| m.max(f64::from(x).abs())),
            }
        }
        m
    }

    /// The largest magnitude in a rendered picture.
    fn image_scale(img: &[f64]) -> f64 {
        img.iter()
            .filter(|x| x.is_finite())
            .fold(1e-12, |m, x| m.max(x.abs()))
    }
}

/// Draws one n-vector in `look` on the symmetric scale ±`scale` (`None`: its own, the
/// largest magnitude in its picture).
pub(super) fn draw_signal<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    x0: i32,
    y0: i32,
    size: i32,
    v: &[f32],
    look: &Look,
    scale: Option<f64>,
) -> std::result::Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    match look.image(v, size as usize) {
        Some((g, img)) => {
            let scale = scale.unwrap_or_else(|| Look::image_scale(&img));
            let cell = size as f64 / g as f64;
            if matches!(look, Look::Surface(_)) {
                area.draw(&Rectangle::new(
                    [(x0, y0), (x0 + size, y0 + size)],
                    RGBColor(250, 250, 250).filled(),
                ))?;
            }
            for j in 0..g {
                for i in 0..g {
                    let value = img[j * g + i];
                    if !value.is_finite() {
                        continue;
                    }
                    let t = 0.5 + value / (2.0 * scale);
                    let (px, py) = (
                        x0 + (i as f64 * cell) as i32,
                        y0 + ((g - 1 - j) as f64 * cell) as i32,
                    );
                    let (qx, qy) = (
                        x0 + ((i + 1) as f64 * cell) as i32,
                        y0 + ((g - j) as f64 * cell) as i32,
                    );
                    area.draw(&Rectangle::new([(px, py), (qx, qy)], viridis(t).filled()))?;
                }
            }
        }
        None => {
            let scale = scale.unwrap_or_else(|| look.scale(std::iter::once(v), size as usize));
            area.draw(&Rectangle::new(
                [(x0, y0), (x0 + size, y0 + size)],
                RGBColor(245, 245, 245).filled(),
            ))?;
            let n = v.len().max(2);
            let pts: Vec<(i32, i32)> = v
                .iter()
                .enumerate()
                .map(|(i, &y)| {
                    let px = x0 + (i as f64 / (n - 1) as f64 * size as f64) as i32;
                    let py = y0 + ((0.5 - y as f64 / (2.0 * scale)) * size as f64) as i32;
                    (px, py)
                })
                .collect();
            area.draw(&PathElement::new(pts, viridis(0.3).stroke_width(1)))?;
        }
    }
    Ok(())
}

/// A vertical colour bar `h` pixels high at (`x`, `y`), labelled +`scale`, 0 and −`scale`.
pub(super) fn colour_bar<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    x: i32,
    y: i32,
    h: i32,
    scale: f64,
) -> std::result::Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    for k in 0..h {
        let t = 1.0 - k as f64 / (h - 1).max(1) as f64;
        area.draw(&Rectangle::new(
            [(x, y + k), (x + 14, y + k + 1)],
            viridis(t).filled(),
        ))?;
    }
    for (t, label) in [(0.0, scale), (0.5, 0.0), (1.0, -scale)] {
        let py = y + (t * (h - 1) as f64) as i32;
        area.draw(&Text::new(
            format!("{label:+.3}"),
            (x + 18, py - 6),
            text_style(12),
        ))?;
    }
    Ok(())
}

/// `atoms.png`: the (at most 1,024) most used atoms of `m`, most used first, on one
/// symmetric scale with a colour bar.
pub(super) fn atoms(path: &Path, m: &Model, look: &Look) -> Result<()> {
    let (k, n, usage) = (m.k, m.n, &m.usage);
    // Atoms by usage (descending), ties by index.
    let mut order: Vec<usize> = (0..k).collect();
    order.sort_by(|&a, &b| usage[b].cmp(&usage[a]).then(a.cmp(&b)));
    // The mosaic shows at most the 1,024 most used atoms (its size grows with them).
    order.truncate(MAX_DRAWN);
    let shown = order.len();
    let cols = (shown as f64).sqrt().ceil() as usize;
    let rows = shown.div_ceil(cols);
    let cell = if shown <= 64 { 72 } else { 44 };
    let shared = look.shared_scale(order.iter().map(|&j| m.atom(j)), cell);
    let gap = 4;
    let (left, top) = (16, 44);
    let w = (left + cols * (cell + gap) + 90) as u32;
    let h = (top + rows * (cell + gap) + 16) as u32;
    let mut c = Canvas::new(w, h);
    {
        let area = c.area();
        let title = format!(
            "{}{k} atoms ({}), most used first; usage {}..{}",
            if shown < k {
                format!("{shown} of ")
            } else {
                String::new()
            },
            if look.own_scale() {
                format!("{}, each on its own scale", look.describe(n))
            } else {
                look.describe(n)
            },
            usage.iter().max().copied().unwrap_or(0),
            usage.iter().min().copied().unwrap_or(0)
        );
        area.draw(&Text::new(title, (left as i32, 12), text_style(16)))
            .map_err(|e| draw_err(path, e))?;
        for (p, &j) in order.iter().enumerate() {
            let (r, q) = (p / cols, p % cols);
            let x0 = (left + q * (cell + gap)) as i32;
            let y0 = (top + r * (cell + gap)) as i32;
            draw_signal(&area, x0, y0, cell as i32, m.atom(j), look, shared)
                .map_err(|e| draw_err(path, e))?;
        }
        colour_bar(
            &area,
            (left + cols * (cell + gap) + 12) as i32,
            top as i32,
            (rows * (cell + gap)).min(300) as i32,
            shared.unwrap_or(1.0),
        )
        .map_err(|e| draw_err(path, e))?;
    }
    c.save(path)
}

/// `singular_values.png`: a bar per singular value in `sv` (largest first), the first 4
/// highlighted.
pub(super) fn singular_values(path: &Path, sv: &[(f64, usize)]) -> Result<()> {
    let mut c = Canvas::new(720, 420);
    {
        let area = c.area();
        let ymax = sv.first().map_or(1.0, |s| s.0) * 1.08;
        let mut chart = ChartBuilder::on(&area)
            .caption(
                "Largest singular values of the dictionary (top 4 highlighted)",
                text_style(16),
            )
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(52)
            .build_cartesian_2d(0..sv.len() as i32, 0.0..ymax)
            .map_err(|e| draw_err(path, e))?;
        chart
            .configure_mesh()
            .x_desc("rank")
            .y_desc("singular value")
            .label_style(text_style(12))
            .axis_desc_style(text_style(13))
            .disable_x_mesh()
            .draw()
            .map_err(|e| draw_err(path, e))?;
        chart
            .draw_series(sv.iter().enumerate().map(|(i, s)| {
                let colour = if i < 4 { viridis(0.95) } else { viridis(0.25) };
                Rectangle::new([(i as i32, 0.0), (i as i32 + 1, s.0)], colour.filled())
            }))
            .map_err(|e| draw_err(path, e))?;
    }
    c.save(path)
}

/// `principal_atoms.png`: the right singular vectors `right` of the largest singular values
/// `sv`, drawn like atoms on their own symmetric scale.
pub(super) fn principal_atoms(
    path: &Path,
    sv: &[(f64, usize)],
    right: &[Vec<f32>],
    look: &Look,
) -> Result<()> {
    let pcell: i32 = 150;
    let mut c = Canvas::new((16 + 4 * (pcell + 16) + 90) as u32, (pcell + 80) as u32);
    {
        let area = c.area();
        area.draw(&Text::new(
            if look.own_scale() {
                "Right singular vectors of the 4 largest singular values, each on its own scale"
            } else {
                "Right singular vectors of the 4 largest singular values"
            },
            (16, 10),
            text_style(16),
        ))
        .map_err(|e| draw_err(path, e))?;
        let vecs: Vec<(f64, &Vec<f32>)> = sv.iter().zip(right).map(|(&(s, _), v)| (s, v)).collect();
        let pscale = look.shared_scale(vecs.iter().map(|(_, v)| v.as_slice()), pcell as usize);
        for (i, (s, v)) in vecs.iter().enumerate() {
            let x0 = 16 + i as i32 * (pcell + 16);
            draw_signal(&area, x0, 40, pcell, v, look, pscale).map_err(|e| draw_err(path, e))?;
            area.draw(&Text::new(
                format!("σ{} = {s:.3}", i + 1),
                (x0, 40 + pcell + 8),
                text_style(13),
            ))
            .map_err(|e| draw_err(path, e))?;
        }
        let bar = pscale.unwrap_or(1.0);
        colour_bar(&area, 16 + 4 * (pcell + 16) + 4, 40, pcell, bar)
            .map_err(|e| draw_err(path, e))?;
    }
    c.save(path)
}

/// `convergence.png`: batch and held-out RMSE of `metrics` against the iteration (`batch`)
/// or the signals seen (online); below it, when the metrics have them, the held-out
/// relative surface error against the plane alone (1) and PCA with s components
/// (`pca`, from train.json), the baselines the codes are judged by (the signals issue).
pub(super) fn convergence(
    path: &Path,
    metrics: &[MetricRow],
    batch: bool,
    pca: Option<(usize, f64)>,
) -> Result<()> {
    let surface = metrics.iter().any(|m| m.heldout_surface_error.is_finite());
    let mut c = Canvas::new(720, if surface { 800 } else { 420 });
    {
        let area = c.area();
        let xs = |m: &MetricRow| if batch { m.step as f64 } else { m.seen as f64 };
        let xmax = metrics.iter().map(xs).fold(1.0, f64::max);
        let x_desc = if batch { "iteration" } else { "signals seen" };
        let (top, bottom) = if surface {
            let (t, b) = area.split_vertically(420);
            (t, Some(b))
        } else {
            (area, None)
        };
        let train_pts: Vec<(f64, f64)> = metrics
            .iter()
            .filter(|m| m.batch_rmse.is_finite())
            .map(|m| (xs(m), m.batch_rmse))
            .collect();
        let held: Vec<(f64, f64)> = metrics
            .iter()
            .filter(|m| m.heldout_rmse.is_finite())
            .map(|m| (xs(m), m.heldout_rmse))
            .collect();
        let lines = [
            (
                train_pts,
                if batch {
                    "training RMSE"
                } else {
                    "batch RMSE (before its update)"
                },
                viridis(0.3),
                false,
            ),
            (held, "held-out RMSE", viridis(0.85), true),
        ];
        let caption = if batch {
            "RMSE per K-SVD iteration (coefficient units)"
        } else {
            "RMSE against signals seen (coefficient units)"
        };
        line_panel(&top, caption, x_desc, "RMSE", xmax, &lines, &[], false)
            .map_err(|e| draw_err(path, e))?;
        if let Some(bottom) = bottom {
            let held: Vec<(f64, f64)> = metrics
                .iter()
                .filter(|m| m.heldout_surface_error.is_finite())
                .map(|m| (xs(m), m.heldout_surface_error))
                .collect();
            let mut levels = vec![("plane alone".to_string(), 1.0, RGBColor(90, 90, 90))];
            if let Some((s, p)) = pca.filter(|p| p.1.is_finite()) {
                levels.push((format!("PCA-{s}"), p, RGBColor(200, 60, 40)));
            }
            let lines = [(held, "held-out codes", viridis(0.85), true)];
            line_panel(
                &bottom,
                "held-out surface error of the codes, relative to the surface's own norm",
                x_desc,
                "relative surface error",
                xmax,
                &lines,
                &levels,
                true,
            )
            .map_err(|e| draw_err(path, e))?;
        }
    }
    c.save(path)
}

type Area<'a> = DrawingArea<BitMapBackend<'a>, plotters::coord::Shift>;
type Line<'a> = (Vec<(f64, f64)>, &'a str, RGBColor, bool);

/// One chart of lines (`(points, label, colour, marked)`) and horizontal reference levels
/// against a shared x range; `from_zero` starts the y axis at 0.
#[allow(clippy::too_many_arguments)]
fn line_panel(
    area: &Area,
    caption: &str,
    x_desc: &str,
    y_desc: &str,
    xmax: f64,
    lines: &[Line],
    levels: &[(String, f64, RGBColor)],
    from_zero: bool,
) -> std::result::Result<
    (),
    DrawingAreaErrorKind<<BitMapBackend<'static> as DrawingBackend>::ErrorType>,
> {
    let ys = lines
        .iter()
        .flat_map(|l| l.0.iter().map(|p| p.1))
        .chain(levels.iter().map(|l| l.1))
        .filter(|v| v.is_finite());
    let ymax = ys.clone().fold(0.0, f64::max).max(1e-12) * 1.08;
    let ymin = if from_zero {
        0.0
    } else {
        ys.fold(f64::INFINITY, f64::min).min(ymax) * 0.95
    };
    let mut chart = ChartBuilder::on(area)
        .caption(caption, text_style(16))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(64)
        .build_cartesian_2d(0.0..xmax, ymin.min(ymax * 0.99)..ymax)?;
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc(y_desc)
        .label_style(text_style(12))
        .axis_desc_style(text_style(13))
        .draw()?;
    for (label, y, colour) in levels {
        let colour = *colour;
        chart
            .draw_series(LineSeries::new(
                vec![(0.0, *y), (xmax, *y)],
                colour.stroke_width(2),
            ))?
            .label(format!("{label} ({y:.3})"))
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 16, y)], colour.stroke_width(2))
            });
    }
    for (pts, label, colour, marked) in lines {
        let colour = *colour;
        chart
            .draw_series(LineSeries::new(pts.clone(), colour.stroke_width(2)))?
            .label(*label)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 16, y)], colour.stroke_width(2))
            });
        if *marked {
            chart.draw_series(pts.iter().map(|&p| Circle::new(p, 3, colour.filled())))?;
        }
    }
    chart
        .configure_series_labels()
        .label_font(text_style(12))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::super::canvas::font_once;
    use super::*;

    #[test]
    fn a_heat_map_puts_index_zero_bottom_left() {
        let (w, h) = (6u32, 6u32);
        let mut buf = vec![255u8; (w * h * 3) as usize];
        {
            let area = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
            // G = 2 in 4 pixels: each cell 2×2; v = [-1, 1, 0.5, 0] on the scale ±1.
            draw_signal(
                &area,
                0,
                0,
                4,
                &[-1.0, 1.0, 0.5, 0.0],
                &Look::Coefficients(2),
                Some(1.0),
            )
            .unwrap();
        }
        let px = |x: u32, y: u32| {
            let o = ((y * w + x) * 3) as usize;
            RGBColor(buf[o], buf[o + 1], buf[o + 2])
        };
        assert_eq!(px(0, 3), viridis(0.0));
        assert_eq!(px(3, 3), viridis(1.0));
        assert_eq!(px(0, 0), viridis(0.75));
        assert_eq!(px(3, 0), viridis(0.5));
    }

    #[test]
    fn the_atom_mosaic_has_its_layout_size() {
        font_once().unwrap();
        let dir = tempfile::tempdir().unwrap();
        let m = Model {
            npy: dir.path().join("dictionary.npy"),
            k: 3,
            n: 4,
            d: (0..12).map(|i| i as f32 - 6.0).collect(),
            usage: vec![1, 5, 2],
            grid: Some(2),
            basis: None,
            train: None,
        };
        let path = dir.path().join("atoms.png");
        atoms(&path, &m, &Look::of(&m, false)).unwrap();
        let r = png::Decoder::new(std::fs::File::open(&path).unwrap())
            .read_info()
            .unwrap();
        // 3 atoms: 2 columns × 2 rows of 72 + 4 pixels, margins 16 + 90 and 44 + 16.
        assert_eq!((r.info().width, r.info().height), (258, 212));
    }
}
