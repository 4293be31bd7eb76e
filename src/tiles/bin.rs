//! Pass 2: stream every input and bin its points into per-tile spill files.
//!
//! Threads: one reader per input (decoding on the tiling's rayon pool) feeds [`Batch`]es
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

use super::format::{encode, record_bytes};
use super::grid::{Grid, Key};
use super::manifest::{write_json, InputDone, Journal, Normalize, Phase, SpillEntry};
use super::{sum_counts, Input, Pass, Progress};
use crate::error::{Error, Location, Result};
use crate::points::{open_with, PointChunk, ReadOptions};
use crossbeam::channel::{bounded, unbounded, Receiver, RecvTimeoutError, Sender};
use std::collections::HashMap;
use std::fs::{File, OpenOptions};
use std::hash::{BuildHasherDefault, Hasher};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

const CORE: usize = 0;
const HALO: usize = 1;

/// What one tile costs besides its buffers: its `TileBins`, id-table entries, its journal
/// entries (old and new copies side by side at a checkpoint) and their JSON text.
pub(super) const TILE_BYTES: u64 = 1024;

/// Open spill files each writer keeps.
const OPEN_FILES_PER_WRITER: usize = 64;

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
    pub chunk_points: usize,
    /// Bytes per pool buffer.
    pub buffer_bytes: usize,
    /// Bytes the pool may hold.
    pub pool_bytes: u64,
    /// Tiles the plan reserved table memory for.
    pub tiles_planned: usize,
    /// Writer threads.
    pub writers: usize,
    /// Points between checkpoints.
    pub checkpoint_points: u64,
}

/// A decoded chunk with what is needed to number its points.
struct Batch {
    chunk: PointChunk,
    /// File index of the chunk's first record.
    first: u64,
    /// File index one past the previous batch (differs from `first` when the reader
    /// skipped a chunk whose points were all dropped).
    begin: u64,
    /// File index one past the chunk's last record.
    end: u64,
    /// Kept positions when points were dropped, else empty.
    kept: Vec<u32>,
}

enum Msg {
    Data {
        key: Key,
        kind: usize,
        records: u64,
        buf: Vec<u8>,
    },
    /// Reply once everything sent before has been written.
    Barrier(Sender<()>),
}

/// FxHash-style hasher for tile keys: the default SipHash costs more than the rest of the
/// per-point work.
#[derive(Default)]
pub(crate) struct KeyHasher(u64);

impl Hasher for KeyHasher {
    fn finish(&self) -> u64 {
        // A multiply moves entropy only upwards, and hashbrown picks buckets from the low
        // bits: finish with murmur3's fmix64 so small keys spread.
        let mut h = self.0;
        h ^= h >> 33;
        h = h.wrapping_mul(0xff51_afd7_ed55_8ccd);
        h ^= h >> 33;
        h = h.wrapping_mul(0xc4ce_b9fe_1a85_ec53);
        h ^ (h >> 33)
    }
    fn write(&mut self, bytes: &[u8]) {
        // `[i64; 3]` hashes as one 24-byte slice: take it 8 bytes at a time.
        let mut chunks = bytes.chunks_exact(8);
        for c in &mut chunks {
            let mut b = [0u8; 8];
            b.copy_from_slice(c);
            self.write_u64(u64::from_le_bytes(b));
        }
        for &b in chunks.remainder() {
            self.write_u64(u64::from(b));
        }
    }
    fn write_u64(&mut self, v: u64) {
        self.0 = (self.0.rotate_left(5) ^ v).wrapping_mul(0x51_7c_c1_b7_27_22_0a_95);
    }
    fn write_i64(&mut self, v: i64) {
        self.write_u64(v as u64);
    }
    fn write_usize(&mut self, v: usize) {
        self.write_u64(v as u64);
    }
}

struct TileBins {
    key: Key,
    bufs: [Option<Vec<u8>>; 2],
    /// Records of each kind sent or buffered.
    counts: [u64; 2],
}

struct Binner<'a> {
    grid: Grid,
    normalize: Option<Normalize>,
    normals: bool,
    rb: usize,
    plan: BinPlan,
    tiles: Vec<TileBins>,
    /// Tile ids for keys inside pass 1's bounds (`u32::MAX`: none yet), indexed directly;
    /// keys outside (points beyond the header's bounds, halo tiles past the edge) go to
    /// `ids`.
    dense: Vec<u32>,
    dense_dims: [i64; 3],
    ids: HashMap<Key, u32, BuildHasherDefault<KeyHasher>>,
    last: Option<(Key, u32)>,
    writers: &'a [Sender<Msg>],
    free: Receiver<Vec<u8>>,
    allocated: usize,
    failed: &'a AtomicBool,
}

impl Binner<'_> {
    fn id(&mut self, key: Key) -> u32 {
        if let Some((k, id)) = self.last {
            if k == key {
                return id;
            }
        }
        let next = self.tiles.len() as u32;
        let [nx, ny, nz] = self.dense_dims;
        let id = if (0..nx).contains(&key[0])
            && (0..ny).contains(&key[1])
            && (0..nz).contains(&key[2])
        {
            let slot = &mut self.dense[((key[2] * ny + key[1]) * nx + key[0]) as usize];
            if *slot == u32::MAX {
                *slot = next;
            }
            *slot
        } else {
            *self.ids.entry(key).or_insert(next)
        };
        if id == next {
            self.tiles.push(TileBins {
                key,
                bufs: [None, None],
                counts: [0, 0],
            });
        }
        self.last = Some((key, id));
        id
    }

    fn writer_failed(&self) -> Error {
        Error::Internal("a spill writer failed".into())
    }

    /// A buffer from the pool: a returned one, a new one while under the cap, else every
    /// buffer at least as full as the average is flushed and we wait for a writer to
    /// return one. Flushing many at once keeps the O(tiles) scan rare when tiles outnumber
    /// buffers.
    fn acquire(&mut self) -> Result<Vec<u8>> {
        if let Ok(b) = self.free.try_recv() {
            return Ok(b);
        }
        if self.allocated < self.buffer_cap()? {
            self.allocated += 1;
            return Ok(Vec::with_capacity(self.plan.buffer_bytes));
        }
        // Flush every buffer holding at least the average: that frees about half the
        // pool per O(tiles) scan, however many tiles share it.
        let (mut total, mut count) = (0usize, 0usize);
        for t in &self.tiles {
            for b in t.bufs.iter().flatten() {
                if !b.is_empty() {
                    total += b.len();
                    count += 1;
                }
            }
        }
        let mean = total / count.max(1);
        for i in 0..self.tiles.len() {
            for k in [CORE, HALO] {
                let len = self.tiles[i].bufs[k].as_ref().map_or(0, Vec::len);
                if len > 0 && len >= mean {
                    self.flush(i, k)?;
                }
            }
        }
        loop {
            match self.free.recv_timeout(Duration::from_millis(200)) {
                Ok(b) => return Ok(b),
                Err(RecvTimeoutError::Timeout) if !self.failed.load(Ordering::Relaxed) => {}
                Err(_) => return Err(self.writer_failed()),
            }
        }
    }

    /// The pool's buffer count, less what tiles beyond the plan's estimate cost
    /// ([`TILE_BYTES`] each): points outside the header's bounds can create tiles the plan
    /// did not foresee, and they must not push memory past the budget.
    fn buffer_cap(&self) -> Result<usize> {
        let extra = self.tiles.len().saturating_sub(self.plan.tiles_planned) as u64 * TILE_BYTES;
        let cap = self.plan.pool_bytes.saturating_sub(extra) / self.plan.buffer_bytes as u64;
        if cap < 4 {
            return Err(Error::Usage(format!(
                "{} tiles do not fit the memory budget (the inputs' header bounds foresaw {}); give a larger --memory-budget or --tile-size",
                self.tiles.len(),
                self.plan.tiles_planned
            )));
        }
        Ok(cap as usize)
    }

    fn flush(&mut self, id: usize, kind: usize) -> Result<()> {
        let t = &mut self.tiles[id];
        let Some(buf) = t.bufs[kind].take() else {
            return Ok(());
        };
        if buf.is_empty() {
            t.bufs[kind] = Some(buf);
            return Ok(());
        }
        let records = (buf.len() / self.rb) as u64;
        let w = &self.writers[id % self.writers.len()];
        w.send(Msg::Data {
            key: t.key,
            kind,
            records,
            buf,
        })
        .map_err(|_| self.writer_failed())
    }

    #[inline]
    fn push(&mut self, id: u32, kind: usize, rec: &[u8]) -> Result<()> {
        let id = id as usize;
        let mut buf = match self.tiles[id].bufs[kind].take() {
            Some(b) => b,
            None => self.acquire()?,
        };
        buf.extend_from_slice(rec);
        let full = buf.len() + rec.len() > self.plan.buffer_bytes;
        let t = &mut self.tiles[id];
        t.bufs[kind] = Some(buf);
        t.counts[kind] += 1;
        if full {
            self.flush(id, kind)?;
        }
        Ok(())
    }

    /// Flushes every partial buffer and waits until the writers have written it all.
    fn drain(&mut self) -> Result<()> {
        for id in 0..self.tiles.len() {
            for kind in [CORE, HALO] {
                self.flush(id, kind)?;
            }
        }
        let (tx, rx) = bounded(self.writers.len());
        for w in self.writers {
            w.send(Msg::Barrier(tx.clone()))
                .map_err(|_| self.writer_failed())?;
        }
        drop(tx);
        for _ in self.writers {
            rx.recv().map_err(|_| self.writer_failed())?;
        }
        if self.failed.load(Ordering::Relaxed) {
            return Err(self.writer_failed());
        }
        Ok(())
    }

    fn spills(&self) -> Vec<SpillEntry> {
        let mut s: Vec<SpillEntry> = self
            .tiles
            .iter()
            .map(|t| SpillEntry {
                key: t.key,
                core: t.counts[CORE],
                halo: t.counts[HALO],
            })
            .collect();
        s.sort_by_key(|e| e.key);
        s
    }

    /// Bins the points of `batch` whose file index is at least `skip`.
    fn bin(
        &mut self,
        input: &Input,
        batch: &Batch,
        skip: u64,
        journal: &mut Journal,
    ) -> Result<()> {
        let c = &batch.chunk;
        let has_normals = !c.nx.is_empty();
        let rb = self.rb;
        let mut rec = [0u8; 48];
        let origin = self.grid.origin;
        let start = if batch.first >= skip {
            0
        } else if batch.kept.is_empty() {
            (skip - batch.first) as usize
        } else {
            batch
                .kept
                .partition_point(|&k| batch.first + u64::from(k) < skip)
        };
        let mut binned = 0u64;
        for j in start..c.len() {
            let local = batch.first
                + if batch.kept.is_empty() {
                    j as u64
                } else {
                    u64::from(batch.kept[j])
                };
            let raw = [c.x[j], c.y[j], c.z[j]];
            let p = match &self.normalize {
                Some(n) => n.apply(raw),
                None => raw,
            };
            let Some(key) = self.grid.core_key(p) else {
                return Err(Error::malformed(
                    &input.path,
                    Location::Record {
                        what: "point",
                        index: local,
                    },
                    format!(
                        "({}, {}, {}) cannot be placed in the grid (tile size {}, origin {:?}): it lies more than 2^31 tiles away, far outside the bounds the headers gave",
                        raw[0], raw[1], raw[2], self.grid.size, origin
                    ),
                ));
            };
            journal
                .stats
                .add(p, [p[0] - origin[0], p[1] - origin[1], p[2] - origin[2]]);
            let normal = if !self.normals {
                None
            } else if has_normals {
                Some([c.nx[j], c.ny[j], c.nz[j]])
            } else {
                Some([0.0; 3])
            };
            encode(&mut rec[..rb], p, input.first + local, normal);
            let id = self.id(key);
            self.push(id, CORE, &rec[..rb])?;
            binned += 1;
            if let Some(r) = self.grid.halo_range(p, key) {
                for x in r.lo[0]..=r.hi[0] {
                    for y in r.lo[1]..=r.hi[1] {
                        for z in r.lo[2]..=r.hi[2] {
                            let k = [x, y, z];
                            if k != key {
                                let id = self.id(k);
                                self.push(id, HALO, &rec[..rb])?;
                                journal.stats.halo_points += 1;
                            }
                        }
                    }
                }
            }
        }
        // Records of this batch at or after `skip` that were not binned were dropped.
        let span = batch.end - batch.begin.max(skip).min(batch.end);
        journal.stats.dropped += span - binned;
        Ok(())
    }
}

/// The dense id table covers tiles `[0, n)` per axis over pass 1's bounds, when that is at
/// most 2^22 tiles (16 MiB); otherwise it is empty and every lookup hashes.
fn dense_dims(grid: &Grid, max: [f64; 3]) -> [i64; 3] {
    let mut d = [1i64; 3];
    for (a, n) in d.iter_mut().enumerate().take(grid.mode.dims()) {
        let span = ((max[a] - grid.origin[a]) / grid.size).floor();
        *n = if (0.0..4096.0).contains(&span) {
            span as i64 + 1
        } else {
            0
        };
    }
    if d.iter().product::<i64>() > 1 << 22 {
        return [0; 3];
    }
    d
}

fn dense_len(d: [i64; 3]) -> usize {
    d.iter().product::<i64>().max(0) as usize
}

/// A spill writer: appends buffers to spill files, returns them to the pool.
fn writer(
    rx: Receiver<Msg>,
    free: Sender<Vec<u8>>,
    dir: &Path,
    dims: usize,
    header_bytes: usize,
    failed: &AtomicBool,
    written: &indicatif::ProgressBar,
) -> Result<()> {
    // Whatever ends this thread, a panic included, the binner must stop waiting on it.
    struct SetOnPanic<'a>(&'a AtomicBool);
    impl Drop for SetOnPanic<'_> {
        fn drop(&mut self) {
            if std::thread::panicking() {
                self.0.store(true, Ordering::Relaxed);
            }
        }
    }
    let _guard = SetOnPanic(failed);
    let mut open: Vec<((Key, usize), File, u64)> = Vec::new();
    let mut tick = 0u64;
    let mut err: Option<Error> = None;
    for msg in rx {
        match msg {
            Msg::Data {
                key,
                kind,
                records,
                mut buf,
            } => {
                if err.is_none() {
                    tick += 1;
                    let r = append(&mut open, tick, dir, (key, dims, kind), header_bytes, &buf);
                    if let Err(e) = r {
                        failed.store(true, Ordering::Relaxed);
                        err = Some(e);
                        open.clear();
                    } else if kind == CORE {
                        written.inc(records);
                    }
                }
                buf.clear();
                let _ = free.send(buf);
            }
            Msg::Barrier(reply) => {
                let _ = reply.send(());
            }
        }
    }
    err.map_or(Ok(()), Err)
}

/// Appends `buf` to a spill file. A core spill file starts with `header_bytes` of zeros:
/// it becomes the tile file itself at assembly (header filled in, halo appended, renamed),
/// so core records, the bulk of the data, are written once.
fn append(
    open: &mut Vec<((Key, usize), File, u64)>,
    tick: u64,
    dir: &Path,
    (key, dims, kind): (Key, usize, usize),
    header_bytes: usize,
    buf: &[u8],
) -> Result<()> {
    let slot = match open.iter().position(|(id, _, _)| *id == (key, kind)) {
        Some(i) => i,
        None => {
            if open.len() >= OPEN_FILES_PER_WRITER {
                // Evict the least recently used.
                if let Some(lru) = open
                    .iter()
                    .enumerate()
                    .min_by_key(|(_, (_, _, t))| *t)
                    .map(|(i, _)| i)
                {
                    open.swap_remove(lru);
                }
            }
            let path = spill_path(dir, key, dims, kind);
            let mut f = OpenOptions::new()
                .create(true)
                .append(true)
                .open(&path)
                .map_err(|e| Error::io(&path, "cannot open spill file", e))?;
            if kind == CORE {
                let len = f
                    .metadata()
                    .map_err(|e| Error::io(&path, "cannot stat spill file", e))?
                    .len();
                if len == 0 {
                    f.write_all(&vec![0u8; header_bytes])
                        .map_err(|e| Error::io(&path, "cannot write spill file", e))?;
                }
            }
            open.push(((key, kind), f, tick));
            open.len() - 1
        }
    };
    let entry = &mut open[slot];
    entry.2 = tick;
    entry.1.write_all(buf).map_err(|e| {
        Error::io(
            &spill_path(dir, key, dims, kind),
            "cannot write spill file",
            e,
        )
    })
}

/// Runs pass 2 from where `journal` says, checkpointing into `journal_path`.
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
    progress: &Progress,
) -> Result<()> {
    let normals = journal.params.normals;
    let dims = grid.mode.dims();
    let header_bytes = super::format::header_bytes(normals);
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
    let read_bar = progress.bar(total, Pass::Read);
    let written_bar = progress.bar(total, Pass::Written);
    let already: u64 = journal.spills.iter().map(|s| s.core).sum();
    written_bar.set_position(already);
    read_bar.set_position(
        sum_counts(&journal.params.counts[..journal.next_input.min(inputs.len())])
            .saturating_add(journal.next_record),
    );
    let (read_bar, written_bar) = (&read_bar, &written_bar);

    std::thread::scope(|s| -> Result<()> {
        let handles: Vec<_> = receivers
            .into_iter()
            .map(|rx| {
                let free = free_tx.clone();
                let failed = &failed;
                s.spawn(move || {
                    writer(rx, free, spill_dir, dims, header_bytes, failed, written_bar)
                })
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
            free: free_rx,
            allocated: 0,
            failed: &failed,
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
            read_bar,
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
        read_bar.finish_and_clear();
        written_bar.finish_and_clear();
        first.map_or(Ok(()), Err)
    })
}

#[allow(clippy::too_many_arguments)]
fn bin_inputs<'s, 'e>(
    binner: &mut Binner<'_>,
    inputs: &'e [Input],
    journal: &mut Journal,
    journal_path: &Path,
    scratch_dir: &'e Path,
    pool: &'e rayon::ThreadPool,
    read: &'e indicatif::ProgressBar,
    scope: &'s std::thread::Scope<'s, 'e>,
) -> Result<()> {
    let mut since_checkpoint = 0u64;
    while journal.next_input < inputs.len() {
        let index = journal.next_input;
        let input = &inputs[index];
        let skip = journal.next_record;
        let options = ReadOptions {
            chunk_points: binner.plan.chunk_points,
            scratch_dir: Some(scratch_dir.to_path_buf()),
            skip_face_normals: false,
        };
        let (batch_tx, batch_rx) = bounded::<Batch>(1);
        let (back_tx, back_rx) = bounded::<PointChunk>(3);
        let stop = Arc::new(AtomicBool::new(false));
        let reader_stop = Arc::clone(&stop);
        let path = input.path.clone();
        let reader = scope.spawn(move || -> Result<Option<u64>> {
            let mut reader = open_with(&path, &options)?;
            loop {
                if reader_stop.load(Ordering::Relaxed) {
                    return Ok(None);
                }
                let mut chunk = back_rx.try_recv().unwrap_or_default();
                let begin = reader.points_read();
                let n = pool.install(|| reader.read_chunk(&mut chunk))?;
                if n == 0 {
                    // The end: report every record read, dropped ones included.
                    return Ok(Some(reader.points_read()));
                }
                let (first, kept) = reader.last_chunk_positions();
                let batch = Batch {
                    chunk,
                    first,
                    begin,
                    end: reader.points_read(),
                    kept: kept.to_vec(),
                };
                // Skipping to a resume point still decodes, but sends nothing to bin.
                if batch.end <= skip {
                    continue;
                }
                if batch_tx.send(batch).is_err() {
                    return Ok(None);
                }
            }
        });
        let mut outcome: Result<()> = Ok(());
        for batch in batch_rx.iter() {
            if let Err(e) = binner.bin(input, &batch, journal.next_record, journal) {
                outcome = Err(e);
                break;
            }
            let span = batch.end - batch.begin.max(journal.next_record).min(batch.end);
            read.inc(span);
            since_checkpoint += span;
            journal.next_record = batch.end;
            let _ = back_tx.try_send(batch.chunk);
            if binner.failed.load(Ordering::Relaxed) {
                break;
            }
            if since_checkpoint >= binner.plan.checkpoint_points {
                since_checkpoint = 0;
                if let Err(e) = checkpoint(binner, journal, journal_path) {
                    outcome = Err(e);
                    break;
                }
            }
        }
        stop.store(true, Ordering::Relaxed);
        drop(batch_rx);
        let read = reader
            .join()
            .unwrap_or_else(|_| Err(Error::Internal("a reader thread panicked".into())));
        outcome?;
        let total = read?;
        if binner.failed.load(Ordering::Relaxed) {
            return Err(binner.writer_failed());
        }
        // Records after the last batch were all dropped: the reader skips chunks that lose
        // every point, so no batch carried them.
        if let Some(total) = total {
            journal.stats.dropped += total.saturating_sub(journal.next_record);
        }
        // The input is done.
        let before: u64 = journal.done.iter().map(|d| d.dropped).sum();
        journal.done.push(InputDone {
            dropped: journal.stats.dropped - before,
        });
        journal.next_input += 1;
        journal.next_record = 0;
        if journal.next_input == inputs.len() {
            journal.phase = Phase::Assembling;
        }
        checkpoint(binner, journal, journal_path)?;
        since_checkpoint = 0;
    }
    Ok(())
}

fn checkpoint(binner: &mut Binner<'_>, journal: &mut Journal, path: &Path) -> Result<()> {
    binner.drain()?;
    journal.spills = binner.spills();
    write_json(path, journal)
}
