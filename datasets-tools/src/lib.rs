//! Deterministic test data for patchdict (same arguments, same bytes): the generators, and
//! the file writers that the `datasets-tools` binary and `patchdict run`'s demo share.
//!
//! The shapes live in [`surface`], [`cloud`] and [`mesh`], the LiDAR tile in [`terrain`], the
//! PLY encoder in [`ply`], the COPC writer in [`copc`].

pub mod cloud;
pub mod copc;
pub mod error;
pub mod geometry;
pub mod mesh;
pub mod ply;
pub mod rng;
pub mod surface;
pub mod terrain;

use cloud::Cloud;
use copc::{CopcParams, Octree, Points, ReadError};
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
    write_file(path, path, body)
}

/// [`write_output`] into `at`, naming `path` in I/O errors.
fn write_file<T>(
    at: &Path,
    path: &Path,
    body: impl FnOnce(BufWriter<File>) -> Result<(BufWriter<File>, T), Error>,
) -> Result<T, Error> {
    let file = File::create(at).map_err(|e| io_error(path, e))?;
    let result = body(BufWriter::with_capacity(1 << 20, file)).and_then(|(out, value)| {
        // Flush explicitly: dropping a BufWriter would swallow a failed final write.
        out.into_inner()
            .map_err(|e| io_error(path, e.into_error()))?;
        Ok(value)
    });
    if result.is_err() {
        let _ = std::fs::remove_file(at);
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

/// [`write_output`] into a sibling temporary name, renamed to `path` once complete, so that a
/// run that fails or is killed leaves no complete-looking file under `path`.
pub fn write_output_renamed<T>(
    path: &Path,
    body: impl FnOnce(BufWriter<File>) -> Result<(BufWriter<File>, T), Error>,
) -> Result<T, Error> {
    let Some(name) = path.file_name() else {
        return Err(Error::Usage {
            file: path.to_path_buf(),
            what: "output is not a file name".to_string(),
        });
    };
    let mut temp = std::ffi::OsString::from(".");
    temp.push(name);
    temp.push(format!(".{}.partial", std::process::id()));
    let temp = path.with_file_name(temp);
    let value = write_file(&temp, path, body)?;
    if let Err(e) = std::fs::rename(&temp, path) {
        let _ = std::fs::remove_file(&temp);
        return Err(io_error(path, e));
    }
    Ok(value)
}

/// Writes a COPC 1.0 file of the points of a LAS/LAZ file (see [`copc`]); returns a summary.
pub fn write_copc(input: &Path, out: &Path, params: &CopcParams) -> Result<String, Error> {
    let unusable = |what: String| Error::Usage {
        file: input.to_path_buf(),
        what,
    };
    if params.depth > copc::MAX_DEPTH {
        return Err(unusable(format!(
            "--depth {} is deeper than {}",
            params.depth,
            copc::MAX_DEPTH
        )));
    }
    let points = Points::read(input).map_err(|e| match e {
        ReadError::Las(source) => Error::Input {
            file: input.to_path_buf(),
            source,
        },
        ReadError::Unusable(what) => unusable(what),
    })?;
    let tree = Octree::build(&points, params).map_err(unusable)?;
    let summary = write_output_renamed(out, |mut w| {
        let summary = copc::write(&mut w, &points, &tree).map_err(|e| io_error(out, e))?;
        Ok((w, summary))
    })?;
    let levels = summary
        .levels
        .iter()
        .map(|(l, nodes, points)| format!("{l}:{nodes}/{points}"))
        .collect::<Vec<_>>()
        .join(" ");
    Ok(format!(
        "{}: COPC 1.0, point format {}, {} points in {} nodes (largest {}), levels \
         (level:nodes/points) {levels}, halfsize {}, spacing {}, {} bytes",
        out.display(),
        points.format,
        summary.points,
        summary.nodes,
        summary.max_node_points,
        tree.halfsize,
        tree.spacing,
        summary.bytes
    ))
}
