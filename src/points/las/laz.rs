//! LAZ: setting up and driving `laz`'s selective decompressor, and the checks on the chunk
//! table and layer sizes that keep a damaged file from asking it for gigabytes.

use super::record::RecordLayout;
use crate::error::{Error, Location, Result};
use crate::points::PointChunk;
use std::fs::File;
use std::io::{BufReader, Seek, SeekFrom};
use std::path::{Path, PathBuf};

/// LAZ records through `laz`'s parallel, selective decompressor.
///
/// `las::Reader` would decompress every field. For the layered point formats 6–10
/// (LASzip v3) the decompressor can skip layers, and we skip what patchdict never reads:
/// GPS time, scan angle, user data, point source, flags, NIR, wave packets and extra bytes.
/// Skipped fields come back zeroed; x, y, z, intensity, classification and RGB are exact.
pub(crate) struct LazStream {
    path: PathBuf,
    decompressor: laz::ParLasZipDecompressor<BufReader<File>>,
    layout: RecordLayout,
    buffer: Vec<u8>,
    total: u64,
    next: u64,
}

impl LazStream {
    /// Decompresses and decodes up to `max` records into `out`; returns how many, 0 at the end.
    pub(crate) fn read_chunk(&mut self, max: usize, out: &mut PointChunk) -> Result<usize> {
        if self.next >= self.total {
            return Ok(0);
        }
        let want = (max as u64).min(self.total - self.next) as usize;
        self.buffer.resize(want * self.layout.len, 0);
        if let Some(detail) = decode_guarded(|| self.decompressor.decompress_many(&mut self.buffer))
        {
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

/// Runs a decode of LAZ data and says what went wrong, if anything. The LAZ decoder panics
/// on some corrupt streams rather than returning an error; a panic on input is a bug for
/// us, so it becomes the error it should have been.
pub(super) fn decode_guarded<E: std::fmt::Display>(
    decode: impl FnOnce() -> std::result::Result<(), E>,
) -> Option<String> {
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(decode)) {
        Ok(Ok(())) => None,
        Ok(Err(e)) => Some(format!("the LAZ decoder stopped: {e}")),
        Err(_) => Some("the LAZ decoder failed on corrupt data".to_string()),
    }
}

/// The layers the selective decompressor must decode for the columns patchdict reads.
pub(super) fn laz_selection(has_color: bool) -> laz::DecompressionSelection {
    use laz::DecompressionSelection as S;
    let mut bits = S::XY_RETURNS_CHANNEL | S::Z | S::CLASSIFICATION | S::INTENSITY;
    if has_color {
        bits |= S::RGB;
    }
    S(bits)
}

/// Sets up the LAZ decompressor from the header's `laszip encoded` VLR.
pub(super) fn laz_stream(
    path: &Path,
    mut read: BufReader<File>,
    header: &las::Header,
    layout: RecordLayout,
    data_offset: u64,
    file_len: u64,
    total: u64,
) -> Result<LazStream> {
    let vlr = laz_vlr(path, header, &layout)?;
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
    .map_err(laz_err(path))?;
    Ok(LazStream {
        path: path.to_path_buf(),
        decompressor,
        layout,
        buffer: Vec::new(),
        total,
        next: 0,
    })
}

fn laz_err(path: &Path) -> impl Fn(laz::LasZipError) -> Error + '_ {
    move |e| Error::malformed(path, Location::File, format!("invalid LAZ data: {e}"))
}

/// The header's `laszip encoded` VLR, checked against the record layout.
pub(super) fn laz_vlr(
    path: &Path,
    header: &las::Header,
    layout: &RecordLayout,
) -> Result<laz::LazVlr> {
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
    let vlr = laz::LazVlr::from_buffer(&vlr.data).map_err(laz_err(path))?;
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
    Ok(vlr)
}

/// A LAZ file starts its point data with the offset of its chunk table, which is written
/// last. When it points past the end, the file was cut short; say so, rather than letting
/// the decoder fail with a bare "failed to fill whole buffer".
pub(super) fn check_chunk_table(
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
    let check = |points: u64, what: &str| check_chunk_points(path, vlr, points, total, what);
    if !vlr.uses_variable_size_chunks() {
        check(u64::from(vlr.chunk_size()), "the laszip VLR's chunk size")?;
    }
    let table = read_chunk_table(path, read, data_offset, vlr)?;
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
    if let Some(table) = table {
        let mut bytes = 0u64;
        for (i, e) in table.iter().enumerate() {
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
        let mut at = data_offset + 8;
        let chunks = table.iter().enumerate().map(|(i, e)| {
            let start = at;
            at = at.saturating_add(e.byte_count);
            (i, start, e.byte_count)
        });
        check_layer_sizes(path, read, vlr, chunks)?;
    }
    Ok(())
}

/// A chunk of `points` points must decode into a plausible buffer: at most 1 GiB, and when
/// it claims more points than the file's `total` (a small file in one default
/// 50,000-point chunk), at most 256 MiB.
pub(super) fn check_chunk_points(
    path: &Path,
    vlr: &laz::LazVlr,
    points: u64,
    total: u64,
    what: &str,
) -> Result<()> {
    const SMALL: u64 = 256 << 20;
    const MOST: u64 = 1 << 30;
    let bytes = points.saturating_mul(vlr.items_size().max(1));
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
}

/// The LAZ chunk table, or `None` when it does not decode (which the decoder's own set-up
/// then reports). Call after [`check_chunk_table`], which bounds its size.
pub(super) fn read_chunk_table(
    path: &Path,
    read: &mut BufReader<File>,
    data_offset: u64,
    vlr: &laz::LazVlr,
) -> Result<Option<Vec<laz::laszip::ChunkTableEntry>>> {
    read.seek(SeekFrom::Start(data_offset))
        .map_err(|e| Error::io(path, "cannot seek", e))?;
    let table = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        laz::laszip::ChunkTable::read_from(&mut *read, vlr)
    }));
    Ok(match table {
        Ok(Ok(t)) => Some(t.as_ref().to_vec()),
        _ => None,
    })
}

/// Point formats 6–10 are compressed in layers: each chunk (`(index, start, bytes)`) starts with its first point raw,
/// a u32 point count, and a u32 byte size per layer, and the decoder zero-fills a buffer of
/// each claimed size before reading it (found by the `las` fuzz target: 2.2 GB for a damaged
/// 1000-point file). Each chunk's layers must fit in the chunk's bytes.
pub(super) fn check_layer_sizes(
    path: &Path,
    read: &mut BufReader<File>,
    vlr: &laz::LazVlr,
    chunks: impl Iterator<Item = (usize, u64, u64)>,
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
    let mut sizes = vec![0u8; 4 * layers as usize];
    for (i, start, byte_count) in chunks {
        if byte_count < header + sizes.len() as u64 {
            continue; // Too short to hold its own header: the decoder reports that.
        }
        read.seek(SeekFrom::Start(start + header))
            .and_then(|_| read.read_exact(&mut sizes))
            .map_err(|e| Error::io(path, "cannot read", e))?;
        let total: u64 = sizes
            .chunks_exact(4)
            .map(|b| u64::from(u32::from_le_bytes([b[0], b[1], b[2], b[3]])))
            .sum();
        let room = byte_count - header - sizes.len() as u64;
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
