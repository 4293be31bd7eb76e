//! `patches.png`: a few sample patches, each shown three ways (the signals issue): its
//! support points in the patch's local frame coloured by height, the surface fitted to them
//! (the row's coefficients, rendered over the disc), and the surface of its s-atom code.
//! Side by side they show what a signal is and what the dictionary keeps of it.
//!
//! The samples come from the model's first training shard: its unrotated rows with the
//! smallest hashes of `patch_id` ([`CANDIDATES`] of them), ordered by the size of their
//! surface `‖Φx‖` and taken at evenly spaced quantiles, so the picture runs from the
//! flattest sampled patch to the most curved rather than showing eight planes. The support
//! points are read back from the tiles the patch stage recorded in its `_manifest.json`
//! (`tiles_dir`), or the folder `--tiles` names; without either the points panel says so.

use super::canvas::{draw_err, text_style, viridis, Canvas};
use super::charts::{colour_bar, draw_signal, Look};
use super::model::Model;
use crate::dict::omp::{self, Codes, Dictionary};
use crate::dict::surface::{SurfaceError, SurfaceNorm};
use crate::error::{Error, Location, Result};
use crate::hash::mix64;
use crate::patches::basis::Basis;
use crate::patches::extract::tangents;
use crate::patches::PatchManifest;
use crate::tiles::format::TileFile;
use arrow_array::{Array, FixedSizeListArray, Float32Array, Float64Array, Int32Array, UInt64Array};
use nalgebra::Vector3;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::arrow::ProjectionMask;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

/// Sample patches drawn.
pub(super) const SAMPLES: usize = 8;
/// Rows (smallest `patch_id` hashes) the samples are chosen among.
const CANDIDATES: usize = 256;
/// Where in the candidates' order by surface size the samples are taken.
const QUANTILES: [f64; SAMPLES] = [0.1, 0.3, 0.5, 0.7, 0.85, 0.93, 0.97, 0.995];
/// Samples drawn side by side in one row of the picture.
const PER_ROW: usize = 2;
/// Support points drawn per patch, at most (the first by distance to the seed).
const MAX_POINTS: usize = 4096;
/// Pixels per panel.
const CELL: i32 = 150;

/// One sample patch.
pub(super) struct Sample {
    patch_id: u64,
    tile: [i32; 3],
    center: [f64; 3],
    normal: [f64; 3],
    radius: f64,
    support_points: u32,
    fit_rmse_r: f32,
    coeffs: Vec<f32>,
    /// The code's reconstruction.
    code: Vec<f32>,
    /// The code's relative surface error.
    code_error: f64,
    /// Support points `(u/R, v/R, h)` in the local frame (h in input units), the nearest
    /// [`MAX_POINTS`] to the seed, or why none could be read.
    points: std::result::Result<Vec<[f64; 3]>, String>,
    /// Points found within R of the seed in the tile (before the cap).
    found: Option<u64>,
}

/// What `report --json` says of one sample of `patches.png`.
#[derive(Debug, Clone, serde::Serialize)]
pub struct SampleSummary {
    /// The row's `patch_id`.
    pub patch_id: u64,
    /// The row's `support_points`.
    pub support_points: u32,
    /// The points the report found within R of the seed in the tiles (equal to
    /// `support_points` for `--support ball` when the tiles are the ones the patches were
    /// cut from); `null` when they could not be read.
    pub points_found: Option<u64>,
    /// The relative surface error of its code.
    pub code_error: f64,
}

impl Sample {
    /// Its summary.
    pub(super) fn summary(&self) -> SampleSummary {
        SampleSummary {
            patch_id: self.patch_id,
            support_points: self.support_points,
            points_found: self.found,
            code_error: self.code_error,
        }
    }
}

/// The columns read from a shard.
const COLUMNS: &[&str] = &[
    "patch_id",
    "tile_x",
    "tile_y",
    "tile_z",
    "center_x",
    "center_y",
    "center_z",
    "normal_x",
    "normal_y",
    "normal_z",
    "radius",
    "rotation_deg",
    "support_points",
    "fit_rmse_r",
    "coeffs",
];

fn column<'a, T: 'static>(
    path: &Path,
    batch: &'a arrow_array::RecordBatch,
    name: &str,
) -> Result<&'a T> {
    batch
        .column_by_name(name)
        .and_then(|c| c.as_any().downcast_ref::<T>())
        .ok_or_else(|| {
            Error::malformed(
                path,
                Location::File,
                format!("column `{name}` is missing or not of the patch stage's type"),
            )
        })
}

/// The model's first training shard, when train.json names one that still exists. Its
/// paths are as `train` was given them: a relative one is tried from the current folder,
/// then from each folder above the model's (where `patchdict run` trained from).
fn first_shard(m: &Model, model: &Path) -> Option<PathBuf> {
    let t = m.train.as_ref()?;
    let input = PathBuf::from(&t.params.inputs.first()?.path);
    if input.is_absolute() || input.is_file() {
        return input.is_file().then_some(input);
    }
    let model = std::fs::canonicalize(model).ok()?;
    model
        .ancestors()
        .skip(1)
        .map(|a| a.join(&input))
        .find(|p| p.is_file())
}

/// Picks the samples from the model's first training shard and reads their support points;
/// `None` when the model has no shard to read or no basis to render.
pub(super) fn pick(m: &Model, model: &Path, tiles: Option<&Path>) -> Result<Option<Vec<Sample>>> {
    let (Some(basis), Some(shard), Some(t)) = (&m.basis, first_shard(m, model), &m.train) else {
        return Ok(None);
    };
    let n = m.n;
    let norm = SurfaceNorm::new(basis.grid(), basis.width())
        .ok_or_else(|| Error::Internal("the model's basis has no surface norm".into()))?;
    let mut cands = candidates(&shard, n)?;
    if cands.is_empty() {
        return Ok(None);
    }
    // By surface size, then sampled at evenly spaced quantiles.
    let mut sized: Vec<(f64, Sample)> = cands
        .drain(..)
        .map(|c| (norm.norm2(&c.coeffs), c))
        .collect();
    sized.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.patch_id.cmp(&b.1.patch_id)));
    // Quantiles weighted towards the top: most patches of a scan are nearly flat, and the
    // shapes worth seeing (edges, steps, bowls) are in the upper tail.
    let picks: Vec<usize> = if sized.len() <= SAMPLES {
        (0..sized.len()).collect()
    } else {
        QUANTILES
            .iter()
            .map(|q| ((q * sized.len() as f64) as usize).min(sized.len() - 1))
            .collect()
    };
    let mut samples: Vec<Sample> = sized
        .into_iter()
        .enumerate()
        .filter(|(i, _)| picks.contains(i))
        .map(|(_, (_, s))| s)
        .collect();
    // Codes with the model's s atoms.
    let dict = Dictionary::new(n, m.k, m.d.clone());
    let x: Vec<f32> = samples
        .iter()
        .flat_map(|s| s.coeffs.iter().copied())
        .collect();
    let mut codes = Codes::default();
    omp::encode(&dict, &x, t.params.sparsity, &mut codes);
    for (i, s) in samples.iter_mut().enumerate() {
        let mut code = vec![0f32; n];
        let (ids, values) = codes.get(i);
        for (&a, &v) in ids.iter().zip(values) {
            for (o, &d) in code
                .iter_mut()
                .zip(&m.d[a as usize * n..(a as usize + 1) * n])
            {
                *o += v * d;
            }
        }
        let mut e = SurfaceError::default();
        let hat: Vec<f64> = code.iter().map(|&v| f64::from(v)).collect();
        norm.add(&s.coeffs, &hat, &mut e);
        s.code = code;
        s.code_error = e.relative();
    }
    let tiles_dir = match tiles {
        Some(t) => Some(t.to_path_buf()),
        None => recorded_tiles(&shard),
    };
    // The tiles manifest once for every sample.
    let tiling = match &tiles_dir {
        Some(dir) => {
            let mpath = dir.join("manifest.json");
            crate::tiles::manifest::Manifest::read(&mpath)
                .map(|tm| (dir.as_path(), mpath, tm))
                .map_err(|e| e.to_string())
        }
        None => Err("no tiles folder recorded (pass --tiles)".into()),
    };
    for s in &mut samples {
        s.points = match &tiling {
            Ok((dir, mpath, tm)) => support(dir, mpath, tm, s).map(|(found, p)| {
                s.found = Some(found);
                p
            }),
            Err(why) => Err(why.clone()),
        };
    }
    Ok(Some(samples))
}

/// The tiles folder the patch stage recorded beside `shard`.
fn recorded_tiles(shard: &Path) -> Option<PathBuf> {
    let m: PatchManifest =
        crate::io::read_json(&shard.parent()?.join(crate::patches::manifest::MANIFEST)).ok()?;
    // Relative to the patch folder (`Path::join` keeps an absolute one as it is).
    (!m.tiles_dir.is_empty()).then(|| shard.parent().unwrap_or(Path::new(".")).join(m.tiles_dir))
}

/// The shard's unrotated rows with the [`CANDIDATES`] smallest `mix64(patch_id)`, read a
/// batch at a time.
fn candidates(path: &Path, n: usize) -> Result<Vec<Sample>> {
    let file = std::fs::File::open(path).map_err(|e| Error::io(path, "cannot open", e))?;
    let pq = |e: parquet::errors::ParquetError| Error::parquet(path, e);
    let builder = ParquetRecordBatchReaderBuilder::try_new(file).map_err(pq)?;
    let schema = builder.parquet_schema();
    let roots: Vec<usize> = COLUMNS
        .iter()
        .map(|c| {
            schema
                .root_schema()
                .get_fields()
                .iter()
                .position(|f| f.name() == *c)
                .ok_or_else(|| {
                    Error::malformed(path, Location::File, format!("has no `{c}` column"))
                })
        })
        .collect::<Result<_>>()?;
    let mask = ProjectionMask::roots(schema, roots);
    let reader = builder
        .with_projection(mask)
        .with_batch_size(4096)
        .build()
        .map_err(pq)?;
    let mut best: Vec<(u64, Sample)> = Vec::new();
    for batch in reader {
        let b = batch.map_err(|e| Error::parquet(path, e))?;
        let id = column::<UInt64Array>(path, &b, "patch_id")?;
        let f64c = |name| column::<Float64Array>(path, &b, name);
        let f32c = |name| column::<Float32Array>(path, &b, name);
        let i32c = |name| column::<Int32Array>(path, &b, name);
        let (cx, cy, cz) = (f64c("center_x")?, f64c("center_y")?, f64c("center_z")?);
        let (nx, ny, nz) = (f32c("normal_x")?, f32c("normal_y")?, f32c("normal_z")?);
        let (tx, ty, tz) = (i32c("tile_x")?, i32c("tile_y")?, i32c("tile_z")?);
        let (radius, rot, rmse) = (f32c("radius")?, f32c("rotation_deg")?, f32c("fit_rmse_r")?);
        let support = column::<arrow_array::UInt32Array>(path, &b, "support_points")?;
        let coeffs = column::<FixedSizeListArray>(path, &b, "coeffs")?;
        if coeffs.value_length() as usize != n {
            return Err(Error::malformed(
                path,
                Location::File,
                format!(
                    "coeffs has {} values a row, the dictionary's atoms {n}",
                    coeffs.value_length()
                ),
            ));
        }
        let values = coeffs
            .values()
            .as_any()
            .downcast_ref::<Float32Array>()
            .ok_or_else(|| Error::malformed(path, Location::File, "coeffs is not float32"))?;
        for i in 0..b.num_rows() {
            if rot.value(i) != 0.0 {
                continue;
            }
            let h = mix64(id.value(i));
            if best.len() == CANDIDATES && best.last().is_some_and(|l| l.0 <= h) {
                continue;
            }
            let start = coeffs.value_offset_at(i);
            let s = Sample {
                patch_id: id.value(i),
                tile: [tx.value(i), ty.value(i), tz.value(i)],
                center: [cx.value(i), cy.value(i), cz.value(i)],
                normal: [nx.value(i), ny.value(i), nz.value(i)].map(f64::from),
                radius: f64::from(radius.value(i)),
                support_points: support.value(i),
                fit_rmse_r: rmse.value(i),
                coeffs: values.values()[start..start + n].to_vec(),
                code: Vec::new(),
                code_error: f64::NAN,
                points: Ok(Vec::new()),
                found: None,
            };
            let at = best.partition_point(|b| b.0 < h);
            best.insert(at, (h, s));
            best.truncate(CANDIDATES);
        }
    }
    Ok(best.into_iter().map(|(_, s)| s).collect())
}

/// The sample's support: every point of its tile (core and halo) within R of the seed, in
/// the local frame (the tangents the patch stage uses, from the recorded normal).
fn support(
    tiles: &Path,
    mpath: &Path,
    tm: &crate::tiles::manifest::Manifest,
    s: &Sample,
) -> std::result::Result<(u64, Vec<[f64; 3]>), String> {
    let entry = tm
        .tiles
        .iter()
        .find(|t| {
            t.key
                .iter()
                .zip(s.tile)
                .all(|(&k, want)| k == i64::from(want))
        })
        .ok_or_else(|| format!("{} has no tile {:?}", mpath.display(), s.tile))?;
    let tile = TileFile::open(&tiles.join(&entry.file)).map_err(|e| e.to_string())?;
    let n = Vector3::from(s.normal).normalize();
    let (t1, t2) = tangents(&n);
    let c = Vector3::from(s.center);
    let r2 = s.radius * s.radius;
    let mut pts: Vec<(f64, [f64; 3])> = Vec::new();
    for i in 0..tile.len() {
        let d = Vector3::from(tile.point(i)) - c;
        let d2 = d.norm_squared();
        if d2 <= r2 {
            pts.push((
                d2,
                [d.dot(&t1) / s.radius, d.dot(&t2) / s.radius, d.dot(&n)],
            ));
        }
    }
    let found = pts.len() as u64;
    pts.sort_by(|a, b| a.0.total_cmp(&b.0));
    pts.truncate(MAX_POINTS);
    Ok((found, pts.into_iter().map(|p| p.1).collect()))
}

/// Draws `patches.png`: the samples [`PER_ROW`] to a row, each as its three panels on one
/// height scale with a colour bar in input units.
pub(super) fn draw(path: &Path, samples: &[Sample], basis: &Basis, sparsity: usize) -> Result<()> {
    let block_w = 3 * (CELL + 12) + 84;
    let row_h = CELL + 40;
    let rows = samples.len().div_ceil(PER_ROW) as i32;
    let width = 16 + PER_ROW as i32 * block_w;
    let height = 64 + rows * row_h;
    let mut c = Canvas::new(width as u32, height as u32);
    {
        let area = c.area();
        let look = Look::Surface(basis);
        let title = format!(
            "Sample patches, seen along the normal over the disc of radius R: support points \
             coloured by height, the fitted surface, its {sparsity}-atom code"
        );
        area.draw(&Text::new(title, (16, 10), text_style(14)))
            .map_err(|e| draw_err(path, e))?;
        for k in 0..PER_ROW as i32 {
            for (j, head) in ["support points", "fitted surface", "code"]
                .iter()
                .enumerate()
            {
                let x = 16 + k * block_w + j as i32 * (CELL + 12);
                area.draw(&Text::new(*head, (x, 36), text_style(12)))
                    .map_err(|e| draw_err(path, e))?;
            }
        }
        for (r, s) in samples.iter().enumerate() {
            let x0 = 16 + (r % PER_ROW) as i32 * block_w;
            let y0 = 56 + (r / PER_ROW) as i32 * row_h;
            // One symmetric scale per sample: the largest height over its three panels.
            let mut scale = 1e-12f64;
            for v in [&s.coeffs, &s.code] {
                scale = basis
                    .render(v, 48)
                    .iter()
                    .filter(|x| x.is_finite())
                    .fold(scale, |m, x| m.max(x.abs()));
            }
            if let Ok(p) = &s.points {
                scale = p.iter().fold(scale, |m, q| m.max(q[2].abs()));
            }
            let x = |k: i32| x0 + k * (CELL + 12);
            draw_points(&area, x(0), y0, &s.points, scale).map_err(|e| draw_err(path, e))?;
            draw_signal(&area, x(1), y0, CELL, &s.coeffs, &look, Some(scale))
                .map_err(|e| draw_err(path, e))?;
            draw_signal(&area, x(2), y0, CELL, &s.code, &look, Some(scale))
                .map_err(|e| draw_err(path, e))?;
            colour_bar(&area, x(3), y0, CELL, scale).map_err(|e| draw_err(path, e))?;
            let label = format!(
                "R {:.3}: {} points, fit RMSE {:.3} R, code error {:.2}",
                s.radius, s.support_points, s.fit_rmse_r, s.code_error
            );
            area.draw(&Text::new(label, (x(0), y0 + CELL + 6), text_style(12)))
                .map_err(|e| draw_err(path, e))?;
            if let Err(why) = &s.points {
                area.draw(&Text::new(
                    why.clone(),
                    (x(0) + 4, y0 + CELL / 2),
                    text_style(10),
                ))
                .map_err(|e| draw_err(path, e))?;
            }
        }
    }
    c.save(path)
}

/// The support points seen from above over the unit disc, on the scale ±`scale`.
fn draw_points<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    x0: i32,
    y0: i32,
    points: &std::result::Result<Vec<[f64; 3]>, String>,
    scale: f64,
) -> std::result::Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let half = f64::from(CELL) / 2.0;
    let (cx, cy) = (f64::from(x0) + half, f64::from(y0) + half);
    area.draw(&Rectangle::new(
        [(x0, y0), (x0 + CELL, y0 + CELL)],
        RGBColor(250, 250, 250).filled(),
    ))?;
    area.draw(&Circle::new(
        (cx as i32, cy as i32),
        half as i32,
        RGBColor(170, 170, 170),
    ))?;
    if let Ok(points) = points {
        let dot = if points.len() > 600 { 1 } else { 2 };
        for p in points {
            let t = 0.5 + p[2] / (2.0 * scale);
            let (px, py) = (cx + p[0] * half, cy - p[1] * half);
            area.draw(&Circle::new(
                (px as i32, py as i32),
                dot,
                viridis(t).filled(),
            ))?;
        }
    }
    Ok(())
}
