//! The memory plan: how pass 2 splits `--memory-budget` between the readers, assembly, the
//! tile table and the buffer pool.

use super::grid::Grid;
use super::manifest::Journal;
use super::{assemble, bin, format, ValidTileParams, MAX_THREADS};
use crate::error::{Error, Result};
use crate::params::ParamError;

/// Splits the memory budget (see ARCHITECTURE.md, "Tiling memory"):
/// - reader: three chunks in flight (decoding, queued, binning), ~100 bytes a point with
///   the LAS map window or LAZ decoder state, capped at 2^19 points a chunk;
/// - assembly: one copy buffer per thread;
/// - the tile table: ~256 bytes a tile;
/// - 16 MiB of slack for allocator fragmentation and channels;
/// - the rest is the buffer pool, in buffers sized so each spill file can hold about two.
pub(super) fn plan_memory(
    params: &ValidTileParams,
    journal: &Journal,
    grid: &Grid,
) -> Result<bin::BinPlan> {
    let budget = params.memory_budget.bytes();
    let per_point = 100u64;
    let chunk_points = ((budget / 8) / (3 * per_point)).clamp(4096, 1 << 19);
    let reader = 3 * per_point * chunk_points;
    let assembly = params.threads.clamp(1, MAX_THREADS) as u64 * assemble::COPY_BYTES as u64;
    // Tiles the pass-1 bounds imply; points outside them add more, charged as they appear
    // (`Binner::buffer_cap`). Only the parameters decide this, so a resumed run plans the
    // same as the first.
    let est_tiles = estimate_tiles(journal, grid) as u64;
    let table = est_tiles * bin::TILE_BYTES;
    let slack = 16u64 << 20;
    let pool = budget
        .checked_sub(reader + assembly + table + slack)
        .filter(|p| *p >= 8 << 20)
        .ok_or_else(|| {
            Error::Param(ParamError::new(
                "memory_budget",
                format!("{}MiB", budget >> 20),
                format!("room for {est_tiles} tiles: give more memory or a larger tile size"),
            ))
        })?;
    let rb = format::record_bytes(journal.params.normals) as u64;
    let buffer_bytes = (pool / (4 * est_tiles.max(1))).clamp(16 << 10, 1 << 20) / rb * rb;
    let threads = params.threads.clamp(1, MAX_THREADS);
    Ok(bin::BinPlan {
        chunk_points: chunk_points as usize,
        buffer_bytes: buffer_bytes as usize,
        pool_bytes: pool,
        tiles_planned: est_tiles as usize,
        writers: (threads / 2).clamp(1, 4),
        checkpoint_points: params.checkpoint_points,
    })
}

/// The number of tiles over pass 1's bounds (in tile units), capped.
fn estimate_tiles(journal: &Journal, grid: &Grid) -> usize {
    let mut n = 1f64;
    for a in 0..grid.mode.dims() {
        let span = (journal.params.max[a] - grid.origin[a]) / grid.size;
        n *= span.max(0.0).floor() + 1.0;
    }
    n.min((1u64 << 24) as f64) as usize
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tiles::grid::Mode;
    use crate::tiles::manifest::test_journal;

    fn options(memory_budget: u64, threads: usize) -> ValidTileParams {
        crate::tiles::TileParams {
            halo: 1.0,
            tile_size: Some(10.0),
            memory_budget: crate::params::ByteSize(memory_budget),
            threads: Some(threads),
            checkpoint_points: 7,
            ..Default::default()
        }
        .check()
        .unwrap()
    }

    fn grid(j: &Journal) -> Grid {
        Grid {
            mode: j.params.mode,
            origin: j.params.origin,
            size: j.params.tile_size,
            halo: j.params.halo,
        }
    }

    #[test]
    fn one_gib_over_fifty_tiles() {
        let j = test_journal(Mode::Xy, 10.0, 1.0, [99.0, 49.0, 0.0], false);
        assert_eq!(estimate_tiles(&j, &grid(&j)), 50);
        let p = plan_memory(&options(1 << 30, 4), &j, &grid(&j)).unwrap();
        // 2^27 bytes for the reader at 300 bytes a chunk point.
        assert_eq!(p.chunk_points, 447_392);
        // The budget less the reader (300 · chunk), 4 copy buffers, 50 tiles and 16 MiB.
        assert_eq!(p.pool_bytes, 918_501_504);
        // A quarter of the pool per tile would be more than 1 MiB: capped.
        assert_eq!(p.buffer_bytes, 1 << 20);
        assert_eq!(p.tiles_planned, 50);
        assert_eq!(p.writers, 2);
        assert_eq!(p.checkpoint_points, 7);
    }

    #[test]
    fn buffers_are_whole_records() {
        let j = test_journal(Mode::Xyz, 10.0, 1.0, [99.0, 99.0, 199.0], true);
        assert_eq!(estimate_tiles(&j, &grid(&j)), 2000);
        let p = plan_memory(&options(256 << 20, 2), &j, &grid(&j)).unwrap();
        assert_eq!(p.chunk_points, 111_848);
        assert_eq!(p.pool_bytes, 213_958_688);
        // pool / (4 · 2000) = 26744, rounded down to 48-byte records.
        assert_eq!(p.buffer_bytes, 26_736);
        assert_eq!(p.buffer_bytes % format::record_bytes(true), 0);
        assert_eq!(p.writers, 1);
    }

    #[test]
    fn too_many_tiles_for_the_budget_are_refused() {
        let j = test_journal(Mode::Xy, 1.0, 0.5, [399.0, 99.0, 0.0], false);
        assert_eq!(estimate_tiles(&j, &grid(&j)), 40_000);
        match plan_memory(&options(64 << 20, 1), &j, &grid(&j)) {
            Err(Error::Param(e)) => {
                assert_eq!(e.key, "memory_budget");
                assert!(e.to_string().contains("40000 tiles"), "{e}");
            }
            other => panic!("expected a parameter error, got {other:?}"),
        }
    }

    #[test]
    fn the_tile_estimate_is_capped() {
        let j = test_journal(Mode::Xyz, 1.0, 0.0, [1e6, 1e6, 1e6], false);
        assert_eq!(estimate_tiles(&j, &grid(&j)), 1 << 24);
    }
}
