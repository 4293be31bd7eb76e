//! Where the signals come from: the seeded held-out and initial-atom rows, reading chosen
//! rows, and the training rows of an epoch ([`Source`]: cached in memory or streamed from
//! Parquet, held-out rows skipped), with the maps between row positions and ordinals.

use crate::dict::signals::{self, Cursor, Decoded, SignalSet, SignalStream};
use crate::error::{Error, Result};
use crate::hash::{name_hash, row_hash};
use std::collections::BinaryHeap;

/// The k rows with the smallest (hash, file, row), as (file, row) sorted by position.
pub(super) fn smallest_rows(
    set: &SignalSet,
    seed: u64,
    k: usize,
    exclude: &[(u32, u64)],
) -> Vec<(u32, u64)> {
    if k == 0 {
        return Vec::new();
    }
    let mut heap: BinaryHeap<(u64, u32, u64)> = BinaryHeap::with_capacity(k + 1);
    for (fi, f) in set.files.iter().enumerate() {
        let nh = name_hash(&f.name);
        for row in 0..f.rows {
            let h = row_hash(seed, nh, row);
            if heap.len() == k {
                if let Some(top) = heap.peek() {
                    if (h, fi as u32, row) >= *top {
                        continue;
                    }
                }
            }
            if exclude.binary_search(&(fi as u32, row)).is_ok() {
                continue;
            }
            heap.push((h, fi as u32, row));
            if heap.len() > k {
                heap.pop();
            }
        }
    }
    let mut v: Vec<(u32, u64)> = heap.into_iter().map(|(_, f, r)| (f, r)).collect();
    v.sort_unstable();
    v
}

/// Reads the given rows (sorted by position), in that order.
pub(super) fn read_rows(set: &SignalSet, rows: &[(u32, u64)]) -> Result<Vec<f32>> {
    let n = set.dim;
    let mut sorted: Vec<(u32, u64, usize)> = rows
        .iter()
        .enumerate()
        .map(|(i, &(f, r))| (f, r, i))
        .collect();
    sorted.sort();
    let mut out = vec![0f32; rows.len() * n];
    let mut stream: Option<SignalStream> = None;
    let mut cur: Option<Decoded> = None;
    for &(f, r, i) in &sorted {
        // Reuse the decoded batch when it covers the row; else seek.
        let covered = cur.as_ref().is_some_and(|d| {
            d.file == f as usize && d.first_row <= r && r < d.first_row + d.batch.num_rows() as u64
        });
        if !covered {
            // Read on when the row is ahead in the same row group (a reopen would decode
            // that group from its start again); reopen to jump to a later group.
            let ahead = stream.as_ref().is_some_and(|s| {
                let c = s.cursor();
                let file = &set.files[f as usize];
                c.file == f as usize
                    && c.row <= r
                    && file.row_group_of(r) == file.row_group_of(c.row)
            });
            if !ahead {
                stream = Some(set.stream(
                    Cursor {
                        file: f as usize,
                        row: r,
                    },
                    false,
                ));
            }
            while let Some(s) = stream.as_mut() {
                match s.next_batch()? {
                    Some(d) => {
                        let end = d.first_row + d.batch.num_rows() as u64;
                        let hit = d.file == f as usize && d.first_row <= r && r < end;
                        cur = Some(d);
                        if hit {
                            break;
                        }
                    }
                    None => {
                        return Err(Error::malformed(
                            &set.files[f as usize].path,
                            crate::error::Location::Record {
                                what: "row",
                                index: r,
                            },
                            "the file ended before this row (it holds fewer rows than its footer \
                             says)",
                        ))
                    }
                }
            }
        }
        let Some(d) = cur.as_ref() else {
            return Err(Error::Internal("row read failed".into()));
        };
        let idx = (r - d.first_row) as usize;
        signals::row_values(set, d, idx, &mut out[i * n..(i + 1) * n])
            .map_err(|w| signals::decoded_row_error(set, d, idx, w))?;
    }
    Ok(out)
}

/// Where training rows come from: memory when they fit, else the Parquet stream.
#[allow(clippy::large_enum_variant)] // one value per run
pub(super) enum Source<'a> {
    Memory {
        data: Vec<f32>,
    },
    Stream {
        set: &'a SignalSet,
        held: &'a [(u32, u64)],
        stream: Option<SignalStream<'a>>,
        pending: Option<(Decoded, usize)>,
    },
}

impl<'a> Source<'a> {
    /// Fills `out` with up to `max` training rows from `cursor`, advancing it. Returns the
    /// number of rows; 0 at the end of the epoch.
    pub(super) fn fill(
        &mut self,
        n: usize,
        cursor: &mut Cursor,
        ordinal: &mut u64,
        max: usize,
        out: &mut Vec<f32>,
    ) -> Result<usize> {
        out.clear();
        match self {
            Source::Memory { data } => {
                let start = *ordinal as usize * n;
                let end = (start + max * n).min(data.len());
                if start >= end {
                    return Ok(0);
                }
                out.extend_from_slice(&data[start..end]);
                let got = (end - start) / n;
                *ordinal += got as u64;
                Ok(got)
            }
            Source::Stream {
                set,
                held,
                stream,
                pending,
            } => {
                if stream.is_none() {
                    *stream = Some(set.stream(*cursor, false));
                    *pending = None;
                }
                let mut got = 0;
                let mut row = vec![0f32; n];
                while got < max {
                    if pending.is_none() {
                        let Some(s) = stream.as_mut() else { break };
                        match s.next_batch()? {
                            Some(d) => *pending = Some((d, 0)),
                            None => break,
                        }
                    }
                    let Some((d, i)) = pending.as_mut() else {
                        break;
                    };
                    let rows = d.batch.num_rows();
                    let view = signals::Rows::new(set, d)
                        .map_err(|w| signals::decoded_row_error(set, d, *i, w))?;
                    while *i < rows && got < max {
                        let r = d.first_row + *i as u64;
                        let f = d.file as u32;
                        if held.binary_search(&(f, r)).is_err() {
                            view.get(*i, &mut row)
                                .map_err(|w| signals::decoded_row_error(set, d, *i, w))?;
                            out.extend_from_slice(&row);
                            got += 1;
                        }
                        *i += 1;
                    }
                    *cursor = Cursor {
                        file: d.file,
                        row: d.first_row + *i as u64,
                    };
                    if *i >= rows {
                        *pending = None;
                    }
                }
                *ordinal += got as u64;
                Ok(got)
            }
        }
    }

    /// Starts the next epoch from the first training row.
    pub(super) fn rewind(&mut self) {
        if let Source::Stream {
            stream, pending, ..
        } = self
        {
            *stream = None;
            *pending = None;
        }
    }
}

/// Reads every row in one pass: the training rows in order, and the held-out rows (sorted
/// by position) apart.
pub(super) fn load_all(
    set: &SignalSet,
    held: &[(u32, u64)],
    rows: u64,
) -> Result<(Vec<f32>, Vec<f32>)> {
    let n = set.dim;
    let mut data = Vec::with_capacity(rows as usize * n);
    let mut held_x = Vec::with_capacity(held.len() * n);
    let mut stream = set.stream(Cursor::default(), false);
    let mut row = vec![0f32; n];
    while let Some(d) = stream.next_batch()? {
        let view =
            signals::Rows::new(set, &d).map_err(|w| signals::decoded_row_error(set, &d, 0, w))?;
        for i in 0..d.batch.num_rows() {
            view.get(i, &mut row)
                .map_err(|w| signals::decoded_row_error(set, &d, i, w))?;
            let pos = (d.file as u32, d.first_row + i as u64);
            if held.binary_search(&pos).is_ok() {
                held_x.extend_from_slice(&row);
            } else {
                data.extend_from_slice(&row);
            }
        }
    }
    Ok((data, held_x))
}

/// The position of the training row with index `ordinal` (held-out rows skipped); one past
/// the last file when `ordinal` is the number of training rows.
pub(super) fn train_position(set: &SignalSet, held: &[(u32, u64)], ordinal: u64) -> Cursor {
    let mut left = ordinal;
    for (fi, f) in set.files.iter().enumerate() {
        let lo = held.partition_point(|h| h.0 < fi as u32);
        let hi = held.partition_point(|h| h.0 <= fi as u32);
        let held_f = &held[lo..hi];
        let train_f = f.rows - held_f.len() as u64;
        if left < train_f {
            // The left-th row of this file that is not held out.
            let mut r = left;
            for h in held_f {
                if h.1 <= r {
                    r += 1;
                } else {
                    break;
                }
            }
            return Cursor { file: fi, row: r };
        }
        left -= train_f;
    }
    Cursor {
        file: set.files.len(),
        row: 0,
    }
}

/// The index among training rows (held-out rows skipped) of a training row.
pub(super) fn train_index(set: &SignalSet, held: &[(u32, u64)], pos: (u32, u64)) -> usize {
    let before: u64 = set.files[..pos.0 as usize].iter().map(|f| f.rows).sum();
    (before + pos.1) as usize - held.partition_point(|h| *h < pos)
}
