//! The direct signal decoder: a signal column's Parquet pages turned into f32 rows without
//! Arrow arrays in between.
//!
//! Arrow's list reader decodes every level into a buffer, counts records from the
//! repetition levels, builds offsets and a validity buffer, and allocates a fresh array per
//! batch; for a list of n floats per row that costs more than the values themselves. Here
//! the `parquet` crate's own page reader parses the page headers and decompresses, and this
//! module handles only the decompressed page bodies: it *checks* the repetition and
//! definition levels run by run (one RLE run covers a whole page of "present" definition
//! levels) and copies the PLAIN (or dictionary-indexed) values straight into the caller's
//! buffer.
//!
//! It accepts only what it fully understands: one leaf of physical type FLOAT or DOUBLE
//! with max repetition level 1; data pages v1 (RLE levels) and v2; PLAIN values or a PLAIN
//! dictionary with RLE_DICTIONARY/PLAIN_DICTIONARY indices; every definition level at its
//! maximum (no null list, no empty list, no null element); every row exactly `dim` values;
//! every value finite; each row group yielding exactly its footer's rows. Anything else —
//! another encoding, a null, a ragged row, a damaged page, a page the parquet crate cannot
//! read — stops it at the last complete row before the page in question, and the caller
//! goes on from that row with the Arrow path ([`super::signals::SignalStream`]), which
//! either reads it or reports the error it always did. So the direct decoder never has to
//! produce an error message of its own, and its output is, row for row, what the Arrow path
//! gives (`tests/direct_decoder.rs` checks that on files of every kind).

use super::signals::SignalSet;
use parquet::basic::{Encoding, Type as PhysicalType};
use parquet::column::page::{Page, PageReader};
use parquet::file::metadata::ParquetMetaData;
use parquet::file::serialized_reader::SerializedPageReader;
use std::fs::File;
use std::sync::Arc;

/// The most values one page may hold here (64 MiB of f32).
const MAX_PAGE_VALUES: usize = 1 << 24;

/// What one call to [`Direct::next`] did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Step {
    /// Appended this many complete rows to the buffer.
    Rows(usize),
    /// Every row of the file has been returned.
    End,
    /// Stopped: rows from `row` on (within the file) must come from the Arrow path. `why`
    /// says what was not handled (for tests and debugging; it is not an error).
    Fallback {
        /// The first row not returned.
        row: u64,
        /// What stopped the direct decoder.
        why: String,
    },
}

/// The element type of the signal column.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Float {
    F32,
    F64,
}

/// A direct reader over one file's signal column.
pub struct Direct {
    file: Arc<File>,
    meta: Arc<ParquetMetaData>,
    leaf: usize,
    float: Float,
    dim: usize,
    max_def: i16,
    /// Next row group to open.
    next_rg: usize,
    pages: Option<SerializedPageReader<File>>,
    /// Rows the open row group's footer promises, and the values seen in it so far.
    rg_rows: u64,
    rg_values: u64,
    /// The open row group's dictionary, as f32 (`x as f32`, as the Arrow path converts).
    dict: Option<Vec<f32>>,
    /// Values of a row that began on an earlier page (writers may split rows across v1
    /// pages).
    tail: Vec<f32>,
    /// Complete rows returned so far.
    rows: u64,
    done: bool,
}

/// The bit width of levels up to `max`.
fn level_width(max: i16) -> u32 {
    16 - (max.max(0) as u16).leading_zeros()
}

impl Direct {
    /// A direct reader for file `fi` of `set`, or `Err(why)` when its column is not one
    /// this decoder handles (then the whole file takes the Arrow path).
    pub fn open(set: &SignalSet, fi: usize) -> Result<Direct, String> {
        let f = &set.files[fi];
        let meta = f.parquet_metadata();
        let schema = meta.file_metadata().schema_descr();
        let leaves: Vec<usize> = (0..schema.num_columns())
            .filter(|&i| schema.get_column_root_idx(i) == f.column_index())
            .collect();
        let [leaf] = leaves[..] else {
            return Err(format!("{} leaves under the column", leaves.len()));
        };
        let desc = schema.column(leaf);
        let float = match desc.physical_type() {
            PhysicalType::FLOAT => Float::F32,
            PhysicalType::DOUBLE => Float::F64,
            t => return Err(format!("physical type {t}")),
        };
        if desc.max_rep_level() != 1 || desc.max_def_level() < 1 {
            return Err(format!(
                "levels: max repetition {}, max definition {}",
                desc.max_rep_level(),
                desc.max_def_level()
            ));
        }
        let file = File::open(&f.path).map_err(|e| format!("cannot open: {e}"))?;
        Ok(Direct {
            file: Arc::new(file),
            meta,
            leaf,
            float,
            dim: set.dim,
            max_def: desc.max_def_level(),
            next_rg: 0,
            pages: None,
            rg_rows: 0,
            rg_values: 0,
            dict: None,
            tail: Vec::new(),
            rows: 0,
            done: false,
        })
    }

    /// Complete rows returned so far.
    pub fn rows(&self) -> u64 {
        self.rows
    }

    /// Before the first [`Direct::next`]: skips the row groups that end at or before row
    /// `row`, from the footer alone. Returns how many rows before `row` the next calls
    /// still return (those of its own row group), for the caller to drop.
    pub fn seek(&mut self, row: u64) -> u64 {
        let mut start = 0u64;
        while self.next_rg < self.meta.num_row_groups() {
            let rows = self.meta.row_group(self.next_rg).num_rows().max(0) as u64;
            if start + rows > row {
                break;
            }
            start += rows;
            self.next_rg += 1;
        }
        self.rows = start;
        row.saturating_sub(start)
    }

    fn stop(&mut self, why: impl Into<String>) -> Step {
        self.done = true;
        self.pages = None;
        Step::Fallback {
            row: self.rows,
            why: why.into(),
        }
    }

    /// Appends the next page's complete rows to `out` (only complete rows: `out` grows by
    /// a multiple of `dim`). After `End` or `Fallback` it keeps returning `End`.
    ///
    /// The parquet crate's page reader panics on some corrupt footers and page headers
    /// (`tests/hostile.rs` keeps one); such a panic hands over to the Arrow path at the
    /// first row not returned, as any page this decoder cannot read does, with `out` and
    /// the row count as they were before the call. The Arrow path then refuses the file by
    /// name ([`super::signals`] guards it the same way).
    pub fn next(&mut self, out: &mut Vec<f32>) -> Step {
        let (len, rows) = (out.len(), self.rows);
        match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| self.next_page(out))) {
            Ok(step) => step,
            Err(_) => {
                out.truncate(len);
                self.rows = rows;
                self.tail.clear();
                self.stop("the parquet crate's page reader failed on corrupt data")
            }
        }
    }

    fn next_page(&mut self, out: &mut Vec<f32>) -> Step {
        loop {
            if self.done {
                return Step::End;
            }
            if self.pages.is_none() {
                if self.next_rg >= self.meta.num_row_groups() {
                    self.done = true;
                    return Step::End;
                }
                let rg = self.meta.row_group(self.next_rg);
                let rows = rg.num_rows();
                let Ok(rows) = u64::try_from(rows) else {
                    return self.stop(format!("row group {}: {rows} rows", self.next_rg));
                };
                let reader = SerializedPageReader::new(
                    self.file.clone(),
                    rg.column(self.leaf),
                    rows as usize,
                    None,
                );
                match reader {
                    Ok(r) => self.pages = Some(r),
                    Err(e) => return self.stop(format!("row group {}: {e}", self.next_rg)),
                }
                self.next_rg += 1;
                self.rg_rows = rows;
                self.rg_values = 0;
                self.dict = None;
            }
            let Some(pages) = self.pages.as_mut() else {
                continue;
            };
            let page = match pages.get_next_page() {
                Ok(Some(p)) => p,
                Ok(None) => {
                    // The chunk is over: it must have held exactly the promised rows.
                    let want = self.rg_rows.checked_mul(self.dim as u64);
                    if want != Some(self.rg_values) || !self.tail.is_empty() {
                        return self.stop(format!(
                            "row group {} holds {} values for {} rows",
                            self.next_rg - 1,
                            self.rg_values,
                            self.rg_rows
                        ));
                    }
                    self.pages = None;
                    continue;
                }
                Err(e) => return self.stop(format!("page: {e}")),
            };
            match self.page(page, out) {
                Ok(Some(rows)) => return Step::Rows(rows),
                Ok(None) => continue,
                Err(why) => return self.stop(why),
            }
        }
    }

    /// One page: `Ok(Some(rows))` for a data page, `Ok(None)` for a dictionary page.
    fn page(&mut self, page: Page, out: &mut Vec<f32>) -> Result<Option<usize>, String> {
        let (buf, nv, encoding, rep, def) = match &page {
            Page::DictionaryPage {
                buf,
                num_values,
                encoding,
                ..
            } => {
                if *encoding != Encoding::PLAIN && *encoding != Encoding::PLAIN_DICTIONARY {
                    return Err(format!("dictionary page encoding {encoding}"));
                }
                if self.dict.is_some() {
                    return Err("a second dictionary page".into());
                }
                let mut d = Vec::new();
                plain(self.float, buf, *num_values as usize, &mut d)?;
                self.dict = Some(d);
                return Ok(None);
            }
            Page::DataPage {
                buf,
                num_values,
                encoding,
                def_level_encoding,
                rep_level_encoding,
                ..
            } => {
                if *rep_level_encoding != Encoding::RLE || *def_level_encoding != Encoding::RLE {
                    return Err(format!(
                        "v1 level encodings {rep_level_encoding}/{def_level_encoding}"
                    ));
                }
                // v1: each level stream is a 4-byte little-endian length, then the hybrid.
                let (rep, rest) = prefixed(buf)?;
                let (def, _) = prefixed(rest)?;
                let vstart = 8 + rep.len() + def.len();
                (&buf[vstart..], *num_values, *encoding, rep, def)
            }
            Page::DataPageV2 {
                buf,
                num_values,
                encoding,
                num_nulls,
                def_levels_byte_len,
                rep_levels_byte_len,
                ..
            } => {
                if *num_nulls != 0 {
                    return Err(format!("{num_nulls} nulls"));
                }
                let (r, d) = (*rep_levels_byte_len as usize, *def_levels_byte_len as usize);
                if r.checked_add(d).is_none_or(|l| l > buf.len()) {
                    return Err("v2 level lengths exceed the page".into());
                }
                (
                    &buf[r + d..],
                    *num_values,
                    *encoding,
                    &buf[..r],
                    &buf[r..r + d],
                )
            }
        };
        let nv = nv as usize;
        // A header's value count is unchecked input, and a few bytes of RLE can claim
        // billions of levels or dictionary indices: past this the page goes to the Arrow
        // path, which decodes in bounded batches. Writers' pages are ~1 MiB.
        if nv > MAX_PAGE_VALUES {
            return Err(format!("{nv} values in one page"));
        }
        let n = self.dim;
        // Levels first, before any value is written: a page either passes whole or not.
        let pos = self.tail.len();
        check_rep(rep, nv, pos, n)?;
        check_def(def, level_width(self.max_def), nv, self.max_def)?;
        let after = self.rg_values.saturating_add(nv as u64);
        if self
            .rg_rows
            .checked_mul(n as u64)
            .is_none_or(|want| after > want)
        {
            return Err("more values than the row group's rows".into());
        }
        let start = out.len();
        out.extend_from_slice(&self.tail);
        let res = if encoding == Encoding::PLAIN {
            plain(self.float, buf, nv, out)
        } else if encoding == Encoding::RLE_DICTIONARY || encoding == Encoding::PLAIN_DICTIONARY {
            match &self.dict {
                Some(d) => indices(buf, nv, d, out),
                None => Err("dictionary-encoded page without a dictionary".into()),
            }
        } else {
            Err(format!("value encoding {encoding}"))
        };
        // NaN and infinities are errors the Arrow path names by row.
        let res = res.and_then(|()| {
            if out[start + pos..].iter().all(|v| v.is_finite()) {
                Ok(())
            } else {
                Err("a value that is not finite".into())
            }
        });
        if let Err(e) = res {
            out.truncate(start);
            return Err(e);
        }
        self.rg_values = after;
        let got = out.len() - start;
        let whole = got - got % n;
        self.tail.clear();
        self.tail.extend_from_slice(&out[start + whole..]);
        out.truncate(start + whole);
        let rows = whole / n;
        self.rows += rows as u64;
        Ok(Some(rows))
    }
}

/// A v1 level stream: a u32 length, then that many bytes.
fn prefixed(b: &[u8]) -> Result<(&[u8], &[u8]), String> {
    let len = b
        .get(..4)
        .map(|l| u32::from_le_bytes([l[0], l[1], l[2], l[3]]) as usize)
        .ok_or("a level length cut short")?;
    let rest = &b[4..];
    if len > rest.len() {
        return Err(format!("level length {len} exceeds the page"));
    }
    Ok(rest.split_at(len))
}

/// PLAIN values: exactly `nv` of them, appended as f32.
fn plain(float: Float, b: &[u8], nv: usize, out: &mut Vec<f32>) -> Result<(), String> {
    let size = if float == Float::F32 { 4 } else { 8 };
    if nv.checked_mul(size) != Some(b.len()) {
        return Err(format!("{} bytes of values for {nv} values", b.len()));
    }
    out.reserve(nv);
    match float {
        #[cfg(target_endian = "little")]
        Float::F32 => {
            // PLAIN floats are little-endian IEEE 754, this target's layout: one memcpy
            // (perf put the element-wise `extend` at 4% of `encode`).
            let len = out.len();
            // SAFETY: `reserve` made room for `nv` more f32s after `len`; `b` holds exactly
            // `nv · 4` bytes (checked above); the two buffers do not overlap, and every bit
            // pattern is a valid f32. The new length covers only the bytes just written.
            unsafe {
                std::ptr::copy_nonoverlapping(
                    b.as_ptr(),
                    out.as_mut_ptr().add(len).cast::<u8>(),
                    nv * 4,
                );
                out.set_len(len + nv);
            }
        }
        #[cfg(not(target_endian = "little"))]
        Float::F32 => out.extend(
            b.chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])),
        ),
        Float::F64 => {
            out.extend(b.chunks_exact(8).map(|c| {
                f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]) as f32
            }))
        }
    }
    Ok(())
}

/// One run of the RLE/bit-packed hybrid encoding.
enum Run<'a> {
    /// `count` copies of `value`.
    Rle { value: u32, count: usize },
    /// `count` values of `width` bits, LSB first.
    Packed { bytes: &'a [u8], count: usize },
}

/// The runs of an RLE/bit-packed hybrid stream (Parquet's `Encodings.md`).
struct Hybrid<'a> {
    b: &'a [u8],
    width: u32,
}

impl<'a> Hybrid<'a> {
    fn next_run(&mut self) -> Result<Run<'a>, String> {
        let mut header = 0u64;
        let mut shift = 0;
        loop {
            let (&byte, rest) = self.b.split_first().ok_or("levels or indices cut short")?;
            self.b = rest;
            header |= u64::from(byte & 0x7f) << shift;
            if byte & 0x80 == 0 {
                break;
            }
            shift += 7;
            if shift > 35 {
                return Err("an overlong run header".into());
            }
        }
        let w = self.width as usize;
        if header & 1 == 1 {
            let groups = (header >> 1) as usize;
            let len = groups.checked_mul(w).ok_or("an absurd bit-packed run")?;
            if len > self.b.len() {
                return Err("a bit-packed run cut short".into());
            }
            let (bytes, rest) = self.b.split_at(len);
            self.b = rest;
            Ok(Run::Packed {
                bytes,
                count: groups * 8,
            })
        } else {
            let vb = w.div_ceil(8);
            if vb > self.b.len() {
                return Err("an RLE run cut short".into());
            }
            let mut v = 0u32;
            for (i, &x) in self.b[..vb].iter().enumerate() {
                v |= u32::from(x) << (8 * i);
            }
            self.b = &self.b[vb..];
            Ok(Run::Rle {
                value: v,
                count: (header >> 1) as usize,
            })
        }
    }
}

/// Value `i` of a bit-packed run of `width` (≤ 32) bits.
fn unpack(bytes: &[u8], width: u32, i: usize) -> u32 {
    let bit = i * width as usize;
    let mut word = [0u8; 8];
    let from = bit / 8;
    let take = (bytes.len() - from.min(bytes.len())).min(8);
    word[..take].copy_from_slice(&bytes[from..from + take]);
    let v = u64::from_le_bytes(word) >> (bit % 8);
    (v & ((1u64 << width) - 1)) as u32
}

/// Walks `nv` values of a hybrid stream, handing `f` each RLE run (clamped to what is
/// left) as `(value, count)` and each bit-packed value as `(value, 1)`.
fn walk(
    b: &[u8],
    width: u32,
    nv: usize,
    mut f: impl FnMut(u32, usize) -> Result<(), String>,
) -> Result<(), String> {
    if width > 32 {
        return Err(format!("bit width {width}"));
    }
    let mut h = Hybrid { b, width };
    let mut left = nv;
    while left > 0 {
        match h.next_run()? {
            Run::Rle { value, count } => {
                let c = count.min(left);
                f(value, c)?;
                left -= c;
            }
            Run::Packed { bytes, count } => {
                let c = count.min(left);
                for i in 0..c {
                    f(unpack(bytes, width, i), 1)?;
                }
                left -= c;
            }
        }
    }
    Ok(())
}

/// Every definition level must be `max`: a value present in a present list.
fn check_def(b: &[u8], width: u32, nv: usize, max: i16) -> Result<(), String> {
    let max = max as u32;
    walk(b, width, nv, |v, _| {
        if v == max {
            Ok(())
        } else {
            Err("a definition level below the maximum (a null or empty list)".into())
        }
    })
}

/// The repetition levels of rows of `n` values, the page starting `pos` values into a row:
/// 0 exactly at each row's first value, 1 elsewhere.
fn check_rep(b: &[u8], nv: usize, pos: usize, n: usize) -> Result<(), String> {
    let mut p = pos % n;
    walk(b, 1, nv, |v, c| {
        let ok = match v {
            0 => p == 0 && (c == 1 || n == 1),
            1 => p != 0 && p + c <= n,
            _ => false,
        };
        if !ok {
            return Err("repetition levels of a row not of the expected length".into());
        }
        p = (p + c) % n;
        Ok(())
    })
}

/// Dictionary indices: a bit-width byte, then the hybrid; each index must be in range.
fn indices(b: &[u8], nv: usize, dict: &[f32], out: &mut Vec<f32>) -> Result<(), String> {
    let (&width, rest) = b.split_first().ok_or("dictionary indices cut short")?;
    out.reserve(nv);
    walk(rest, u32::from(width), nv, |i, c| {
        let v = *dict
            .get(i as usize)
            .ok_or_else(|| format!("dictionary index {i} of {}", dict.len()))?;
        out.extend(std::iter::repeat_n(v, c));
        Ok(())
    })
}

/// Appends rows `from..` of file `fi` through the Arrow path.
fn arrow_from(
    set: &SignalSet,
    fi: usize,
    from: u64,
    out: &mut Vec<f32>,
) -> crate::error::Result<()> {
    use super::signals::{decoded_row_error, Cursor, Rows};
    let rows = set.files[fi].rows;
    let mut stream = set.stream(
        Cursor {
            file: fi,
            row: from,
        },
        false,
    );
    while stream.cursor().file == fi && stream.cursor().row < rows {
        let Some(d) = stream.next_batch()? else { break };
        let view = Rows::new(set, &d).map_err(|w| decoded_row_error(set, &d, 0, w))?;
        for i in 0..d.batch.num_rows() {
            let at = out.len();
            out.resize(at + set.dim, 0.0);
            view.get(i, &mut out[at..])
                .map_err(|w| decoded_row_error(set, &d, i, w))?;
        }
    }
    Ok(())
}

/// Every row of file `fi` through the Arrow path alone, as f32 (row-major).
#[doc(hidden)]
pub fn arrow_rows(set: &SignalSet, fi: usize) -> crate::error::Result<Vec<f32>> {
    let mut out = Vec::new();
    arrow_from(set, fi, 0, &mut out)?;
    Ok(out)
}

/// Where the direct decoder handed over to the Arrow path: the row, and why.
pub type Handover = (u64, String);

/// Every row of file `fi` as `encode` reads it: the direct decoder as far as it goes, then
/// the Arrow path; with where (and why) the direct decoder stopped, `None` if it read the
/// whole file. For tests and the fuzz target.
#[doc(hidden)]
pub fn direct_rows(
    set: &SignalSet,
    fi: usize,
) -> crate::error::Result<(Vec<f32>, Option<Handover>)> {
    let mut out = Vec::new();
    let mut direct = match Direct::open(set, fi) {
        Ok(d) => d,
        Err(why) => return Ok((arrow_rows(set, fi)?, Some((0, why)))),
    };
    loop {
        match direct.next(&mut out) {
            Step::Rows(_) => {}
            Step::End => return Ok((out, None)),
            Step::Fallback { row, why } => {
                arrow_from(set, fi, row, &mut out)?;
                return Ok((out, Some((row, why))));
            }
        }
    }
}
