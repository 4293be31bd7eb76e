//! The tile grid: which tile's core a point belongs to, and which tiles' halos it joins.
//!
//! Tile `k` along an axis has the half-open core interval `[o + k·s, o + (k+1)·s)` where `o`
//! is the grid origin and `s` the tile size. A point belongs to the core of the one tile
//! whose intervals contain it on every tiled axis (x, y in `xy` mode; x, y, z in `xyz`), and
//! to the halo of every other tile whose core box grown by the halo width `H` contains it
//! (closed: `min − H ≤ v ≤ max + H`).
//!
//! Both tests are evaluated with exactly the arithmetic that produces the `min`/`max` values
//! in the manifest (`o + k·s`), so a consumer re-checking a tile against its manifest entry
//! agrees with the tiler to the last bit, even at box edges where `floor((v − o)/s)` alone
//! could be off by one.

use serde::{Deserialize, Serialize};

/// How the grid divides space.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Columns over x and y, unbounded in z: aerial and terrestrial scans of terrain.
    Xy,
    /// Cubes: scanned objects.
    Xyz,
}

impl Mode {
    /// The number of tiled axes.
    pub fn dims(self) -> usize {
        match self {
            Mode::Xy => 2,
            Mode::Xyz => 3,
        }
    }

    /// The lower-case name used on the command line and in the manifest.
    pub fn name(self) -> &'static str {
        match self {
            Mode::Xy => "xy",
            Mode::Xyz => "xyz",
        }
    }
}

impl std::str::FromStr for Mode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "xy" => Ok(Mode::Xy),
            "xyz" => Ok(Mode::Xyz),
            _ => Err(format!("{s:?}: expected xy or xyz")),
        }
    }
}

impl std::fmt::Display for Mode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A tile's integer coordinates. In `xy` mode the third entry is always 0.
pub type Key = [i64; 3];

/// The largest tile index magnitude accepted. A point further out than this many tiles
/// from the origin means the header bounds the grid was built from are wrong, or the tile
/// size is absurdly small; either way we refuse rather than create a billion tiles.
pub const MAX_INDEX: i64 = 1 << 31;

/// A regular grid with a halo.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Grid {
    /// Which axes are tiled.
    pub mode: Mode,
    /// The corner of tile `[0, 0, 0]`.
    pub origin: [f64; 3],
    /// The edge length of a tile's core.
    pub size: f64,
    /// The halo width `H`.
    pub halo: f64,
}

/// Per-axis halo flags of a point in its core tile ([`Grid::near_mask`]).
pub type NearMask = u8;

/// The neighbour slots of a [`NearMask`]: bit `(dx + 1) + 3(dy + 1) + 9(dz + 1)` for each
/// offset whose every non-zero axis is flagged on its side, the tile itself (13) excluded.
pub const fn halo_slots(mask: NearMask) -> u32 {
    let mut slots = 0u32;
    let mut s = 0;
    while s < 27 {
        let d = [s % 3, (s / 3) % 3, s / 9];
        let mut a = 0;
        let mut ok = s != 13;
        while a < 3 {
            // d = 0: the offset −1 needs the lower flag; 2: +1 needs the upper.
            ok &= match d[a] {
                0 => mask >> (2 * a) & 1 == 1,
                2 => mask >> (2 * a + 1) & 1 == 1,
                _ => true,
            };
            a += 1;
        }
        if ok {
            slots |= 1 << s;
        }
        s += 1;
    }
    slots
}

/// A [`stage_axis`] flag: the estimate is not settled (off by one at an edge, far out, or
/// NaN), so the exact path ([`Grid::core_key_by`]) decides.
pub const UNSETTLED: u8 = 0x80;

crate::dict::simd::multiversion! {
    /// One tiled axis `a` of a block of coordinates `v`: each value's tile index into
    /// `index`, and into `flags` its halo bits `2a`, `2a + 1` ([`Grid::near_mask`])
    /// or [`UNSETTLED`].
    ///
    /// Same bits as [`Grid::core_key_by`] then [`Grid::near_mask`] wherever the estimate
    /// settles: the edges are `origin + k·size` with `k` held as an exact f64
    /// (`|k| < 2^30`), and the tests are the same expressions. What it drops is their
    /// branches and the per-point order: near a halo a quarter of the time at 1,024 tiles,
    /// which the branchy form mispredicted (perf: 41 ns a point in the binner's staging),
    /// and the loop vectorises. The floor is round-to-nearest by adding and removing
    /// 1.5·2^52 (exact for |x| < 2^51), then one step down where that rounded up; the
    /// integer is read from the bits of `t + 1.5·2^52` (whose ulp is 1), which Rust's
    /// saturating `as i64` would have cost a third of the staging's time (perf).
    #[allow(clippy::too_many_arguments)]
    pub fn stage_axis(
        v: &[f64],
        origin: f64,
        size: f64,
        inv_size: f64,
        halo: f64,
        a: usize,
        index: &mut [i64],
        flags: &mut [u8],
    ) => stage_axis_impl
}

#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn stage_axis_impl(
    v: &[f64],
    origin: f64,
    size: f64,
    inv_size: f64,
    halo: f64,
    a: usize,
    index: &mut [i64],
    flags: &mut [u8],
) {
    const LIMIT: f64 = (MAX_INDEX / 2) as f64;
    const ROUND: f64 = 6_755_399_441_055_744.0; // 1.5 · 2^52
    let shift = 2 * a as u32;
    for ((&v, k), fl) in v.iter().zip(index.iter_mut()).zip(flags.iter_mut()) {
        let f = (v - origin) * inv_size;
        // NaN fails this too.
        let inside = f.abs() < LIMIT;
        let f = if inside { f } else { 0.0 };
        let r = (f + ROUND) - ROUND;
        let t = if r > f { r - 1.0 } else { r };
        let (lo, hi) = (origin + t * size, origin + (t + 1.0) * size);
        let settled = inside & (v >= lo) & (v < hi);
        let near = u8::from(v <= lo + halo) | (u8::from(v >= hi - halo) << 1);
        // |t| < 2^30: t + ROUND is exact and its bits are ROUND's plus t.
        *k = (t + ROUND).to_bits() as i64 - ROUND.to_bits() as i64;
        *fl |= (near << shift) | if settled { 0 } else { UNSETTLED };
    }
}

/// The tile offset of a [`halo_slots`] slot.
pub const fn slot_offset(slot: u32) -> [i64; 3] {
    [
        (slot % 3) as i64 - 1,
        ((slot / 3) % 3) as i64 - 1,
        (slot / 9) as i64 - 1,
    ]
}

/// The halo tiles of one point along each axis: inclusive index ranges.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HaloRange {
    /// Smallest and largest tile index, per axis.
    pub lo: [i64; 3],
    /// Largest tile index, per axis.
    pub hi: [i64; 3],
}

/// `f64::floor` without the call: the default x86-64 target has no SSE4.1 `roundsd`, so
/// `floor` is a libm function, 4 % of a tiling's samples at 1,024 tiles (perf), all from
/// the binner's per-point core key. Equal to `floor` for every input but the sign of a
/// zero (−0.0 gives 0.0); NaN and |x| ≥ 2^52 (already integers) pass through.
#[inline(always)]
pub(crate) fn floor_fast(x: f64) -> f64 {
    const BIG: f64 = 4_503_599_627_370_496.0; // 2^52
    if x.is_nan() || x.abs() >= BIG {
        return x;
    }
    let t = x as i64 as f64;
    if t > x {
        t - 1.0
    } else {
        t
    }
}

impl Grid {
    /// The lower edge of tile index `k` along `axis`, exactly as the manifest records it.
    #[inline]
    pub fn edge(&self, axis: usize, k: i64) -> f64 {
        self.origin[axis] + k as f64 * self.size
    }

    /// The core box of tile `key`: `(min, max)` over the tiled axes (the z entries are
    /// infinite in `xy` mode).
    pub fn core_box(&self, key: Key) -> ([f64; 3], [f64; 3]) {
        let mut min = [f64::NEG_INFINITY; 3];
        let mut max = [f64::INFINITY; 3];
        for a in 0..self.mode.dims() {
            min[a] = self.edge(a, key[a]);
            max[a] = self.edge(a, key[a] + 1);
        }
        (min, max)
    }

    /// The core tile index of coordinate `v` along `axis`, or `None` when it lies beyond
    /// [`MAX_INDEX`] tiles from the origin.
    #[inline]
    pub fn core_index(&self, axis: usize, v: f64) -> Option<i64> {
        let f = floor_fast((v - self.origin[axis]) / self.size);
        if f.is_nan() || f.abs() >= MAX_INDEX as f64 {
            return None;
        }
        let mut k = f as i64;
        // The division rounds; settle the edge cases with the manifest's own arithmetic.
        // One step suffices unless the tile size is near f64's resolution at v, which the
        // tiler refuses up front; a few more steps, then give up rather than loop.
        for _ in 0..4 {
            if v < self.edge(axis, k) {
                k -= 1;
            } else if v >= self.edge(axis, k + 1) {
                k += 1;
            } else {
                return Some(k);
            }
        }
        None
    }

    /// [`Grid::core_key`] with the division replaced by a multiplication by `inv_size`
    /// (`1 / size`, computed once by the caller): the estimate may be a tile off, which
    /// the same edge tests settle, so the key is the same. Two dependent divisions a point
    /// were most of the binner's per-point time (perf).
    #[inline]
    pub fn core_key_by(&self, p: [f64; 3], inv_size: f64) -> Option<Key> {
        let mut key = [0i64; 3];
        for (a, out) in key.iter_mut().enumerate().take(self.mode.dims()) {
            let v = p[a];
            let f = floor_fast((v - self.origin[a]) * inv_size);
            // Far out, or not a number: the exact path decides (and refuses).
            if f.is_nan() || f.abs() >= (MAX_INDEX / 2) as f64 {
                *out = self.core_index(a, v)?;
                continue;
            }
            let mut k = f as i64;
            let mut settled = false;
            for _ in 0..4 {
                if v < self.edge(a, k) {
                    k -= 1;
                } else if v >= self.edge(a, k + 1) {
                    k += 1;
                } else {
                    settled = true;
                    break;
                }
            }
            *out = if settled { k } else { self.core_index(a, v)? };
        }
        Some(key)
    }

    /// Which neighbours' grown boxes may hold `p`, in core tile `core`: bit `2a` when it
    /// lies within H of the tile's lower edge on axis `a` (tile `k − 1`'s grown box ends at
    /// `lo + H`, closed), bit `2a + 1` within H of its upper edge. Non-zero exactly when
    /// [`Grid::near_halo`] is true.
    #[inline]
    pub fn near_mask(&self, p: [f64; 3], core: Key) -> NearMask {
        let h = self.halo;
        let mut mask = 0;
        for (a, &v) in p.iter().enumerate().take(self.mode.dims()) {
            let (lo, hi) = (self.edge(a, core[a]), self.edge(a, core[a] + 1));
            mask |= (u8::from(v <= lo + h) | (u8::from(v >= hi - h) << 1)) << (2 * a);
        }
        mask
    }

    /// True when a point's halo tiles are exactly its [`NearMask`]'s neighbours, one tile
    /// either way per flagged axis ([`halo_slots`]), as [`Grid::halo_range`] would walk
    /// them. That holds when H ≤ size / 2: the walk's second step would need
    /// `edge(k − 1) + H ≥ v ≥ edge(k)`, short of the edge by size/2 in exact arithmetic,
    /// while the f64 edges are off by a few ulps of the coordinates: the grid refuses a
    /// tile size under 10⁻⁹ of their magnitude, so that is under 10⁻⁶ of the size.
    pub fn halo_by_mask(&self) -> bool {
        self.halo <= 0.5 * self.size
    }

    /// The core tile of point `p`, or `None` when it is too far from the origin.
    #[inline]
    pub fn core_key(&self, p: [f64; 3]) -> Option<Key> {
        let mut key = [0i64; 3];
        for (a, k) in key.iter_mut().enumerate().take(self.mode.dims()) {
            *k = self.core_index(a, p[a])?;
        }
        Some(key)
    }

    /// The tiles (the core tile `core` included) whose grown boxes contain `p`, as index
    /// ranges per axis; `None` when `p` is farther than `H` from every edge of its core
    /// tile, the common case, which costs two comparisons per axis.
    #[inline]
    pub fn halo_range(&self, p: [f64; 3], core: Key) -> Option<HaloRange> {
        if !self.near_halo(p, core) {
            return None;
        }
        let h = self.halo;
        let dims = self.mode.dims();
        let mut r = HaloRange { lo: core, hi: core };
        for (a, &v) in p.iter().enumerate().take(dims) {
            // Walk outwards while the neighbour's grown box still contains v; H may exceed
            // the tile size, so this can go several tiles.
            while r.lo[a] - 1 > -MAX_INDEX && self.edge(a, r.lo[a]) + h >= v {
                // Tile lo−1 spans [edge(lo−1), edge(lo)]; grown, it ends at edge(lo) + H.
                r.lo[a] -= 1;
            }
            while r.hi[a] + 1 < MAX_INDEX && self.edge(a, r.hi[a] + 1) - h <= v {
                r.hi[a] += 1;
            }
        }
        Some(r)
    }

    /// Whether `p`, in core tile `core`, lies within H of an edge of that tile's box (closed):
    /// only then can a neighbour's grown box hold it, so only then is
    /// [`Grid::halo_range`] `Some`.
    #[inline]
    pub fn near_halo(&self, p: [f64; 3], core: Key) -> bool {
        let h = self.halo;
        p.iter().enumerate().take(self.mode.dims()).any(|(a, &v)| {
            let (lo, hi) = (self.edge(a, core[a]), self.edge(a, core[a] + 1));
            // Tile k−1's grown box ends at `lo + H` (closed), tile k+1's starts at `hi − H`.
            v <= lo + h || v >= hi - h
        })
    }

    /// True when `p` lies in the core box of `key` grown by `H` (closed), evaluated exactly
    /// as a consumer of the manifest would.
    pub fn in_grown_box(&self, key: Key, p: [f64; 3]) -> bool {
        (0..self.mode.dims()).all(|a| {
            p[a] >= self.edge(a, key[a]) - self.halo && p[a] <= self.edge(a, key[a] + 1) + self.halo
        })
    }
}

/// The number of points (core plus halo) an automatically sized tile aims at. At the 48
/// bytes a point takes in a tile file with normals, that is ~190 MB per tile: small enough
/// that the patch stage holds one tile per thread comfortably, large enough that the halo
/// (duplicated work) stays a small fraction.
pub const TARGET_TILE_POINTS: f64 = 4.0e6;

/// Chooses a tile size from the point count and bounds so that a tile plus its halo holds
/// about [`TARGET_TILE_POINTS`].
///
/// `xy` mode assumes the points cover the xy bounding box evenly (terrain). `xyz` mode
/// assumes they sample a surface (a scanned object), whose area is estimated as half the
/// bounding box's surface, `ex·ey + ey·ez + ez·ex` (a sphere of diameter D: 3D², true
/// value πD²); a cube of side t then holds about t² of it. The result is rounded to three
/// significant digits, so manifests read well and the choice is stable.
pub fn auto_tile_size(mode: Mode, points: u64, min: [f64; 3], max: [f64; 3], halo: f64) -> f64 {
    let e: Vec<f64> = (0..3).map(|a| (max[a] - min[a]).max(0.0)).collect();
    let longest = e[..mode.dims()].iter().copied().fold(0.0, f64::max);
    // One tile covering everything: a little larger than the extent so the maximum
    // coordinate is not alone in a second tile.
    let whole = if longest > 0.0 {
        longest * (1.0 + 1e-6)
    } else {
        1.0
    };
    let area = match mode {
        Mode::Xy => e[0] * e[1],
        Mode::Xyz => e[0] * e[1] + e[1] * e[2] + e[2] * e[0],
    };
    if points as f64 <= TARGET_TILE_POINTS || area.is_nan() || area <= 0.0 {
        return round3(whole);
    }
    let density = points as f64 / area;
    let with_halo = (TARGET_TILE_POINTS / density).sqrt();
    // At least the halo width: below that a tile would be mostly halo.
    let mut s = (with_halo - 2.0 * halo).max(halo).max(with_halo / 4.0);
    // At most about a million tiles (xy) or four million (xyz).
    s = s.max(match mode {
        Mode::Xy => longest / 1024.0,
        Mode::Xyz => longest / 160.0,
    });
    round3(s.min(whole))
}

/// Rounds to three significant digits, upwards, so a single-tile size still covers.
fn round3(v: f64) -> f64 {
    if v.is_nan() || v <= 0.0 || !v.is_finite() {
        return 1.0;
    }
    let mag = 10f64.powi(v.log10().floor() as i32 - 2);
    let r = (v / mag).ceil() * mag;
    // Subnormal extents underflow `mag`; keep v then.
    if r.is_finite() && r > 0.0 {
        r
    } else {
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn floor_fast_equals_floor() {
        let mut x = 0x1234_5678_u64;
        let mut values = vec![
            0.0,
            -0.0,
            0.5,
            -0.5,
            1.0,
            -1.0,
            2.5,
            -2.5,
            1e15 + 0.5,
            -1e15 - 0.5,
            4.5e15,
            -4.5e15,
            9.1e18,
            -9.3e18,
            1e300,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::MIN_POSITIVE,
            -f64::MIN_POSITIVE,
            0.999_999_999_999_999_9,
            -0.999_999_999_999_999_9,
        ];
        for _ in 0..10_000 {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            values.push(f64::from_bits(x));
            values.push((x >> 11) as f64 / 1024.0 - 4e12);
        }
        let sign = 1u64 << 63;
        for v in values {
            assert_eq!(
                floor_fast(v).to_bits() | sign,
                v.floor().to_bits() | sign,
                "{v}"
            );
        }
        assert!(floor_fast(f64::NAN).is_nan());
    }

    fn grid(mode: Mode, s: f64, h: f64) -> Grid {
        Grid {
            mode,
            origin: [0.1, -3.0, 7.0],
            size: s,
            halo: h,
        }
    }

    /// `n` points uniform in [−3, 3)³ from the generator seeded with `seed`.
    fn random_points(seed: u64, n: usize) -> Vec<[f64; 3]> {
        let mut rng = seed;
        (0..n)
            .map(|_| {
                [0; 3].map(|_| {
                    rng = crate::hash::lcg(rng);
                    crate::hash::unit(rng) * 6.0 - 3.0
                })
            })
            .collect()
    }

    /// The reference: every tile within a few of the core, tested one by one.
    fn brute_halo(g: &Grid, p: [f64; 3]) -> Vec<Key> {
        let core = g.core_key(p).unwrap();
        let mut out = Vec::new();
        let span = (g.halo / g.size).ceil() as i64 + 2;
        let zr = if g.mode == Mode::Xy {
            0..=0
        } else {
            -span..=span
        };
        for dx in -span..=span {
            for dy in -span..=span {
                for dz in zr.clone() {
                    let k = [core[0] + dx, core[1] + dy, core[2] + dz];
                    if k != core && g.in_grown_box(k, p) {
                        out.push(k);
                    }
                }
            }
        }
        out.sort();
        out
    }

    fn fast_halo(g: &Grid, p: [f64; 3]) -> Vec<Key> {
        let core = g.core_key(p).unwrap();
        let mut out = Vec::new();
        if let Some(r) = g.halo_range(p, core) {
            for x in r.lo[0]..=r.hi[0] {
                for y in r.lo[1]..=r.hi[1] {
                    for z in r.lo[2]..=r.hi[2] {
                        let k = [x, y, z];
                        if k != core {
                            out.push(k);
                        }
                    }
                }
            }
        }
        out.sort();
        out
    }

    #[test]
    fn core_contains_point_with_manifest_arithmetic() {
        let g = grid(Mode::Xyz, 0.3, 0.05);
        let mut rng = 12345u64;
        for _ in 0..20000 {
            let mut p = [0.0; 3];
            for v in &mut p {
                rng = crate::hash::lcg(rng);
                *v = crate::hash::unit(rng) * 20.0 - 10.0;
            }
            let k = g.core_key(p).unwrap();
            let (min, max) = g.core_box(k);
            for a in 0..3 {
                assert!(min[a] <= p[a] && p[a] < max[a], "{p:?} not in {k:?}");
            }
        }
        // Exactly on edges.
        for k in -5..5 {
            let v = g.edge(0, k);
            assert_eq!(g.core_index(0, v), Some(k));
        }
    }

    #[test]
    fn halo_matches_brute_force_including_edges_and_wide_halos() {
        for (mode, s, h) in [
            (Mode::Xy, 1.0, 0.1),
            (Mode::Xyz, 0.5, 0.2),
            (Mode::Xyz, 0.25, 0.6),
            (Mode::Xy, 2.0, 0.0),
        ] {
            let g = grid(mode, s, h);
            let mut pts = random_points(99, 4000);
            // Points exactly on edges and exactly H away from them.
            for k in -3..3 {
                let e = g.edge(0, k);
                pts.push([e, 0.0, 7.0]);
                pts.push([e + h, 0.0, 7.0]);
                pts.push([e - h, g.edge(1, k), g.edge(2, k) + h]);
            }
            for p in pts {
                assert_eq!(
                    fast_halo(&g, p),
                    brute_halo(&g, p),
                    "{mode:?} s={s} h={h} {p:?}"
                );
            }
        }
    }

    /// The binner's staged path: [`stage_axis`] over a block, the exact path where it is
    /// unsettled, and the halo tiles from the mask's [`halo_slots`] where
    /// [`Grid::halo_by_mask`] holds.
    fn staged(g: &Grid, pts: &[[f64; 3]]) -> Vec<Option<(Key, NearMask, Vec<Key>)>> {
        let n = pts.len();
        let inv = 1.0 / g.size;
        let (mut index, mut flags) = ([vec![0; n], vec![0; n], vec![0; n]], vec![0u8; n]);
        for (a, ix) in index.iter_mut().enumerate().take(g.mode.dims()) {
            let v: Vec<f64> = pts.iter().map(|p| p[a]).collect();
            stage_axis(&v, g.origin[a], g.size, inv, g.halo, a, ix, &mut flags);
        }
        (0..n)
            .map(|i| {
                let (key, mask) = if flags[i] & UNSETTLED == 0 {
                    let mut key = [0i64; 3];
                    for a in 0..g.mode.dims() {
                        key[a] = index[a][i];
                    }
                    (key, flags[i])
                } else {
                    let key = g.core_key_by(pts[i], inv)?;
                    (key, g.near_mask(pts[i], key))
                };
                let mut halo: Vec<Key> = (0..27)
                    .filter(|&s| halo_slots(mask) >> s & 1 == 1)
                    .map(|s| {
                        let d = slot_offset(s);
                        [key[0] + d[0], key[1] + d[1], key[2] + d[2]]
                    })
                    .collect();
                halo.sort();
                Some((key, mask, halo))
            })
            .collect()
    }

    #[test]
    fn the_staged_keys_masks_and_halo_slots_equal_the_exact_path() {
        for (mode, s, h) in [
            (Mode::Xy, 1.0, 0.1),
            (Mode::Xyz, 0.5, 0.2),
            (Mode::Xyz, 0.5, 0.25),
            (Mode::Xy, 2.0, 0.0),
            (Mode::Xy, 0.3, 0.15),
        ] {
            let g = grid(mode, s, h);
            assert!(g.halo_by_mask());
            let mut pts = random_points(5, 4000);
            // On edges, H away, and one ulp either side of both: where the estimate from
            // the multiplication is a tile off and the exact path must settle it.
            for k in -4..4 {
                for e in [g.edge(0, k), g.edge(0, k) + h, g.edge(0, k) - h] {
                    for v in [e, e.next_down(), e.next_up()] {
                        pts.push([v, g.edge(1, k).next_down(), g.edge(2, -k)]);
                        pts.push([v, 0.0, v]);
                    }
                }
            }
            pts.push([f64::NAN, 0.0, 0.0]);
            pts.push([1e300, 0.0, 0.0]);
            for (p, got) in pts.iter().zip(staged(&g, &pts)) {
                let Some(core) = g.core_key(*p) else {
                    assert!(got.is_none(), "{p:?}: {got:?}");
                    continue;
                };
                let (key, mask, halo) = got.expect("placed");
                assert_eq!(key, core, "{mode:?} s={s} h={h} {p:?}");
                assert_eq!(mask != 0, g.near_halo(*p, core), "{p:?}");
                assert_eq!(mask, g.near_mask(*p, core), "{p:?}");
                assert_eq!(halo, fast_halo(&g, *p), "{mode:?} s={s} h={h} {p:?}");
                assert_eq!(halo, brute_halo(&g, *p), "{mode:?} s={s} h={h} {p:?}");
            }
        }
        // Wider halos take the walk.
        assert!(!grid(Mode::Xy, 1.0, 0.6).halo_by_mask());
    }

    #[test]
    fn far_points_are_refused_not_wrapped() {
        let g = grid(Mode::Xy, 1e-9, 0.0);
        assert_eq!(g.core_key([1e9, 0.0, 0.0]), None);
    }

    #[test]
    fn auto_size_aims_at_target_and_covers_small_inputs() {
        // 100M points over 1 km²: 100 pts/m², 4M points need 200 m with the halo.
        let s = auto_tile_size(Mode::Xy, 100_000_000, [0.0; 3], [1000.0, 1000.0, 50.0], 2.0);
        assert!((190.0..=200.0).contains(&s), "{s}");
        // A small input is one tile.
        let s = auto_tile_size(Mode::Xyz, 5500, [-1.0; 3], [1.0; 3], 0.5);
        assert!(s >= 2.0, "{s}");
        let g = Grid {
            mode: Mode::Xyz,
            origin: [-1.0; 3],
            size: s,
            halo: 0.5,
        };
        assert_eq!(g.core_key([1.0, 1.0, 1.0]), Some([0, 0, 0]));
        // Degenerate bounds do not give zero or NaN.
        let s = auto_tile_size(Mode::Xy, 10_000_000, [5.0; 3], [5.0; 3], 1.0);
        assert!(s > 0.0 && s.is_finite());
    }
}
