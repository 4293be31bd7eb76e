//! The shard plan: which tiles each shard holds, decided from the tiles manifest and the
//! patch parameters alone, before any patch is computed.
//!
//! A shard is a fixed group of consecutive tiles (manifest order), so shard `g`'s bytes
//! depend only on the tiles, the parameters and `g`: a distributed runner can hand each
//! group to its own worker and get the single-machine folder byte for byte. Closing a shard
//! once it *held* `shard_rows` rows (the layout before issue 17) needed the rows of every
//! earlier tile to know where a shard starts.

use super::params::ValidPatchParams;
use crate::tiles::manifest::Manifest as TilesManifest;
use serde::{Deserialize, Serialize};

/// Surface area a seed stands for, in units of S²: seeds are more than S apart and
/// maximal, which on a surface packs like discs of diameter S laid at random until none
/// fits (a jammed random sequential packing covers 0.547 of the plane, so 0.547/(π/4) =
/// 0.697 seeds per S²). Only an estimate for sizing shards; no output but the shard
/// boundaries depends on it.
pub const SEED_AREA: f64 = 1.436;

/// One shard's tiles.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Group {
    /// Tiles `[first, end)` in the tiles manifest's order; never empty.
    pub tiles: [usize; 2],
    /// The shard's file name, `part-{group:05}.parquet`.
    pub file: String,
}

/// The shards of a patch run over one tiling.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Plan {
    /// Core points a shard gathers before it closes (at a tile boundary), from
    /// `shard_rows` through [`core_points_per_shard`].
    pub core_points: u64,
    /// The groups in order; shard `g` holds `groups[g]`.
    pub groups: Vec<Group>,
    /// XXH64 of the tiles manifest the plan was made from (hex), so that a group is not
    /// run against another tiling.
    pub tiles_manifest: String,
}

/// Core points that give about `shard_rows` rows: a tiling of P points over a surface of
/// area A has about A / ([`SEED_AREA`]·S²) seeds, each giving `rotations` rows, so a row
/// costs P·SEED_AREA·S² / (A·rotations) core points. A is estimated as in the tiler and
/// the k-NN grid: half the surface of the tiled points' bounding box (exact for a flat
/// terrain, 12r² against 4πr² for a sphere). Only multiplications and divisions of values
/// the tiles manifest and the parameters record, so every machine gets the same number.
pub fn core_points_per_shard(tm: &TilesManifest, params: &ValidPatchParams) -> u64 {
    let e: Vec<f64> = (0..3)
        .map(|a| (tm.bounds.max[a] - tm.bounds.min[a]).max(0.0))
        .collect();
    let area = e[0] * e[1] + e[1] * e[2] + e[2] * e[0];
    let per_row = tm.points as f64 * SEED_AREA * params.seed_spacing * params.seed_spacing
        / (area * params.rotations.max(1) as f64);
    let points = (params.shard_rows as f64 * per_row).ceil();
    // A degenerate tiling (no area: one point, a line) has no meaningful estimate (an
    // infinite or NaN cost): one shard for all of it. `as` saturates; at least one point,
    // so that a group closes at its first tile however small the cost.
    if points.is_finite() {
        (points as u64).max(1)
    } else {
        u64::MAX
    }
}

/// The groups: consecutive tiles, a group closing at the tile where its core points reach
/// `core_points` (so every group holds at least one tile, and only the last may hold
/// fewer points). Core points because patches belong to the tile whose core holds their
/// seed: rows follow core points, not the halo copies.
pub fn groups(tm: &TilesManifest, core_points: u64) -> Vec<Group> {
    let mut groups = Vec::new();
    let mut first = 0;
    let mut held = 0u64;
    for (i, t) in tm.tiles.iter().enumerate() {
        held = held.saturating_add(t.core);
        if held >= core_points || i + 1 == tm.tiles.len() {
            groups.push(Group {
                tiles: [first, i + 1],
                file: shard_name(groups.len()),
            });
            first = i + 1;
            held = 0;
        }
    }
    groups
}

/// Shard `g`'s file name.
pub fn shard_name(g: usize) -> String {
    format!("part-{g:05}.parquet")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tiles::manifest::TileEntry;

    fn tiling(cores: &[u64]) -> TilesManifest {
        let json = serde_json::json!({
            "version": 1, "mode": "xy", "tile_size": 1.0, "halo": 0.5,
            "origin": [0.0, 0.0, 0.0], "normalize": null, "crs": null, "normals": false,
            "points": cores.iter().sum::<u64>(), "halo_points": 0, "dropped": 0,
            "centroid": [0.0, 0.0, 0.0],
            "bounds": {"min": [0.0, 0.0, 0.0], "max": [10.0, 10.0, 0.0]},
            "inputs": [], "tiles": []
        });
        let mut tm: TilesManifest = serde_json::from_value(json).unwrap();
        tm.tiles = cores
            .iter()
            .enumerate()
            .map(|(i, &core)| TileEntry {
                key: vec![i as i64, 0],
                min: vec![i as f64, 0.0],
                max: vec![i as f64 + 1.0, 1.0],
                core,
                halo: 7,
                file: format!("t{i}"),
                bytes: 0,
                checksum: String::new(),
            })
            .collect();
        tm
    }

    #[test]
    fn a_group_closes_at_the_tile_that_reaches_the_target() {
        let tm = tiling(&[3, 3, 5, 0, 1, 9, 2]);
        let ranges: Vec<[usize; 2]> = groups(&tm, 6).iter().map(|g| g.tiles).collect();
        // 3+3 reaches 6; 5+0+1 reaches 6; 9 alone passes it; 2 is what is left.
        assert_eq!(ranges, vec![[0, 2], [2, 5], [5, 6], [6, 7]]);
        let g = groups(&tm, 6);
        assert_eq!(g[3].file, "part-00003.parquet");
        // A target of one point gives a group per tile but for the empty tile, which joins
        // the next; a huge one, one group.
        let ones: Vec<[usize; 2]> = groups(&tm, 1).iter().map(|g| g.tiles).collect();
        assert_eq!(ones, vec![[0, 1], [1, 2], [2, 3], [3, 5], [5, 6], [6, 7]]);
        assert_eq!(groups(&tm, u64::MAX).len(), 1);
        assert_eq!(groups(&tm, u64::MAX)[0].tiles, [0, 7]);
        assert!(groups(&tiling(&[]), 6).is_empty());
    }

    #[test]
    fn the_target_follows_rows_per_point() {
        let tm = tiling(&[1000; 4]);
        let mut p = crate::patches::PatchParams {
            radius: crate::patches::Radius::Value(1.0),
            ..Default::default()
        }
        .check()
        .unwrap();
        p.seed_spacing = 0.5;
        p.rotations = 2;
        p.shard_rows = 100;
        // 4000 points over 100 units², 0.25·1.436 units² a seed: 278.6 seeds, 557 rows,
        // so 100 rows are 4000·100/557.2 = 717.9 points, rounded up.
        assert_eq!(core_points_per_shard(&tm, &p), 718);
        p.rotations = 4;
        assert_eq!(core_points_per_shard(&tm, &p), 359);
        // No area: one shard.
        let mut flat = tm.clone();
        flat.bounds.max = [10.0, 0.0, 0.0];
        assert_eq!(core_points_per_shard(&flat, &p), u64::MAX);
    }
}
