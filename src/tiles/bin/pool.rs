//! The buffer pool: a fixed budget of equal buffers shared by every tile. Writers return
//! each buffer once written; when none is free and the cap is reached, the binner flushes
//! and waits ([`Pool::wait`]), so memory stays within the budget whatever the tile count.

use super::writer::writer_failed;
use super::{BinPlan, TILE_BYTES};
use crate::error::{Error, Result};
use crossbeam::channel::{Receiver, RecvTimeoutError};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// The buffers pass 2 may hold: those the writers returned, and how many exist.
pub(super) struct Pool {
    /// Emptied buffers coming back from the writers.
    free: Receiver<Vec<u8>>,
    /// Buffers allocated so far.
    allocated: usize,
    /// Bytes per buffer.
    buffer_bytes: usize,
    /// Bytes the pool may hold.
    pool_bytes: u64,
    /// Tiles the plan reserved table memory for.
    tiles_planned: usize,
}

impl Pool {
    /// A pool sized by `plan`, its buffers coming back through `free`.
    pub(super) fn new(free: Receiver<Vec<u8>>, plan: &BinPlan) -> Self {
        Pool {
            free,
            allocated: 0,
            buffer_bytes: plan.buffer_bytes,
            pool_bytes: plan.pool_bytes,
            tiles_planned: plan.tiles_planned,
        }
    }

    /// A returned buffer, or a new one while fewer than [`Pool::cap`] exist; `None` when
    /// the pool is dry.
    pub(super) fn try_take(&mut self, tiles: usize) -> Result<Option<Vec<u8>>> {
        if let Ok(b) = self.free.try_recv() {
            return Ok(Some(b));
        }
        if self.allocated < self.cap(tiles)? {
            self.allocated += 1;
            return Ok(Some(Vec::with_capacity(self.buffer_bytes)));
        }
        Ok(None)
    }

    /// The pool's buffer count, less what tiles beyond the plan's estimate cost
    /// ([`TILE_BYTES`] each): points outside the header's bounds can create tiles the plan
    /// did not foresee, and they must not push memory past the budget.
    pub(super) fn cap(&self, tiles: usize) -> Result<usize> {
        let extra = tiles.saturating_sub(self.tiles_planned) as u64 * TILE_BYTES;
        let cap = self.pool_bytes.saturating_sub(extra) / self.buffer_bytes as u64;
        if cap < 4 {
            return Err(Error::Usage(format!(
                "{} tiles do not fit the memory budget (the inputs' header bounds foresaw {}); give a larger --memory-budget or --tile-size",
                tiles,
                self.tiles_planned
            )));
        }
        Ok(cap as usize)
    }

    /// Waits for a writer to return a buffer; fails once a writer has failed.
    pub(super) fn wait(&self, failed: &AtomicBool) -> Result<Vec<u8>> {
        loop {
            match self.free.recv_timeout(Duration::from_millis(200)) {
                Ok(b) => return Ok(b),
                Err(RecvTimeoutError::Timeout) if !failed.load(Ordering::Relaxed) => {}
                Err(_) => return Err(writer_failed()),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crossbeam::channel::unbounded;

    fn plan(pool_bytes: u64, buffer_bytes: usize, tiles_planned: usize) -> BinPlan {
        BinPlan {
            chunk_points: 4096,
            buffer_bytes,
            pool_bytes,
            tiles_planned,
            writers: 1,
            checkpoint_points: 1,
        }
    }

    #[test]
    fn unforeseen_tiles_shrink_the_cap_until_it_is_refused() {
        let (_tx, rx) = unbounded();
        let p = Pool::new(rx, &plan(64 << 10, 4 << 10, 10));
        assert_eq!(p.cap(0).unwrap(), 16);
        assert_eq!(p.cap(10).unwrap(), 16);
        // Each tile past the plan takes TILE_BYTES (1 KiB) from the pool's 64 KiB.
        assert_eq!(p.cap(11).unwrap(), 15);
        assert_eq!(p.cap(14).unwrap(), 15);
        assert_eq!(p.cap(15).unwrap(), 14);
        match p.cap(10 + 64) {
            Err(Error::Usage(m)) => assert!(m.contains("74 tiles"), "{m}"),
            other => panic!("expected a usage error, got {other:?}"),
        }
    }

    #[test]
    fn buffers_are_made_up_to_the_cap_then_only_returned_ones_are_handed_out() {
        let (tx, rx) = unbounded();
        let mut p = Pool::new(rx, &plan(16 << 10, 4 << 10, 1));
        let mut taken = Vec::new();
        while let Some(b) = p.try_take(1).unwrap() {
            assert_eq!(b.capacity(), 4 << 10);
            taken.push(b);
        }
        assert_eq!(taken.len(), 4);
        tx.send(taken.pop().unwrap()).unwrap();
        assert!(p.try_take(1).unwrap().is_some());
        assert!(p.try_take(1).unwrap().is_none());
        tx.send(taken.pop().unwrap()).unwrap();
        let failed = AtomicBool::new(false);
        assert_eq!(p.wait(&failed).unwrap().capacity(), 4 << 10);
        failed.store(true, Ordering::Relaxed);
        assert!(p.wait(&failed).is_err());
    }
}
