//! The LAS header as patchdict reports it: a seek-clamping reader for `las::Header::new`,
//! the EVLR length check, and the [`FileInfo`] with its VLRs, CRS and extra-bytes names.

use crate::error::{Error, Location, Result};
use crate::points::{Attributes, Bounds, FileInfo, Format, VlrInfo};
use std::io::{Seek, SeekFrom};
use std::path::Path;

/// A reader that treats seeks past the end of the file as landing at the end.
///
/// `las::Header::new` seeks to where the header says the points end before it looks for
/// EVLRs. A header that claims 10^12 points puts that past the largest file ext4 allows,
/// and the OS answers EINVAL: an error about the OS instead of about the file. Clamped,
/// the header parses and the stream later reports how many points were really there.
pub(super) struct ClampedSeek<R> {
    /// The reader clamped.
    pub(super) inner: R,
    /// The file's length, where seeks past the end land.
    pub(super) len: u64,
    /// The virtual position, which may lie past `len`.
    pub(super) pos: u64,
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

/// `las::Header::new` allocates an EVLR's data at the length its header claims, a u64, before
/// reading it: a flipped bit there is a request for exabytes, which aborts the process (found
/// by the `las` fuzz target). Checked against the file size first.
pub(super) fn check_evlr_length<R: std::io::Read + Seek>(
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

/// What `info` reports for a LAS or LAZ file, from its raw and parsed headers.
pub(super) fn file_info(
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
        copc: None,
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
