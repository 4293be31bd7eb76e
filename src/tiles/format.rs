//! The tile file format, version 1 (`*.pdt`). Little-endian throughout.
//!
//! ```text
//! offset  size  field
//!      0     8  magic  b"PDTILE\0\0"
//!      8     4  version (u32) = 1
//!     12     4  header_bytes (u32): offset of the first record, a multiple of 64
//!     16     4  dims (u32): 2 for an xy tile, 3 for xyz
//!     20     4  flags (u32): bit 0 = records carry normals
//!     24    24  key (3 × i64; the third is 0 for xy)
//!     48     8  core (u64): records [0, core) are the tile's core points
//!     56     8  halo (u64): records [core, core + halo) are halo points
//!     64     4  record_bytes (u32): 32, or 48 with normals
//!     68     4  columns (u32): entries in the column table
//!     72     8  checksum (u64): XXH64, seed 0, of the whole file with these 8 bytes zero
//!     80    24  core box min (3 × f64; −inf for z in xy mode)
//!    104    24  core box max (3 × f64; +inf for z in xy mode)
//!    128  16·n  column table, per column: name (8 bytes, NUL-padded), type (u8: 1 = f64,
//!               2 = f32, 3 = u64, 4 = u32), 3 reserved zero bytes, offset in record (u32)
//!      …        zero padding up to header_bytes
//! header_bytes  records, fixed stride record_bytes
//! ```
//!
//! Records: `x y z` (f64, in the manifest's units, normalised when `normalize` is set),
//! `source` (u64: the point's global input index, see the manifest's `inputs[].first`),
//! and with normals `nx ny nz` (f32) plus a zero `pad` (u32) that keeps the stride a
//! multiple of 8, so every f64 is aligned in a page-aligned map. The file's length is
//! exactly `header_bytes + (core + halo) · record_bytes`.
//!
//! [`TileFile`] maps a file with `memmap2` and reads fields in place, no copy.

use crate::error::{Error, Location, Result};
use std::fs::File;
use std::hash::Hasher;
use std::ops::Range;
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};
use twox_hash::XxHash64;

/// The first eight bytes of every tile file.
pub const MAGIC: &[u8; 8] = b"PDTILE\0\0";
/// The format version this build writes and reads.
pub const VERSION: u32 = 1;
/// Where the checksum sits in the header.
pub const CHECKSUM_AT: usize = 72;
const TABLE_AT: usize = 128;

/// A column's stored type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ColumnType {
    /// 8-byte float.
    F64 = 1,
    /// 4-byte float.
    F32 = 2,
    /// 8-byte unsigned integer.
    U64 = 3,
    /// 4-byte unsigned integer.
    U32 = 4,
}

/// The fixed record layout: the column table that every v1 file carries.
pub fn columns(normals: bool) -> Vec<(&'static str, ColumnType, u32)> {
    let mut c = vec![
        ("x", ColumnType::F64, 0),
        ("y", ColumnType::F64, 8),
        ("z", ColumnType::F64, 16),
        ("source", ColumnType::U64, 24),
    ];
    if normals {
        c.extend([
            ("nx", ColumnType::F32, 32),
            ("ny", ColumnType::F32, 36),
            ("nz", ColumnType::F32, 40),
            ("pad", ColumnType::U32, 44),
        ]);
    }
    c
}

/// Bytes per record.
pub fn record_bytes(normals: bool) -> usize {
    if normals {
        48
    } else {
        32
    }
}

/// Bytes before the first record.
pub fn header_bytes(normals: bool) -> usize {
    (TABLE_AT + 16 * columns(normals).len()).div_ceil(64) * 64
}

/// Encodes one record into `out` (which must be `record_bytes(normal.is_some())` long).
#[inline]
pub fn encode(out: &mut [u8], p: [f64; 3], source: u64, normal: Option<[f32; 3]>) {
    out[0..8].copy_from_slice(&p[0].to_le_bytes());
    out[8..16].copy_from_slice(&p[1].to_le_bytes());
    out[16..24].copy_from_slice(&p[2].to_le_bytes());
    out[24..32].copy_from_slice(&source.to_le_bytes());
    if let Some(n) = normal {
        out[32..36].copy_from_slice(&n[0].to_le_bytes());
        out[36..40].copy_from_slice(&n[1].to_le_bytes());
        out[40..44].copy_from_slice(&n[2].to_le_bytes());
        out[44..48].copy_from_slice(&0u32.to_le_bytes());
    }
}

/// What a tile file's header holds.
#[derive(Debug, Clone, PartialEq)]
pub struct TileHeader {
    /// 2 (xy) or 3 (xyz).
    pub dims: u32,
    /// Records carry normals.
    pub normals: bool,
    /// The tile's key.
    pub key: [i64; 3],
    /// Core records.
    pub core: u64,
    /// Halo records.
    pub halo: u64,
    /// The core box.
    pub min: [f64; 3],
    /// The core box.
    pub max: [f64; 3],
}

impl TileHeader {
    /// Bytes before the first record.
    pub fn header_bytes(&self) -> usize {
        header_bytes(self.normals)
    }

    /// Bytes per record.
    pub fn record_bytes(&self) -> usize {
        record_bytes(self.normals)
    }

    /// The exact file length this header implies.
    pub fn file_bytes(&self) -> u64 {
        self.header_bytes() as u64 + (self.core + self.halo) * self.record_bytes() as u64
    }

    /// The header bytes, with a zero checksum.
    pub fn encode(&self) -> Vec<u8> {
        let mut h = vec![0u8; self.header_bytes()];
        h[0..8].copy_from_slice(MAGIC);
        h[8..12].copy_from_slice(&VERSION.to_le_bytes());
        h[12..16].copy_from_slice(&(self.header_bytes() as u32).to_le_bytes());
        h[16..20].copy_from_slice(&self.dims.to_le_bytes());
        h[20..24].copy_from_slice(&u32::from(self.normals).to_le_bytes());
        for a in 0..3 {
            h[24 + 8 * a..32 + 8 * a].copy_from_slice(&self.key[a].to_le_bytes());
            h[80 + 8 * a..88 + 8 * a].copy_from_slice(&self.min[a].to_le_bytes());
            h[104 + 8 * a..112 + 8 * a].copy_from_slice(&self.max[a].to_le_bytes());
        }
        h[48..56].copy_from_slice(&self.core.to_le_bytes());
        h[56..64].copy_from_slice(&self.halo.to_le_bytes());
        h[64..68].copy_from_slice(&(self.record_bytes() as u32).to_le_bytes());
        let cols = columns(self.normals);
        h[68..72].copy_from_slice(&(cols.len() as u32).to_le_bytes());
        for (i, (name, ty, off)) in cols.into_iter().enumerate() {
            let at = TABLE_AT + 16 * i;
            h[at..at + name.len()].copy_from_slice(name.as_bytes());
            h[at + 8] = ty as u8;
            h[at + 12..at + 16].copy_from_slice(&off.to_le_bytes());
        }
        h
    }

    /// Parses and checks a header. `len` is the file's length.
    pub fn decode(path: &Path, bytes: &[u8], len: u64) -> Result<TileHeader> {
        let bad = |at: u64, what: String| Error::malformed(path, Location::Byte(at), what);
        if bytes.len() < TABLE_AT {
            return Err(bad(
                0,
                format!(
                    "{} bytes is too short for a tile header ({TABLE_AT})",
                    bytes.len()
                ),
            ));
        }
        if &bytes[0..8] != MAGIC {
            return Err(bad(0, "not a patchdict tile file (bad magic)".into()));
        }
        let u32_at = |at: usize| {
            u32::from_le_bytes([bytes[at], bytes[at + 1], bytes[at + 2], bytes[at + 3]])
        };
        let u64_at = |at: usize| {
            let mut b = [0u8; 8];
            b.copy_from_slice(&bytes[at..at + 8]);
            u64::from_le_bytes(b)
        };
        let version = u32_at(8);
        if version != VERSION {
            return Err(bad(
                8,
                format!("tile format version {version}, this build reads {VERSION}"),
            ));
        }
        let dims = u32_at(16);
        if dims != 2 && dims != 3 {
            return Err(bad(16, format!("dims {dims}, expected 2 or 3")));
        }
        let flags = u32_at(20);
        if flags > 1 {
            return Err(bad(20, format!("unknown flags {flags:#x}")));
        }
        let mut key = [0i64; 3];
        let mut min = [0f64; 3];
        let mut max = [0f64; 3];
        for a in 0..3 {
            key[a] = u64_at(24 + 8 * a) as i64;
            min[a] = f64::from_bits(u64_at(80 + 8 * a));
            max[a] = f64::from_bits(u64_at(104 + 8 * a));
        }
        let h = TileHeader {
            dims,
            normals: flags & 1 == 1,
            key,
            core: u64_at(48),
            halo: u64_at(56),
            min,
            max,
        };
        if u32_at(12) as usize != h.header_bytes() || bytes.len() < h.header_bytes() {
            return Err(bad(12, format!("header_bytes {} is wrong", u32_at(12))));
        }
        if u32_at(64) as usize != h.record_bytes() {
            return Err(bad(
                64,
                format!("record_bytes {}, expected {}", u32_at(64), h.record_bytes()),
            ));
        }
        let expected = h
            .core
            .checked_add(h.halo)
            .and_then(|n| n.checked_mul(h.record_bytes() as u64))
            .and_then(|n| n.checked_add(h.header_bytes() as u64));
        if expected != Some(len) {
            return Err(bad(
                48,
                format!(
                    "the header's {} core + {} halo records need {} bytes, the file has {len}",
                    h.core,
                    h.halo,
                    expected.map_or("more than 2^64".to_string(), |e| e.to_string())
                ),
            ));
        }
        Ok(h)
    }
}

/// A running checksum over a file written in order, with the checksum field zeroed.
pub struct Checksum(XxHash64);

impl Default for Checksum {
    fn default() -> Self {
        Checksum(XxHash64::with_seed(0))
    }
}

impl Checksum {
    /// Adds bytes.
    pub fn update(&mut self, bytes: &[u8]) {
        self.0.write(bytes);
    }

    /// The checksum.
    pub fn finish(&self) -> u64 {
        self.0.finish()
    }

    /// Reads bytes `range` of the spill file `src` (at `path`) through `buf`, adds them
    /// and hands each piece to `sink` in order: the copy loop of a tile's assembly from
    /// its spill files, whether it writes the bytes on or only sums them.
    pub(crate) fn read_spill(
        &mut self,
        src: &File,
        path: &Path,
        range: Range<u64>,
        buf: &mut [u8],
        mut sink: impl FnMut(&[u8]) -> Result<()>,
    ) -> Result<()> {
        let mut at = range.start;
        while at < range.end {
            let m = (buf.len() as u64).min(range.end - at) as usize;
            src.read_exact_at(&mut buf[..m], at)
                .map_err(|e| Error::io(path, "cannot read spill file", e))?;
            self.update(&buf[..m]);
            sink(&buf[..m])?;
            at += m as u64;
        }
        Ok(())
    }
}

/// A tile file mapped read-only.
pub struct TileFile {
    path: PathBuf,
    header: TileHeader,
    map: memmap2::Mmap,
}

impl std::fmt::Debug for TileFile {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TileFile")
            .field("path", &self.path)
            .field("header", &self.header)
            .finish_non_exhaustive()
    }
}

impl TileFile {
    /// Maps `path` and checks its header and length (not the checksum: see
    /// [`TileFile::verify`]).
    pub fn open(path: &Path) -> Result<TileFile> {
        let file = std::fs::File::open(path).map_err(|e| Error::io(path, "cannot open", e))?;
        let len = file
            .metadata()
            .map_err(|e| Error::io(path, "cannot stat", e))?
            .len();
        if len == 0 {
            return Err(Error::malformed(path, Location::File, "tile file is empty"));
        }
        // SAFETY: the map is read-only and private to us. Tile files are written under a
        // temporary name and renamed into place complete; patchdict never modifies one in
        // place, so the mapped bytes do not change under us unless another program
        // truncates the file, which the format cannot defend against (as with any mmap).
        let map =
            unsafe { memmap2::Mmap::map(&file) }.map_err(|e| Error::io(path, "cannot map", e))?;
        let header = TileHeader::decode(path, &map, len)?;
        Ok(TileFile {
            path: path.to_path_buf(),
            header,
            map,
        })
    }

    /// The header.
    pub fn header(&self) -> &TileHeader {
        &self.header
    }

    /// Core plus halo records.
    pub fn len(&self) -> usize {
        (self.header.core + self.header.halo) as usize
    }

    /// True when the tile holds no record.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The raw bytes of record `i`.
    #[inline]
    fn record(&self, i: usize) -> &[u8] {
        let rb = self.header.record_bytes();
        let at = self.header.header_bytes() + i * rb;
        &self.map[at..at + rb]
    }

    /// The position of record `i` (`i < len()`; core records come first).
    #[inline]
    pub fn point(&self, i: usize) -> [f64; 3] {
        let r = self.record(i);
        let f = |at: usize| {
            let mut b = [0u8; 8];
            b.copy_from_slice(&r[at..at + 8]);
            f64::from_le_bytes(b)
        };
        [f(0), f(8), f(16)]
    }

    /// The global input index of record `i`.
    #[inline]
    pub fn source(&self, i: usize) -> u64 {
        let r = self.record(i);
        let mut b = [0u8; 8];
        b.copy_from_slice(&r[24..32]);
        u64::from_le_bytes(b)
    }

    /// The normal of record `i`, when the tile has normals. A zero normal means the input
    /// had none for this point (a mesh vertex no face with area touches, or an input
    /// without normals tiled with others that have them).
    #[inline]
    pub fn normal(&self, i: usize) -> Option<[f32; 3]> {
        if !self.header.normals {
            return None;
        }
        let r = self.record(i);
        let f = |at: usize| f32::from_le_bytes([r[at], r[at + 1], r[at + 2], r[at + 3]]);
        Some([f(32), f(36), f(40)])
    }

    /// The checksum stored in the header.
    pub fn checksum(&self) -> u64 {
        let mut b = [0u8; 8];
        b.copy_from_slice(&self.map[CHECKSUM_AT..CHECKSUM_AT + 8]);
        u64::from_le_bytes(b)
    }

    /// Recomputes the checksum and fails when it differs from the stored one.
    pub fn verify(&self) -> Result<()> {
        let mut c = Checksum::default();
        c.update(&self.map[..CHECKSUM_AT]);
        c.update(&[0u8; 8]);
        c.update(&self.map[CHECKSUM_AT + 8..]);
        let stored = self.checksum();
        if c.finish() != stored {
            return Err(Error::malformed(
                &self.path,
                Location::File,
                format!(
                    "tile checksum mismatch: stored {stored:016x}, computed {:016x}",
                    c.finish()
                ),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    #[test]
    fn header_round_trips_and_length_is_checked() {
        for normals in [false, true] {
            let h = TileHeader {
                dims: 2,
                normals,
                key: [-3, 7, 0],
                core: 2,
                halo: 1,
                min: [0.0, 1.0, f64::NEG_INFINITY],
                max: [1.0, 2.0, f64::INFINITY],
            };
            let bytes = h.encode();
            assert_eq!(bytes.len() % 64, 0);
            assert_eq!(
                TileHeader::decode(Path::new("t"), &bytes, h.file_bytes()).unwrap(),
                h
            );
            let e = TileHeader::decode(Path::new("t"), &bytes, h.file_bytes() - 1).unwrap_err();
            assert!(e.to_string().contains("need"), "{e}");
        }
    }

    #[test]
    fn mapped_file_reads_records_and_checks_checksum() {
        let h = TileHeader {
            dims: 3,
            normals: true,
            key: [1, 2, 3],
            core: 1,
            halo: 1,
            min: [0.0; 3],
            max: [1.0; 3],
        };
        let mut bytes = h.encode();
        let mut rec = [0u8; 48];
        encode(&mut rec, [0.5, 0.25, 0.125], 42, Some([0.0, 0.0, 1.0]));
        bytes.extend_from_slice(&rec);
        encode(&mut rec, [1.5, 0.25, 0.125], 7, Some([1.0, 0.0, 0.0]));
        bytes.extend_from_slice(&rec);
        let mut c = Checksum::default();
        c.update(&bytes);
        let sum = c.finish();
        bytes[CHECKSUM_AT..CHECKSUM_AT + 8].copy_from_slice(&sum.to_le_bytes());
        let mut f = tempfile::NamedTempFile::new().unwrap();
        f.write_all(&bytes).unwrap();
        let t = TileFile::open(f.path()).unwrap();
        t.verify().unwrap();
        assert_eq!(t.len(), 2);
        assert_eq!(t.point(1), [1.5, 0.25, 0.125]);
        assert_eq!(t.source(0), 42);
        assert_eq!(t.normal(1), Some([1.0, 0.0, 0.0]));
        // Flip one payload byte.
        let last = bytes.len() - 20;
        bytes[last] ^= 1;
        let mut g = tempfile::NamedTempFile::new().unwrap();
        g.write_all(&bytes).unwrap();
        let e = TileFile::open(g.path()).unwrap().verify().unwrap_err();
        assert!(e.to_string().contains("checksum"), "{e}");
    }
}
