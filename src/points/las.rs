//! LAS and LAZ: the header, VLRs and CRS through the `las` crate; the point records through
//! one raw-byte decoder shared by both.
//!
//! Uncompressed records are parsed straight from a `memmap2` window over the file: the
//! window covers one chunk and is unmapped before the next, so the pages of a multi-GB
//! file never pile up in the resident set. LAZ goes through `laz`'s parallel, selective
//! decompressor into a reused byte buffer that the same decoder parses. Decoding to
//! `las::Point` structs is avoided: measured at ~10 M pts/s against ~40 M pts/s for raw
//! bytes.

use super::{Attributes, Bounds, FileInfo, Format, Inner, PointChunk, VlrInfo};
use crate::error::{Error, Location, Result};
use las::point::Format as LasFormat;
use std::fs::File;
use std::io::{BufReader, Seek, SeekFrom};
use std::path::{Path, PathBuf};

/// Where the fields patchdict reads sit in one point record.
#[derive(Debug, Clone, Copy)]
struct RecordLayout {
    /// Bytes per record, extra bytes included.
    len: usize,
    /// Offset of the classification byte.
    class_offset: usize,
    /// Mask applied to the classification byte (formats 0–5 keep flags in the top 3 bits).
    class_mask: u8,
    /// Offset of red (green and blue follow), when the format has colour.
    rgb_offset: Option<usize>,
    /// Scale and offset per axis.
    transforms: [(f64, f64); 3],
}

impl RecordLayout {
    fn new(path: &Path, format: u8, record_len: u16, transforms: [(f64, f64); 3]) -> Result<Self> {
        // ASPRS LAS 1.4 R15, tables 7–17: the fixed part of each point data record format.
        let (min_len, rgb_offset) = match format {
            0 => (20, None),
            1 => (28, None),
            2 => (26, Some(20)),
            3 => (34, Some(28)),
            4 => (57, None),
            5 => (63, Some(28)),
            6 => (30, None),
            7 => (36, Some(30)),
            8 => (38, Some(30)),
            9 => (59, None),
            10 => (67, Some(30)),
            n => {
                return Err(Error::malformed(
                    path,
                    Location::Byte(104),
                    format!("point data record format {n} is not defined, expected 0 to 10"),
                ))
            }
        };
        if usize::from(record_len) < min_len {
            return Err(Error::malformed(
                path,
                Location::Byte(105),
                format!(
                    "point record length {record_len} is shorter than the {min_len} bytes point format {format} needs"
                ),
            ));
        }
        let (class_offset, class_mask) = if format >= 6 { (16, 0xFF) } else { (15, 0x1F) };
        Ok(RecordLayout {
            len: usize::from(record_len),
            class_offset,
            class_mask,
            rgb_offset,
            transforms,
        })
    }

    /// Appends the records in `bytes` (a whole number of records) to `out`.
    ///
    /// This is the hot path of every LAS/LAZ read. The columns are sized once, then one
    /// pass over the records fills them all (each record is touched once, while in cache),
    /// split across the rayon pool in halves down to [`PAR_RECORDS`]: the work is pure
    /// arithmetic on bytes already in memory, so two cores decode twice as fast. Every
    /// point lands at its own index, so the result does not depend on the thread count.
    fn decode(&self, bytes: &[u8], out: &mut PointChunk) {
        let n = bytes.len() / self.len;
        let base = out.x.len();
        let grow = |v: &mut Vec<u16>| v.resize(base + n, 0);
        out.x.resize(base + n, 0.0);
        out.y.resize(base + n, 0.0);
        out.z.resize(base + n, 0.0);
        grow(&mut out.intensity);
        out.classification.resize(base + n, 0);
        if self.rgb_offset.is_some() {
            grow(&mut out.red);
            grow(&mut out.green);
            grow(&mut out.blue);
        }
        let cols = Columns {
            x: &mut out.x[base..],
            y: &mut out.y[base..],
            z: &mut out.z[base..],
            intensity: &mut out.intensity[base..],
            classification: &mut out.classification[base..],
            rgb: self.rgb_offset.map(|_| {
                (
                    &mut out.red[base..],
                    &mut out.green[base..],
                    &mut out.blue[base..],
                )
            }),
        };
        self.decode_into(&bytes[..n * self.len], cols);
    }

    fn decode_into(&self, bytes: &[u8], cols: Columns<'_>) {
        let n = cols.x.len();
        if n > PAR_RECORDS {
            let (left, right) = cols.split_at(n / 2);
            let (lb, rb) = bytes.split_at(n / 2 * self.len);
            rayon::join(
                || self.decode_into(lb, left),
                || self.decode_into(rb, right),
            );
            return;
        }
        let [(sx, ox), (sy, oy), (sz, oz)] = self.transforms;
        let (co, cm) = (self.class_offset, self.class_mask);
        let i32_at = |r: &[u8; 20], at: usize| {
            f64::from(i32::from_le_bytes([r[at], r[at + 1], r[at + 2], r[at + 3]]))
        };
        let Columns {
            x,
            y,
            z,
            intensity,
            classification,
            mut rgb,
        } = cols;
        for (i, rec) in bytes.chunks_exact(self.len).enumerate() {
            // Every format's record is at least 20 bytes (checked in `new`), and the fields
            // read here all sit in those first 20 bytes.
            let Some(r) = rec.first_chunk::<20>() else {
                continue;
            };
            x[i] = i32_at(r, 0) * sx + ox;
            y[i] = i32_at(r, 4) * sy + oy;
            z[i] = i32_at(r, 8) * sz + oz;
            intensity[i] = u16::from_le_bytes([r[12], r[13]]);
            classification[i] = r[co] & cm;
            if let (Some((red, green, blue)), Some(o)) = (rgb.as_mut(), self.rgb_offset) {
                if let Some(c) = rec.get(o..o + 6) {
                    red[i] = u16::from_le_bytes([c[0], c[1]]);
                    green[i] = u16::from_le_bytes([c[2], c[3]]);
                    blue[i] = u16::from_le_bytes([c[4], c[5]]);
                }
            }
        }
    }
}

/// Below this many records a chunk is decoded on one thread: splitting further costs more
/// than it saves.
const PAR_RECORDS: usize = 1 << 16;

/// Mutable views of the output columns for one run of records.
struct Columns<'a> {
    x: &'a mut [f64],
    y: &'a mut [f64],
    z: &'a mut [f64],
    intensity: &'a mut [u16],
    classification: &'a mut [u8],
    rgb: Option<(&'a mut [u16], &'a mut [u16], &'a mut [u16])>,
}

impl<'a> Columns<'a> {
    fn split_at(self, at: usize) -> (Columns<'a>, Columns<'a>) {
        let (x0, x1) = self.x.split_at_mut(at);
        let (y0, y1) = self.y.split_at_mut(at);
        let (z0, z1) = self.z.split_at_mut(at);
        let (i0, i1) = self.intensity.split_at_mut(at);
        let (c0, c1) = self.classification.split_at_mut(at);
        let (rgb0, rgb1) = match self.rgb {
            Some((r, g, b)) => {
                let (r0, r1) = r.split_at_mut(at);
                let (g0, g1) = g.split_at_mut(at);
                let (b0, b1) = b.split_at_mut(at);
                (Some((r0, g0, b0)), Some((r1, g1, b1)))
            }
            None => (None, None),
        };
        (
            Columns {
                x: x0,
                y: y0,
                z: z0,
                intensity: i0,
                classification: c0,
                rgb: rgb0,
            },
            Columns {
                x: x1,
                y: y1,
                z: z1,
                intensity: i1,
                classification: c1,
                rgb: rgb1,
            },
        )
    }
}

/// Uncompressed LAS records read through a sliding memory map.
pub(super) struct LasStream {
    path: PathBuf,
    file: File,
    layout: RecordLayout,
    data_offset: u64,
    total: u64,
    /// Whole records present in the file (less than `total` for a truncated file).
    available: u64,
    next: u64,
}

impl LasStream {
    pub(super) fn read_chunk(&mut self, max: usize, out: &mut PointChunk) -> Result<usize> {
        if self.next >= self.total {
            return Ok(0);
        }
        if self.next >= self.available {
            return Err(Error::Truncated {
                path: self.path.clone(),
                what: "point",
                read: self.next,
                expected: self.total,
                detail: Some(format!(
                    "the point data holds {} whole records of {} bytes",
                    self.available, self.layout.len
                )),
            });
        }
        let n = (max as u64).min(self.available - self.next);
        let start = self.data_offset + self.next * self.layout.len as u64;
        let aligned = start - start % page_size();
        let skip = (start - aligned) as usize;
        let len = skip + n as usize * self.layout.len;
        // SAFETY: the map is read-only and lives only for this call. It covers bytes that
        // were inside the file when it was opened (`available` was computed from its length).
        // If another process truncates the file while we read, touching the lost pages
        // raises SIGBUS: the documented risk of mapping files (as in ripgrep), accepted
        // because scans are inputs nobody edits while we read them.
        let map = unsafe {
            memmap2::MmapOptions::new()
                .offset(aligned)
                .len(len)
                .map(&self.file)
        }
        .map_err(|e| Error::io(&self.path, "cannot map point data", e))?;
        // Sequential access: let the kernel read ahead and drop pages behind us.
        let _ = map.advise(memmap2::Advice::Sequential);
        self.layout.decode(&map[skip..], out);
        self.next += n;
        Ok(n as usize)
    }
}

/// LAZ records through `laz`'s parallel, selective decompressor.
///
/// `las::Reader` would decompress every field. For the layered point formats 6–10
/// (LASzip v3) the decompressor can skip layers, and we skip what patchdict never reads:
/// GPS time, scan angle, user data, point source, flags, NIR, wave packets and extra bytes.
/// Skipped fields come back zeroed; x, y, z, intensity, classification and RGB are exact.
pub(super) struct LazStream {
    path: PathBuf,
    decompressor: laz::ParLasZipDecompressor<BufReader<File>>,
    layout: RecordLayout,
    buffer: Vec<u8>,
    total: u64,
    next: u64,
}

impl LazStream {
    pub(super) fn read_chunk(&mut self, max: usize, out: &mut PointChunk) -> Result<usize> {
        if self.next >= self.total {
            return Ok(0);
        }
        let want = (max as u64).min(self.total - self.next) as usize;
        self.buffer.resize(want * self.layout.len, 0);
        // The LAZ decoder panics on some corrupt streams rather than returning an error;
        // a panic on input is a bug for us, so it becomes the error it should have been.
        let got = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            self.decompressor.decompress_many(&mut self.buffer)
        }));
        let detail = match got {
            Ok(Ok(())) => None,
            Ok(Err(e)) => Some(format!("the LAZ decoder stopped: {e}")),
            Err(_) => Some("the LAZ decoder failed on corrupt data".to_string()),
        };
        if let Some(detail) = detail {
            return Err(Error::Truncated {
                path: self.path.clone(),
                what: "point",
                read: self.next,
                expected: self.total,
                detail: Some(detail),
            });
        }
        self.layout.decode(&self.buffer, out);
        self.next += want as u64;
        Ok(want)
    }
}

/// The layers the selective decompressor must decode for the columns patchdict reads.
fn laz_selection(has_color: bool) -> laz::DecompressionSelection {
    use laz::DecompressionSelection as S;
    let mut bits = S::XY_RETURNS_CHANNEL | S::Z | S::CLASSIFICATION | S::INTENSITY;
    if has_color {
        bits |= S::RGB;
    }
    S(bits)
}

/// Sets up the LAZ decompressor from the header's `laszip encoded` VLR.
fn laz_stream(
    path: &Path,
    mut read: BufReader<File>,
    header: &las::Header,
    layout: RecordLayout,
    data_offset: u64,
    file_len: u64,
    total: u64,
) -> Result<LazStream> {
    let vlr = header
        .vlrs()
        .iter()
        .find(|v| v.user_id == laz::LazVlr::USER_ID && v.record_id == laz::LazVlr::RECORD_ID)
        .ok_or_else(|| {
            Error::malformed(
                path,
                Location::File,
                "the point format is compressed but there is no `laszip encoded` VLR",
            )
        })?;
    let laz_err = |e: laz::LasZipError| {
        Error::malformed(path, Location::File, format!("invalid LAZ data: {e}"))
    };
    let vlr = laz::LazVlr::from_buffer(&vlr.data).map_err(laz_err)?;
    if vlr.items_size() != layout.len as u64 {
        return Err(Error::malformed(
            path,
            Location::File,
            format!(
                "the laszip VLR describes {}-byte points, the header {}-byte records",
                vlr.items_size(),
                layout.len
            ),
        ));
    }
    check_chunk_table(path, &mut read, data_offset, file_len)?;
    check_chunk_sizes(path, &mut read, data_offset, &vlr, total)?;
    read.seek(SeekFrom::Start(data_offset))
        .map_err(|e| Error::io(path, "cannot seek", e))?;
    let selection = laz_selection(header.point_format().has_color);
    let decompressor = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        laz::ParLasZipDecompressor::selective(read, vlr, selection)
    }))
    .map_err(|_| {
        Error::malformed(
            path,
            Location::File,
            "the LAZ decoder failed on its set-up data",
        )
    })?
    .map_err(laz_err)?;
    Ok(LazStream {
        path: path.to_path_buf(),
        decompressor,
        layout,
        buffer: Vec::new(),
        total,
        next: 0,
    })
}

/// A LAZ file starts its point data with the offset of its chunk table, which is written
/// last. When it points past the end, the file was cut short; say so, rather than letting
/// the decoder fail with a bare "failed to fill whole buffer".
fn check_chunk_table(
    path: &Path,
    read: &mut BufReader<File>,
    data_offset: u64,
    file_len: u64,
) -> Result<()> {
    use std::io::Read;
    let mut b = [0u8; 8];
    read.seek(SeekFrom::Start(data_offset))
        .and_then(|_| read.read_exact(&mut b))
        .map_err(|_| {
            Error::malformed(
                path,
                Location::Byte(data_offset),
                format!("the file ({file_len} bytes) ends before its LAZ point data: truncated"),
            )
        })?;
    // Where the decoder will look for the table (laz's `ChunkTable::read_offset`): the
    // offset at the start of the data if it points past it, else the file's last 8 bytes
    // (a writer that could not seek back), else nowhere (a streamed file without a
    // table, which the decoder then refuses as such).
    let mut table = i64::from_le_bytes(b);
    if table <= data_offset as i64 {
        let mut e = [0u8; 8];
        table = if file_len >= 8
            && read
                .seek(SeekFrom::Start(file_len - 8))
                .and_then(|_| read.read_exact(&mut e))
                .is_ok()
        {
            i64::from_le_bytes(e)
        } else {
            -1
        };
        if table <= data_offset as i64 {
            return Ok(());
        }
    }
    let table = table as u64;
    if table.saturating_add(8) > file_len {
        return Err(Error::malformed(
            path,
            Location::Byte(data_offset),
            format!(
                "the LAZ chunk table offset {table} lies past the end of the file ({file_len} bytes): the file is truncated"
            ),
        ));
    }
    // The decoder reserves a table entry per claimed chunk before decoding any (found by
    // the `las` fuzz target: 32 GB). Every chunk takes at least one byte of the file, and
    // 16 M chunks of the default 50,000 points would be 800 billion points.
    let mut h = [0u8; 8];
    read.seek(SeekFrom::Start(table))
        .and_then(|_| read.read_exact(&mut h))
        .map_err(|e| Error::io(path, "cannot read", e))?;
    let chunks = u64::from(u32::from_le_bytes([h[4], h[5], h[6], h[7]]));
    if chunks > file_len || chunks > 1 << 24 {
        return Err(Error::malformed(
            path,
            Location::Byte(table + 4),
            format!(
                "the LAZ chunk table claims {chunks} chunks, more than a file of {file_len} bytes can hold"
            ),
        ));
    }
    Ok(())
}

/// The LAZ decoder fills a buffer of a whole chunk's points (the VLR's `chunk_size`, or the
/// chunk table's count for variable chunks) before handing any over. A damaged size would
/// have it zero-fill gigabytes (found by the mutation corpus: a flipped high byte of
/// `chunk_size` took `info --verify` to 3.9 GB). A chunk may claim more points than the
/// file holds (a small file in one default 50,000-point chunk), but only a modest buffer's
/// worth (256 MiB); and no chunk needs more than 1 GiB.
fn check_chunk_sizes(
    path: &Path,
    read: &mut BufReader<File>,
    data_offset: u64,
    vlr: &laz::LazVlr,
    total: u64,
) -> Result<()> {
    const SMALL: u64 = 256 << 20;
    const MOST: u64 = 1 << 30;
    let point = vlr.items_size().max(1);
    let check = |points: u64, what: &str| -> Result<()> {
        let bytes = points.saturating_mul(point);
        if bytes > MOST || (points > total && bytes > SMALL) {
            return Err(Error::malformed(
                path,
                Location::File,
                format!(
                    "{what} of {points} points ({} MiB decoded) is implausible for a file of {total} points: the LAZ set-up data is damaged",
                    bytes >> 20
                ),
            ));
        }
        Ok(())
    };
    if !vlr.uses_variable_size_chunks() {
        check(u64::from(vlr.chunk_size()), "the laszip VLR's chunk size")?;
    }
    read.seek(SeekFrom::Start(data_offset))
        .map_err(|e| Error::io(path, "cannot seek", e))?;
    let table = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        laz::laszip::ChunkTable::read_from(&mut *read, vlr)
    }));
    // A table that does not decode is reported by the decoder's own set-up just after.
    // The decoder also reads a chunk's compressed bytes into a buffer of the size the table
    // gives (found by the `las` fuzz target: a capacity overflow), so those must fit in the
    // file.
    // The chunks lie between the 8-byte table offset at the start of the data and the end.
    let file_len = read
        .get_ref()
        .metadata()
        .map_err(|e| Error::io(path, "cannot stat", e))?
        .len()
        .saturating_sub(data_offset + 8);
    if let Ok(Ok(table)) = table {
        let mut bytes = 0u64;
        for (i, e) in table.as_ref().iter().enumerate() {
            if vlr.uses_variable_size_chunks() {
                check(e.point_count, &format!("chunk {i}"))?;
            }
            bytes = bytes.saturating_add(e.byte_count);
            if bytes > file_len {
                return Err(Error::malformed(
                    path,
                    Location::File,
                    format!(
                        "the LAZ chunk table gives chunks 0 to {i} {bytes} bytes, more than the {file_len} bytes of point data: the table is damaged"
                    ),
                ));
            }
        }
        check_layer_sizes(path, read, data_offset + 8, vlr, table.as_ref())?;
    }
    Ok(())
}

/// Point formats 6–10 are compressed in layers: each chunk starts with its first point raw,
/// a u32 point count, and a u32 byte size per layer, and the decoder zero-fills a buffer of
/// each claimed size before reading it (found by the `las` fuzz target: 2.2 GB for a damaged
/// 1000-point file). Each chunk's layers must fit in the chunk's bytes.
fn check_layer_sizes(
    path: &Path,
    read: &mut BufReader<File>,
    first_chunk: u64,
    vlr: &laz::LazVlr,
    table: &[laz::laszip::ChunkTableEntry],
) -> Result<()> {
    use laz::LazItemType as T;
    use std::io::Read;
    let mut layers = 0u64;
    for item in vlr.items() {
        layers += match item.item_type() {
            T::Point14 => 9,
            T::RGB14 | T::WavePacket14 => 1,
            T::RGBNIR14 => 2,
            T::Byte14(n) => u64::from(n),
            // Point-wise compressed items (formats 0–5) have no layers.
            _ => return Ok(()),
        };
    }
    let header = vlr.items_size() + 4;
    let mut at = first_chunk;
    let mut sizes = vec![0u8; 4 * layers as usize];
    for (i, e) in table.iter().enumerate() {
        let start = at;
        at = at.saturating_add(e.byte_count);
        if e.byte_count < header + sizes.len() as u64 {
            continue; // Too short to hold its own header: the decoder reports that.
        }
        read.seek(SeekFrom::Start(start + header))
            .and_then(|_| read.read_exact(&mut sizes))
            .map_err(|e| Error::io(path, "cannot read", e))?;
        let total: u64 = sizes
            .chunks_exact(4)
            .map(|b| u64::from(u32::from_le_bytes([b[0], b[1], b[2], b[3]])))
            .sum();
        let room = e.byte_count - header - sizes.len() as u64;
        if total > room {
            return Err(Error::malformed(
                path,
                Location::Byte(start + header),
                format!(
                    "LAZ chunk {i} claims {total} bytes of layers in {room} bytes: the chunk is damaged"
                ),
            ));
        }
    }
    Ok(())
}

/// A reader that treats seeks past the end of the file as landing at the end.
///
/// `las::Header::new` seeks to where the header says the points end before it looks for
/// EVLRs. A header that claims 10^12 points puts that past the largest file ext4 allows,
/// and the OS answers EINVAL: an error about the OS instead of about the file. Clamped,
/// the header parses and the stream later reports how many points were really there.
struct ClampedSeek<R> {
    inner: R,
    len: u64,
    /// The virtual position, which may lie past `len`.
    pos: u64,
}

impl<R: std::io::Read> std::io::Read for ClampedSeek<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let left = self.len.saturating_sub(self.pos);
        let want = buf.len().min(usize::try_from(left).unwrap_or(usize::MAX));
        let n = self.inner.read(&mut buf[..want])?;
        self.pos += n as u64;
        Ok(n)
    }
}

impl<R: Seek> Seek for ClampedSeek<R> {
    fn seek(&mut self, to: SeekFrom) -> std::io::Result<u64> {
        let bad = || std::io::Error::new(std::io::ErrorKind::InvalidInput, "seek before the start");
        let target = match to {
            SeekFrom::Start(n) => n,
            SeekFrom::Current(d) => self.pos.checked_add_signed(d).ok_or_else(bad)?,
            SeekFrom::End(d) => self.len.checked_add_signed(d).ok_or_else(bad)?,
        };
        self.inner.seek(SeekFrom::Start(target.min(self.len)))?;
        self.pos = target;
        Ok(target)
    }
}

fn page_size() -> u64 {
    // 64 KiB is a multiple of every page size Linux uses on x86-64 and aarch64 (4, 16 and
    // 64 KiB), so an offset aligned to it is always a valid map offset.
    64 * 1024
}

/// `las::Header::new` allocates an EVLR's data at the length its header claims, a u64, before
/// reading it: a flipped bit there is a request for exabytes, which aborts the process (found
/// by the `las` fuzz target). Checked against the file size first.
fn check_evlr_length<R: std::io::Read + Seek>(
    path: &Path,
    read: &mut R,
    raw: &las::raw::Header,
    file_len: u64,
) -> Result<()> {
    let Some(evlr) = raw.evlr else {
        return Ok(());
    };
    let start = evlr.start_of_first_evlr;
    // reserved (2), user id (16), record id (2), then the u64 length; then a 32-byte
    // description (LAS 1.4 R15 §2.6).
    const LENGTH_AT: u64 = 20;
    const HEADER: u64 = 60;
    if start.saturating_add(HEADER) > file_len {
        return Ok(()); // Nothing to allocate from: las reports the short read.
    }
    read.seek(SeekFrom::Start(start + LENGTH_AT))
        .map_err(|e| Error::io(path, "cannot seek", e))?;
    let mut b = [0u8; 8];
    read.read_exact(&mut b)
        .map_err(|e| Error::io(path, "cannot read", e))?;
    let len = u64::from_le_bytes(b);
    let left = file_len - start - HEADER;
    if len > left {
        return Err(Error::malformed(
            path,
            Location::Byte(start + LENGTH_AT),
            format!(
                "the first EVLR claims {len} bytes of data, but only {left} bytes follow its header"
            ),
        ));
    }
    Ok(())
}

/// Opens a LAS or LAZ file: parses the header, VLRs, EVLRs and CRS, and sets up the stream.
pub(super) fn open(path: &Path) -> Result<(FileInfo, Inner)> {
    let las_err = |source: las::Error| Error::Las {
        path: path.to_path_buf(),
        source,
    };
    let file = File::open(path).map_err(|e| Error::io(path, "cannot open", e))?;
    let file_len = file
        .metadata()
        .map_err(|e| Error::io(path, "cannot stat", e))?
        .len();
    let mut read = ClampedSeek {
        inner: BufReader::new(file),
        len: file_len,
        pos: 0,
    };
    // The raw header keeps what `las::Header` normalises away: the version as written and
    // the record length and data offset we map by.
    let raw = las::raw::Header::read_from(&mut read).map_err(|e| match e {
        las::Error::Io(io) if io.kind() == std::io::ErrorKind::UnexpectedEof => Error::malformed(
            path,
            Location::File,
            format!(
                "truncated header: the file has {file_len} bytes, a LAS header needs at least 227"
            ),
        ),
        other => las_err(other),
    })?;
    // las-rs computes where the points end as offset + count × record length, unchecked; a
    // LAS 1.4 count near 2⁶⁴ overflows it (a panic, found by the mutation corpus).
    // Either count may be the one las-rs uses (LAS 1.4 R15 §2.4); checking the larger is
    // safe, and a file whose two counts disagree by that much is damaged anyway.
    let count = u64::from(raw.number_of_point_records).max(
        raw.large_file
            .as_ref()
            .map_or(0, |l| l.number_of_point_records),
    );
    if count
        .checked_mul(u64::from(raw.point_data_record_length))
        .and_then(|b| b.checked_add(u64::from(raw.offset_to_point_data)))
        .is_none()
    {
        return Err(Error::malformed(
            path,
            Location::Byte(if raw.large_file.is_some() { 247 } else { 107 }),
            format!(
                "the header claims {count} points of {} bytes: more than any file can hold",
                raw.point_data_record_length
            ),
        ));
    }
    check_evlr_length(path, &mut read, &raw, file_len)?;
    read.seek(SeekFrom::Start(0))
        .map_err(|e| Error::io(path, "cannot seek", e))?;
    let header = las::Header::new(&mut read).map_err(las_err)?;
    let format: &LasFormat = header.point_format();
    let format_number = format.to_u8().map_err(las_err)?;
    let compressed = format.is_compressed;
    let transforms = header.transforms();
    let t = [
        (transforms.x.scale, transforms.x.offset),
        (transforms.y.scale, transforms.y.offset),
        (transforms.z.scale, transforms.z.offset),
    ];
    for (axis, (scale, offset)) in ["x", "y", "z"].iter().zip(t) {
        if !(scale.is_finite() && scale != 0.0 && offset.is_finite()) {
            return Err(Error::malformed(
                path,
                Location::Byte(131),
                format!("{axis} scale {scale} / offset {offset}: expected a finite non-zero scale and a finite offset"),
            ));
        }
    }
    let layout = RecordLayout::new(path, format_number, raw.point_data_record_length, t)?;
    let total = header.number_of_points();
    let data_offset = u64::from(raw.offset_to_point_data);

    let info = file_info(path, &raw, &header, format_number, compressed, total)?;
    let inner = if compressed {
        let read = read.inner;
        let stream = laz_stream(path, read, &header, layout, data_offset, file_len, total)?;
        Inner::Laz(Box::new(stream))
    } else {
        let end = match header.evlrs().first().and(raw.evlr.as_ref()) {
            Some(e) if e.start_of_first_evlr > data_offset => e.start_of_first_evlr.min(file_len),
            _ => file_len,
        };
        let available = end.saturating_sub(data_offset) / layout.len as u64;
        Inner::Las(LasStream {
            path: path.to_path_buf(),
            file: read.inner.into_inner(),
            layout,
            data_offset,
            total,
            available,
            next: 0,
        })
    };
    Ok((info, inner))
}

fn file_info(
    path: &Path,
    raw: &las::raw::Header,
    header: &las::Header,
    format_number: u8,
    compressed: bool,
    total: u64,
) -> Result<FileInfo> {
    let b = header.bounds();
    let t = header.transforms();
    let mut warnings = Vec::new();
    let vlrs = header
        .vlrs()
        .iter()
        .map(|v| (v, false))
        .chain(header.evlrs().iter().map(|v| (v, true)))
        .map(|(v, extended)| VlrInfo {
            user_id: v.user_id.clone(),
            record_id: v.record_id,
            description: v.description.clone(),
            bytes: v.data.len(),
            extended,
        })
        .collect();
    let crs = crs(header, &mut warnings);
    let format = header.point_format();
    Ok(FileInfo {
        path: path.to_path_buf(),
        format: if compressed { Format::Laz } else { Format::Las },
        version: format!("{}.{}", raw.version.major, raw.version.minor),
        point_format: Some(format_number),
        record_length: Some(raw.point_data_record_length),
        points: total,
        bounds: Some(Bounds {
            min: [b.min.x, b.min.y, b.min.z],
            max: [b.max.x, b.max.y, b.max.z],
        }),
        scale: Some([t.x.scale, t.y.scale, t.z.scale]),
        offset: Some([t.x.offset, t.y.offset, t.z.offset]),
        crs,
        attributes: Attributes {
            normals: false,
            intensity: true,
            classification: true,
            color: format.has_color,
        },
        vlrs,
        extra_bytes: extra_bytes_names(header),
        ply: None,
        warnings,
    })
}

/// The CRS as the issue asks for it: the OGC WKT from a `LASF_Projection` 2112 record, else
/// `EPSG:n` from the GeoTIFF keys, else the WKT that old liblas wrote under its own user id.
fn crs(header: &las::Header, warnings: &mut Vec<String>) -> Option<String> {
    let text = |bytes: &[u8]| {
        let s = String::from_utf8_lossy(bytes);
        let s = s.trim_end_matches('\0').trim();
        (!s.is_empty()).then(|| s.to_string())
    };
    if let Some(wkt) = header.get_wkt_crs_bytes().and_then(text) {
        return Some(wkt);
    }
    match header.get_geotiff_crs() {
        Ok(Some(g)) => {
            let code = g
                .get_projected_crs_geo_key_value()
                .or_else(|| g.get_geodetic_crs_geo_key_value())
                .filter(|&c| c != 0 && c != 32767);
            if let Some(code) = code {
                return Some(format!("EPSG:{code}"));
            }
        }
        Ok(None) => {}
        Err(e) => warnings.push(format!("GeoTIFF CRS keys could not be read: {e}")),
    }
    header
        .all_vlrs()
        .find(|v| v.user_id.eq_ignore_ascii_case("liblas") && v.record_id == 2112)
        .and_then(|v| text(&v.data))
}

/// Names from the extra-bytes VLR (`LASF_Spec` 4): 192-byte descriptors with the name at
/// bytes 4..36 (LAS 1.4 R15, table 24).
fn extra_bytes_names(header: &las::Header) -> Vec<String> {
    header
        .all_vlrs()
        .filter(|v| v.user_id.eq_ignore_ascii_case("LASF_Spec") && v.record_id == 4)
        .flat_map(|v| v.data.chunks_exact(192))
        .map(|d| {
            String::from_utf8_lossy(&d[4..36])
                .trim_end_matches('\0')
                .trim()
                .to_string()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(format: u8, len: usize, xyz: [i32; 3], intensity: u16, class: u8) -> Vec<u8> {
        let mut r = vec![0u8; len];
        for (k, v) in xyz.iter().enumerate() {
            r[4 * k..4 * k + 4].copy_from_slice(&v.to_le_bytes());
        }
        r[12..14].copy_from_slice(&intensity.to_le_bytes());
        if format >= 6 {
            r[16] = class;
        } else {
            r[15] = class;
        }
        r
    }

    #[test]
    fn decode_applies_scale_offset_and_masks_legacy_classification() {
        let t = [(0.01, 100.0), (0.5, 0.0), (1.0, -3.0)];
        let layout = RecordLayout::new(Path::new("t.las"), 1, 30, t).unwrap();
        let mut bytes = record(1, 30, [150, -2, 7], 900, 0b1110_0010);
        bytes.extend(record(1, 30, [0, 4, 0], 1, 5));
        let mut out = PointChunk::default();
        layout.decode(&bytes, &mut out);
        assert_eq!(out.x, vec![101.5, 100.0]);
        assert_eq!(out.y, vec![-1.0, 2.0]);
        assert_eq!(out.z, vec![4.0, -3.0]);
        assert_eq!(out.intensity, vec![900, 1]);
        assert_eq!(
            out.classification,
            vec![2, 5],
            "flags in the top bits are masked"
        );
        assert!(out.red.is_empty());
    }

    #[test]
    fn decode_reads_full_classification_byte_and_rgb_for_format_7() {
        let t = [(1.0, 0.0); 3];
        let layout = RecordLayout::new(Path::new("t.las"), 7, 36, t).unwrap();
        let mut r = record(7, 36, [1, 2, 3], 0, 200);
        r[30..32].copy_from_slice(&65535u16.to_le_bytes());
        r[32..34].copy_from_slice(&2u16.to_le_bytes());
        r[34..36].copy_from_slice(&3u16.to_le_bytes());
        let mut out = PointChunk::default();
        layout.decode(&r, &mut out);
        assert_eq!(out.classification, vec![200]);
        assert_eq!((out.red[0], out.green[0], out.blue[0]), (65535, 2, 3));
    }

    #[test]
    fn short_record_length_and_unknown_format_are_rejected() {
        let t = [(1.0, 0.0); 3];
        let e = RecordLayout::new(Path::new("a.las"), 3, 20, t).unwrap_err();
        assert!(e.to_string().contains("shorter than the 34 bytes"), "{e}");
        let e = RecordLayout::new(Path::new("a.las"), 11, 80, t).unwrap_err();
        assert!(e.to_string().contains("format 11"), "{e}");
    }
}
