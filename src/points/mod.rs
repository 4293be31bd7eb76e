//! Streaming point readers for LAS, LAZ and PLY (stage 1 of the pipeline, `DESIGN.md`).
//!
//! [`open`] detects the format from the magic bytes (never the extension) and returns a
//! [`PointReader`] that yields [`PointChunk`]s of at most [`ReadOptions::chunk_points`]
//! points, so memory stays bounded whatever the file's size. Nothing here ever allocates in
//! proportion to a count that a header claims.
//!
//! ```no_run
//! use patchdict::points::{open, PointChunk};
//! let mut reader = open("scan.laz".as_ref()).unwrap();
//! let mut chunk = PointChunk::default();
//! let mut n = 0;
//! while reader.read_chunk(&mut chunk).unwrap() > 0 {
//!     n += chunk.len();
//! }
//! println!("{n} points");
//! ```
//!
//! Points with a NaN or infinite coordinate are counted ([`PointReader::dropped`]) and
//! dropped, so they never poison bounds downstream.

mod las;
pub use las::copc::{CopcInfo, CopcLevel};
pub use las::copc_stream::CopcWindowRead;
mod ply;

pub mod convert;
pub mod window;

use crate::error::{Error, Location, Result};
use serde::Serialize;
use std::io::Read;
use std::path::{Path, PathBuf};

/// The container formats patchdict reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Format {
    /// Uncompressed ASPRS LAS 1.0–1.4.
    Las,
    /// LASzip-compressed LAS.
    Laz,
    /// Stanford PLY (ascii, binary little or big endian).
    Ply,
}

impl Format {
    /// The lower-case name used in `info` output and Parquet metadata.
    pub fn name(self) -> &'static str {
        match self {
            Format::Las => "las",
            Format::Laz => "laz",
            Format::Ply => "ply",
        }
    }
}

/// Which optional per-point attributes a file carries.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct Attributes {
    /// Normals: stored in the file, or computed from a mesh's faces (see
    /// [`PlyInfo::normals_from_faces`]).
    pub normals: bool,
    /// LAS intensity, or a PLY `intensity` property.
    pub intensity: bool,
    /// LAS classification.
    pub classification: bool,
    /// RGB colour.
    pub color: bool,
}

/// An axis-aligned bounding box.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, serde::Deserialize)]
pub struct Bounds {
    /// Smallest x, y, z.
    pub min: [f64; 3],
    /// Largest x, y, z.
    pub max: [f64; 3],
}

impl Bounds {
    /// An empty box that any point grows.
    pub fn empty() -> Self {
        Bounds {
            min: [f64::INFINITY; 3],
            max: [f64::NEG_INFINITY; 3],
        }
    }

    /// True when no point has been added.
    pub fn is_empty(&self) -> bool {
        self.min[0] > self.max[0]
    }

    /// Grows the box to hold every point of `chunk`.
    ///
    /// Chunks hold only finite coordinates ([`PointReader::read_chunk`] drops the rest), so
    /// plain comparisons suffice; folding eight lanes at a time lets them vectorise.
    pub fn grow(&mut self, chunk: &PointChunk) {
        for (axis, col) in [&chunk.x, &chunk.y, &chunk.z].into_iter().enumerate() {
            let (mut lo, mut hi) = ([self.min[axis]; 8], [self.max[axis]; 8]);
            let lanes = col.chunks_exact(8);
            for &v in lanes.remainder() {
                lo[0] = if v < lo[0] { v } else { lo[0] };
                hi[0] = if v > hi[0] { v } else { hi[0] };
            }
            for c in lanes {
                for k in 0..8 {
                    lo[k] = if c[k] < lo[k] { c[k] } else { lo[k] };
                    hi[k] = if c[k] > hi[k] { c[k] } else { hi[k] };
                }
            }
            self.min[axis] = lo.iter().copied().fold(f64::INFINITY, f64::min);
            self.max[axis] = hi.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        }
    }
}

/// One variable-length record of a LAS file (VLR or EVLR).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VlrInfo {
    /// The user id, e.g. `LASF_Projection`.
    pub user_id: String,
    /// The record id, e.g. 2112 for a WKT CRS.
    pub record_id: u16,
    /// The free-text description.
    pub description: String,
    /// Payload size in bytes.
    pub bytes: usize,
    /// True for an extended VLR stored after the point data.
    pub extended: bool,
}

/// What a PLY header says beyond the vertices.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PlyInfo {
    /// `ascii`, `binary_little_endian` or `binary_big_endian`.
    pub encoding: String,
    /// Every element in file order, with its count.
    pub elements: Vec<(String, u64)>,
    /// The number of faces (0 for a point cloud).
    pub faces: u64,
    /// True when the file has faces but no normals, so normals are computed from the
    /// faces (area-weighted).
    pub normals_from_faces: bool,
    /// The vertex element's properties, in file order, as `type name`.
    pub vertex_properties: Vec<String>,
}

/// What a file's header says, before any point is read.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FileInfo {
    /// The file.
    pub path: PathBuf,
    /// The detected container format.
    pub format: Format,
    /// The format version, e.g. `"1.4"` for LAS or `"1.0"` for PLY.
    pub version: String,
    /// The LAS point data record format (0–10); `None` for PLY.
    pub point_format: Option<u8>,
    /// The LAS point record length in bytes, extra bytes included.
    pub record_length: Option<u16>,
    /// The point (vertex) count the header claims.
    pub points: u64,
    /// The bounds the header claims (LAS only; PLY headers have none).
    pub bounds: Option<Bounds>,
    /// LAS scale factors for x, y, z.
    pub scale: Option<[f64; 3]>,
    /// LAS offsets for x, y, z.
    pub offset: Option<[f64; 3]>,
    /// The CRS: WKT when present, else `EPSG:n` from GeoTIFF keys, else `None`.
    pub crs: Option<String>,
    /// Which optional attributes the points carry.
    pub attributes: Attributes,
    /// LAS VLRs then EVLRs, in file order.
    pub vlrs: Vec<VlrInfo>,
    /// Names of LAS extra-bytes dimensions (from the `LASF_Spec` 4 VLR).
    pub extra_bytes: Vec<String>,
    /// PLY-specific details.
    pub ply: Option<PlyInfo>,
    /// The octree of a COPC file (`None` for any other).
    pub copc: Option<CopcInfo>,
    /// Things that are odd but tolerated, for the user to see.
    pub warnings: Vec<String>,
}

/// A batch of points as structure-of-arrays columns.
///
/// `x`, `y`, `z` always have [`PointChunk::len`] entries. Each optional column is either
/// empty (the file lacks it, see [`FileInfo::attributes`]) or has `len()` entries.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PointChunk {
    /// X coordinates.
    pub x: Vec<f64>,
    /// Y coordinates.
    pub y: Vec<f64>,
    /// Z coordinates.
    pub z: Vec<f64>,
    /// Normal x components.
    pub nx: Vec<f32>,
    /// Normal y components.
    pub ny: Vec<f32>,
    /// Normal z components.
    pub nz: Vec<f32>,
    /// Intensity.
    pub intensity: Vec<u16>,
    /// Classification (LAS formats 0–5: the low 5 bits; 6–10: the whole byte).
    pub classification: Vec<u8>,
    /// Red.
    pub red: Vec<u16>,
    /// Green.
    pub green: Vec<u16>,
    /// Blue.
    pub blue: Vec<u16>,
}

impl PointChunk {
    /// The number of points.
    pub fn len(&self) -> usize {
        self.x.len()
    }

    /// True when the chunk holds no point.
    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
    }

    /// Empties every column, keeping the allocations for the next chunk.
    pub fn clear(&mut self) {
        self.x.clear();
        self.y.clear();
        self.z.clear();
        self.nx.clear();
        self.ny.clear();
        self.nz.clear();
        self.intensity.clear();
        self.classification.clear();
        self.red.clear();
        self.green.clear();
        self.blue.clear();
    }

    /// Appends every column of `other` (a later chunk of the same file) to this one.
    pub fn append(&mut self, other: &PointChunk) {
        self.x.extend_from_slice(&other.x);
        self.y.extend_from_slice(&other.y);
        self.z.extend_from_slice(&other.z);
        self.nx.extend_from_slice(&other.nx);
        self.ny.extend_from_slice(&other.ny);
        self.nz.extend_from_slice(&other.nz);
        self.intensity.extend_from_slice(&other.intensity);
        self.classification.extend_from_slice(&other.classification);
        self.red.extend_from_slice(&other.red);
        self.green.extend_from_slice(&other.green);
        self.blue.extend_from_slice(&other.blue);
    }

    /// Removes the points with a NaN or infinite coordinate, and those outside `window`,
    /// and returns how many of each it removed. `kept` is cleared, and when something was
    /// removed it receives each kept point's position before removal.
    ///
    /// The common case, no window and no such point, costs one vectorised counting pass
    /// per axis.
    fn retain(&mut self, window: Option<&window::Window>, kept: &mut Vec<u32>) -> (u64, u64) {
        kept.clear();
        let bad = |c: &[f64]| c.iter().map(|v| usize::from(!v.is_finite())).sum::<usize>();
        if window.is_none() && bad(&self.x) + bad(&self.y) + bad(&self.z) == 0 {
            return (0, 0);
        }
        let finite: Vec<bool> = (0..self.len())
            .map(|i| self.x[i].is_finite() && self.y[i].is_finite() && self.z[i].is_finite())
            .collect();
        let keep: Vec<bool> = match window {
            None => finite.clone(),
            Some(w) => (0..self.len())
                .map(|i| finite[i] && w.contains(self.x[i], self.y[i], self.z[i]))
                .collect(),
        };
        let non_finite = finite.iter().filter(|f| !**f).count() as u64;
        if keep.iter().all(|&k| k) {
            return (0, 0);
        }
        // Chunks hold at most `chunk_points` (a usize from the caller) points; positions
        // past u32 would need a chunk of 4 billion points, which no budget allows.
        kept.extend(
            keep.iter()
                .enumerate()
                .filter(|(_, k)| **k)
                .map(|(i, _)| i as u32),
        );
        let removed = keep.iter().filter(|k| !**k).count() as u64;
        fn compact<T: Copy>(col: &mut Vec<T>, keep: &[bool]) {
            if col.len() == keep.len() {
                let mut k = keep.iter();
                col.retain(|_| k.next().copied().unwrap_or(false));
            }
        }
        compact(&mut self.x, &keep);
        compact(&mut self.y, &keep);
        compact(&mut self.z, &keep);
        compact(&mut self.nx, &keep);
        compact(&mut self.ny, &keep);
        compact(&mut self.nz, &keep);
        compact(&mut self.intensity, &keep);
        compact(&mut self.classification, &keep);
        compact(&mut self.red, &keep);
        compact(&mut self.green, &keep);
        compact(&mut self.blue, &keep);
        (non_finite, removed - non_finite)
    }
}

/// Options for [`open_with`].
#[derive(Debug, Clone)]
pub struct ReadOptions {
    /// The most points one chunk holds. The default, 2^19 = 524,288, is large enough for
    /// the parallel LAZ decoder (which wants ≥ 500k points a call) and keeps a chunk of
    /// every column under ~30 MiB.
    pub chunk_points: usize,
    /// Where scratch files go (the out-of-core normal accumulator for PLY meshes).
    /// `None`: the system temp directory.
    pub scratch_dir: Option<PathBuf>,
    /// Skip computing normals from a mesh's faces: the chunks then carry no normals for
    /// such a file. For passes that need only positions (the tiler's bounds pass), where
    /// the face pass would cost a second read of the file for nothing.
    pub skip_face_normals: bool,
    /// Keep only the points inside this box ([`window::Window`]); the others count as
    /// [`PointReader::outside`], not as dropped. On LAS and LAZ the box is first put on the
    /// file's integer grid ([`window::Window::on_grid`]), so a point is kept when its stored
    /// coordinates lie in the box rounded to the grid, as laspy's `CopcReader.query` does.
    /// A COPC file is then read node by node, only the nodes whose cube meets the box.
    pub window: Option<window::Window>,
}

impl Default for ReadOptions {
    fn default() -> Self {
        ReadOptions {
            chunk_points: 1 << 19,
            scratch_dir: None,
            skip_face_normals: false,
            window: None,
        }
    }
}

/// A streaming reader over one file's points.
pub struct PointReader {
    info: FileInfo,
    inner: Inner,
    chunk_points: usize,
    read: u64,
    dropped: u64,
    /// Points outside the window (finite ones only).
    outside: u64,
    window: Option<window::Window>,
    /// The file index of the last chunk's first record.
    chunk_first: u64,
    /// For the last chunk, when it lost points: each kept point's position in the chunk.
    kept: Vec<u32>,
}

enum Inner {
    Las(las::LasStream),
    Laz(Box<las::LazStream>),
    Copc(Box<las::CopcStream>),
    Ply(Box<ply::PlyStream>),
}

impl std::fmt::Debug for PointReader {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PointReader")
            .field("info", &self.info)
            .field("read", &self.read)
            .field("dropped", &self.dropped)
            .finish_non_exhaustive()
    }
}

impl PointReader {
    /// What the header says.
    pub fn info(&self) -> &FileInfo {
        &self.info
    }

    /// Points read so far, dropped ones included.
    pub fn points_read(&self) -> u64 {
        self.read
    }

    /// Points dropped so far for a NaN or infinite coordinate.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }

    /// Finite points left out so far because they lie outside [`ReadOptions::window`]
    /// (on a COPC file, with the points of the nodes not read).
    pub fn outside(&self) -> u64 {
        self.outside
    }

    /// The window actually applied: [`ReadOptions::window`], on the file's grid for LAS
    /// and LAZ.
    pub fn window(&self) -> Option<&window::Window> {
        self.window.as_ref()
    }

    /// For a window read of a COPC file, the nodes and bytes read so far.
    pub fn copc_read(&self) -> Option<CopcWindowRead> {
        match &self.inner {
            Inner::Copc(s) => Some(s.stats()),
            _ => None,
        }
    }

    /// Where the points of the chunk the last [`PointReader::read_chunk`] returned sit in
    /// the file: the index (0-based, dropped points counted) of the chunk's first record,
    /// and, when the chunk lost points to [`PointReader::dropped`], each kept point's
    /// position within the chunk (empty when none was dropped). Point `i` is record
    /// `first + kept[i]` (or `first + i`). The tiler records it so every tiled point can be
    /// traced back to its input record.
    pub fn last_chunk_positions(&self) -> (u64, &[u32]) {
        (self.chunk_first, &self.kept)
    }

    /// Fills `out` with the next chunk (clearing it first) and returns the number of points
    /// put there; 0 means the file is done. The count before dropping non-finite points is
    /// what [`PointReader::points_read`] adds up; a chunk whose every point was dropped is
    /// skipped, so 0 is returned only at the end.
    ///
    /// Fails with [`Error::Truncated`] when the data ends before the header's count.
    pub fn read_chunk(&mut self, out: &mut PointChunk) -> Result<usize> {
        loop {
            out.clear();
            let (n, first) = match &mut self.inner {
                Inner::Las(s) => (s.read_chunk(self.chunk_points, out)?, self.read),
                Inner::Laz(s) => (s.read_chunk(self.chunk_points, out)?, self.read),
                Inner::Copc(s) => s.read_chunk(self.chunk_points, out)?,
                Inner::Ply(s) => (s.read_chunk(self.chunk_points, out)?, self.read),
            };
            // A COPC window read skips the nodes that miss the window: their points are
            // outside it, and the file position moves past them.
            let skipped = first.saturating_sub(self.read);
            self.read += skipped;
            self.outside += skipped;
            if n == 0 {
                return Ok(0);
            }
            self.chunk_first = self.read;
            self.read += n as u64;
            let (dropped, outside) = out.retain(self.window.as_ref(), &mut self.kept);
            self.dropped += dropped;
            self.outside += outside;
            if !out.is_empty() {
                return Ok(out.len());
            }
        }
    }
}

/// Opens `path` with [`ReadOptions::default`].
pub fn open(path: &Path) -> Result<PointReader> {
    open_with(path, &ReadOptions::default())
}

/// Opens `path`, detecting the format from its first bytes.
pub fn open_with(path: &Path, options: &ReadOptions) -> Result<PointReader> {
    if options.chunk_points == 0 || options.chunk_points > u32::MAX as usize {
        return Err(Error::Usage(
            "chunk_points must be between 1 and 2^32 - 1".into(),
        ));
    }
    let meta = std::fs::metadata(path).map_err(|e| Error::io(path, "cannot open", e))?;
    if meta.is_dir() {
        return Err(Error::malformed(
            path,
            Location::File,
            "is a directory, expected a LAS, LAZ or PLY file",
        ));
    }
    let mut magic = [0u8; 4];
    let got = read_prefix(path, &mut magic)?;
    let mut window = options.window;
    let (info, inner) = match &magic[..got] {
        b"LASF" => {
            let (info, inner, on_grid) = las::open(path, window)?;
            window = on_grid;
            (info, inner)
        }
        [b'p', b'l', b'y', b'\n' | b'\r'] => {
            let (info, stream) = ply::open(path, options)?;
            (info, Inner::Ply(Box::new(stream)))
        }
        [] => {
            return Err(Error::malformed(
                path,
                Location::File,
                "file is empty, expected a LAS, LAZ or PLY file",
            ))
        }
        other => {
            return Err(Error::malformed(
                path,
                Location::Byte(0),
                format!(
                    "unknown format: the file starts with {:?}, expected \"LASF\" (LAS/LAZ) or \"ply\" (PLY)",
                    String::from_utf8_lossy(other)
                ),
            ))
        }
    };
    Ok(PointReader {
        info,
        inner,
        chunk_points: options.chunk_points,
        read: 0,
        dropped: 0,
        outside: 0,
        window,
        chunk_first: 0,
        kept: Vec::new(),
    })
}

/// Reads up to `buf.len()` bytes from the start of `path`, returning how many it got.
fn read_prefix(path: &Path, buf: &mut [u8]) -> Result<usize> {
    let mut f = std::fs::File::open(path).map_err(|e| Error::io(path, "cannot open", e))?;
    let mut got = 0;
    while got < buf.len() {
        match f.read(&mut buf[got..]) {
            Ok(0) => break,
            Ok(n) => got += n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(Error::io(path, "cannot read", e)),
        }
    }
    Ok(got)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn retain_finite_compacts_every_present_column() {
        let mut c = PointChunk {
            x: vec![0.0, f64::NAN, 2.0, 3.0],
            y: vec![0.0, 1.0, f64::INFINITY, 3.0],
            z: vec![0.0, 1.0, 2.0, 3.0],
            intensity: vec![10, 11, 12, 13],
            ..Default::default()
        };
        let mut kept = vec![7];
        assert_eq!(c.retain(None, &mut kept), (2, 0));
        assert_eq!(kept, vec![0, 3]);
        assert_eq!(c.x, vec![0.0, 3.0]);
        assert_eq!(c.intensity, vec![10, 13]);
        assert!(c.nx.is_empty());
    }

    #[test]
    fn a_window_removes_outside_points_apart_from_non_finite_ones() {
        let mut c = PointChunk {
            x: vec![0.0, f64::NAN, 2.0, 3.0, 0.5],
            y: vec![0.0, 1.0, 1.0, 3.0, 0.5],
            z: vec![0.0; 5],
            ..Default::default()
        };
        let w: window::Window = "0,0,2,2".parse().unwrap();
        let mut kept = Vec::new();
        // Point 1 is NaN (dropped); point 3 is outside; 0, 2 (on the edge) and 4 stay.
        assert_eq!(c.retain(Some(&w), &mut kept), (1, 1));
        assert_eq!(kept, vec![0, 2, 4]);
        assert_eq!(c.x, vec![0.0, 2.0, 0.5]);
    }

    #[test]
    fn bounds_grow_ignores_nothing_and_starts_empty() {
        let mut b = Bounds::empty();
        assert!(b.is_empty());
        let c = PointChunk {
            x: vec![1.0, -1.0],
            y: vec![2.0, 5.0],
            z: vec![0.5, 0.25],
            ..Default::default()
        };
        b.grow(&c);
        assert_eq!(b.min, [-1.0, 2.0, 0.25]);
        assert_eq!(b.max, [1.0, 5.0, 0.5]);
    }

    fn write_tmp(bytes: &[u8]) -> tempfile::NamedTempFile {
        use std::io::Write;
        let mut f = tempfile::NamedTempFile::new().unwrap();
        f.write_all(bytes).unwrap();
        f
    }

    #[test]
    fn empty_file_and_unknown_magic_are_input_errors() {
        let empty = write_tmp(b"");
        let e = open(empty.path()).unwrap_err();
        assert!(e.is_input_error());
        assert!(e.to_string().contains("empty"), "{e}");
        let junk = write_tmp(b"GIF89a....");
        let e = open(junk.path()).unwrap_err();
        assert!(e.to_string().contains("unknown format"), "{e}");
    }

    #[test]
    fn directory_and_missing_file_are_input_errors() {
        let dir = tempfile::tempdir().unwrap();
        let e = open(dir.path()).unwrap_err();
        assert!(
            e.is_input_error() && e.to_string().contains("directory"),
            "{e}"
        );
        let e = open(&dir.path().join("nope.las")).unwrap_err();
        assert!(e.is_input_error(), "{e}");
    }
}
