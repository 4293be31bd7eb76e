//! The binner: places every point in its core tile's buffer and in the halo buffer of
//! every neighbour whose grown box holds it, in input order, and sends full buffers to the
//! tile's writer.

use super::pool::Pool;
use super::writer::{writer_failed, Msg};
use super::{BinPlan, CORE, HALO};
use crate::error::{Error, Location, Result};
use crate::hash::KeyHasher;
use crate::points::PointChunk;
use crate::tiles::format::encode;
use crate::tiles::grid::{halo_slots, slot_offset, stage_axis, Grid, Key, NearMask, UNSETTLED};
use crate::tiles::inputs::Input;
use crate::tiles::manifest::{Journal, Normalize, SpillEntry, Stats};
use crossbeam::channel::{bounded, Sender};
use std::collections::HashMap;
use std::hash::BuildHasherDefault;
use std::sync::atomic::{AtomicBool, Ordering};

/// A decoded chunk with what is needed to number its points.
pub(super) struct Batch {
    pub(super) chunk: PointChunk,
    /// File index of the chunk's first record.
    pub(super) first: u64,
    /// File index one past the previous batch (differs from `first` when the reader
    /// skipped a chunk whose points were all dropped).
    pub(super) begin: u64,
    /// File index one past the chunk's last record.
    pub(super) end: u64,
    /// Kept positions when points were dropped, else empty.
    pub(super) kept: Vec<u32>,
}

/// One tile's buffers and record counts.
pub(super) struct TileBins {
    pub(super) key: Key,
    pub(super) bufs: [Option<Vec<u8>>; 2],
    /// Records of each kind sent or buffered.
    pub(super) counts: [u64; 2],
}

/// Places points in their tiles' buffers and sends full buffers to the writers.
pub(super) struct Binner<'a> {
    pub(super) grid: Grid,
    pub(super) normalize: Option<Normalize>,
    pub(super) normals: bool,
    pub(super) rb: usize,
    pub(super) plan: BinPlan,
    pub(super) tiles: Vec<TileBins>,
    /// Tile ids for keys inside pass 1's bounds (`u32::MAX`: none yet), indexed directly;
    /// keys outside (points beyond the header's bounds, halo tiles past the edge) go to
    /// `ids`.
    pub(super) dense: Vec<u32>,
    pub(super) dense_dims: [i64; 3],
    pub(super) ids: HashMap<Key, u32, BuildHasherDefault<KeyHasher>>,
    pub(super) last: Option<(Key, u32)>,
    pub(super) writers: &'a [Sender<Msg>],
    pub(super) pool: Pool,
    pub(super) failed: &'a AtomicBool,
    /// The two staged blocks of the pipeline, reused between batches.
    pub(super) stages: [Stage; 2],
    /// One neighbour's halo records of a run, gathered ([`Binner::place_halo_by_slot`]).
    pub(super) gathered: Vec<u8>,
    /// The run's points near a halo: their [`halo_slots`] and positions in the block.
    pub(super) near_run: Vec<(u32, usize)>,
}

impl Binner<'_> {
    pub(super) fn id(&mut self, key: Key) -> u32 {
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

    /// A buffer from the pool: a returned one, a new one while under the cap, else every
    /// buffer at least as full as the average is flushed and we wait for a writer to
    /// return one. Flushing many at once keeps the O(tiles) scan rare when tiles outnumber
    /// buffers.
    fn acquire(&mut self) -> Result<Vec<u8>> {
        if let Some(b) = self.pool.try_take(self.tiles.len())? {
            return Ok(b);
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
        self.pool.wait(self.failed)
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
        .map_err(|_| writer_failed())
    }

    /// Appends whole records to tile `id`'s buffer of `kind`, flushing it each time it
    /// holds as many as fit (`buffer_bytes` is a multiple of the record size).
    #[inline]
    fn push_run(&mut self, id: u32, kind: usize, mut recs: &[u8]) -> Result<()> {
        let id = id as usize;
        let cap = self.plan.buffer_bytes.max(self.rb);
        while !recs.is_empty() {
            let mut buf = match self.tiles[id].bufs[kind].take() {
                Some(b) => b,
                None => self.acquire()?,
            };
            let room = (cap - buf.len().min(cap)) / self.rb * self.rb;
            let take = room.clamp(self.rb, recs.len());
            buf.extend_from_slice(&recs[..take]);
            recs = &recs[take..];
            let full = buf.len() + self.rb > cap;
            let t = &mut self.tiles[id];
            t.bufs[kind] = Some(buf);
            t.counts[kind] += (take / self.rb) as u64;
            if full {
                self.flush(id, kind)?;
            }
        }
        Ok(())
    }

    /// Flushes every partial buffer and waits until the writers have written it all.
    pub(super) fn drain(&mut self) -> Result<()> {
        for id in 0..self.tiles.len() {
            for kind in [CORE, HALO] {
                self.flush(id, kind)?;
            }
        }
        let (tx, rx) = bounded(self.writers.len());
        for w in self.writers {
            w.send(Msg::Barrier(tx.clone()))
                .map_err(|_| writer_failed())?;
        }
        drop(tx);
        for _ in self.writers {
            rx.recv().map_err(|_| writer_failed())?;
        }
        if self.failed.load(Ordering::Relaxed) {
            return Err(writer_failed());
        }
        Ok(())
    }

    pub(super) fn spills(&self) -> Vec<SpillEntry> {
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
    ///
    /// Two phases, pipelined over blocks of [`BLOCK`] points: the per-point work that
    /// depends on nothing but the point (normalising, the core key, whether it is near a
    /// halo, encoding its record) is staged into a [`Stage`] on a `pool` thread for the
    /// next block while this thread places the current one ([`Binner::place`]): in input
    /// order, the running statistics
    /// (a compensated sum, so the order must be the input's) and the buffers: the core
    /// records of a run of consecutive points in the same tile, the common case in a scan,
    /// are one copy, then the run's halo copies follow. Every buffer receives the same
    /// records in the same order as point-by-point binning (only the interleaving between
    /// buffers differs, which decides when the pool flushes, never what a spill holds).
    pub(super) fn bin(
        &mut self,
        input: &Input,
        batch: &Batch,
        skip: u64,
        journal: &mut Journal,
        pool: &rayon::ThreadPool,
    ) -> Result<()> {
        let c = &batch.chunk;
        let start = if batch.first >= skip {
            0
        } else if batch.kept.is_empty() {
            (skip - batch.first) as usize
        } else {
            batch
                .kept
                .partition_point(|&k| batch.first + u64::from(k) < skip)
        };
        // Blocks small enough that a block's staged points stay in cache between the two
        // phases, pipelined: while this thread places block b, a pool thread prepares b + 1.
        let blocks: Vec<(usize, usize)> = (start..c.len())
            .step_by(BLOCK)
            .map(|from| (from, (from + BLOCK).min(c.len())))
            .collect();
        let [mut cur, mut next] = std::mem::take(&mut self.stages);
        let prep = Prep {
            grid: self.grid,
            normalize: self.normalize,
            normals: self.normals,
            rb: self.rb,
        };
        let outcome = pool.install(|| -> Result<()> {
            if let Some(&(from, to)) = blocks.first() {
                cur.fill(&prep, input, batch, from, to);
            }
            for b in 0..blocks.len() {
                let (placed, ()) = rayon::join(
                    || self.place(&cur, input, batch, &mut journal.stats),
                    || {
                        if let Some(&(from, to)) = blocks.get(b + 1) {
                            next.fill(&prep, input, batch, from, to);
                        }
                    },
                );
                placed?;
                std::mem::swap(&mut cur, &mut next);
            }
            Ok(())
        });
        self.stages = [cur, next];
        outcome
    }

    /// The sequential phase for one staged block: statistics in input order, then each run
    /// of points in one core tile as one copy, then the run's halo copies.
    fn place(
        &mut self,
        stage: &Stage,
        input: &Input,
        batch: &Batch,
        stats: &mut Stats,
    ) -> Result<()> {
        let rb = self.rb;
        let origin = self.grid.origin;
        let n = stage.keys.len();
        let mut j = 0;
        while j < n {
            let key = stage.keys[j];
            if key[0] == NO_KEY {
                let c = &batch.chunk;
                let at = stage.from + j;
                return Err(Error::malformed(
                    &input.path,
                    Location::Record {
                        what: "point",
                        index: stage.local(batch, j),
                    },
                    format!(
                        "({}, {}, {}) cannot be placed in the grid (tile size {}, origin {:?}): it lies more than 2^31 tiles away, far outside the bounds the headers gave",
                        c.x[at], c.y[at], c.z[at], self.grid.size, origin
                    ),
                ));
            }
            let mut e = j + 1;
            while e < n && stage.keys[e] == key {
                e += 1;
            }
            for p in &stage.points[j..e] {
                stats.add(*p, [p[0] - origin[0], p[1] - origin[1], p[2] - origin[2]]);
            }
            let id = self.id(key);
            self.push_run(id, CORE, &stage.recs[j * rb..e * rb])?;
            if self.grid.halo_by_mask() {
                self.place_halo_by_slot(stage, key, j, e, stats)?;
            } else {
                self.place_halo_by_walk(stage, key, j, e, stats)?;
            }
            j = e;
        }
        Ok(())
    }

    /// The halo copies of the run `j..e` (core tile `key`), one neighbour at a time: each
    /// neighbour's records of the run are gathered in input order and appended in one
    /// copy. At 1,024 tiles a quarter of the points are near a halo, and appending them one
    /// record at a time (a buffer taken and put back, a tile lookup each) was the binner's
    /// largest cost after the staging (perf). Each buffer still gets its records in input
    /// order: only this run's points are placed until it is done. Needs
    /// [`Grid::halo_by_mask`].
    fn place_halo_by_slot(
        &mut self,
        stage: &Stage,
        key: Key,
        j: usize,
        e: usize,
        stats: &mut Stats,
    ) -> Result<()> {
        let rb = self.rb;
        let mut near = std::mem::take(&mut self.near_run);
        near.clear();
        let mut touched = 0u32;
        for (i, &m) in stage.near[j..e].iter().enumerate() {
            if m != 0 {
                let slots = SLOTS[usize::from(m)];
                near.push((slots, j + i));
                touched |= slots;
            }
        }
        let mut gathered = std::mem::take(&mut self.gathered);
        let mut left = touched;
        let mut outcome = Ok(());
        while left != 0 {
            let slot = left.trailing_zeros();
            left &= left - 1;
            gathered.clear();
            for &(slots, i) in &near {
                if slots >> slot & 1 == 1 {
                    push_record(&mut gathered, &stage.recs[i * rb..(i + 1) * rb]);
                }
            }
            let d = slot_offset(slot);
            let id = self.id([key[0] + d[0], key[1] + d[1], key[2] + d[2]]);
            stats.halo_points += (gathered.len() / rb) as u64;
            outcome = self.push_run(id, HALO, &gathered);
            if outcome.is_err() {
                break;
            }
        }
        self.gathered = gathered;
        self.near_run = near;
        outcome
    }

    /// The halo copies of the run `j..e` point by point, walking [`Grid::halo_range`]:
    /// for halos wider than half a tile, where a point can reach tiles two away.
    fn place_halo_by_walk(
        &mut self,
        stage: &Stage,
        key: Key,
        j: usize,
        e: usize,
        stats: &mut Stats,
    ) -> Result<()> {
        let rb = self.rb;
        for i in (j..e).filter(|&i| stage.near[i] != 0) {
            let Some(r) = self.grid.halo_range(stage.points[i], key) else {
                continue;
            };
            let rec = &stage.recs[i * rb..(i + 1) * rb];
            for x in r.lo[0]..=r.hi[0] {
                for y in r.lo[1]..=r.hi[1] {
                    for z in r.lo[2]..=r.hi[2] {
                        let k = [x, y, z];
                        if k != key {
                            let id = self.id(k);
                            self.push_run(id, HALO, rec)?;
                            stats.halo_points += 1;
                        }
                    }
                }
            }
        }
        Ok(())
    }
}

/// Appends one record: with the two record sizes spelled out, the copy is inlined instead
/// of a `memmove` call per 32 or 48 bytes.
#[inline(always)]
fn push_record(out: &mut Vec<u8>, rec: &[u8]) {
    match rec.len() {
        32 => out.extend_from_slice(&rec[..32]),
        48 => out.extend_from_slice(&rec[..48]),
        _ => out.extend_from_slice(rec),
    }
}

/// [`halo_slots`] of every [`NearMask`].
static SLOTS: [u32; 64] = {
    let mut t = [0u32; 64];
    let mut m = 0;
    while m < 64 {
        t[m] = halo_slots(m as NearMask);
        m += 1;
    }
    t
};

/// Points a staged block holds: about `rb + 82` bytes each (position, key, flags, the
/// per-axis indices, one normalised axis, the record), so two blocks (the pipeline's depth)
/// take about 1 MiB, with the halo gather's buffers another 256 KiB at most: negligible
/// beside the memory plan's 16 MiB of slack.
const BLOCK: usize = 4096;

/// What the parallel phase needs of the binner (copied, so the two phases share nothing
/// mutable).
struct Prep {
    grid: Grid,
    normalize: Option<Normalize>,
    normals: bool,
    rb: usize,
}

/// A core key no point has: the point could not be placed.
const NO_KEY: i64 = i64::MIN;

/// One block of a batch's points prepared for binning (`Binner::bin`'s parallel phase),
/// reused between blocks.
#[derive(Default)]
pub(super) struct Stage {
    /// The block's first position in the chunk.
    from: usize,
    /// The point after normalisation.
    points: Vec<[f64; 3]>,
    /// Its core key (`[NO_KEY; 3]` when it has none).
    keys: Vec<Key>,
    /// Which neighbours' halos it may lie in ([`Grid::near_mask`]; 0: none).
    near: Vec<NearMask>,
    /// Its tile record.
    recs: Vec<u8>,
    /// Per axis, its tile index where settled (0 on an axis not tiled).
    index: [Vec<i64>; 3],
    /// Its halo flags ([`NearMask`]), with [`UNSETTLED`] where the estimate needs the
    /// exact path.
    flags: Vec<u8>,
    /// One axis of the block after normalisation.
    coord: Vec<f64>,
}

impl Stage {
    /// The file index (within its input) of staged point `j`.
    fn local(&self, batch: &Batch, j: usize) -> u64 {
        let at = self.from + j;
        batch.first
            + if batch.kept.is_empty() {
                at as u64
            } else {
                u64::from(batch.kept[at])
            }
    }

    /// Prepares the points at positions `from..to` of `batch`.
    fn fill(&mut self, prep: &Prep, input: &Input, batch: &Batch, from: usize, to: usize) {
        let c = &batch.chunk;
        let n = to - from;
        let rb = prep.rb;
        self.from = from;
        self.points.resize(n, [0.0; 3]);
        self.keys.resize(n, [0; 3]);
        self.near.resize(n, 0);
        self.recs.resize(n * rb, 0);
        let has_normals = !c.nx.is_empty();
        let grid = &prep.grid;
        let inv_size = 1.0 / grid.size;
        let dims = grid.mode.dims();
        // Axis by axis over the block, branch-free (`grid::stage_axis`): tile estimates,
        // edge tests and halo flags; then point by point, the keys and records.
        self.flags.clear();
        self.flags.resize(n, 0);
        for (a, kf) in self.index.iter_mut().enumerate() {
            kf.resize(n, 0);
            if a >= dims {
                kf.fill(0);
                continue;
            }
            // Normalised by `Normalize::apply`'s expression, so the point loop's copy below
            // has the same bits.
            let v: &[f64] = match &prep.normalize {
                Some(t) => {
                    let raw = [&c.x, &c.y, &c.z][a];
                    self.coord.clear();
                    self.coord
                        .extend(raw[from..to].iter().map(|&r| (r - t.offset[a]) * t.scale));
                    &self.coord
                }
                None => &[&c.x, &c.y, &c.z][a][from..to],
            };
            stage_axis(
                v,
                grid.origin[a],
                grid.size,
                inv_size,
                grid.halo,
                a,
                kf,
                &mut self.flags,
            );
        }
        // Point by point: the position, the key (the exact path where unsettled) and the
        // record. Slices of exactly n and the branches that do not depend on the point
        // taken out of the loop: its bounds checks and `match`es were most of what was left
        // of the staging's time (perf).
        let (xs, ys, zs) = (&c.x[from..to], &c.y[from..to], &c.z[from..to]);
        let [ix, iy, iz] = &self.index;
        let (ix, iy, iz) = (&ix[..n], &iy[..n], &iz[..n]);
        let flags = &self.flags[..n];
        let normals = (prep.normals && has_normals)
            .then(|| (&c.nx[from..to], &c.ny[from..to], &c.nz[from..to]));
        let zero_normal = (prep.normals && !has_normals).then_some([0.0f32; 3]);
        let kept = (!batch.kept.is_empty()).then(|| &batch.kept[from..to]);
        let first = input.first + batch.first;
        let staged = self.points[..n]
            .iter_mut()
            .zip(&mut self.keys[..n])
            .zip(&mut self.near[..n])
            .zip(self.recs[..n * rb].chunks_exact_mut(rb));
        for (i, (((point, key), near), rec)) in staged.enumerate() {
            let raw = [xs[i], ys[i], zs[i]];
            let p = match &prep.normalize {
                Some(t) => t.apply(raw),
                None => raw,
            };
            *point = p;
            let fl = flags[i];
            if fl & UNSETTLED == 0 {
                *key = [ix[i], iy[i], iz[i]];
                *near = fl;
            } else if let Some(k) = grid.core_key_by(p, inv_size) {
                *key = k;
                *near = grid.near_mask(p, k);
            } else {
                *key = [NO_KEY; 3];
                continue;
            }
            let normal = match normals {
                Some((nx, ny, nz)) => Some([nx[i], ny[i], nz[i]]),
                None => zero_normal,
            };
            let local = match kept {
                Some(k) => u64::from(k[i]),
                None => (from + i) as u64,
            };
            encode(rec, p, first + local, normal);
        }
    }
}

/// The dense id table covers tiles `[0, n)` per axis over pass 1's bounds, when that is at
/// most 2^22 tiles (16 MiB); otherwise it is empty and every lookup hashes.
pub(super) fn dense_dims(grid: &Grid, max: [f64; 3]) -> [i64; 3] {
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

/// Entries of the dense id table.
pub(super) fn dense_len(d: [i64; 3]) -> usize {
    d.iter().product::<i64>().max(0) as usize
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tiles::grid::Mode;

    fn grid(mode: Mode) -> Grid {
        Grid {
            mode,
            origin: [0.0; 3],
            size: 10.0,
            halo: 1.0,
        }
    }

    #[test]
    fn the_dense_table_covers_pass_one_bounds_on_the_tiled_axes() {
        assert_eq!(dense_dims(&grid(Mode::Xy), [25.0, 9.0, 1e9]), [3, 1, 1]);
        assert_eq!(dense_dims(&grid(Mode::Xyz), [25.0, 9.0, 30.0]), [3, 1, 4]);
        assert_eq!(dense_len([3, 1, 4]), 12);
    }

    #[test]
    fn too_large_or_negative_spans_fall_back_to_hashing() {
        // 4096 tiles or more along an axis.
        assert_eq!(dense_dims(&grid(Mode::Xy), [40960.0, 0.0, 0.0]), [0, 1, 1]);
        assert_eq!(dense_dims(&grid(Mode::Xy), [-5.0, 0.0, 0.0]), [0, 1, 1]);
        // More than 2^22 tiles in all.
        assert_eq!(dense_dims(&grid(Mode::Xyz), [40000.0; 3]), [0; 3]);
        assert_eq!(dense_len([0, 1, 1]), 0);
    }
}
