//! `patchdict report MODEL_DIR`: what was learned, as pictures (§III of the paper).
//!
//! - `atoms.png`: every atom as a G×G height-field heat map, most used first, on one
//!   symmetric viridis-like scale with a colour bar (the paper's Fig. 4);
//! - `singular_values.png`: the dictionary's largest singular values, the top 4 highlighted
//!   (Fig. 6 and 7);
//! - `principal_atoms.png`: the right singular vectors of those 4 (Fig. 6 and 7);
//! - `convergence.png`: batch and held-out RMSE against iteration (batch) or signals seen
//!   (online) (Fig. 3);
//! - `report.md`, which embeds them beside a table of the figures.
//!
//! Text is drawn with DejaVu Sans compiled into the binary, so no system font is needed.
//! Atoms whose length is not a square, with no `patchdict.grid` in the metadata, are drawn
//! as profiles (one curve per atom) instead of heat maps.

use crate::atomic::AtomicFile;
use crate::dict::output::{read_npy, read_train_json};
use crate::error::{Error, Location, Result};
use plotters::prelude::*;
use plotters::style::FontStyle;
use std::io::Write;
use std::path::{Path, PathBuf};

/// What `report` wrote.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ReportSummary {
    /// The output folder.
    pub out: PathBuf,
    /// Files written, in order.
    pub files: Vec<String>,
    /// K, n and G (None: drawn as profiles).
    pub atoms: usize,
    /// Signal dimension.
    pub dim: usize,
    /// Grid size used for heat maps.
    pub grid: Option<usize>,
    /// The largest singular values (up to 32).
    pub singular_values: Vec<f64>,
}

const FONT: &str = "patchdict-sans";
/// Most atoms drawn in `atoms.png`.
const MAX_DRAWN: usize = 1024;
/// The coherence needs the K×K Gram matrix; above this K it is left out.
const MAX_COHERENCE_ATOMS: usize = 16384;
/// The most atoms a report accepts (codes store atoms as u16).
const MAX_ATOMS: usize = 65536;

fn font_once() -> Result<()> {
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

fn draw_err(path: &Path, e: impl std::fmt::Display) -> Error {
    Error::Internal(format!("{}: drawing failed: {e}", path.display()))
}

/// An RGB canvas that becomes a PNG written atomically.
struct Canvas {
    w: u32,
    h: u32,
    buf: Vec<u8>,
}

impl Canvas {
    fn new(w: u32, h: u32) -> Canvas {
        Canvas {
            w,
            h,
            buf: vec![255; (w * h * 3) as usize],
        }
    }

    fn area(&mut self) -> DrawingArea<BitMapBackend<'_>, plotters::coord::Shift> {
        BitMapBackend::with_buffer(&mut self.buf, (self.w, self.h)).into_drawing_area()
    }

    fn save(self, path: &Path) -> Result<()> {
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

fn text_style(size: u32) -> TextStyle<'static> {
    (FONT, size).into_font().color(&BLACK)
}

/// Draws one n-vector: a G×G heat map (row j, column i ↔ index j·G + i, v up) on the
/// symmetric scale ±`scale`, or a profile when `grid` is None.
fn draw_signal<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    x0: i32,
    y0: i32,
    size: i32,
    v: &[f32],
    grid: Option<usize>,
    scale: f64,
) -> std::result::Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    match grid {
        Some(g) => {
            let cell = size as f64 / g as f64;
            for j in 0..g {
                for i in 0..g {
                    let t = 0.5 + v[j * g + i] as f64 / (2.0 * scale);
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

fn colour_bar<DB: DrawingBackend>(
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

/// What `report` writes.
const REPORT_FILES: &[&str] = &[
    "atoms.png",
    "singular_values.png",
    "principal_atoms.png",
    "convergence.png",
    "report.md",
];

/// Writes the report of `model` into `out` (default: the model folder).
pub fn report(model: &Path, out: Option<&Path>) -> Result<ReportSummary> {
    font_once()?;
    let npy = model.join("dictionary.npy");
    let (k, n, d) = read_npy(&npy)?;
    if k == 0 || n == 0 {
        return Err(Error::malformed(
            &npy,
            Location::File,
            "the dictionary is empty",
        ));
    }
    if k > MAX_ATOMS {
        return Err(Error::malformed(
            &npy,
            Location::File,
            format!("{k} atoms: more than the {MAX_ATOMS} a patchdict model can have"),
        ));
    }
    if let Some(i) = d.iter().position(|v| !v.is_finite()) {
        return Err(Error::malformed(
            &npy,
            Location::Record {
                what: "value",
                index: i as u64,
            },
            "the dictionary holds NaN or infinite values",
        ));
    }
    let (usage, grid_meta) = read_parquet_side(model, k)?;
    // Optional, but a train.json that is there must be sound.
    let train = if model.join("train.json").exists() {
        Some(read_train_json(model)?)
    } else {
        None
    };
    let grid = grid_meta
        .or_else(|| train.as_ref().and_then(|t| t.params.grid))
        .filter(|g| g.checked_mul(*g) == Some(n))
        .or_else(|| {
            let g = (n as f64).sqrt().round() as usize;
            (g * g == n).then_some(g)
        });
    let out = out.unwrap_or(model).to_path_buf();
    std::fs::create_dir_all(&out).map_err(|e| Error::io(&out, "cannot create", e))?;
    // No lock: a report may be drawn in a model folder while `train` still holds it. So only
    // the temporaries of report processes that no longer exist are removed.
    crate::atomic::remove_dead_temporaries(&out, REPORT_FILES)?;
    let metrics = read_metrics(model)?;

    // Atoms by usage (descending), ties by index.
    let mut order: Vec<usize> = (0..k).collect();
    order.sort_by(|&a, &b| usage[b].cmp(&usage[a]).then(a.cmp(&b)));
    // The mosaic shows at most the 1,024 most used atoms (its size grows with them).
    order.truncate(MAX_DRAWN);
    let scale = d.iter().fold(0f32, |m, v| m.max(v.abs())).max(1e-12) as f64;
    let atom = |j: usize| &d[j * n..(j + 1) * n];

    let mut files = Vec::new();
    // atoms.png
    let shown = order.len();
    let cols = (shown as f64).sqrt().ceil() as usize;
    let rows = shown.div_ceil(cols);
    let cell = if shown <= 64 { 72 } else { 44 };
    let gap = 4;
    let (left, top) = (16, 44);
    let w = (left + cols * (cell + gap) + 90) as u32;
    let h = (top + rows * (cell + gap) + 16) as u32;
    let path = out.join("atoms.png");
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
            grid.map_or(format!("profiles of {n}"), |g| format!("{g}×{g}")),
            usage.iter().max().copied().unwrap_or(0),
            usage.iter().min().copied().unwrap_or(0)
        );
        area.draw(&Text::new(title, (left as i32, 12), text_style(16)))
            .map_err(|e| draw_err(&path, e))?;
        for (p, &j) in order.iter().enumerate() {
            let (r, q) = (p / cols, p % cols);
            let x0 = (left + q * (cell + gap)) as i32;
            let y0 = (top + r * (cell + gap)) as i32;
            draw_signal(&area, x0, y0, cell as i32, atom(j), grid, scale)
                .map_err(|e| draw_err(&path, e))?;
        }
        colour_bar(
            &area,
            (left + cols * (cell + gap) + 12) as i32,
            top as i32,
            (rows * (cell + gap)).min(300) as i32,
            scale,
        )
        .map_err(|e| draw_err(&path, e))?;
    }
    c.save(&path)?;
    files.push("atoms.png".to_string());

    // Singular values and right singular vectors of D (K × n).
    let (sv, right) = singular(&d, k, n, &npy)?;
    let top_n = sv.len().min(32);
    let path = out.join("singular_values.png");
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
            .build_cartesian_2d(0..top_n as i32, 0.0..ymax)
            .map_err(|e| draw_err(&path, e))?;
        chart
            .configure_mesh()
            .x_desc("rank")
            .y_desc("singular value")
            .label_style(text_style(12))
            .axis_desc_style(text_style(13))
            .disable_x_mesh()
            .draw()
            .map_err(|e| draw_err(&path, e))?;
        chart
            .draw_series(sv.iter().take(top_n).enumerate().map(|(i, s)| {
                let colour = if i < 4 { viridis(0.95) } else { viridis(0.25) };
                Rectangle::new([(i as i32, 0.0), (i as i32 + 1, s.0)], colour.filled())
            }))
            .map_err(|e| draw_err(&path, e))?;
    }
    c.save(&path)?;
    files.push("singular_values.png".to_string());

    let path = out.join("principal_atoms.png");
    let pcell: i32 = 150;
    let mut c = Canvas::new((16 + 4 * (pcell + 16) + 90) as u32, (pcell + 80) as u32);
    {
        let area = c.area();
        area.draw(&Text::new(
            "Right singular vectors of the 4 largest singular values",
            (16, 10),
            text_style(16),
        ))
        .map_err(|e| draw_err(&path, e))?;
        let mut pscale = 1e-12f64;
        let mut vecs = Vec::new();
        for (&(s, _), v) in sv.iter().zip(&right) {
            pscale = pscale.max(v.iter().fold(0f32, |m, x| m.max(x.abs())) as f64);
            vecs.push((s, v.clone()));
        }
        for (i, (s, v)) in vecs.iter().enumerate() {
            let x0 = 16 + i as i32 * (pcell + 16);
            draw_signal(&area, x0, 40, pcell, v, grid, pscale).map_err(|e| draw_err(&path, e))?;
            area.draw(&Text::new(
                format!("σ{} = {s:.3}", i + 1),
                (x0, 40 + pcell + 8),
                text_style(13),
            ))
            .map_err(|e| draw_err(&path, e))?;
        }
        colour_bar(&area, 16 + 4 * (pcell + 16) + 4, 40, pcell, pscale)
            .map_err(|e| draw_err(&path, e))?;
    }
    c.save(&path)?;
    files.push("principal_atoms.png".to_string());

    // convergence.png
    let batch = train
        .as_ref()
        .is_some_and(|t| t.params.algorithm == "batch");
    let path = out.join("convergence.png");
    let mut c = Canvas::new(720, 420);
    {
        let area = c.area();
        let xs = |m: &MetricRow| if batch { m.step as f64 } else { m.seen as f64 };
        let xmax = metrics.iter().map(xs).fold(1.0, f64::max);
        let ys = metrics
            .iter()
            .flat_map(|m| [m.batch_rmse, m.heldout_rmse])
            .filter(|v| v.is_finite());
        let ymax = ys.clone().fold(0.0, f64::max).max(1e-12) * 1.05;
        let ymin = ys.fold(f64::INFINITY, f64::min).min(ymax) * 0.95;
        let mut chart = ChartBuilder::on(&area)
            .caption(
                if batch {
                    "RMSE per K-SVD iteration"
                } else {
                    "RMSE against signals seen"
                },
                text_style(16),
            )
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(64)
            .build_cartesian_2d(0.0..xmax, ymin.min(ymax * 0.99)..ymax)
            .map_err(|e| draw_err(&path, e))?;
        chart
            .configure_mesh()
            .x_desc(if batch { "iteration" } else { "signals seen" })
            .y_desc("RMSE")
            .label_style(text_style(12))
            .axis_desc_style(text_style(13))
            .draw()
            .map_err(|e| draw_err(&path, e))?;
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
        let c1 = viridis(0.3);
        let c2 = viridis(0.85);
        chart
            .draw_series(LineSeries::new(train_pts, c1.stroke_width(2)))
            .map_err(|e| draw_err(&path, e))?
            .label(if batch {
                "training RMSE"
            } else {
                "batch RMSE (before its update)"
            })
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], c1.stroke_width(2)));
        chart
            .draw_series(LineSeries::new(held.clone(), c2.stroke_width(2)))
            .map_err(|e| draw_err(&path, e))?
            .label("held-out RMSE")
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], c2.stroke_width(2)));
        chart
            .draw_series(held.iter().map(|&p| Circle::new(p, 3, c2.filled())))
            .map_err(|e| draw_err(&path, e))?;
        chart
            .configure_series_labels()
            .label_font(text_style(12))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()
            .map_err(|e| draw_err(&path, e))?;
    }
    c.save(&path)?;
    files.push("convergence.png".to_string());

    // report.md
    let last = metrics.last();
    let held_last = metrics.iter().rev().find(|m| m.heldout_rmse.is_finite());
    // The K×K Gram only for dictionaries where it is cheap; the table says so otherwise.
    let coh = (k <= MAX_COHERENCE_ATOMS).then(|| {
        crate::dict::omp::Dictionary::new(n, k, d.clone())
            .max_coherence()
            .0
    });
    let used = usage.iter().filter(|&&u| u > 0).count();
    let mut md = String::new();
    md.push_str(&format!("# Dictionary report: {}\n\n", model.display()));
    md.push_str("| figure | value |\n|---|---|\n");
    let mut row = |a: &str, b: String| md.push_str(&format!("| {a} | {b} |\n"));
    row("atoms K × dimension n", format!("{k} × {n}"));
    row(
        "grid",
        grid.map_or("none (profiles)".into(), |g| format!("{g} × {g}")),
    );
    if let Some(t) = &train {
        row("algorithm", t.params.algorithm.clone());
        row("sparsity s", t.params.sparsity.to_string());
        row(
            "inputs",
            t.params
                .inputs
                .iter()
                .map(|i| i.name.clone())
                .collect::<Vec<_>>()
                .join(", "),
        );
        row("complete", t.complete.to_string());
    }
    row("steps", last.map_or("0".into(), |m| m.step.to_string()));
    row(
        "signals coded",
        last.map_or("0".into(), |m| m.seen.to_string()),
    );
    row(
        "last batch RMSE",
        last.map_or("–".into(), |m| format!("{:.6}", m.batch_rmse)),
    );
    row(
        "last held-out RMSE",
        held_last.map_or("–".into(), |m| format!("{:.6}", m.heldout_rmse)),
    );
    row(
        "top 4 singular values",
        sv.iter()
            .take(4)
            .map(|s| format!("{:.4}", s.0))
            .collect::<Vec<_>>()
            .join(", "),
    );
    row(
        "max coherence \\|⟨dᵢ, dⱼ⟩\\|",
        coh.map_or(format!("not computed (K > {MAX_COHERENCE_ATOMS})"), |c| {
            format!("{c:.4}")
        }),
    );
    row("atoms used in the last pass", format!("{used} of {k}"));
    md.push_str("\n## Atoms, most used first (Fig. 4)\n\n![atoms](atoms.png)\n");
    md.push_str("\n## Singular values (Fig. 6, 7)\n\n![singular values](singular_values.png)\n");
    md.push_str("\n## Principal atoms (Fig. 6, 7)\n\n![principal atoms](principal_atoms.png)\n");
    md.push_str("\n## Convergence (Fig. 3)\n\n![convergence](convergence.png)\n");
    let path = out.join("report.md");
    let file = AtomicFile::create(&path)?;
    let mut hdl = file.handle()?;
    hdl.write_all(md.as_bytes())
        .map_err(|e| Error::io(file.temp_path(), "cannot write", e))?;
    drop(hdl);
    file.commit()?;
    files.push("report.md".to_string());
    Ok(ReportSummary {
        out,
        files,
        atoms: k,
        dim: n,
        grid,
        singular_values: sv.iter().take(top_n).map(|s| s.0).collect(),
    })
}

/// The singular values of D (K × n), largest first (with their rank index), and the right
/// singular vectors of the largest 4, from the eigen-decomposition of the smaller Gram
/// matrix (D Dᵀ or Dᵀ D), so a long dimension or many atoms cost min(K, n)² memory.
#[allow(clippy::type_complexity)]
fn singular(
    d: &[f32],
    k: usize,
    n: usize,
    path: &Path,
) -> Result<(Vec<(f64, usize)>, Vec<Vec<f32>>)> {
    let m = k.min(n);
    if m > 8192 {
        return Err(Error::malformed(
            path,
            Location::File,
            format!("{k} × {n}: too large for the singular-value plots (min(K, n) ≤ 8192)"),
        ));
    }
    let at = |i: usize, j: usize| d[i * n + j] as f64;
    let gram = if k <= n {
        nalgebra::DMatrix::from_fn(k, k, |a, b| {
            (0..n).map(|j| at(a, j) * at(b, j)).sum::<f64>()
        })
    } else {
        nalgebra::DMatrix::from_fn(n, n, |a, b| {
            (0..k).map(|i| at(i, a) * at(i, b)).sum::<f64>()
        })
    };
    let eig = gram.symmetric_eigen();
    let mut sv: Vec<(f64, usize)> = eig
        .eigenvalues
        .iter()
        .map(|&l| l.max(0.0).sqrt())
        .zip(0..)
        .collect();
    sv.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
    let top = sv.first().map_or(0.0, |p| p.0);
    let mut right = Vec::new();
    for &(s, idx) in sv.iter().take(4) {
        let col = eig.eigenvectors.column(idx);
        let v: Vec<f32> = if k <= n {
            // v = Dᵀ u / σ.
            (0..n)
                // A zero singular value (a rank-deficient dictionary) has no direction.
                .map(|j| {
                    if s <= 1e-9 * top {
                        0.0
                    } else {
                        (0..k).map(|i| at(i, j) * col[i]).sum::<f64>() / s
                    }
                })
                .map(|x| x as f32)
                .collect()
        } else {
            col.iter().map(|&x| x as f32).collect()
        };
        right.push(v);
    }
    Ok((sv, right))
}

/// Usage per atom and `patchdict.grid` from `dictionary.parquet` (usage all 1 when the file
/// is absent, as for a dictionary written by other tools).
fn read_parquet_side(model: &Path, k: usize) -> Result<(Vec<u64>, Option<usize>)> {
    let path = model.join("dictionary.parquet");
    if !path.exists() {
        return Ok((vec![1; k], None));
    }
    let f = std::fs::File::open(&path).map_err(|e| Error::io(&path, "cannot open", e))?;
    let bad = |what: String| Error::malformed(&path, Location::File, what);
    let builder = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(f)
        .map_err(|e| bad(format!("not a readable Parquet file: {e}")))?;
    let grid = builder
        .metadata()
        .file_metadata()
        .key_value_metadata()
        .and_then(|kv| kv.iter().find(|x| x.key == "patchdict.grid"))
        .and_then(|x| x.value.as_deref())
        .and_then(|v| v.parse::<usize>().ok());
    let reader = builder
        .build()
        .map_err(|e| bad(format!("cannot read: {e}")))?;
    let mut usage = Vec::with_capacity(k);
    for b in reader {
        let b = b.map_err(|e| bad(format!("cannot decode: {e}")))?;
        let col = b
            .column_by_name("usage")
            .and_then(|c| c.as_any().downcast_ref::<arrow_array::UInt64Array>())
            .ok_or_else(|| bad("no u64 `usage` column".into()))?;
        usage.extend(col.values().iter().copied());
    }
    if usage.len() != k {
        return Err(bad(format!(
            "{} usage rows for the {k} atoms of dictionary.npy",
            usage.len()
        )));
    }
    Ok((usage, grid))
}

struct MetricRow {
    step: u64,
    seen: u64,
    batch_rmse: f64,
    heldout_rmse: f64,
}

fn read_metrics(model: &Path) -> Result<Vec<MetricRow>> {
    let path = model.join("metrics.csv");
    let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, "cannot read", e))?;
    let mut out = Vec::new();
    let mut lines = text.lines();
    let header = lines.next().unwrap_or_default();
    if !header.starts_with("step,epoch,signals_seen,batch_rmse,heldout_rmse") {
        return Err(Error::malformed(
            &path,
            Location::Line(1),
            "not a patchdict metrics.csv header",
        ));
    }
    for (i, line) in lines.enumerate() {
        let f: Vec<&str> = line.split(',').collect();
        let num = |j: usize| -> Option<f64> {
            f.get(j).and_then(|v| {
                if v.is_empty() {
                    Some(f64::NAN)
                } else {
                    v.parse().ok()
                }
            })
        };
        let (Some(step), Some(seen), Some(b), Some(h)) = (num(0), num(2), num(3), num(4)) else {
            return Err(Error::malformed(
                &path,
                Location::Line(i as u64 + 2),
                "expected numbers in step, signals_seen, batch_rmse, heldout_rmse",
            ));
        };
        out.push(MetricRow {
            step: step as u64,
            seen: seen as u64,
            batch_rmse: b,
            heldout_rmse: h,
        });
    }
    Ok(out)
}
