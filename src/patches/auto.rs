//! `--radius auto`: R from the tiles' measured density, so that the median patch's support
//! (every point within R of its seed) holds about a target number of points k
//! ([`PatchParams::auto_target`](super::PatchParams::auto_target), 64 by default).
//!
//! The rule: sample core points, take each one's distance to its k-th nearest point of
//! its tile (the point itself the first, so that a ball of that radius around it holds k
//! points, as a support counts its seed), and let R be the median of those distances, to
//! 3 significant digits (the estimate is good to about 2%, see
//! [`super::params::AUTO_SAMPLES`]; a short number is one a user can
//! retype). At that R, half the sampled points have at least k points within R, so a seed
//! placed at a typical point has a support of about k.
//!
//! The result is the same to the bit for every thread count and every tiling:
//! - a point is sampled by a hash of its source index (its global identity), never by its
//!   place in a tile; each point is in the core of exactly one tile, so it is sampled once;
//! - a distance is a function of the two points alone, and the median is a sort;
//! - a core point's neighbours within the halo are all in its tile. A sample whose k-th
//!   neighbour lies beyond the halo gets a distance that may depend on the tiling, but both
//!   it and the true one are at least the halo; the stage refuses any R that needs more
//!   than the halo (2R + 7S > halo, so R < halo), and a median below the halo is decided by
//!   the samples below it, which are exact.

use super::extract::{index, load};
use super::manifest::open_tile;
use super::params::{AutoRadius, AUTO_SAMPLES};
use crate::error::{Error, Result};
use crate::tiles::manifest::Manifest as TilesManifest;
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rayon::prelude::*;
use std::num::NonZeroUsize;
use std::path::Path;

/// Salts the sample hash, so the sample is not the same as any other hash of the index.
const SALT: u64 = 0x6175_746f_2d72_6164;

/// What the measurement found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measured {
    /// R: the median distance, to 3 significant digits.
    pub radius: f64,
    /// How: the target and the number of points sampled.
    pub how: AutoRadius,
}

/// Whether the point with source index `source` is one of about `want` sampled out of
/// `total`: the hash, scaled into [0, total), is below `want` (every point when
/// `total ≤ want`).
pub fn sampled(source: u64, total: u64, want: u64) -> bool {
    let h = crate::hash::mix64(source ^ SALT);
    ((u128::from(h) * u128::from(total)) >> 64) < u128::from(want)
}

/// The squared distance from each of `queries` (indices into `points`) to its k-th
/// nearest point of `points`, itself the first; +∞ when there are fewer than k points.
/// Runs on the current rayon pool; the result does not depend on its size.
pub fn kth_distances(
    points: &[[f64; 3]],
    tree: &ImmutableKdTree<f64, 3>,
    queries: &[usize],
    k: NonZeroUsize,
) -> Vec<f64> {
    queries
        .par_iter()
        .map(|&i| {
            let found = tree
                .query(&points[i])
                .nearest_n::<SquaredEuclidean<f64>>(k)
                .execute();
            if found.len() < k.get() {
                f64::INFINITY
            } else {
                found.iter().fold(0.0f64, |m, r| m.max(r.distance))
            }
        })
        .collect()
}

/// R from the samples' squared k-th-neighbour distances: the square root of their lower
/// median, to 3 significant digits. `None` without samples.
pub fn radius_of(d2: Vec<f64>) -> Option<f64> {
    median(d2).map(round3)
}

/// `r` to 3 significant digits, through its decimal form so that the result is the f64
/// nearest the short number (what `--radius 9.87` would give).
fn round3(r: f64) -> f64 {
    if r.is_finite() && r > 0.0 {
        format!("{r:.2e}").parse().unwrap_or(r)
    } else {
        r
    }
}

/// The median of the samples' squared distances, as a distance (no rounding); `None`
/// without samples.
fn median(mut d2: Vec<f64>) -> Option<f64> {
    if d2.is_empty() {
        return None;
    }
    d2.sort_unstable_by(f64::total_cmp);
    Some(d2[(d2.len() - 1) / 2].sqrt())
}

/// Measures R for the tiling in `tiles` (its manifest `tm`), for patches whose seed
/// spacing at radius R is `spacing(R)`, one tile in memory at a time (its points and a
/// k-d tree: less than the patch stage holds for it), on `pool`. Two passes:
/// 1. about [`AUTO_SAMPLES`] core points ([`sampled`]) give a first R₀;
/// 2. the stage's own seed rule at S₀ = `spacing(R₀)` picks seeds, and the
///    [`AUTO_SAMPLES`] core seeds of smallest hash give R. Seeds, not points, are where
///    supports are counted, and they are spread evenly over the surface while points are
///    not: on `autzen_trim.laz` (overlapping flight lines, trees) R₀ = 8.8 gives a median
///    support of 51 where the target is 64.
///
/// Pass 2 needs a halo of 2R₀ + 7S₀ to be tiling-independent; with less, R₀ is returned
/// and the stage refuses that halo.
pub fn measure(
    tiles: &Path,
    tm: &TilesManifest,
    target: usize,
    spacing: &dyn Fn(f64) -> f64,
    pool: &rayon::ThreadPool,
) -> Result<Measured> {
    let k = NonZeroUsize::new(target)
        .ok_or_else(|| Error::Internal("--radius auto with a target of 0 points".into()))?;
    let want = usize::try_from(AUTO_SAMPLES).unwrap_or(usize::MAX);
    let mut d2 = Vec::new();
    for t in &tm.tiles {
        let path = tiles.join(&t.file);
        let tile = open_tile(&path, t)?;
        let core = tile.header().core as usize;
        let picked: Vec<usize> = (0..core)
            .filter(|&i| sampled(tile.source(i), tm.points, AUTO_SAMPLES))
            .collect();
        if picked.is_empty() {
            continue;
        }
        let (points, _) = load(&path, &tile)?;
        drop(tile);
        let tree = index(&path, &points)?;
        d2.extend(pool.install(|| kth_distances(&points, &tree, &picked, k)));
    }
    let points_sampled = d2.len() as u64;
    let first = median(d2).ok_or_else(|| {
        Error::Usage(format!(
            "--radius auto: the tiles in {} hold no points to measure; give --radius",
            tiles.display()
        ))
    })?;
    check_finite(first, target)?;
    let s0 = spacing(first);
    let mut how = AutoRadius {
        target,
        points: points_sampled,
        first: round3(first),
        seeds: 0,
    };
    if tm.tiles.len() > 1 && tm.halo < 2.0 * first + 7.0 * s0 {
        return Ok(Measured {
            radius: how.first,
            how,
        });
    }
    // Pass 2: (hash, source, squared distance) of the `want` core seeds of smallest hash
    // so far, largest first out: the result is the same set whatever the tile order.
    let mut best: std::collections::BinaryHeap<(u64, u64, u64)> = Default::default();
    for t in &tm.tiles {
        let path = tiles.join(&t.file);
        let tile = open_tile(&path, t)?;
        let core = tile.header().core as usize;
        let (points, sources) = load(&path, &tile)?;
        drop(tile);
        if core == 0 {
            continue;
        }
        let seeds = pool.install(|| super::extract::seeds(&points, &sources, s0));
        let top = |b: &std::collections::BinaryHeap<(u64, u64, u64)>| {
            if b.len() < want {
                u64::MAX
            } else {
                b.peek().map_or(u64::MAX, |x| x.0)
            }
        };
        let mut cand: Vec<(u64, u64, usize)> = seeds
            .into_iter()
            .filter(|&s| s < core)
            .map(|s| (crate::hash::mix64(sources[s] ^ SALT), sources[s], s))
            .collect();
        cand.sort_unstable();
        cand.truncate(want);
        cand.retain(|c| c.0 <= top(&best));
        if cand.is_empty() {
            continue;
        }
        let tree = index(&path, &points)?;
        let at: Vec<usize> = cand.iter().map(|c| c.2).collect();
        let d = pool.install(|| kth_distances(&points, &tree, &at, k));
        for (c, d) in cand.iter().zip(d) {
            best.push((c.0, c.1, d.to_bits()));
            if best.len() > want {
                best.pop();
            }
        }
    }
    how.seeds = best.len() as u64;
    let d2: Vec<f64> = best.into_iter().map(|b| f64::from_bits(b.2)).collect();
    let radius = radius_of(d2).unwrap_or(how.first);
    check_finite(radius, target)?;
    Ok(Measured { radius, how })
}

/// Refuses a measured median that is not a usable radius, saying why.
fn check_finite(radius: f64, target: usize) -> Result<()> {
    if radius.is_finite() && radius > 0.0 {
        return Ok(());
    }
    Err(Error::Usage(format!(
        "--radius auto: the median sampled point has {} (R = {radius}); give --radius",
        if radius > 0.0 {
            format!(
                "fewer than {target} points in its tile: the scan is too small for this target (lower --min-points)"
            )
        } else {
            format!(
                "{} others at its own position: the scan is mostly duplicated points",
                target - 1
            )
        }
    )))
}

/// The line that tells the user the chosen radius.
pub fn describe(radius: f64, how: &AutoRadius) -> String {
    if how.seeds == 0 {
        return format!(
            "radius auto: R = {radius} (first estimate: median distance to the {}th nearest point over {} sampled core points)",
            how.target, how.points
        );
    }
    format!(
        "radius auto: R = {radius} (median distance to the {}th nearest point over {} seeds, \
         picked at the spacing of a first R = {} from {} sampled core points)",
        how.target, how.seeds, how.first, how.points
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Uniform random points on the plane z = 0 over [0, side)², density `n / side²`, and
    /// the indices of the central ones (at least `margin` from the edge).
    fn plane(n: usize, side: f64, margin: f64) -> (Vec<[f64; 3]>, Vec<usize>) {
        let mut s = 11u64;
        let mut rnd = || {
            s = crate::hash::lcg(s);
            crate::hash::unit(s)
        };
        let pts: Vec<[f64; 3]> = (0..n).map(|_| [rnd() * side, rnd() * side, 0.0]).collect();
        let inner = (0..n)
            .filter(|&i| pts[i][..2].iter().all(|&v| v > margin && v < side - margin))
            .collect();
        (pts, inner)
    }

    #[test]
    fn a_uniform_plane_gives_the_disc_that_holds_the_target() {
        let (n, side) = (200_000, 100.0);
        let rho = n as f64 / (side * side);
        let (pts, inner) = plane(n, side, 5.0);
        let tree = ImmutableKdTree::new_from_slice(&pts).unwrap();
        let k = NonZeroUsize::new(64).unwrap();
        let q: Vec<usize> = inner
            .iter()
            .copied()
            .filter(|&i| sampled(i as u64, n as u64, AUTO_SAMPLES))
            .collect();
        assert!(q.len() > 2000, "{}", q.len());
        let r = radius_of(kth_distances(&pts, &tree, &q, k)).unwrap();
        let want = (64.0 / (std::f64::consts::PI * rho)).sqrt();
        assert!((r / want - 1.0).abs() < 0.03, "R = {r}, want {want}");
        // And the ball of that radius at the sampled points holds the target, at the median.
        let mut counts: Vec<usize> = q
            .iter()
            .map(|&i| {
                tree.query(&pts[i])
                    .within::<SquaredEuclidean<f64>>(r * r)
                    .execute()
                    .len()
            })
            .collect();
        counts.sort_unstable();
        let median = counts[counts.len() / 2];
        assert!((58..=70).contains(&median), "median support {median}");
    }

    #[test]
    fn the_radius_does_not_depend_on_the_thread_count() {
        let (pts, inner) = plane(30_000, 30.0, 3.0);
        let tree = ImmutableKdTree::new_from_slice(&pts).unwrap();
        let k = NonZeroUsize::new(64).unwrap();
        let run = |threads| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let d = pool.install(|| kth_distances(&pts, &tree, &inner, k));
            (
                d.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                radius_of(d),
            )
        };
        let one = run(1);
        assert_eq!(one, run(3));
        assert_eq!(one, run(1));
    }

    #[test]
    fn sampling_takes_about_the_count_asked_and_every_point_of_a_small_scan() {
        let total = 1_000_000u64;
        let got = (0..total).filter(|&s| sampled(s, total, 4096)).count();
        assert!((3800..4400).contains(&got), "{got}");
        assert!((0..100).all(|s| sampled(s, 100, 4096)));
    }

    #[test]
    fn too_few_points_and_rounding() {
        let pts = [[0.0; 3], [1.0, 0.0, 0.0]];
        let tree = ImmutableKdTree::new_from_slice(&pts).unwrap();
        let d = kth_distances(&pts, &tree, &[0, 1], NonZeroUsize::new(3).unwrap());
        assert_eq!(d, vec![f64::INFINITY; 2]);
        assert_eq!(radius_of(vec![]), None);
        assert_eq!(radius_of(vec![97.4169]), Some(9.87));
        assert_eq!(radius_of(vec![4.0, 1.0, 9.0, 16.0]), Some(2.0));
    }
}
