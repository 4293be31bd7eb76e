//! LAS and LAZ: the header, VLRs and CRS through the `las` crate; the point records through
//! one raw-byte decoder shared by both.
//!
//! Uncompressed records are parsed straight from a `memmap2` window over the file: the
//! window covers one chunk and is unmapped before the next, so the pages of a multi-GB
//! file never pile up in the resident set. LAZ goes through `laz`'s parallel, selective
//! decompressor into a reused byte buffer that the same decoder parses. Decoding to
//! `las::Point` structs is avoided: measured at ~10 M pts/s against ~40 M pts/s for raw
//! bytes.
//!
//! The pieces: [`header`] (what the header and VLRs say), [`record`] (the raw record decoder),
//! [`stream`] (uncompressed records through a memory map) and [`laz`] (the LAZ decompressor
//! and the checks on its set-up data). [`open`] ties them together.

pub(super) mod copc;
pub(super) mod copc_stream;
mod header;
mod laz;
mod record;
mod stream;

pub(super) use self::copc_stream::CopcStream;
pub(super) use self::laz::LazStream;
pub(super) use self::stream::LasStream;

use self::header::{check_evlr_length, file_info, ClampedSeek};
use self::laz::laz_stream;
use self::record::RecordLayout;
use super::window::Window;
use super::{FileInfo, Inner};
use crate::error::{Error, Location, Result};
use las::point::Format as LasFormat;
use std::fs::File;
use std::io::{BufReader, Seek, SeekFrom};
use std::path::Path;

/// Opens a LAS or LAZ file: parses the header, VLRs, EVLRs and CRS, and sets up the stream.
/// A window is put on the file's grid and returned; with it, a COPC file is read node by
/// node, only the nodes meeting it.
pub(super) fn open(
    path: &Path,
    window: Option<Window>,
) -> Result<(FileInfo, Inner, Option<Window>)> {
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
    let window = window.map(|w| w.on_grid(t.map(|a| a.0), t.map(|a| a.1)));
    let total = header.number_of_points();
    let data_offset = u64::from(raw.offset_to_point_data);

    let mut info = file_info(path, &raw, &header, format_number, compressed, total)?;
    let copc = copc::read(path, &header, &info)?;
    info.copc = copc.as_ref().map(|c| c.0.clone());
    let inner = if let (Some((copc, entries)), Some(window), true) = (&copc, &window, compressed) {
        let stream = copc_stream::copc_stream(
            path,
            read.inner,
            &header,
            layout,
            data_offset,
            file_len,
            total,
            (copc, entries),
            window,
            [t[0].0, t[1].0, t[2].0],
        )?;
        Inner::Copc(Box::new(stream))
    } else if compressed {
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
    Ok((info, inner, window))
}
