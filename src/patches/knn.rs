//! Exact k-nearest neighbours of every point of a tile, by a uniform hash grid processed
//! cell by cell: the points of one cell share their candidate set (the 3×3×3 block of
//! cells around it), gathered once, so a query costs a scan of ~50–150 candidates instead
//! of a tree descent. A query whose k-th neighbour lies farther than the block reaches
//! (the distance from the point to the block's boundary) falls back to the k-d tree, so
//! the result is always exact.
//!
//! Ties are broken by the points' source index, which every tiling shares, so a point's
//! neighbourhood, hence its normal, does not depend on the tile it is computed in.

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rayon::prelude::*;
use std::collections::HashMap;
use std::num::NonZeroUsize;

/// Calls `f(i, neighbours)` for every point `i` (in parallel; `neighbours` are indices,
/// nearest first, the point itself included) and collects the results in point order.
pub fn for_each_knn<T: Send>(
    points: &[[f64; 3]],
    sources: &[u64],
    tree: &ImmutableKdTree<f64, 3>,
    k: usize,
    f: impl Fn(usize, &[u32], f64) -> T + Sync,
) -> Vec<T> {
    let n = points.len();
    let k = k.min(n).max(1);
    let cell = cell_size(points, k);
    let key = |p: &[f64; 3]| -> [i64; 3] { p.map(|v| (v / cell).floor() as i64) };
    // Points grouped by cell, cells in a deterministic order.
    let mut order: Vec<([i64; 3], u32)> = points
        .iter()
        .enumerate()
        .map(|(i, p)| (key(p), i as u32))
        .collect();
    order.sort_unstable();
    let mut cells: HashMap<[i64; 3], (usize, usize)> = HashMap::new();
    let mut starts = Vec::new();
    let mut i = 0;
    while i < order.len() {
        let c = order[i].0;
        let mut j = i;
        while j < order.len() && order[j].0 == c {
            j += 1;
        }
        cells.insert(c, (i, j));
        starts.push((i, j));
        i = j;
    }
    let kk = NonZeroUsize::new(k).unwrap_or(NonZeroUsize::MIN);
    let per_cell: Vec<Vec<(u32, T)>> = starts
        .par_iter()
        .map(|&(a, b)| {
            let c = order[a].0;
            let mut cand: Vec<u32> = Vec::with_capacity(256);
            for dz in -1..=1 {
                for dy in -1..=1 {
                    for dx in -1..=1 {
                        if let Some(&(s, e)) = cells.get(&[c[0] + dx, c[1] + dy, c[2] + dz]) {
                            cand.extend(order[s..e].iter().map(|o| o.1));
                        }
                    }
                }
            }
            let lo = c.map(|v| (v - 1) as f64 * cell);
            let hi = c.map(|v| (v + 2) as f64 * cell);
            let mut best: Vec<(f64, u64, u32)> = Vec::with_capacity(256);
            let mut ids: Vec<u32> = Vec::with_capacity(k);
            let mut out = Vec::with_capacity(b - a);
            for &(_, qi) in &order[a..b] {
                let q = points[qi as usize];
                // All candidates, then a selection of the k nearest: cheaper than keeping
                // a sorted top-k while scanning.
                best.clear();
                best.extend(cand.iter().map(|&ci| {
                    let p = points[ci as usize];
                    let d = (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2);
                    (d, sources[ci as usize], ci)
                }));
                if best.len() > k {
                    best.select_nth_unstable_by(k - 1, order_key);
                    best.truncate(k);
                }
                best.sort_unstable_by(order_key);
                // The block holds every point within `reach` of q.
                let reach = (0..3)
                    .map(|a| (q[a] - lo[a]).min(hi[a] - q[a]))
                    .fold(f64::INFINITY, f64::min);
                let exact = best.len() == k && best[k - 1].0 <= reach * reach;
                if !exact {
                    // Rare: a sparse neighbourhood. Ask the tree for more than k, then
                    // apply the same tie rule.
                    let more = NonZeroUsize::new((2 * k).min(points.len())).unwrap_or(kk);
                    let found = tree
                        .query(&q)
                        .nearest_n::<SquaredEuclidean<f64>>(more)
                        .execute();
                    best.clear();
                    best.extend(found.iter().map(|r| {
                        let i = r.item;
                        (r.distance, sources[i as usize], i)
                    }));
                    best.sort_by(order_key);
                    best.truncate(k);
                }
                ids.clear();
                ids.extend(best.iter().map(|b| b.2));
                let kth = best.last().map_or(0.0, |b| b.0);
                out.push((qi, f(qi as usize, &ids, kth)));
            }
            out
        })
        .collect();
    let mut slots: Vec<Option<T>> = (0..n).map(|_| None).collect();
    for v in per_cell {
        for (i, t) in v {
            slots[i as usize] = Some(t);
        }
    }
    slots.into_iter().flatten().collect()
}

/// (distance², source, index) order.
#[inline]
fn order_key(a: &(f64, u64, u32), b: &(f64, u64, u32)) -> std::cmp::Ordering {
    a.0.total_cmp(&b.0).then((a.1, a.2).cmp(&(b.1, b.2)))
}

/// A cell size such that a cell on a sampled surface holds about k/2 points: the surface
/// is estimated as in the tiler (half the bounding box's surface).
fn cell_size(points: &[[f64; 3]], k: usize) -> f64 {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in points {
        for a in 0..3 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    let e: Vec<f64> = (0..3).map(|a| (hi[a] - lo[a]).max(0.0)).collect();
    let area = e[0] * e[1] + e[1] * e[2] + e[2] * e[0];
    let c = (area * k as f64 / 2.0 / points.len().max(1) as f64).sqrt();
    if c.is_finite() && c > 0.0 {
        c
    } else {
        e.iter().copied().fold(1.0, f64::max)
    }
}
