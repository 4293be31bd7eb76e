//! Deterministic test data for patchdict (same arguments, same bytes): the generators, and
//! the file writers that the `datasets-tools` binary and `patchdict run`'s demo share.
//!
//! The shapes live in [`surface`], [`cloud`] and [`mesh`], the LiDAR tile in [`terrain`], the
//! PLY encoder in [`ply`].

pub mod cloud;
pub mod error;
pub mod geometry;
pub mod mesh;
pub mod ply;
pub mod rng;
pub mod surface;
pub mod terrain;

use cloud::Cloud;
use error::Error;
use ply::Encoding;
use std::fs::File;
use std::io::{self, BufWriter};
use std::path::Path;
use terrain::TerrainParams;

fn io_error(path: &Path, source: io::Error) -> Error {
    Error::Io {
        file: path.to_path_buf(),
        source,
    }
}

/// Creates `path`, streams `body` into it through a buffer and flushes. On failure the
/// partial file is removed, so nothing half-written passes for test data.
pub fn write_output<T>(
    path: &Path,
    body: impl FnOnce(BufWriter<File>) -> Result<(BufWriter<File>, T), Error>,
) -> Result<T, Error> {
    let file = File::create(path).map_err(|e| io_error(path, e))?;
    let result = body(BufWriter::with_capacity(1 << 20, file)).and_then(|(out, value)| {
        // Flush explicitly: dropping a BufWriter would swallow a failed final write.
        out.into_inner()
            .map_err(|e| io_error(path, e.into_error()))?;
        Ok(value)
    });
    if result.is_err() {
        let _ = std::fs::remove_file(path);
    }
    result
}

/// [`write_output`] for the PLY writers, which fail with plain I/O errors.
pub fn write_ply(
    path: &Path,
    body: impl FnOnce(BufWriter<File>) -> io::Result<BufWriter<File>>,
) -> Result<(), Error> {
    write_output(path, |out| {
        body(out)
            .map(|out| (out, ()))
            .map_err(|e| io_error(path, e))
    })
}

/// Writes a point cloud (sphere or bumpy sphere, with normals) as PLY; returns a summary.
pub fn write_cloud(
    path: &Path,
    cloud: &Cloud,
    points: u64,
    encoding: Encoding,
) -> Result<String, Error> {
    write_ply(path, |out| cloud.write(out, encoding))?;
    Ok(format!(
        "{}: {} {} points, {}",
        path.display(),
        cloud.kind,
        points,
        encoding.name()
    ))
}

/// Writes an aerial LiDAR terrain tile as LAS or LAZ (by the name's extension).
pub fn write_terrain(path: &Path, points: u64, density: f64, seed: u64) -> Result<String, Error> {
    let usage = |what: &str| Error::Usage {
        file: path.to_path_buf(),
        what: what.to_string(),
    };
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    let compressed = match ext.as_deref() {
        Some("las") => false,
        Some("laz") => true,
        _ => return Err(usage("output name must end in .las or .laz")),
    };
    let params = TerrainParams {
        points,
        density,
        seed,
        compressed,
    };
    if !params.fits_las() {
        return Err(usage(
            "tile too large for LAS coordinates at 1 mm scale; raise --density",
        ));
    }
    let summary = write_output(path, |out| {
        terrain::write(out, &params).map_err(|source| Error::Las {
            file: path.to_path_buf(),
            source,
        })
    })?;
    Ok(format!(
        "{}: {} points, {:.1} m square tile, z {:.2}..{:.2} m",
        path.display(),
        summary.points,
        summary.side,
        summary.min_z,
        summary.max_z
    ))
}
