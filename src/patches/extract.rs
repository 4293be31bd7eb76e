//! One tile's patches (paper §II.A–B): normals, seeds, nearest-seed assignment, local
//! frames, height fields and their RBF signals. Everything here is a pure function of the
//! tile's points, so the bytes do not depend on the thread count; given a wide enough halo
//! the same patches come out of any tiling, equal to rounding (sums over a patch's points
//! run in tile order, which differs between tilings: ~1e-16 relative).

use super::fit::{Fit, Fitter, Prior};
use super::grid::CellGrid;
use super::knn::LazyTree;
use super::params::Support;
use crate::error::{Error, Location, Result};
use crate::params::ParamError;
use crate::tiles::format::TileFile;
use kiddo::ImmutableKdTree;
use nalgebra::{Matrix3, Vector3};

use rayon::prelude::*;
use std::hash::Hasher;
use std::num::NonZeroUsize;
use std::path::Path;
use std::sync::Arc;

pub use super::params::{NormalSource, SEED_ROUNDS};

/// How normals are oriented.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Orient {
    /// Towards +z.
    Up,
    /// Away from a point (the input's centroid).
    Outward([f64; 3]),
    /// Towards a point.
    Viewpoint([f64; 3]),
}

/// Per-run parameters of the patch stage.
#[derive(Debug, Clone)]
pub struct Params {
    /// Patch radius R.
    pub radius: f64,
    /// Seed spacing S.
    pub spacing: f64,
    /// Neighbours for PCA normals.
    pub knn: usize,
    /// Normal source.
    pub normals: NormalSource,
    /// Orientation of PCA normals.
    pub orient: Orient,
    /// The basis (W in units of R) and its thin-plate prior, computed once per run.
    pub prior: Arc<Prior>,
    /// Which points each fit uses.
    pub support: Support,
    /// Patches with fewer support points are not written.
    pub min_points: usize,
    /// Thin-plate weight κ.
    pub smoothness: f64,
    /// Ridge λ.
    pub lambda: f64,
    /// Rotated copies per patch.
    pub rotations: usize,
    /// Tiled axes (2 or 3), for the halo-edge count.
    pub dims: usize,
    /// The tiles' halo width.
    pub halo: f64,
}

/// One output row: a patch or one rotated copy.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    /// Stable id: a hash of the seed's coordinates and the rotation.
    pub patch_id: u64,
    /// The seed's global input index (maps to an input through the tiles manifest).
    pub source: u64,
    /// The tile's key.
    pub tile: [i64; 3],
    /// The seed.
    pub center: [f64; 3],
    /// The frame normal.
    pub normal: [f32; 3],
    /// Rotation about the normal, degrees.
    pub rotation_deg: f32,
    /// Points in the patch (those whose nearest seed it is).
    pub point_count: u32,
    /// Points the surface was fitted from (the ball within R, or the patch's own).
    pub support_points: u32,
    /// The fit.
    pub fit: Fit,
}

/// What one tile gave (its rows went to `emit`).
#[derive(Debug, Clone, Default)]
pub struct TileResult {
    /// Rows emitted.
    pub rows: u64,
    /// Points in the tile (core and halo).
    pub points: u64,
    /// Core seeds.
    pub patches: u64,
    /// Core seeds not written: their support has fewer than `min_points` points.
    pub few_points: u64,
    /// How many core seeds had each support size (sizes above
    /// [`SUPPORT_SIZES_CAP`](super::manifest::SUPPORT_SIZES_CAP) count as the cap).
    pub support_sizes: std::collections::BTreeMap<u32, u64>,
    /// Core points whose k-neighbourhood reaches past the halo (its normal may be wrong).
    pub normals_at_halo_edge: u64,
    /// Points no seed lies within R of.
    pub unassigned: u64,
    /// Normals estimated by PCA (the rest came from the input).
    pub normals_estimated: u64,
    /// Seconds spent per phase: normals, seeds, assignment, frames and fits.
    pub seconds: [f64; 4],
}

/// Core seeds fitted per batch handed to `emit`, at most: bounds the rows held at once.
pub const SEEDS_PER_BATCH: usize = 2048;
/// Bytes of rows in one batch, at most (fewer seeds a batch for large G or many
/// rotations).
pub const BATCH_BYTES: usize = 16 << 20;

/// Processes one tile, handing its rows to `emit` in order (seed order, rotations
/// innermost), in batches of at most [`SEEDS_PER_BATCH`] patches and [`BATCH_BYTES`]. `min`/`max` are its core box
/// from the tiles manifest.
pub fn process(
    path: &Path,
    tile: TileFile,
    key: [i64; 3],
    min: &[f64],
    max: &[f64],
    p: &Params,
    emit: &mut dyn FnMut(Vec<Row>) -> Result<()>,
) -> Result<TileResult> {
    let n = tile.len();
    let core = tile.header().core as usize;
    let (points, sources) = load(path, &tile)?;
    if n == 0 || core == 0 {
        return Ok(TileResult::default());
    }
    let tree = LazyTree::new(&points);
    let clock = std::time::Instant::now();
    let (normals, at_edge, estimated) =
        normals(path, &tile, &points, &sources, &tree, core, min, max, p)?;
    // Everything needed is copied out: unmap, so its pages leave the resident set.
    drop(tile);
    let t_normals = clock.elapsed().as_secs_f64();
    let seeds = seeds(&points, &sources, p.spacing);
    let t_seeds = clock.elapsed().as_secs_f64() - t_normals;
    let mut result = TileResult {
        points: n as u64,
        normals_at_halo_edge: at_edge,
        normals_estimated: estimated,
        seconds: [t_normals, t_seeds, 0.0, 0.0],
        ..Default::default()
    };
    if seeds.is_empty() {
        result.unassigned = n as u64;
        return Ok(result);
    }
    let seed_pts: Vec<[f64; 3]> = seeds.iter().map(|&s| points[s]).collect();
    let r2 = p.radius * p.radius;
    // Cells a hair wider than R: every point within R of a point lies in its cell's
    // 3×3×3 block even when `floor((p − o)/cell)` rounds at a cell edge. The seeds go on
    // the same cells, so a cell's block of seeds is found by the same keys.
    let near = CellGrid::new(&points, p.radius * (1.0 + 1e-6));
    let seed_grid = near.same_cells(&seed_pts);
    // The points in that grid's cell order, for the scans below (28 bytes a point, and 8
    // more for the balls' sources further down, while the normals' structures are gone:
    // within the stage's per-point budget): a cell is then one contiguous run, not a
    // gather from the tile's order.
    let (index, cell_order) = (near.indices(), near.in_cell_order(&points));
    // Nearest seed within R for every point (§II.A: "the sampled points are included in
    // the nearest bounding sphere"); ties go to the seed with the smaller source index.
    let owner = nearest_seed(
        &near,
        &seed_grid,
        &cell_order,
        &index,
        &seed_pts,
        |s| sources[seeds[s]],
        r2,
    );
    result.unassigned = owner.iter().filter(|&&o| o == u32::MAX).count() as u64;
    result.seconds[2] = clock.elapsed().as_secs_f64() - t_normals - t_seeds;
    let mut members: Vec<Vec<u32>> = vec![Vec::new(); seeds.len()];
    for (i, &o) in owner.iter().enumerate() {
        if o != u32::MAX {
            members[o as usize].push(i as u32);
        }
    }
    drop(owner);
    // Core seeds in source order: the row order does not depend on the tiling.
    let mut core_seeds: Vec<usize> = (0..seeds.len()).filter(|&s| seeds[s] < core).collect();
    core_seeds.sort_by_key(|&s| sources[seeds[s]]);
    result.patches = core_seeds.len() as u64;
    let row_bytes = p.prior.basis().len() * 4 + 128;
    let per_batch = (BATCH_BYTES / (row_bytes * p.rotations)).clamp(1, SEEDS_PER_BATCH);
    // Each support is found by the task that fits it, right before the fit reads its
    // points: no separate pass over the batch (a barrier and a list a seed), and the
    // points are still in cache.
    let cell_sources = match p.support {
        Support::Cell => Vec::new(),
        Support::Ball => near.in_cell_order(&sources),
    };
    for batch in core_seeds.chunks(per_batch) {
        let fitted: Vec<(usize, Option<Vec<Row>>)> = (0..batch.len())
            .into_par_iter()
            .map_init(
                || {
                    let fitter = Fitter::new(p.prior.clone(), p.radius, p.lambda, p.smoothness);
                    (fitter, Vec::new(), Vec::new())
                },
                |(fitter, pairs, found), x| {
                    let s = batch[x];
                    let support: &[u32] = match p.support {
                        Support::Cell => &members[s],
                        Support::Ball => {
                            let centre = &points[seeds[s]];
                            let at = (&cell_order[..], &index[..], &cell_sources[..]);
                            ball(&near, at, centre, r2, pairs, found);
                            found
                        }
                    };
                    if support.len() < p.min_points {
                        return (support.len(), None);
                    }
                    (
                        support.len(),
                        Some(patch(
                            fitter,
                            &points,
                            &normals,
                            &members[s],
                            support,
                            seeds[s],
                            sources[seeds[s]],
                            key,
                            p,
                        )),
                    )
                },
            )
            .collect();
        let mut kept = Vec::with_capacity(fitted.len() * p.rotations);
        for (size, r) in fitted {
            let size = (size as u32).min(super::manifest::SUPPORT_SIZES_CAP);
            *result.support_sizes.entry(size).or_insert(0) += 1;
            match r {
                Some(r) => kept.extend(r),
                None => result.few_points += 1,
            }
        }
        let rows = kept;
        result.rows += rows.len() as u64;
        emit(rows)?;
    }
    result.seconds[3] = clock.elapsed().as_secs_f64() - result.seconds[..3].iter().sum::<f64>();
    Ok(result)
}

/// A tile's points and their source indices, copied out of the map (core first), refusing
/// a non-finite coordinate.
pub(super) fn load(path: &Path, tile: &TileFile) -> Result<(Vec<[f64; 3]>, Vec<u64>)> {
    let n = tile.len();
    let points: Vec<[f64; 3]> = (0..n).map(|i| tile.point(i)).collect();
    let sources: Vec<u64> = (0..n).map(|i| tile.source(i)).collect();
    if let Some(i) = points.iter().position(|p| !p.iter().all(|v| v.is_finite())) {
        return Err(Error::malformed(
            path,
            Location::Record {
                what: "point",
                index: i as u64,
            },
            "has a NaN or infinite coordinate (patchdict tile never writes one: the file was altered)",
        ));
    }
    Ok((points, sources))
}

/// The k-d tree of a tile's points.
pub(super) fn index(path: &Path, points: &[[f64; 3]]) -> Result<ImmutableKdTree<f64, 3>> {
    ImmutableKdTree::new_from_slice(points).map_err(|e| {
        Error::malformed(
            path,
            Location::File,
            format!("cannot index the tile's points: {e:?}"),
        )
    })
}

/// Every point within R of `centre` (the bounding sphere, §II.A), in source order so that
/// the fit's sums, and so its bits, do not depend on the tiling: into `found`, the points
/// within `r2` (squared) of `centre`. A scan of the block of `centre`'s cell in `at`, the
/// tile's points as `near` orders them, with the map from a position back to the point and
/// the sources in the same order: the sort by source reads them in sequence, not one
/// cache miss a comparison. `pairs` is scratch.
fn ball(
    near: &CellGrid,
    at: (&[[f64; 3]], &[u32], &[u64]),
    centre: &[f64; 3],
    r2: f64,
    pairs: &mut Vec<(u64, u32)>,
    found: &mut Vec<u32>,
) {
    let (cell_order, index, cell_sources) = at;
    pairs.clear();
    near.block_ranges(near.cell_of(centre), |s, e| {
        for ((p, &i), &src) in cell_order[s..e]
            .iter()
            .zip(&index[s..e])
            .zip(&cell_sources[s..e])
        {
            if dist2(p, centre) <= r2 {
                pairs.push((src, i));
            }
        }
    });
    // Sources are unique, so the order is total.
    pairs.sort_unstable();
    found.clear();
    found.extend(pairs.iter().map(|&(_, i)| i));
}

/// For every point, the index of its nearest seed within `r2` (squared), ties to the
/// smaller `source(seed)`; `u32::MAX` where none is. `near` holds the points on cells at
/// least R wide and `seed_grid` the seeds on the same cells, so a point's candidates are
/// the seeds of its cell's 3×3×3 block, gathered once per cell: a scan of a few tens of
/// seeds instead of a tree descent per point. The points come as `near` orders them
/// (`cell_order`, with `index` mapping a position back to the point).
#[allow(clippy::too_many_arguments)]
fn nearest_seed(
    near: &CellGrid,
    seed_grid: &CellGrid,
    cell_order: &[[f64; 3]],
    index: &[u32],
    seed_pts: &[[f64; 3]],
    source: impl Fn(usize) -> u64 + Sync,
    r2: f64,
) -> Vec<u32> {
    let per_cell: Vec<Vec<(u32, u32)>> = near
        .runs()
        .par_iter()
        .map_init(Vec::new, |cand: &mut Vec<([f64; 3], u64, u32)>, &run| {
            cand.clear();
            seed_grid.block(near.key_of(run), |s| {
                cand.push((seed_pts[s as usize], source(s as usize), s));
            });
            let (s, e) = (run.0 as usize, run.1 as usize);
            cell_order[s..e]
                .iter()
                .zip(&index[s..e])
                .map(|(q, &i)| {
                    let mut best = (f64::INFINITY, u64::MAX, u32::MAX);
                    for &(sp, src, s) in cand.iter() {
                        let d = dist2(&sp, q);
                        if d <= r2 && (d < best.0 || (d == best.0 && src < best.1)) {
                            best = (d, src, s);
                        }
                    }
                    (i, best.2)
                })
                .collect()
        })
        .collect();
    let mut owner = vec![u32::MAX; index.len()];
    for (i, s) in per_cell.into_iter().flatten() {
        owner[i as usize] = s;
    }
    owner
}

/// The squared distance of two points.
#[inline]
fn dist2(p: &[f64; 3], q: &[f64; 3]) -> f64 {
    (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)
}

/// The frame, height field and fit of one patch, for each rotation. The frame's normal
/// averages the support's normals ("averaging vertex normals in a bounding sphere",
/// §II.A); its origin is the seed.
#[allow(clippy::too_many_arguments)]
fn patch(
    fitter: &mut Fitter,
    points: &[[f64; 3]],
    normals: &[[f32; 3]],
    members: &[u32],
    support: &[u32],
    seed: usize,
    source: u64,
    key: [i64; 3],
    p: &Params,
) -> Vec<Row> {
    let c = Vector3::from(points[seed]);
    let mut sum = Vector3::zeros();
    let f = |n: [f32; 3]| Vector3::new(f64::from(n[0]), f64::from(n[1]), f64::from(n[2]));
    for &m in support {
        sum += f(normals[m as usize]);
    }
    let n = if sum.norm() > 1e-12 {
        sum.normalize()
    } else {
        f(normals[seed]).normalize()
    };
    let (t1, t2) = tangents(&n);
    // The plane's offset along n: the support's mean height, which is the least-squares
    // plane of that orientation. Through the seed instead, the seed's own noise shifts the
    // whole height field and pins its centre, and dictionaries learn that offset and its
    // dimple rather than the surface's shape.
    let offset = support
        .iter()
        .map(|&m| (Vector3::from(points[m as usize]) - c).dot(&n))
        .sum::<f64>()
        / support.len().max(1) as f64;
    let mut rows = Vec::with_capacity(p.rotations);
    let mut uv = Vec::with_capacity(support.len());
    let mut h = Vec::with_capacity(support.len());
    for k in 0..p.rotations {
        let theta = std::f64::consts::TAU * k as f64 / p.rotations as f64;
        let (s, co) = theta.sin_cos();
        let a = t1 * co + t2 * s;
        let b = -t1 * s + t2 * co;
        uv.clear();
        h.clear();
        for &m in support {
            let d = Vector3::from(points[m as usize]) - c;
            uv.push([d.dot(&a), d.dot(&b)]);
            h.push(d.dot(&n) - offset);
        }
        let fit = fitter.fit(&uv, &h);
        let mut hasher = twox_hash::XxHash64::with_seed(0x7061_7463_6864_6963);
        for v in points[seed] {
            hasher.write_u64(v.to_bits());
        }
        hasher.write_u64(k as u64);
        hasher.write_u64(p.rotations as u64);
        rows.push(Row {
            patch_id: hasher.finish(),
            source,
            tile: key,
            center: points[seed],
            normal: [n.x as f32, n.y as f32, n.z as f32],
            rotation_deg: (360.0 * k as f64 / p.rotations as f64) as f32,
            point_count: members.len() as u32,
            support_points: support.len() as u32,
            fit,
        });
    }
    rows
}

/// The tangent axes: the world axis least aligned with `n` (the first on ties), projected
/// onto the plane, then `n × t1`.
pub fn tangents(n: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let a = [n.x.abs(), n.y.abs(), n.z.abs()];
    let mut k = 0;
    for i in 1..3 {
        if a[i] < a[k] {
            k = i;
        }
    }
    let mut e = Vector3::zeros();
    e[k] = 1.0;
    let t1 = (e - n * n.dot(&e)).normalize();
    let t2 = n.cross(&t1);
    (t1, t2)
}

/// Unit normals for every point: the input's where usable, else PCA over the k nearest
/// neighbours (the eigenvector of the covariance's smallest eigenvalue), oriented. Also
/// counts core points whose neighbourhood reaches past the tile's grown box.
#[allow(clippy::too_many_arguments)]
fn normals(
    path: &Path,
    tile: &TileFile,
    points: &[[f64; 3]],
    sources: &[u64],
    tree: &LazyTree<'_>,
    core: usize,
    min: &[f64],
    max: &[f64],
    p: &Params,
) -> Result<(Vec<[f32; 3]>, u64, u64)> {
    let k = NonZeroUsize::new(p.knn.clamp(3, points.len().max(3)))
        .ok_or_else(|| Error::Param(ParamError::new("knn", p.knn, "at least 3")))?;
    let input = |i: usize| -> Option<[f64; 3]> {
        let n = tile.normal(i)?;
        let v = Vector3::new(f64::from(n[0]), f64::from(n[1]), f64::from(n[2]));
        let len = v.norm();
        (len > 1e-6 && len.is_finite()).then(|| (v / len).into())
    };
    if p.normals == NormalSource::Input {
        if let Some(i) = (0..points.len()).find(|&i| input(i).is_none()) {
            return Err(Error::malformed(
                path,
                Location::Record {
                    what: "point",
                    index: i as u64,
                },
                "has no normal and --normals input was given (use auto to estimate missing ones)",
            ));
        }
    }
    let narrow = |n: [f64; 3]| n.map(|v| v as f32);
    if p.normals != NormalSource::Pca && (0..points.len()).all(|i| input(i).is_some()) {
        let all = (0..points.len()).filter_map(input).map(narrow).collect();
        return Ok((all, 0, 0));
    }
    // (normal, flags: 1 = core point at the halo edge, 2 = estimated here)
    let out: Vec<([f32; 3], u8)> = super::knn::for_each_knn(
        points,
        sources,
        tree,
        k.get(),
        |i, &q, nb: &[[f64; 3]], kth| {
            if p.normals != NormalSource::Pca {
                if let Some(n) = input(i) {
                    return (narrow(n), 0);
                }
            }
            let mut n = pca_normal(nb);
            let flip = match p.orient {
                Orient::Up => n.z < 0.0,
                Orient::Outward(c) => n.dot(&(Vector3::from(q) - Vector3::from(c))) < 0.0,
                Orient::Viewpoint(v) => n.dot(&(Vector3::from(v) - Vector3::from(q))) < 0.0,
            };
            if flip {
                n = -n;
            }
            // A core point whose k-ball leaves the grown box may miss neighbours.
            let edge = i < core && {
                let r = kth.sqrt();
                (0..p.dims).any(|a| q[a] - r < min[a] - p.halo || q[a] + r > max[a] + p.halo)
            };
            (narrow(n.into()), 2 | u8::from(edge))
        },
    )
    .map_err(|e| Error::malformed(path, Location::File, e))?;
    let at_edge = out.iter().filter(|(_, e)| e & 1 != 0).count() as u64;
    let estimated = out.iter().filter(|(_, e)| e & 2 != 0).count() as u64;
    Ok((
        out.into_iter().map(|(n, _)| n).collect(),
        at_edge,
        estimated,
    ))
}

/// The PCA normal of a neighbourhood (unoriented): the eigenvector of the smallest
/// eigenvalue of the points' covariance about their mean. The covariance's six distinct
/// sums are taken in plain arrays, one pass after the mean's (the two passes keep its
/// precision for points far from the origin).
pub fn pca_normal(nb: &[[f64; 3]]) -> Vector3<f64> {
    let mut s = [0.0f64; 3];
    for v in nb {
        for a in 0..3 {
            s[a] += v[a];
        }
    }
    let inv = 1.0 / nb.len().max(1) as f64;
    let m = s.map(|v| v * inv);
    let mut c = [0.0f64; 6];
    for v in nb {
        let d = [v[0] - m[0], v[1] - m[1], v[2] - m[2]];
        c[0] += d[0] * d[0];
        c[1] += d[0] * d[1];
        c[2] += d[0] * d[2];
        c[3] += d[1] * d[1];
        c[4] += d[1] * d[2];
        c[5] += d[2] * d[2];
    }
    smallest_eigenvector(&Matrix3::new(
        c[0], c[1], c[2], c[1], c[3], c[4], c[2], c[4], c[5],
    ))
}

/// The unit eigenvector of a symmetric 3×3 matrix's smallest eigenvalue: the eigenvalues
/// in closed form (the trigonometric solution of the characteristic cubic), then the
/// eigenvector as the largest cross product of two rows of `A − λI`. A hundred flops
/// instead of an iterative decomposition; when the smallest eigenvalue is (nearly)
/// repeated, so the cross products vanish, nalgebra's `symmetric_eigen` decides.
pub fn smallest_eigenvector(a: &Matrix3<f64>) -> Vector3<f64> {
    // Plain scalars over the six distinct entries, [[xx, xy, xz], [xy, yy, yz],
    // [xz, yz, zz]], instead of nalgebra's 3×3 arithmetic over nine.
    let e = [
        a[(0, 0)],
        a[(0, 1)],
        a[(0, 2)],
        a[(1, 1)],
        a[(1, 2)],
        a[(2, 2)],
    ];
    let scale = e.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    if !(scale > 0.0 && scale.is_finite()) {
        return Vector3::z();
    }
    // Products by constants, not divisions: the chain from the entries to the normal is
    // latency-bound, and each division was 13 cycles of it.
    const THIRD: f64 = 1.0 / 3.0;
    let inv = 1.0 / scale;
    let [xx, xy, xz, yy, yz, zz] = e.map(|v| v * inv);
    let p1 = xy * xy + xz * xz + yz * yz;
    let q = (xx + yy + zz) * THIRD;
    let (dx, dy, dz) = (xx - q, yy - q, zz - q);
    let p2 = dx * dx + dy * dy + dz * dz + 2.0 * p1;
    let p = (p2 * (0.5 * THIRD)).sqrt();
    let lambda = if p < 1e-12 {
        q
    } else {
        // det((M − qI)/p) / 2, the determinant of the symmetric matrix expanded by its
        // first row.
        let det = dx * (dy * dz - yz * yz) - xy * (xy * dz - yz * xz) + xz * (xy * yz - dy * xz);
        let r = (det / (2.0 * p * p * p)).clamp(-1.0, 1.0);
        let phi = r.acos() * THIRD;
        // Eigenvalues q + 2p·cos(φ + 2πk/3); k = 1 gives the smallest.
        q + 2.0 * p * (phi + 2.0 * std::f64::consts::PI / 3.0).cos()
    };
    // The rows of M − λI; the eigenvector is orthogonal to all three, so the largest of
    // their cross products is the best conditioned.
    let r0 = [xx - lambda, xy, xz];
    let r1 = [xy, yy - lambda, yz];
    let r2 = [xz, yz, zz - lambda];
    let cross = |u: [f64; 3], v: [f64; 3]| {
        [
            u[1] * v[2] - u[2] * v[1],
            u[2] * v[0] - u[0] * v[2],
            u[0] * v[1] - u[1] * v[0],
        ]
    };
    let norm2 = |v: &[f64; 3]| v[0] * v[0] + v[1] * v[1] + v[2] * v[2];
    let mut best = cross(r0, r1);
    for v in [cross(r0, r2), cross(r1, r2)] {
        if norm2(&v) > norm2(&best) {
            best = v;
        }
    }
    let n2 = norm2(&best);
    if n2 > 1e-20 {
        let s = 1.0 / n2.sqrt();
        return Vector3::new(best[0] * s, best[1] * s, best[2] * s);
    }
    let eig = a.symmetric_eigen();
    let mut k = 0;
    for j in 1..3 {
        if eig.eigenvalues[j] < eig.eigenvalues[k] {
            k = j;
        }
    }
    eig.eigenvectors.column(k).into_owned()
}

/// A test of [`seeds`]' passes: whether candidate position `i` is kept, given its block's
/// runs.
type KeepRule<'a> = dyn Fn(usize, &[u32]) -> bool + Sync + 'a;

/// The seed rule: `SEED_ROUNDS` rounds of hash-priority selection (Luby's maximal
/// independent set on the graph joining points within S). Every point gets the priority
/// `(xxh64 of its coordinates' bits, source index)`, the same in every tile. In each round,
/// a remaining candidate becomes a seed when it outranks every candidate within S; then
/// every candidate within S of a new seed is removed. Candidates left after the last round
/// are not seeds.
///
/// Reach: whether a point is a candidate after round r depends only on points within 2rS,
/// so the final decision depends only on points within D = (2·SEED_ROUNDS − 1)·S = 7S.
/// Seeds are more than S apart.
pub fn seeds(points: &[[f64; 3]], sources: &[u64], spacing: f64) -> Vec<usize> {
    const CAND: u8 = 0;
    const SEED: u8 = 1;
    const GONE: u8 = 2;
    let s2 = spacing * spacing;
    let near = |p: &[f64; 3], q: &[f64; 3]| dist2(p, q) <= s2;
    // Cells a hair wider than S: every point within S of a point is in its cell's 3×3×3
    // block even when `floor((p − o)/cell)` rounds at a cell edge.
    //
    // Everything below works on positions in the grid's cell order, where a cell is one
    // contiguous run and a block nine to 27 of them (found once, not once per pass): each
    // test reads coordinates, priorities and states in sequence instead of gathering them
    // from the tile's order for every pass and round. The grid itself (16 bytes a point
    // and its map) is dropped once those are made.
    let (order, pts, runs, blocks) = {
        let grid = CellGrid::new(points, spacing * (1.0 + 1e-6));
        (
            grid.indices(),
            grid.in_cell_order(points),
            grid.runs().to_vec(),
            grid.neighbour_runs(),
        )
    };
    let prio: Vec<(u64, u64)> = order
        .par_iter()
        .map(|&i| {
            let mut h = twox_hash::XxHash64::with_seed(0x7365_6564);
            for v in points[i as usize] {
                h.write_u64(v.to_bits());
            }
            (h.finish(), sources[i as usize])
        })
        .collect();
    // The positions of a block's points, run by run.
    fn in_runs<'a>(runs: &'a [(u32, u32)], block: &'a [u32]) -> impl Iterator<Item = usize> + 'a {
        block.iter().flat_map(move |&b| {
            let (s, e) = runs[b as usize];
            s as usize..e as usize
        })
    }
    let mut state = vec![CAND; pts.len()];
    // One pass over the cells: the candidates `i` of each cell for which `keep(i, block)`
    // holds, `block` being the runs (indices into `runs`) of the cell's 3×3×3 block.
    let pass = |state: &[u8], keep: &KeepRule| -> Vec<u32> {
        runs.par_iter()
            .enumerate()
            .flat_map_iter(|(r, &(s, e))| {
                let (s, e) = (s as usize, e as usize);
                // Later rounds have few candidates left: a cell without one is skipped.
                if !state[s..e].contains(&CAND) {
                    return Vec::new();
                }
                let block = blocks.of(r);
                (s..e)
                    .filter(|&i| state[i] == CAND && keep(i, block))
                    .map(|i| i as u32)
                    .collect::<Vec<u32>>()
            })
            .collect()
    };
    for _ in 0..SEED_ROUNDS {
        // A candidate becomes a seed when it outranks every candidate within S.
        let new = pass(&state, &|i, block| {
            let (p, pr) = (&pts[i], prio[i]);
            in_runs(&runs, block)
                .all(|j| j == i || state[j] != CAND || !near(p, &pts[j]) || pr > prio[j])
        });
        for &i in &new {
            state[i as usize] = SEED;
        }
        // Every candidate within S of a new seed is removed. (A candidate within S of an
        // older seed was removed in that seed's round, so any seed will do.)
        let gone = pass(&state, &|i, block| {
            let p = &pts[i];
            in_runs(&runs, block).any(|j| state[j] == SEED && near(p, &pts[j]))
        });
        for &i in &gone {
            state[i as usize] = GONE;
        }
        if !state.contains(&CAND) {
            break;
        }
    }
    let mut out: Vec<usize> = (0..pts.len())
        .filter(|&i| state[i] == SEED)
        .map(|i| order[i] as usize)
        .collect();
    out.sort_unstable();
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn closed_form_eigenvector_matches_nalgebra() {
        let mut s = 11u64;
        let mut rnd = || {
            s = crate::hash::lcg(s);
            crate::hash::unit(s) - 0.5
        };
        for t in 0..2000 {
            // Covariances of flattened clouds (a surface's), and a few generic ones.
            let flat = if t % 4 == 0 { 1.0 } else { 1e-3 };
            let mut m = Matrix3::zeros();
            for _ in 0..16 {
                let v = Vector3::new(rnd(), rnd(), rnd() * flat);
                let rot = nalgebra::Rotation3::from_euler_angles(0.3, -0.7, 1.1);
                let w = rot * v;
                m += w * w.transpose();
            }
            let ours = smallest_eigenvector(&m);
            let eig = m.symmetric_eigen();
            let k = (0..3)
                .min_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]))
                .unwrap();
            let theirs = eig.eigenvectors.column(k).into_owned();
            let gap = {
                let mut e: Vec<f64> = eig.eigenvalues.iter().copied().collect();
                e.sort_by(f64::total_cmp);
                (e[1] - e[0]) / e[2]
            };
            if gap > 1e-6 {
                assert!(
                    ours.dot(&theirs).abs() > 1.0 - 1e-8,
                    "{t}: {ours:?} vs {theirs:?}"
                );
            }
        }
    }

    /// The seed rule by brute force: the documented rounds over all pairs.
    fn seeds_brute(points: &[[f64; 3]], sources: &[u64], s: f64) -> Vec<usize> {
        let prio: Vec<(u64, u64)> = points
            .iter()
            .zip(sources)
            .map(|(p, &src)| {
                let mut h = twox_hash::XxHash64::with_seed(0x7365_6564);
                for v in p {
                    h.write_u64(v.to_bits());
                }
                (h.finish(), src)
            })
            .collect();
        let n = points.len();
        let near = |i: usize, j: usize| {
            let (p, q) = (points[i], points[j]);
            (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2) <= s * s
        };
        let mut state = vec![0u8; n];
        for _ in 0..SEED_ROUNDS {
            let new: Vec<usize> = (0..n)
                .filter(|&i| state[i] == 0)
                .filter(|&i| {
                    (0..n).all(|j| j == i || state[j] != 0 || !near(i, j) || prio[i] > prio[j])
                })
                .collect();
            for &i in &new {
                state[i] = 1;
            }
            for (i, st) in state.iter_mut().enumerate() {
                if *st == 0 && new.iter().any(|&j| near(i, j)) {
                    *st = 2;
                }
            }
        }
        (0..n).filter(|&i| state[i] == 1).collect()
    }

    #[test]
    fn grid_seeds_equal_brute_force_on_lattices_and_noise() {
        // A lattice whose spacing equals S, with an origin that makes floor() round at
        // cell edges, and a jittered cloud.
        let mut lattice = Vec::new();
        for j in 0..10 {
            for i in 0..200 {
                // Decimal coordinates, as a text file would give them.
                lattice.push([(28 + i) as f64 / 10.0, (13 + j) as f64 / 10.0, 0.0]);
            }
        }
        let mut s = 9u64;
        let mut rnd = || {
            s = crate::hash::lcg(s);
            crate::hash::unit(s)
        };
        let cloud: Vec<[f64; 3]> = (0..1500)
            .map(|_| [rnd() * 3.0, rnd() * 3.0, rnd() * 0.2])
            .collect();
        for (pts, spacing) in [(&lattice, 0.1), (&lattice, 0.25), (&cloud, 0.2)] {
            let src: Vec<u64> = (0..pts.len() as u64).collect();
            let grid = seeds(pts, &src, spacing);
            let brute = seeds_brute(pts, &src, spacing);
            assert_eq!(grid, brute, "spacing {spacing}");
            for (x, &a) in grid.iter().enumerate() {
                for &b in &grid[x + 1..] {
                    let (p, q) = (pts[a], pts[b]);
                    let d2 = (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2);
                    assert!(d2 > spacing * spacing, "seeds {a} and {b} are within S");
                }
            }
        }
    }
}
