//! Exact k-nearest neighbours of every point of a tile, by a uniform hash grid processed
//! cell by cell: the points of one cell share their candidate set (the 3×3×3 block of
//! cells around it), copied once into a contiguous local array, so a query is a
//! sequential scan of ~50–150 candidates and a selection by counting (no quickselect's
//! unpredictable branches), instead of a tree descent. A
//! query whose k-th neighbour lies farther than the block reaches (the distance from the
//! point to the block's boundary) tries the 5³, 7³ and 9³ blocks around its cell, then a
//! scan of the whole tile (for a few outliers), and only then the k-d tree, which is
//! built on first use; every path is exact.
//!
//! Ties are broken by the points' source index, which every tiling shares, so a point's
//! neighbourhood, hence its normal, does not depend on the tile it is computed in.

use super::grid::{bounds, CellGrid};
use crate::dict::simd::multiversion;
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rayon::prelude::*;
use std::cmp::Ordering;
use std::num::NonZeroUsize;
use std::sync::atomic::{AtomicUsize, Ordering::Relaxed};
use std::sync::OnceLock;

/// Calls `f(i, p, neighbours, kth²)` for every point `i` at `p`, in parallel, where
/// `neighbours` are the k nearest points' coordinates (the point itself included, in no
/// particular order) and `kth²` the squared distance of the farthest, and returns the
/// results in point order. (`p` is handed over because the scan reads the points in its
/// own order: `points[i]` would be a cache miss a point.)
///
/// Fails only when the k-d tree a fallback query needs cannot be built (its message).
pub fn for_each_knn<T: Send + Clone + Default>(
    points: &[[f64; 3]],
    sources: &[u64],
    tree: &LazyTree<'_>,
    k: usize,
    f: impl Fn(usize, &[f64; 3], &[[f64; 3]], f64) -> T + Sync,
) -> Result<Vec<T>, String> {
    let n = points.len();
    let k = k.min(n).max(1);
    let grid = CellGrid::new(points, cell_size(points, k));
    // The 3×3×3 block misses about 2.5 % of a terrain's points (near a cell's corner, with
    // a far k-th neighbour), and a k-d tree of the whole tile built for them alone cost a
    // tenth of the normals' time: wider blocks answer them. A block of r ≥ 3 costs several
    // tree queries (49 or 81 column lookups, and their points, on top of r = 2's 25), so
    // where many points need one (a tile much sparser in places than its mean density) the
    // tree takes over after a budget of such queries. Either path gives the same
    // neighbours in the same order, so the switch, whenever a race makes it, changes no
    // bit.
    let wide_left = AtomicUsize::new(n / 200 + 64);
    // An outlier beyond the widest block: a scan of the whole tile (n distances) is far
    // cheaper than building the tree for a handful of them.
    let brute_left = AtomicUsize::new(BRUTE_QUERIES);
    // The points and sources in the grid's cell order (32 bytes a point, within the stage's
    // per-point budget: the k-d tree it counts is rarely built): a cell's block is then a
    // few contiguous runs to copy instead of one gather a point from the tile's order,
    // which was the scan's largest line in `perf annotate`.
    let (spts, ssrc) = (grid.in_cell_order(points), grid.in_cell_order(sources));
    // The results in cell order, each run's slice filled by its own task: no list a cell
    // (a quarter of a million allocations on a 2M tile), then one scatter to point order.
    let mut in_cells = vec![T::default(); n];
    let mut slices: Vec<&mut [T]> = Vec::with_capacity(grid.runs().len());
    let mut rest = in_cells.as_mut_slice();
    for &(s, e) in grid.runs() {
        let (here, after) = std::mem::take(&mut rest).split_at_mut((e - s) as usize);
        slices.push(here);
        rest = after;
    }
    grid.runs()
        .par_iter()
        .zip(slices)
        .for_each_init(Scratch::default, |sc, (&run, out)| {
            let c = grid.key_of(run);
            sc.load_block(&grid, c, &spts, &ssrc);
            let (lo, hi) = grid.block_bounds(c);
            // The previous query of the cell and its k-th distance: its k neighbours lie
            // within `d + |q − q_prev|` of q (the triangle inequality), so the k nearest
            // of q do too, and candidates beyond that bound cannot be among them. Only the
            // survivors are selected (about half of the block on a surface).
            let mut prev: Option<([f64; 3], f64)> = None;
            let here = &spts[run.0 as usize..run.1 as usize];
            for ((qi, &q), slot) in grid.points_of(run).zip(here).zip(out.iter_mut()) {
                let bound = prev.map_or(f64::INFINITY, |(p, d)| {
                    let t = d + dist2(&p, &q).sqrt();
                    // A relative margin for the rounding of the distances and the root.
                    t * t * (1.0 + 1e-9)
                });
                sc.distances_to(q);
                let mut found = sc.nearest_within(bound, k);
                if found.is_none() && bound.is_finite() {
                    // The bound's k points were the tree's, outside the block: take it all.
                    found = sc.nearest_within(f64::INFINITY, k);
                }
                // The block holds every point within `reach` of q.
                let reach = (0..3)
                    .map(|a| (q[a] - lo[a]).min(hi[a] - q[a]))
                    .fold(f64::INFINITY, f64::min);
                // A relative margin: the block's bounds and a point's cell come from
                // separately rounded products.
                let reach = reach - 1e-9 * grid.cell.max(reach.abs());
                let accepted = found.filter(|&far| reach > 0.0 && far < reach * reach);
                if accepted.is_none() {
                    sc.nb.clear();
                }
                let kth = if let Some(far) = accepted {
                    far
                } else if let Some((kth, r)) = grid.wider_knn(
                    &spts,
                    &ssrc,
                    c,
                    q,
                    k,
                    if wide_left.load(Relaxed) > 0 {
                        WIDEST_RING
                    } else {
                        2
                    },
                    &mut sc.wide,
                    &mut sc.nb,
                ) {
                    if r > 2 {
                        let _ = wide_left.fetch_update(Relaxed, Relaxed, |v| v.checked_sub(1));
                    }
                    kth
                } else if brute_left
                    .fetch_update(Relaxed, Relaxed, |v| v.checked_sub(1))
                    .is_ok()
                {
                    scan_all(points, sources, q, k, &mut sc.wide, &mut sc.nb)
                } else {
                    // Rare: a sparse neighbourhood. Ask the tree for more than k, then
                    // apply the same tie rule.
                    let more = NonZeroUsize::new((2 * k).min(n)).unwrap_or(NonZeroUsize::MIN);
                    let Ok(tree) = tree.get() else {
                        // Reported after the scan (the tree's error is kept); the slot
                        // keeps its default.
                        continue;
                    };
                    sc.wide.clear();
                    sc.wide.extend(
                        tree.query(&q)
                            .nearest_n::<SquaredEuclidean<f64>>(more)
                            .execute()
                            .iter()
                            .map(|r| (r.distance, r.item)),
                    );
                    nearest_k(&mut sc.wide, k, sources);
                    sorted_into(&mut sc.wide, sources, points, &mut sc.nb)
                };
                prev = Some((q, kth.sqrt()));
                *slot = f(qi as usize, &q, &sc.nb, kth);
            }
        });
    if let Some(Err(e)) = tree.tree.get() {
        return Err(e.clone());
    }
    let mut all = vec![T::default(); n];
    for (i, t) in grid.points_of((0, n as u32)).zip(in_cells) {
        all[i as usize] = t;
    }
    Ok(all)
}

/// The k-d tree of a tile's points, built on first use: the kNN scan needs it only for
/// the rare query whose k-th neighbour lies beyond its block, and a tile whose normals
/// all come from the input not at all (building it was 7 % of the non-fit time at R = 1).
pub struct LazyTree<'a> {
    points: &'a [[f64; 3]],
    tree: OnceLock<Result<ImmutableKdTree<f64, 3>, String>>,
}

impl<'a> LazyTree<'a> {
    /// The tree of `points`, not built yet.
    pub fn new(points: &'a [[f64; 3]]) -> LazyTree<'a> {
        LazyTree {
            points,
            tree: OnceLock::new(),
        }
    }

    /// Whether some query needed the tree (so it was built).
    pub fn is_built(&self) -> bool {
        self.tree.get().is_some()
    }

    /// The tree, built by the first caller (the others wait for it).
    pub fn get(&self) -> Result<&ImmutableKdTree<f64, 3>, &str> {
        self.tree
            .get_or_init(|| {
                ImmutableKdTree::new_from_slice(self.points)
                    .map_err(|e| format!("cannot index the tile's points: {e:?}"))
            })
            .as_ref()
            .map_err(|e| e.as_str())
    }
}

impl CellGrid {
    /// The k nearest points of `q` (in cell `c`) with ties by source index, searched in
    /// the (2r + 1)³ blocks around `c` for r = 2 up to `max_r`: the first block whose
    /// reach exceeds the k-th distance holds them all. `pts` and `src` are the points and
    /// their sources in cell order ([`CellGrid::in_cell_order`]). `nb` gets them ordered
    /// by (distance, source), the order of the k-d tree's path, so a normal's bits do not
    /// depend on which of these paths found its neighbours; returns the k-th squared
    /// distance and the r that answered, or `None` (the tree decides) for a neighbourhood
    /// wider than the largest block.
    #[allow(clippy::too_many_arguments)]
    fn wider_knn(
        &self,
        pts: &[[f64; 3]],
        src: &[u64],
        c: [i64; 3],
        q: [f64; 3],
        k: usize,
        max_r: i64,
        wide: &mut Vec<(f64, u32)>,
        nb: &mut Vec<[f64; 3]>,
    ) -> Option<(f64, i64)> {
        for r in 2..=max_r {
            wide.clear();
            self.ranges_within(c, r, |s, e| {
                for (x, p) in pts[s..e].iter().zip(s..) {
                    wide.push((dist2(x, &q), p as u32));
                }
            });
            if wide.len() < k {
                continue;
            }
            let far = nearest_k(wide, k, src);
            let (lo, hi) = self.bounds_within(c, r);
            let reach = (0..3)
                .map(|a| (q[a] - lo[a]).min(hi[a] - q[a]))
                .fold(f64::INFINITY, f64::min);
            let reach = reach - 1e-9 * self.cell.max(reach.abs());
            if reach > 0.0 && far < reach * reach {
                return Some((sorted_into(wide, src, pts, nb), r));
            }
        }
        None
    }
}

/// The k nearest points of `q` among all `points` (ties by source), into `nb` ordered as
/// [`sorted_into`] does; returns the k-th squared distance. The candidates are kept to at
/// most 4k: when the buffer fills, it is cut to its k nearest and their k-th distance
/// becomes a bound (any point beyond it has k nearer ones, so it cannot be among q's k
/// nearest; points at the bound are kept for the tie rule). A scan of a large tile thus
/// holds a few hundred candidates, not one per point.
fn scan_all(
    points: &[[f64; 3]],
    sources: &[u64],
    q: [f64; 3],
    k: usize,
    cands: &mut Vec<(f64, u32)>,
    nb: &mut Vec<[f64; 3]>,
) -> f64 {
    cands.clear();
    let mut bound = f64::INFINITY;
    for (j, p) in points.iter().enumerate() {
        let d = dist2(p, &q);
        if d <= bound {
            cands.push((d, j as u32));
            if cands.len() >= 4 * k {
                bound = nearest_k(cands, k, sources);
            }
        }
    }
    nearest_k(cands, k, sources);
    sorted_into(cands, sources, points, nb)
}

/// Keeps the k (≤ len) least of `cands` (squared distance, point index) by (distance,
/// source, index), in no order, and returns the k-th squared distance.
fn nearest_k(cands: &mut Vec<(f64, u32)>, k: usize, sources: &[u64]) -> f64 {
    cands.select_nth_unstable_by(k - 1, |a, b| by_distance_source(a, b, sources));
    cands.truncate(k);
    cands[k - 1].0
}

/// Sorts `cands` by (distance, source, index), the k-d tree path's order, appends their
/// points to `nb`, and returns the last squared distance.
fn sorted_into(
    cands: &mut [(f64, u32)],
    sources: &[u64],
    points: &[[f64; 3]],
    nb: &mut Vec<[f64; 3]>,
) -> f64 {
    cands.sort_unstable_by(|a, b| by_distance_source(a, b, sources));
    nb.extend(cands.iter().map(|a| points[a.1 as usize]));
    cands.last().map_or(0.0, |a| a.0)
}

fn by_distance_source(a: &(f64, u32), b: &(f64, u32), sources: &[u64]) -> Ordering {
    a.0.total_cmp(&b.0)
        .then(sources[a.1 as usize].cmp(&sources[b.1 as usize]))
        .then(a.1.cmp(&b.1))
}

/// Outliers per tile answered by a scan of all its points before the k-d tree is built.
/// A scan of a 4M-point tile costs a few milliseconds; the tree for it most of a second
/// on one core, while the other waits for it. The 10M terrain's largest tile (3.9M points)
/// has 23 such outliers: with 16 allowed, the tree was built for the last 7, and that
/// tile's normals took 2.4 s instead of 1.8.
const BRUTE_QUERIES: usize = 64;

/// The widest block tried before the k-d tree: 9×9×9 cells (155 column lookups for the
/// three rings), beyond which a neighbourhood is an outlier's.
const WIDEST_RING: i64 = 4;

/// Per-thread buffers.
#[derive(Default)]
struct Scratch {
    /// The block's points, as they are handed out in a neighbourhood, and their
    /// coordinates axis by axis, for the distance loop.
    pts: Vec<[f64; 3]>,
    axes: [Vec<f64>; 3],
    src: Vec<u64>,
    /// The squared distances of the query to the block's points.
    d: Vec<f64>,
    /// Positions in the block nearer than the k-th's interval and inside it
    /// ([`Scratch::nearest_within`]); only their first entries are meaningful.
    inside: Vec<u32>,
    ties: Vec<u32>,
    nb: Vec<[f64; 3]>,
    /// (squared distance, point index) of a wider block's points.
    wide: Vec<(f64, u32)>,
}

impl Scratch {
    /// Copies the 3×3×3 block around cell `c` from the points and sources in cell order.
    fn load_block(&mut self, grid: &CellGrid, c: [i64; 3], pts: &[[f64; 3]], src: &[u64]) {
        self.pts.clear();
        self.src.clear();
        grid.block_ranges(c, |s, e| {
            self.pts.extend_from_slice(&pts[s..e]);
            self.src.extend_from_slice(&src[s..e]);
        });
        for (a, axis) in self.axes.iter_mut().enumerate() {
            axis.clear();
            axis.extend(self.pts.iter().map(|p| p[a]));
        }
    }

    /// `d` = the squared distances of `q` to the block's points.
    #[inline]
    fn distances_to(&mut self, q: [f64; 3]) {
        self.d.resize(self.pts.len(), 0.0);
        let [x, y, z] = &self.axes;
        distances(x, y, z, q, &mut self.d);
    }

    /// The k nearest of the block's points within `bound` (squared) of the query whose
    /// distances [`Scratch::distances_to`] took, ties by source: into `nb` (those nearer
    /// than the k-th's neighbourhood in block order, then the rest by distance and source),
    /// with the k-th squared distance; `None` (and `nb` untouched) when fewer than k lie
    /// within `bound`.
    ///
    /// A selection by counting instead of a quickselect, whose unpredictable branches cost
    /// 180 ns over the ~40 points within the bound, a fifth of a query: the interval
    /// (lo, hi] of squared distance that holds the k-th is narrowed by counting the block's
    /// points at most a trial value (a branch-free pass, four at a time), the trial
    /// interpolated as if the count grew linearly with the squared distance, as it does on
    /// a surface, so two or three passes leave a handful of points in the interval; those
    /// at most lo are in, and the few inside are sorted.
    #[inline]
    fn nearest_within(&mut self, bound: f64, k: usize) -> Option<f64> {
        let d = &self.d;
        let mut hi = if bound.is_finite() {
            bound
        } else {
            d.iter().copied().fold(0.0, f64::max)
        };
        let mut c_hi = count_at_most(d, hi);
        if c_hi < k {
            return None;
        }
        // count(d ≤ lo) = c_lo < k ≤ c_hi = count(d ≤ hi).
        let (mut lo, mut c_lo) = (-1.0f64, 0usize);
        for pass in 0..MAX_PASSES {
            if c_hi - c_lo <= SORTED {
                break;
            }
            let base = lo.max(0.0);
            // Aim half a point past the k-th; every other pass bisects, in case the counts
            // do not grow as assumed (a few points far apart, or many at one distance).
            let f = if pass % 2 == 0 {
                ((k - c_lo) as f64 + 0.5) / (c_hi - c_lo) as f64
            } else {
                0.5
            };
            let mid = base + (hi - base) * f.min(0.99);
            if !(mid > lo && mid < hi) {
                break;
            }
            let c = count_at_most(d, mid);
            if c >= k {
                (hi, c_hi) = (mid, c);
            } else {
                (lo, c_lo) = (mid, c);
            }
        }
        // Branch-free: each position is written at the next free place of both lists,
        // which advances only for a point that belongs there.
        let n = d.len();
        if self.inside.len() < n {
            self.inside.resize(n, 0);
            self.ties.resize(n, 0);
        }
        let (mut a, mut t) = (0, 0);
        for (j, &v) in d.iter().enumerate() {
            self.inside[a] = j as u32;
            self.ties[t] = j as u32;
            a += usize::from(v <= lo);
            t += usize::from(v > lo && v <= hi);
        }
        let (pts, src) = (&self.pts, &self.src);
        self.nb.clear();
        self.nb
            .extend(self.inside[..a].iter().map(|&j| pts[j as usize]));
        let ties = &mut self.ties[..t];
        ties.sort_unstable_by(|&x, &y| {
            let (x, y) = (x as usize, y as usize);
            d[x].total_cmp(&d[y])
                .then(src[x].cmp(&src[y]))
                .then(x.cmp(&y))
        });
        let need = k - a;
        self.nb
            .extend(ties[..need].iter().map(|&j| pts[j as usize]));
        Some(d[ties[need - 1] as usize])
    }
}

/// The most counting passes of [`Scratch::nearest_within`], and the interval's count at
/// which it sorts instead.
const MAX_PASSES: usize = 8;
const SORTED: usize = 6;

multiversion! {
    /// The number of `d` at most `t` (never NaN), four at a time with AVX2 where the CPU
    /// has it.
    fn count_at_most(d: &[f64], t: f64) -> usize => count_at_most_body
}

#[inline(always)]
fn count_at_most_body(d: &[f64], t: f64) -> usize {
    d.iter().map(|&v| u64::from(v <= t)).sum::<u64>() as usize
}

multiversion! {
    /// `d[j]` = the squared distance of `q` to point j, given axis by axis: [`dist2`]'s
    /// sum in its order, so the same bits, four points at a time with AVX2 where the CPU
    /// has it (no FMA: Rust does not contract the products).
    fn distances(x: &[f64], y: &[f64], z: &[f64], q: [f64; 3], d: &mut [f64]) => distances_body
}

#[inline(always)]
fn distances_body(x: &[f64], y: &[f64], z: &[f64], q: [f64; 3], d: &mut [f64]) {
    for (((d, &x), &y), &z) in d.iter_mut().zip(x).zip(y).zip(z) {
        *d = (x - q[0]).powi(2) + (y - q[1]).powi(2) + (z - q[2]).powi(2);
    }
}

/// The squared distance of two points.
#[inline]
fn dist2(p: &[f64; 3], q: &[f64; 3]) -> f64 {
    (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)
}

/// A cell size such that a cell on a sampled surface holds about k/2 points: the surface
/// is estimated as in the tiler (half the bounding box's surface).
fn cell_size(points: &[[f64; 3]], k: usize) -> f64 {
    let (lo, hi) = bounds(points);
    let e: Vec<f64> = (0..3).map(|a| (hi[a] - lo[a]).max(0.0)).collect();
    let area = e[0] * e[1] + e[1] * e[2] + e[2] * e[0];
    let c = (area * k as f64 / 2.0 / points.len().max(1) as f64).sqrt();
    if c.is_finite() && c > 0.0 {
        c
    } else {
        e.iter().copied().fold(1.0, f64::max)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hash::unit_source;

    /// The k nearest of every point by brute force, ties by source: (points, k-th d²).
    fn brute(pts: &[[f64; 3]], src: &[u64], k: usize) -> Vec<(Vec<[f64; 3]>, f64)> {
        pts.iter()
            .map(|q| {
                let mut all: Vec<(f64, u64, usize)> = pts
                    .iter()
                    .enumerate()
                    .map(|(j, p)| (dist2(p, q), src[j], j))
                    .collect();
                all.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
                (all[..k].iter().map(|a| pts[a.2]).collect(), all[k - 1].0)
            })
            .collect()
    }

    #[test]
    fn wider_blocks_the_scan_and_the_tree_agree_where_density_varies() {
        let mut rnd = unit_source(11);
        // A dense plane (30 pts/m²) beside a sparse one (0.5 pts/m²): the cells suit
        // neither, so the sparse points need blocks of r = 3 or 4, more of them than the
        // budget for those (the rest take the tree); far outliers take the scan, then the
        // tree.
        let mut pts: Vec<[f64; 3]> = (0..3000)
            .map(|_| [rnd() * 10.0, rnd() * 10.0, rnd() * 0.05])
            .collect();
        pts.extend((0..200).map(|_| [10.0 + rnd() * 20.0, rnd() * 20.0, rnd() * 0.05]));
        let outliers = BRUTE_QUERIES + 14;
        pts.extend((0..outliers).map(|i| [80.0 + i as f64 * 13.0, -40.0, 7.0]));
        let src: Vec<u64> = (0..pts.len() as u64).rev().collect();
        let k = 16;
        let tree = LazyTree::new(&pts);
        let got = for_each_knn(&pts, &src, &tree, k, |_, _, nb, kth| (nb.to_vec(), kth)).unwrap();
        assert!(
            tree.is_built(),
            "the outliers beyond the scan's budget need the tree"
        );
        let key = |p: &[f64; 3]| (p[0].to_bits(), p[1].to_bits(), p[2].to_bits());
        let want_all = brute(&pts, &src, k);
        // The wider blocks alone: whenever they answer, the neighbours are the tree's, in
        // its order (distance, then source), so a normal's sums do not depend on the path.
        let grid = CellGrid::new(&pts, cell_size(&pts, k));
        let (spts, ssrc) = (grid.in_cell_order(&pts), grid.in_cell_order(&src));
        let (mut wide, mut nb, mut answered) = (Vec::new(), Vec::new(), 0);
        for (q, (want, want_kth)) in pts.iter().zip(&want_all) {
            nb.clear();
            let c = grid.cell_of(q);
            if let Some((kth, _)) =
                grid.wider_knn(&spts, &ssrc, c, *q, k, WIDEST_RING, &mut wide, &mut nb)
            {
                assert_eq!((&nb, kth), (want, *want_kth));
                answered += 1;
            }
        }
        assert!(answered > 3000, "{answered}");
        for (i, ((have, kth), (want, want_kth))) in got.iter().zip(want_all).enumerate() {
            assert_eq!(*kth, want_kth, "point {i}");
            let (mut have, mut want) = (have.clone(), want);
            have.sort_by_key(key);
            want.sort_by_key(key);
            assert_eq!(have, want, "point {i}");
        }
    }

    #[test]
    fn grid_knn_equals_brute_force() {
        let mut rnd = unit_source(5);
        // A plane; the same plane with a few far outliers (which take the fallback); a thick
        // slab, columns of many z cells. (The cell size follows the span, so all three use
        // the column table; `cell_lookups_agree_on_both_tables` covers the map.)
        let plane: Vec<[f64; 3]> = (0..3000)
            .map(|_| [rnd() * 10.0, rnd() * 10.0, rnd() * 0.1])
            .collect();
        let mut outliers = plane.clone();
        outliers.extend((0..20).map(|i| [50.0 + i as f64 * 7.0, -30.0, 9.0]));
        let slab: Vec<[f64; 3]> = (0..3000)
            .map(|_| [rnd() * 4.0, rnd() * 4.0, rnd() * 3.0])
            .collect();
        for (name, pts, dense) in [
            ("plane", plane, true),
            ("outliers", outliers, true),
            ("slab", slab, true),
        ] {
            let src: Vec<u64> = (0..pts.len() as u64).map(|i| i * 3 + 1).collect();
            let grid = CellGrid::new(&pts, cell_size(&pts, 16));
            assert_eq!(grid.uses_column_table(), dense, "{name}");
            let tree = LazyTree::new(&pts);
            let got =
                for_each_knn(&pts, &src, &tree, 16, |_, _, nb, kth| (nb.to_vec(), kth)).unwrap();
            let key = |p: &[f64; 3]| (p[0].to_bits(), p[1].to_bits(), p[2].to_bits());
            for (i, (mut want, want_kth)) in brute(&pts, &src, 16).into_iter().enumerate() {
                let mut have = got[i].0.clone();
                want.sort_by_key(key);
                have.sort_by_key(key);
                assert_eq!(have, want, "{name}: point {i}");
                assert_eq!(got[i].1, want_kth, "{name}: point {i}");
            }
        }
    }
}
