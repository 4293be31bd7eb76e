//! The reader of `patchdict encode`: fills blocks of [`BLOCK_ROWS`] rows from the inputs'
//! signal columns (the direct page decoder where it applies, Arrow's reader where it falls
//! back) and sends them to the coder; a block never straddles a shard.

use super::{Block, BLOCK_ROWS};
use crate::dict::omp::Codes;
use crate::dict::pages::{self, Step};
use crate::dict::signals::{self, Cursor, SignalSet};
use crate::error::Result;

/// The rows a reader fills blocks with: `lo..hi` (global indices), in shards of
/// `shard_rows` counted from row 0.
#[derive(Debug, Clone, Copy)]
pub(super) struct Span {
    pub(super) lo: u64,
    pub(super) hi: u64,
    pub(super) shard_rows: u64,
}

/// The reader's state: the block being filled and where full ones go.
struct Filler<'a> {
    n: usize,
    with_pid: bool,
    shard_rows: u64,
    block: Block,
    tx: crossbeam::channel::Sender<Result<Block>>,
    back: &'a crossbeam::channel::Receiver<Block>,
}

impl Filler<'_> {
    fn fresh(&self) -> Block {
        match self.back.try_recv() {
            Ok(mut b) => {
                b.start = 0;
                b.signals.clear();
                b.file.clear();
                b.row.clear();
                b.patch_id.clear();
                b
            }
            Err(_) => Block {
                start: 0,
                signals: Vec::with_capacity(BLOCK_ROWS * self.n),
                file: Vec::with_capacity(BLOCK_ROWS),
                row: Vec::with_capacity(BLOCK_ROWS),
                patch_id: Vec::new(),
                codes: Codes::default(),
            },
        }
    }

    /// The rows of the block that starts at global row `start`: up to the next multiple of
    /// `BLOCK_ROWS` or the next shard boundary, whichever comes first. Only the global
    /// index decides, so a shard coded alone is cut into the same blocks as in a whole
    /// run (the writer's bytes, and the sums' order, depend on them), and no block
    /// straddles two shards.
    fn cut(&self, start: u64) -> usize {
        let to_block = BLOCK_ROWS as u64 - start % BLOCK_ROWS as u64;
        let to_shard = self.shard_rows - start % self.shard_rows;
        to_block.min(to_shard) as usize
    }

    /// Sends the block on once it holds its [`Filler::cut`] of rows. Any rows past it (the
    /// direct decoder appends a page at a time) start the next block. False when the
    /// coder has gone.
    fn flush_full(&mut self) -> bool {
        loop {
            let cut = self.cut(self.block.start);
            if self.block.row.len() < cut {
                return true;
            }
            let mut next = self.fresh();
            let b = &mut self.block;
            next.start = b.start + cut as u64;
            next.signals.extend_from_slice(&b.signals[cut * self.n..]);
            b.signals.truncate(cut * self.n);
            next.file.extend_from_slice(&b.file[cut..]);
            b.file.truncate(cut);
            next.row.extend_from_slice(&b.row[cut..]);
            b.row.truncate(cut);
            if b.patch_id.len() > cut {
                next.patch_id.extend_from_slice(&b.patch_id[cut..]);
                b.patch_id.truncate(cut);
            }
            let full = std::mem::replace(&mut self.block, next);
            if self.tx.send(Ok(full)).is_err() {
                return false;
            }
        }
    }

    /// Rows `from..to` of file `fi` through the Arrow path.
    fn arrow_rows(&mut self, set: &SignalSet, fi: usize, from: u64, to: u64) -> Result<bool> {
        let n = self.n;
        let rows = to.min(set.files[fi].rows);
        let mut stream = set.stream(
            Cursor {
                file: fi,
                row: from,
            },
            self.with_pid,
        );
        while stream.cursor().file == fi && stream.cursor().row < rows {
            let Some(d) = stream.next_batch()? else { break };
            let view = signals::Rows::new(set, &d)
                .map_err(|w| signals::decoded_row_error(set, &d, 0, w))?;
            let take = (d.batch.num_rows() as u64).min(rows.saturating_sub(d.first_row)) as usize;
            for i in 0..take {
                let b = &mut self.block;
                let at = b.signals.len();
                b.signals.resize(at + n, 0.0);
                view.get(i, &mut b.signals[at..])
                    .map_err(|w| signals::decoded_row_error(set, &d, i, w))?;
                b.file.push(d.file as u32);
                b.row.push(d.first_row + i as u64);
                if self.with_pid {
                    b.patch_id.push(signals::row_patch_id(&d, i).unwrap_or(0));
                }
                if !self.flush_full() {
                    return Ok(false);
                }
            }
        }
        Ok(true)
    }

    /// Rows `from..to` of file `fi` through the direct decoder as far as it goes, then the
    /// Arrow path for the rest (`dict::pages`). False when the coder has gone.
    fn file_rows(&mut self, set: &SignalSet, fi: usize, from: u64, to: u64) -> Result<bool> {
        let f = &set.files[fi];
        let Ok(mut direct) = pages::Direct::open(set, fi) else {
            return self.arrow_rows(set, fi, from, to);
        };
        // Whole row groups before `from` are skipped; the rows before it in its own row
        // group are decoded and dropped.
        let mut drop = direct.seek(from);
        let mut pids = if self.with_pid {
            Some(signals::PatchIds::open_at(f, from)?)
        } else {
            None
        };
        let n = self.n;
        let mut row = from;
        loop {
            let before = self.block.signals.len();
            match direct.next(&mut self.block.signals) {
                Step::Rows(r) => {
                    let b = &mut self.block;
                    let mut r = r as u64;
                    if drop > 0 {
                        let d = drop.min(r);
                        b.signals.drain(before..before + d as usize * n);
                        drop -= d;
                        r -= d;
                    }
                    if r > to - row {
                        b.signals
                            .truncate(b.signals.len() - (r - (to - row)) as usize * n);
                        r = to - row;
                    }
                    for _ in 0..r {
                        b.file.push(fi as u32);
                        b.row.push(row);
                        if let Some(p) = pids.as_mut() {
                            b.patch_id.push(p.next(row)?);
                        }
                        row += 1;
                    }
                    if !self.flush_full() {
                        return Ok(false);
                    }
                    if row >= to {
                        return Ok(true);
                    }
                }
                Step::End => return Ok(true),
                // Rows already kept (or dropped) are not read again.
                Step::Fallback { row: at, .. } => return self.arrow_rows(set, fi, at.max(row), to),
            }
        }
    }
}

/// The reader thread: fills blocks with the rows of `span` and sends them on, each error
/// as the last message.
pub(super) fn read_blocks(
    set: &SignalSet,
    n: usize,
    with_pid: bool,
    span: Span,
    tx: crossbeam::channel::Sender<Result<Block>>,
    back: crossbeam::channel::Receiver<Block>,
) {
    let mut fill = Filler {
        n,
        with_pid,
        shard_rows: span.shard_rows,
        block: Block {
            start: span.lo,
            signals: Vec::with_capacity(BLOCK_ROWS * n),
            file: Vec::with_capacity(BLOCK_ROWS),
            row: Vec::with_capacity(BLOCK_ROWS),
            patch_id: Vec::new(),
            codes: Codes::default(),
        },
        tx,
        back: &back,
    };
    // The files' parts of `lo..hi`, in order.
    let mut first = 0u64;
    for fi in 0..set.files.len() {
        let rows = set.files[fi].rows;
        let (a, b) = (span.lo.max(first), span.hi.min(first + rows));
        first += rows;
        if a >= b {
            continue;
        }
        match fill.file_rows(set, fi, a - (first - rows), b - (first - rows)) {
            Ok(true) => {}
            Ok(false) => return,
            Err(e) => {
                let _ = fill.tx.send(Err(e));
                return;
            }
        }
    }
    if !fill.block.row.is_empty() {
        let _ = fill.tx.send(Ok(fill.block));
    }
}
