//! Pass 2: stream every input and bin its points into per-tile spill files.
//!
//! Threads: one reader per input (decoding on the tiling's rayon pool) feeds `Batch`es
//! through a bounded channel to the binner (the calling thread), which appends each point's
//! record to its core tile's buffer and to the halo buffer of every neighbour whose grown
//! box holds it. Full buffers go through bounded channels to the writer threads, which
//! append them to `KEY.core` / `KEY.halo` spill files (open-append through a small LRU of
//! open files, so descriptors stay bounded however many tiles there are) and hand the
//! emptied buffer back. Buffers come from a fixed pool: when it runs dry the binner flushes
//! its fullest partial buffer and waits for one to come back, so memory stays within the
//! budget whatever the tile count.
//!
//! Order, hence bytes, is deterministic: the binner handles points in input order, and all
//! buffers of one tile go to the same writer, whose channel is FIFO. The thread count
//! changes only who decodes, never the order.
//!
//! Checkpoints: every `checkpoint_points` points and at the end of each input the binner
//! flushes every partial buffer, waits until the writers have written everything (a barrier
//! message), and rewrites the journal with each spill's length. A rerun truncates every
//! spill back to those lengths and resumes after the last checkpointed record, so a
//! `kill -9` at any moment neither loses nor duplicates a point.
//!
//! The code: `reader.rs` runs one reader thread per input and feeds its batches to the
//! binner, checkpointing; `binner.rs` places each point in its core and halo tiles' buffers;
//! `pool.rs` is the fixed pool those buffers come from; `writer.rs` appends full buffers to
//! the spill files. This file names the spill files and starts and stops the threads.

mod binner;
mod pool;
mod reader;
mod writer;

use super::format::{header_bytes, record_bytes};
use super::grid::{Grid, Key};
use super::inputs::Input;
use super::manifest::Journal;
use super::sum_counts;
use crate::error::{Error, Result};
use crate::progress::{Observer, Phase};
use binner::{dense_dims, dense_len, Binner};
use crossbeam::channel::{bounded, unbounded};
use pool::Pool;
use reader::bin_inputs;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use writer::{writer, Msg};

/// A core spill file or buffer (`KEY.core`).
const CORE: usize = 0;
/// A halo spill file or buffer (`KEY.halo`).
const HALO: usize = 1;

/// What one tile costs besides its buffers: its `TileBins`, id-table entries, its journal
/// entries (old and new copies side by side at a checkpoint) and their JSON text.
pub(super) const TILE_BYTES: u64 = 1024;

/// The name of a tile, used for its spill and tile files: `ix_iy` or `ix_iy_iz`.
pub(super) fn tile_name(key: Key, dims: usize) -> String {
    key[..dims]
        .iter()
        .map(|k| k.to_string())
        .collect::<Vec<_>>()
        .join("_")
}

/// A spill file's path.
pub(super) fn spill_path(dir: &Path, key: Key, dims: usize, kind: usize) -> PathBuf {
    let ext = if kind == CORE { "core" } else { "halo" };
    dir.join(format!("{}.{ext}", tile_name(key, dims)))
}

/// How pass 2 may use memory and threads.
#[derive(Debug, Clone, Copy)]
pub(super) struct BinPlan {
    /// Points per reader chunk.
    pub(crate) chunk_points: usize,
    /// Bytes per pool buffer.
    pub(crate) buffer_bytes: usize,
    /// Bytes the pool may hold.
    pub(crate) pool_bytes: u64,
    /// Tiles the plan reserved table memory for.
    pub(crate) tiles_planned: usize,
    /// Writer threads.
    pub(crate) writers: usize,
    /// Points between checkpoints.
    pub(crate) checkpoint_points: u64,
}

/// Runs pass 2 from where `journal` says, checkpointing into `journal_path`. Points
/// decoded are reported as [`Phase::TileRead`], core records written as
/// [`Phase::TileWritten`], each from the counts a resumed run starts with.
#[allow(clippy::too_many_arguments)]
pub(super) fn run(
    inputs: &[Input],
    grid: Grid,
    journal: &mut Journal,
    journal_path: &Path,
    spill_dir: &Path,
    scratch_dir: &Path,
    plan: BinPlan,
    pool: &rayon::ThreadPool,
    observer: &dyn Observer,
) -> Result<()> {
    let normals = journal.params.normals;
    let dims = grid.mode.dims();
    let header_bytes = header_bytes(normals);
    let dense_dims = dense_dims(&grid, journal.params.max);
    let failed = AtomicBool::new(false);
    let (free_tx, free_rx) = unbounded::<Vec<u8>>();
    let mut senders = Vec::new();
    let mut receivers = Vec::new();
    for _ in 0..plan.writers {
        let (tx, rx) = bounded::<Msg>(64);
        senders.push(tx);
        receivers.push(rx);
    }
    let total = sum_counts(&journal.params.counts);
    observer.begin(Phase::TileRead, total);
    observer.begin(Phase::TileWritten, total);
    let already: u64 = journal.spills.iter().map(|s| s.core).sum();
    observer.position(Phase::TileWritten, already);
    observer.position(
        Phase::TileRead,
        sum_counts(&journal.params.counts[..journal.next_input.min(inputs.len())])
            .saturating_add(journal.next_record),
    );

    std::thread::scope(|s| -> Result<()> {
        let handles: Vec<_> = receivers
            .into_iter()
            .map(|rx| {
                let free = free_tx.clone();
                let failed = &failed;
                s.spawn(move || writer(rx, free, spill_dir, dims, header_bytes, failed, observer))
            })
            .collect();
        drop(free_tx);
        let mut binner = Binner {
            grid,
            normalize: journal.params.normalize,
            normals,
            rb: record_bytes(normals),
            plan,
            tiles: Vec::new(),
            dense: vec![u32::MAX; dense_len(dense_dims)],
            dense_dims,
            ids: HashMap::default(),
            last: None,
            writers: &senders,
            pool: Pool::new(free_rx, &plan),
            failed: &failed,
            stages: Default::default(),
            gathered: Vec::new(),
            near_run: Vec::new(),
        };
        // Resume: the spill files hold exactly the journal's counts.
        for e in &journal.spills {
            let id = binner.id(e.key) as usize;
            binner.tiles[id].counts = [e.core, e.halo];
        }
        let result = bin_inputs(
            &mut binner,
            inputs,
            journal,
            journal_path,
            scratch_dir,
            pool,
            observer,
            s,
        );
        // Stop the writers whatever happened, then report the first error.
        drop(binner);
        drop(senders);
        let mut first: Option<Error> = result.err();
        for h in handles {
            let r = h
                .join()
                .unwrap_or_else(|_| Err(Error::Internal("a spill writer panicked".into())));
            if let Err(e) = r {
                // A writer's own error (EFBIG, ENOSPC) explains a "writer failed".
                if first
                    .as_ref()
                    .is_none_or(|f| matches!(f, Error::Internal(m) if m.contains("spill writer")))
                {
                    first = Some(e);
                }
            }
        }
        observer.end(Phase::TileRead);
        observer.end(Phase::TileWritten);
        first.map_or(Ok(()), Err)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tiles_and_spill_files_are_named_by_their_tiled_axes() {
        assert_eq!(tile_name([3, -2, 7], 2), "3_-2");
        assert_eq!(tile_name([3, -2, 7], 3), "3_-2_7");
        let dir = Path::new("/s");
        assert_eq!(spill_path(dir, [0, 1, 0], 2, CORE), dir.join("0_1.core"));
        assert_eq!(spill_path(dir, [0, 1, 5], 3, HALO), dir.join("0_1_5.halo"));
    }
}
