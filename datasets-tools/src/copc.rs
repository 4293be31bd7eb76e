//! COPC 1.0 files (Cloud Optimized Point Cloud, <https://copc.io>) made from a LAS/LAZ file:
//! a LAZ 1.4 file whose points are grouped into the nodes of an octree, one LAZ chunk a node,
//! with the octree's hierarchy in an extended VLR. Same input and arguments, same bytes.
//!
//! Three steps: [`Points::read`] loads the input as format 6/7 records (30 or 36 bytes a
//! point), [`Octree::build`] assigns every point to a node, and [`write()`] compresses each
//! node as one LAZ chunk and writes the header, VLRs, chunk table and hierarchy around them.
//!
//! # The octree
//!
//! The root is a cube centred on the bounding box's centre with `halfsize` half the largest
//! extent, enlarged by one coordinate unit (the largest scale) so every point lies strictly
//! inside, and rounded to a power of two `q` (about 2⁻¹⁴ m for UTM coordinates at depth 6)
//! so that `center ± halfsize` and every node boundary `center − halfsize + k·2·halfsize/2^L`
//! are exact in f64. Readers that compute node bounds either way (laspy, the las crate,
//! patchdict) therefore agree to the bit on which node a point lies in, and every point lies
//! inside its node's half-open cube. `spacing` is `2·halfsize / 128`: each node is split into
//! a grid of 128³ cells.
//!
//! A point goes to the shallowest level `L < depth` where it is the first point, in input
//! order, in its cell of that level's grid (cell edge `spacing / 2^L`), and where its node
//! holds fewer than `--max-node-points` points (when given); points placed at no shallower
//! level go to `depth`. Each level is thus a thinned copy of the cloud about `spacing / 2^L`
//! apart, as in a level-of-detail octree, and every ancestor of a node holds points (a point
//! was passed down only because its cell or node above was taken), so readers walking from
//! the root find every node. Nodes at `depth` take whatever is left and may exceed the cap.
//!
//! # The file
//!
//! LAS 1.4 header (375 bytes; point format 6, or 7 when the input has RGB, with the
//! compression bit; global encoding with the WKT bit; the input's scale, offset, file source
//! id, creation date and GPS time type), then the VLRs: the COPC info (`copc`/1, 160 bytes),
//! the laszip VLR with variable-size chunks, and the input's WKT CRS (`LASF_Projection`/2112)
//! when it has one (a CRS given only as GeoTIFF keys is left out: LAS 1.4 allows only WKT for
//! format 6/7). Then the LAZ point data: the 8-byte offset of the chunk table, one chunk per
//! node in (level, Morton order of the key) order, and the chunk table (one entry a node).
//! Then one EVLR, the hierarchy (`copc`/1000): a single page of 32-byte entries
//! `{level, x, y, z: i32; offset: u64; byte_size: i32; point_count: i32}`, one per node in
//! the same order, which `root_hier_offset`/`root_hier_size` point at. A WKT over 65,535
//! bytes follows as a second EVLR.
//!
//! Of the input's fields the records keep X, Y, Z (integers, unchanged), intensity, return
//! number and count, the classification flags, scan direction, edge of flight line,
//! classification, user data, scan angle (converted to 0.006° units from a legacy rank),
//! point source id, GPS time (0 when the input has none) and RGB. NIR, extra bytes and
//! waveforms are dropped.

use las::{Transform, Vector};
use laz::laszip::{ChunkTable, ChunkTableEntry};
use laz::{LasZipCompressor, LazVlr, LazVlrBuilder};
use std::collections::{HashMap, HashSet};
use std::hash::{BuildHasherDefault, Hasher};
use std::io::{self, Seek, SeekFrom, Write};
use std::ops::Range;
use std::path::Path;

/// The deepest `--depth` accepted: cell indices at the deepest grid take 7 + depth bits an
/// axis, and three axes interleaved must fit a u64.
pub const MAX_DEPTH: u8 = 14;
/// Cells per node edge (2⁷): `spacing = 2·halfsize / 128`.
const GRID_BITS: u32 = 7;
/// Points read from the input at a time.
const READ_BATCH: u64 = 1 << 20;
/// Bytes of the header, of a VLR header, of an EVLR header, of the COPC info payload and of
/// a hierarchy entry.
const HEADER_BYTES: u16 = 375;
const VLR_HEADER_BYTES: u64 = 54;
const EVLR_HEADER_BYTES: u64 = 60;
const INFO_BYTES: usize = 160;
const ENTRY_BYTES: usize = 32;
/// Where the info VLR's payload starts (the spec puts the VLR itself at byte 375).
const INFO_AT: u64 = HEADER_BYTES as u64 + VLR_HEADER_BYTES;
/// Global encoding bits kept from the input (0: standard GPS time, 3: synthetic return
/// numbers) and the WKT bit (4), always set.
const KEPT_ENCODING_BITS: u16 = 0b1001;
const WKT_BIT: u16 = 1 << 4;

/// The input, as point format 6 or 7 records in input order.
#[derive(Debug, Clone)]
pub struct Points {
    /// 6, or 7 when the input has RGB.
    pub format: u8,
    /// 30 or 36.
    pub record_len: usize,
    /// `len × record_len` bytes, little endian as in a LAS file.
    pub records: Vec<u8>,
    pub len: usize,
    /// The input's scale and offset (the records' X, Y, Z are the input's integers).
    pub transforms: Vector<Transform>,
    /// The input's WKT CRS, NUL-terminated.
    pub wkt: Option<Vec<u8>>,
    pub file_source_id: u16,
    /// The input's global encoding bits that still apply (GPS time type, synthetic returns).
    pub global_encoding: u16,
    /// File creation day of year and year.
    pub created: (u16, u16),
    /// Integer bounds of X, Y, Z.
    pub min: [i32; 3],
    pub max: [i32; 3],
    /// Smallest and largest GPS time.
    pub gps_time: [f64; 2],
    /// Points by return number 1..=15.
    pub by_return: [u64; 15],
}

/// Why the input cannot be read.
#[derive(Debug)]
pub enum ReadError {
    Las(las::Error),
    /// Readable, but no COPC can be made of it.
    Unusable(String),
}

impl From<las::Error> for ReadError {
    fn from(e: las::Error) -> Self {
        ReadError::Las(e)
    }
}

/// Copies `N` bytes at `at` (the callers' offsets are within a record's fixed layout).
fn bytes<const N: usize>(rec: &[u8], at: usize) -> [u8; N] {
    let mut a = [0u8; N];
    a.copy_from_slice(&rec[at..at + N]);
    a
}

impl Points {
    /// Reads every point of a LAS/LAZ file.
    pub fn read(path: &Path) -> Result<Points, ReadError> {
        let mut reader = las::Reader::from_path(path)?;
        let header = reader.header().clone();
        let input = *header.point_format();
        let format = if input.has_color { 7 } else { 6 };
        let record_len = if input.has_color { 36 } else { 30 };
        let t = header.transforms();
        if [t.x, t.y, t.z]
            .iter()
            .any(|t| !(t.scale.is_finite() && t.scale != 0.0 && t.offset.is_finite()))
        {
            return Err(ReadError::Unusable(format!(
                "the header's scales {:?} and offsets {:?} must be finite, with no zero scale",
                [t.x.scale, t.y.scale, t.z.scale],
                [t.x.offset, t.y.offset, t.z.offset]
            )));
        }
        let raw = header.clone().into_raw()?;
        // The header's count is untrusted: reserve at most 50 M points ahead.
        let claimed = header.number_of_points().min(50_000_000) as usize;
        let mut points = Points {
            format,
            record_len,
            records: Vec::with_capacity(claimed * record_len),
            len: 0,
            transforms: *header.transforms(),
            wkt: header.get_wkt_crs_bytes().map(|w| {
                let mut w = w.to_vec();
                if w.last() != Some(&0) {
                    w.push(0);
                }
                w
            }),
            file_source_id: header.file_source_id(),
            global_encoding: raw.global_encoding & KEPT_ENCODING_BITS,
            created: (raw.file_creation_day_of_year, raw.file_creation_year),
            min: [i32::MAX; 3],
            max: [i32::MIN; 3],
            gps_time: [f64::INFINITY, f64::NEG_INFINITY],
            by_return: [0; 15],
        };
        // Offsets of GPS time and RGB in the input's records (LAS 1.4 tables 7–17).
        let (gps_at, rgb_at) = if input.is_extended {
            (Some(22), 30)
        } else if input.has_gps_time {
            (Some(20), 28)
        } else {
            (None, 20)
        };
        let mut batch = las::PointDataBuilder::new().for_header(&header).build();
        let mut out = [0u8; 36];
        while reader.fill_points(READ_BATCH, &mut batch)? > 0 {
            for rec in batch.raw_bytes().chunks_exact(batch.record_len()) {
                out[..14].copy_from_slice(&rec[..14]);
                if input.is_extended {
                    out[14..22].copy_from_slice(&rec[14..22]);
                } else {
                    // Legacy: byte 14 holds return (bits 0–2), count (3–5), scan direction
                    // and edge; byte 15 classification (0–4) and synthetic, key point and
                    // withheld (5–7); byte 16 the scan angle rank in degrees.
                    let (r, c) = (rec[14], rec[15]);
                    out[14] = (r & 7) | ((r >> 3) & 7) << 4;
                    out[15] = (c >> 5) | (r & 0xC0);
                    out[16] = c & 31;
                    out[17] = rec[17];
                    let angle = (f64::from(rec[16] as i8) / 0.006).round() as i16;
                    out[18..20].copy_from_slice(&angle.to_le_bytes());
                    out[20..22].copy_from_slice(&rec[18..20]);
                }
                let gps = gps_at.map_or(0.0, |at| f64::from_le_bytes(bytes(rec, at)));
                out[22..30].copy_from_slice(&gps.to_le_bytes());
                if input.has_color {
                    out[30..36].copy_from_slice(&rec[rgb_at..rgb_at + 6]);
                }
                points.records.extend_from_slice(&out[..record_len]);
                for a in 0..3 {
                    let v = i32::from_le_bytes(bytes(&out, 4 * a));
                    points.min[a] = points.min[a].min(v);
                    points.max[a] = points.max[a].max(v);
                }
                points.gps_time = [points.gps_time[0].min(gps), points.gps_time[1].max(gps)];
                let ret = out[14] & 15;
                if ret > 0 {
                    points.by_return[usize::from(ret - 1)] += 1;
                }
                points.len += 1;
            }
        }
        if points.len == 0 {
            return Err(ReadError::Unusable("the input holds no points".into()));
        }
        if points.len >= u32::MAX as usize {
            return Err(ReadError::Unusable(format!(
                "the input holds {} points; this tool handles fewer than 2^32",
                points.len
            )));
        }
        if points.gps_time[0] > points.gps_time[1] {
            // Every GPS time was NaN (f64::min and max skip NaN).
            points.gps_time = [0.0, 0.0];
        }
        Ok(points)
    }

    fn record(&self, i: usize) -> &[u8] {
        &self.records[i * self.record_len..(i + 1) * self.record_len]
    }

    /// World coordinate of the integer `v` on axis `a`, as readers compute it.
    fn world(&self, a: usize, v: i32) -> f64 {
        let t = [self.transforms.x, self.transforms.y, self.transforms.z][a];
        t.direct(v)
    }
}

/// How to build the octree.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CopcParams {
    /// Deepest level, 0..=[`MAX_DEPTH`].
    pub depth: u8,
    /// Most points a node above `depth` takes before passing points down.
    pub max_node_points: Option<u32>,
}

/// One node: its key and its points (a range of [`Octree::order`]).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Node {
    /// level, x, y, z.
    pub key: [i32; 4],
    pub points: Range<usize>,
}

/// The points' assignment to nodes.
#[derive(Debug, Clone)]
pub struct Octree {
    pub center: [f64; 3],
    pub halfsize: f64,
    pub spacing: f64,
    /// Nodes with points, in (level, Morton order of the key) order: the order of the
    /// chunks in the file and of the hierarchy entries.
    pub nodes: Vec<Node>,
    /// Point indices grouped by node, in input order within a node.
    pub order: Vec<u32>,
}

/// A multiply-xorshift hash for the u64 cell keys (std's SipHash is several times slower
/// and its resistance to chosen keys is not needed here).
#[derive(Default, Clone, Copy)]
struct KeyHasher(u64);

impl Hasher for KeyHasher {
    fn finish(&self) -> u64 {
        self.0
    }

    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.write_u64(u64::from(b));
        }
    }

    fn write_u64(&mut self, x: u64) {
        // splitmix64's finaliser.
        let mut z = (self.0 ^ x).wrapping_add(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        self.0 = z ^ (z >> 31);
    }
}

type KeyBuild = BuildHasherDefault<KeyHasher>;

/// Spreads the low 21 bits of `v` to every third bit.
fn spread(v: u64) -> u64 {
    let mut x = v & 0x1F_FFFF;
    x = (x | x << 32) & 0x001F_0000_0000_FFFF;
    x = (x | x << 16) & 0x001F_0000_FF00_00FF;
    x = (x | x << 8) & 0x100F_00F0_0F00_F00F;
    x = (x | x << 4) & 0x10C3_0C30_C30C_30C3;
    x = (x | x << 2) & 0x1249_2492_4924_9249;
    x
}

/// The inverse of [`spread`].
fn compact(v: u64) -> u64 {
    let mut x = v & 0x1249_2492_4924_9249;
    x = (x | x >> 2) & 0x10C3_0C30_C30C_30C3;
    x = (x | x >> 4) & 0x100F_00F0_0F00_F00F;
    x = (x | x >> 8) & 0x001F_0000_FF00_00FF;
    x = (x | x >> 16) & 0x001F_0000_0000_FFFF;
    x = (x | x >> 32) & 0x1F_FFFF;
    x
}

/// Morton code with x in bit 0, y in bit 1, z in bit 2 (COPC's child numbering).
fn morton(c: [u64; 3]) -> u64 {
    spread(c[0]) | spread(c[1]) << 1 | spread(c[2]) << 2
}

/// ⌊log₂ v⌋ of a positive, normal `v`, from its exponent bits (no libm, so the same on
/// every platform).
fn floor_log2(v: f64) -> i32 {
    ((v.to_bits() >> 52) & 0x7FF) as i32 - 1023
}

/// The root cube of `points` for a finest grid of 2^`bits` cells an axis: centre, half size.
///
/// The centre and half size are multiples of a power of two `q` chosen so that all the
/// numbers of the form `centre ± halfsize` and `centre − halfsize + k·2·halfsize/2^bits` use
/// at most 50 bits of mantissa: every node boundary any reader computes is exact.
fn cube(points: &Points, bits: u32) -> ([f64; 3], f64) {
    let lo: [f64; 3] = std::array::from_fn(|a| points.world(a, points.min[a]));
    let hi: [f64; 3] = std::array::from_fn(|a| points.world(a, points.max[a]));
    let t = &points.transforms;
    let unit = t.x.scale.abs().max(t.y.scale.abs()).max(t.z.scale.abs());
    let extent = (0..3).map(|a| hi[a] - lo[a]).fold(0.0, f64::max);
    let exact: [f64; 3] = std::array::from_fn(|a| lo[a] + (hi[a] - lo[a]) / 2.0);
    let half = extent / 2.0 + unit;
    let mag = 2.0 * (exact.iter().fold(0.0f64, |m, c| m.max(c.abs())) + half);
    let e = (floor_log2(mag) + 1 + bits as i32 + 2 - 53).clamp(-1000, 1000);
    let q = f64::from_bits(((e + 1023) as u64) << 52);
    let center = exact.map(|c| (c / q).round() * q);
    // The centre moved by at most q/2; one more q keeps every point strictly inside.
    let halfsize = ((half + q) / q).ceil() * q;
    (center, halfsize)
}

impl Octree {
    /// Assigns every point to a node (see the module documentation). Fails when a node
    /// would hold more points than COPC's i32 count allows.
    pub fn build(points: &Points, params: &CopcParams) -> Result<Octree, String> {
        let depth = u32::from(params.depth.min(MAX_DEPTH));
        let bits = GRID_BITS + depth;
        let (center, halfsize) = cube(points, bits);
        let last = (1u64 << bits) - 1;
        let cell = 2.0 * halfsize / (1u64 << bits) as f64;
        let root_min = center.map(|c| c - halfsize);

        // The finest cell of every point, as a Morton code: the cell at level L is the code
        // shifted right by 3·(depth − L), the node at level L by 3·(7 + depth − L).
        let mut codes: Vec<u64> = (0..points.len)
            .map(|i| {
                let rec = points.record(i);
                morton(std::array::from_fn(|a| {
                    let x = points.world(a, i32::from_le_bytes(bytes(rec, 4 * a)));
                    let bound = |j: u64| root_min[a] + j as f64 * cell;
                    let guess = ((x - root_min[a]) / cell).floor();
                    let mut j = if guess > 0.0 {
                        (guess as u64).min(last)
                    } else {
                        0
                    };
                    // Settle on bound(j) <= x < bound(j + 1) with the exact bounds.
                    while j > 0 && bound(j) > x {
                        j -= 1;
                    }
                    while j < last && bound(j + 1) <= x {
                        j += 1;
                    }
                    j
                }))
            })
            .collect();

        let mut level = vec![depth as u8; points.len];
        let mut pending: Vec<u32> = (0..points.len as u32).collect();
        for l in 0..depth {
            let shift = 3 * (depth - l);
            let mut cells: HashSet<u64, KeyBuild> = HashSet::default();
            let mut full: HashMap<u64, u32, KeyBuild> = HashMap::default();
            pending.retain(|&i| {
                let c = codes[i as usize] >> shift;
                if let Some(cap) = params.max_node_points {
                    let n = full.entry(c >> (3 * GRID_BITS)).or_insert(0);
                    if *n >= cap || !cells.insert(c) {
                        return true;
                    }
                    *n += 1;
                } else if !cells.insert(c) {
                    return true;
                }
                level[i as usize] = l as u8;
                false
            });
        }
        drop(pending);

        // Node key of every point: the level in the top 6 bits, the node's Morton code below.
        for (code, &l) in codes.iter_mut().zip(&level) {
            let l = u32::from(l);
            *code = u64::from(l) << 58 | *code >> (3 * (GRID_BITS + depth - l));
        }
        drop(level);
        let mut counts: HashMap<u64, usize, KeyBuild> = HashMap::default();
        for &k in &codes {
            *counts.entry(k).or_insert(0) += 1;
        }
        let mut keys: Vec<(u64, usize)> = counts.into_iter().collect();
        keys.sort_unstable();
        let mut nodes = Vec::with_capacity(keys.len());
        let mut start = 0;
        for &(k, n) in &keys {
            let l = (k >> 58) as i32;
            let m = k & ((1 << 58) - 1);
            let key = [
                l,
                compact(m) as i32,
                compact(m >> 1) as i32,
                compact(m >> 2) as i32,
            ];
            if n > i32::MAX as usize {
                return Err(format!(
                    "node {key:?} would hold {n} points, more than a COPC node's count allows; \
                     raise --depth or set --max-node-points"
                ));
            }
            nodes.push(Node {
                key,
                points: start..start + n,
            });
            start += n;
        }
        // Place the points node by node, in input order within a node.
        let mut next: HashMap<u64, usize, KeyBuild> = keys
            .iter()
            .zip(&nodes)
            .map(|(&(k, _), node)| (k, node.points.start))
            .collect();
        let mut order = vec![0u32; points.len];
        for (i, k) in codes.iter().enumerate() {
            if let Some(at) = next.get_mut(k) {
                order[*at] = i as u32;
                *at += 1;
            }
        }
        Ok(Octree {
            center,
            halfsize,
            spacing: 2.0 * halfsize / f64::from(1u32 << GRID_BITS),
            nodes,
            order,
        })
    }
}

/// What was written.
#[derive(Debug, Clone, PartialEq)]
pub struct Summary {
    pub points: u64,
    pub nodes: usize,
    /// Per level: (level, nodes, points).
    pub levels: Vec<(i32, usize, u64)>,
    /// Points of the fullest node.
    pub max_node_points: usize,
    pub bytes: u64,
}

fn other(what: String) -> io::Error {
    io::Error::other(what)
}

/// A VLR (`extended`: an EVLR) header and payload.
fn vlr(out: &mut Vec<u8>, user_id: &str, record_id: u16, description: &str, data: &[u8]) {
    let mut header = las::raw::Vlr {
        record_id,
        data: data.to_vec(),
        ..Default::default()
    };
    header.user_id[..user_id.len()].copy_from_slice(user_id.as_bytes());
    header.description[..description.len()].copy_from_slice(description.as_bytes());
    header.record_length_after_header = las::raw::vlr::RecordLength::Vlr(data.len() as u16);
    // Writing into a Vec cannot fail.
    let _ = header.write_to(out);
}

fn evlr_header(out: &mut Vec<u8>, user_id: &str, record_id: u16, description: &str, len: u64) {
    let mut header = las::raw::Vlr {
        record_id,
        record_length_after_header: las::raw::vlr::RecordLength::Evlr(len),
        ..Default::default()
    };
    header.user_id[..user_id.len()].copy_from_slice(user_id.as_bytes());
    header.description[..description.len()].copy_from_slice(description.as_bytes());
    let _ = header.write_to(out);
}

/// Fixed-width, NUL-padded text field.
fn text<const N: usize>(s: &str) -> [u8; N] {
    let mut a = [0u8; N];
    let n = s.len().min(N);
    a[..n].copy_from_slice(&s.as_bytes()[..n]);
    a
}

/// Where the hierarchy and the EVLRs ended up, for the header written last.
#[derive(Default, Clone, Copy)]
struct Tail {
    root_hier_offset: u64,
    root_hier_size: u64,
    start_of_first_evlr: u64,
    number_of_evlrs: u32,
}

/// The header and VLRs: everything before the point data.
fn head(points: &Points, tree: &Octree, laz_vlr: &LazVlr, tail: Tail) -> io::Result<Vec<u8>> {
    let mut vlrs = Vec::new();
    let mut info = Vec::with_capacity(INFO_BYTES);
    for v in tree.center {
        info.extend_from_slice(&v.to_le_bytes());
    }
    info.extend_from_slice(&tree.halfsize.to_le_bytes());
    info.extend_from_slice(&tree.spacing.to_le_bytes());
    info.extend_from_slice(&tail.root_hier_offset.to_le_bytes());
    info.extend_from_slice(&tail.root_hier_size.to_le_bytes());
    info.extend_from_slice(&points.gps_time[0].to_le_bytes());
    info.extend_from_slice(&points.gps_time[1].to_le_bytes());
    info.resize(INFO_BYTES, 0);
    vlr(&mut vlrs, "copc", 1, "COPC info VLR", &info);
    let mut laszip = Vec::new();
    laz_vlr.write_to(&mut laszip)?;
    vlr(
        &mut vlrs,
        LazVlr::USER_ID,
        LazVlr::RECORD_ID,
        LazVlr::DESCRIPTION,
        &laszip,
    );
    let mut count = 2;
    if let Some(wkt) = points
        .wkt
        .as_ref()
        .filter(|w| w.len() <= usize::from(u16::MAX))
    {
        vlr(&mut vlrs, "LASF_Projection", 2112, "OGC WKT", wkt);
        count += 1;
    }
    let t = &points.transforms;
    let bound = |a: usize, v: &[i32; 3]| points.world(a, v[a]);
    let raw = las::raw::Header {
        file_source_id: points.file_source_id,
        global_encoding: points.global_encoding | WKT_BIT,
        version: las::Version::new(1, 4),
        system_identifier: text("datasets-tools copc"),
        generating_software: text(concat!("datasets-tools ", env!("CARGO_PKG_VERSION"))),
        file_creation_day_of_year: points.created.0,
        file_creation_year: points.created.1,
        header_size: HEADER_BYTES,
        offset_to_point_data: u32::from(HEADER_BYTES) + vlrs.len() as u32,
        number_of_variable_length_records: count,
        point_data_record_format: points.format | 0x80,
        point_data_record_length: points.record_len as u16,
        number_of_point_records: 0,
        number_of_points_by_return: [0; 5],
        x_scale_factor: t.x.scale,
        y_scale_factor: t.y.scale,
        z_scale_factor: t.z.scale,
        x_offset: t.x.offset,
        y_offset: t.y.offset,
        z_offset: t.z.offset,
        max_x: bound(0, &points.max),
        min_x: bound(0, &points.min),
        max_y: bound(1, &points.max),
        min_y: bound(1, &points.min),
        max_z: bound(2, &points.max),
        min_z: bound(2, &points.min),
        start_of_waveform_data_packet_record: Some(0),
        evlr: Some(las::raw::header::Evlr {
            start_of_first_evlr: tail.start_of_first_evlr,
            number_of_evlrs: tail.number_of_evlrs,
        }),
        large_file: Some(las::raw::header::LargeFile {
            number_of_point_records: points.len as u64,
            number_of_points_by_return: points.by_return,
        }),
        ..Default::default()
    };
    let mut out = Vec::with_capacity(usize::from(HEADER_BYTES) + vlrs.len());
    raw.write_to(&mut out).map_err(|e| other(e.to_string()))?;
    debug_assert_eq!(out.len(), usize::from(HEADER_BYTES));
    out.extend_from_slice(&vlrs);
    Ok(out)
}

/// Writes the COPC file into `out` from its start: header and VLRs, one LAZ chunk per node,
/// the chunk table, the hierarchy EVLR; then rewrites the header and the info VLR with the
/// hierarchy's offset and size. Leaves `out` at the end of the file.
pub fn write<W>(out: &mut W, points: &Points, tree: &Octree) -> io::Result<Summary>
where
    W: Write + Seek + Send + Sync,
{
    let laz_vlr = LazVlrBuilder::default()
        .with_point_format(points.format, 0)
        .map_err(|e| other(e.to_string()))?
        .with_variable_chunk_size()
        .build();
    out.seek(SeekFrom::Start(0))?;
    let placeholder = head(points, tree, &laz_vlr, Tail::default())?;
    out.write_all(&placeholder)?;
    let point_data = placeholder.len() as u64;

    // One chunk per node. `done()` would close the last chunk itself but then append an
    // empty one to the table after a `finish_current_chunk`, so every chunk is finished
    // here and the chunk table is written below, one entry per node.
    let mut compressor =
        LasZipCompressor::new(&mut *out, laz_vlr.clone()).map_err(|e| other(e.to_string()))?;
    compressor.reserve_offset_to_chunk_table()?;
    let mut table = ChunkTable::default();
    let mut entries = Vec::with_capacity(tree.nodes.len() * ENTRY_BYTES);
    let mut buffer = Vec::new();
    for node in &tree.nodes {
        buffer.clear();
        for &i in &tree.order[node.points.clone()] {
            buffer.extend_from_slice(points.record(i as usize));
        }
        let before = compressor.get_mut().stream_position()?;
        compressor.compress_many(&buffer)?;
        compressor.finish_current_chunk()?;
        let size = compressor.get_mut().stream_position()? - before;
        let n = node.points.len();
        table.push(ChunkTableEntry {
            point_count: n as u64,
            byte_count: size,
        });
        let byte_size = i32::try_from(size)
            .map_err(|_| other(format!("node {:?} compresses to {size} bytes", node.key)))?;
        for k in node.key {
            entries.extend_from_slice(&k.to_le_bytes());
        }
        entries.extend_from_slice(&before.to_le_bytes());
        entries.extend_from_slice(&byte_size.to_le_bytes());
        // Build has checked that every node's count fits an i32.
        entries.extend_from_slice(&(n as i32).to_le_bytes());
    }
    drop(compressor);
    let table_at = out.stream_position()?;
    table.write_to(&mut *out, &laz_vlr)?;
    let evlrs_at = out.stream_position()?;
    out.seek(SeekFrom::Start(point_data))?;
    out.write_all(&(table_at as i64).to_le_bytes())?;

    out.seek(SeekFrom::Start(evlrs_at))?;
    let mut evlrs = Vec::with_capacity(EVLR_HEADER_BYTES as usize + entries.len());
    evlr_header(
        &mut evlrs,
        "copc",
        1000,
        "EPT hierarchy",
        entries.len() as u64,
    );
    evlrs.extend_from_slice(&entries);
    let mut number_of_evlrs = 1;
    if let Some(wkt) = points
        .wkt
        .as_ref()
        .filter(|w| w.len() > usize::from(u16::MAX))
    {
        evlr_header(
            &mut evlrs,
            "LASF_Projection",
            2112,
            "OGC WKT",
            wkt.len() as u64,
        );
        evlrs.extend_from_slice(wkt);
        number_of_evlrs += 1;
    }
    out.write_all(&evlrs)?;
    let end = out.stream_position()?;

    let tail = Tail {
        root_hier_offset: evlrs_at + EVLR_HEADER_BYTES,
        root_hier_size: entries.len() as u64,
        start_of_first_evlr: evlrs_at,
        number_of_evlrs,
    };
    let final_head = head(points, tree, &laz_vlr, tail)?;
    debug_assert_eq!(final_head.len(), placeholder.len());
    debug_assert!(final_head.len() as u64 >= INFO_AT + INFO_BYTES as u64);
    out.seek(SeekFrom::Start(0))?;
    out.write_all(&final_head)?;
    out.seek(SeekFrom::Start(end))?;

    let mut levels: Vec<(i32, usize, u64)> = Vec::new();
    for node in &tree.nodes {
        match levels.last_mut() {
            Some(l) if l.0 == node.key[0] => {
                l.1 += 1;
                l.2 += node.points.len() as u64;
            }
            _ => levels.push((node.key[0], 1, node.points.len() as u64)),
        }
    }
    Ok(Summary {
        points: points.len as u64,
        nodes: tree.nodes.len(),
        levels,
        max_node_points: tree.nodes.iter().map(|n| n.points.len()).max().unwrap_or(0),
        bytes: end,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn morton_round_trips() {
        for c in [
            [0, 0, 0],
            [1, 2, 3],
            [0x1F_FFFF, 0, 0x12345],
            [7, 0x1F_FFFF, 9],
        ] {
            let m = morton(c);
            assert_eq!([compact(m), compact(m >> 1), compact(m >> 2)], c);
        }
        // Child numbering: x in bit 0, y in bit 1, z in bit 2.
        assert_eq!(morton([1, 0, 0]), 1);
        assert_eq!(morton([0, 1, 0]), 2);
        assert_eq!(morton([0, 0, 1]), 4);
    }

    #[test]
    fn floor_log2_of_powers_and_between() {
        assert_eq!(floor_log2(1.0), 0);
        assert_eq!(floor_log2(1.5), 0);
        assert_eq!(floor_log2(1024.0), 10);
        assert_eq!(floor_log2(0.3), -2);
    }

    fn points(xyz: &[[i32; 3]], scale: f64, offset: [f64; 3]) -> Points {
        let mut records = Vec::new();
        for p in xyz {
            let mut r = [0u8; 30];
            for a in 0..3 {
                r[4 * a..4 * a + 4].copy_from_slice(&p[a].to_le_bytes());
            }
            r[14] = 0x11;
            records.extend_from_slice(&r);
        }
        let t = |offset| Transform { scale, offset };
        Points {
            format: 6,
            record_len: 30,
            records,
            len: xyz.len(),
            transforms: Vector {
                x: t(offset[0]),
                y: t(offset[1]),
                z: t(offset[2]),
            },
            wkt: None,
            file_source_id: 0,
            global_encoding: 0,
            created: (1, 2024),
            min: std::array::from_fn(|a| xyz.iter().map(|p| p[a]).min().unwrap()),
            max: std::array::from_fn(|a| xyz.iter().map(|p| p[a]).max().unwrap()),
            gps_time: [0.0, 0.0],
            by_return: [0; 15],
        }
    }

    #[test]
    fn cube_is_exact_and_holds_every_point_strictly() {
        let p = points(
            &[[0, 0, 0], [123_457, 98_765, 4_321], [-5, 7, 1]],
            0.01,
            [636_001.76, 848_935.2, 406.26],
        );
        for depth in [0, 5, MAX_DEPTH] {
            let bits = GRID_BITS + u32::from(depth);
            let (c, h) = cube(&p, bits);
            for (a, c) in c.into_iter().enumerate() {
                let (lo, hi) = (c - h, c + h);
                // The two ways readers get the edge agree, and boundaries are exact.
                assert_eq!(hi - lo, 2.0 * h);
                let n = (1u64 << bits) as f64;
                let cell = 2.0 * h / n;
                assert_eq!(lo + n * cell, hi);
                assert!(lo < p.world(a, p.min[a]) && p.world(a, p.max[a]) < hi);
            }
        }
    }

    #[test]
    fn every_ancestor_holds_points_and_points_lie_in_their_node() {
        let mut xyz = Vec::new();
        let mut s = 12345u64;
        for _ in 0..5000 {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            xyz.push([
                (s >> 40) as i32 % 100_000,
                (s >> 20) as i32 % 50_000,
                (s % 3000) as i32,
            ]);
        }
        let p = points(&xyz, 0.001, [500_000.0, 5_000_000.0, 0.0]);
        for cap in [None, Some(50)] {
            let params = CopcParams {
                depth: 4,
                max_node_points: cap,
            };
            let tree = Octree::build(&p, &params).unwrap();
            let keys: HashSet<[i32; 4]> = tree.nodes.iter().map(|n| n.key).collect();
            let mut seen = vec![false; p.len];
            for node in &tree.nodes {
                let [l, x, y, z] = node.key;
                if l > 0 {
                    assert!(
                        keys.contains(&[l - 1, x >> 1, y >> 1, z >> 1]),
                        "{:?}",
                        node.key
                    );
                }
                if let (Some(cap), true) = (cap, l < 4) {
                    assert!(node.points.len() <= cap as usize);
                }
                let side = 2.0 * tree.halfsize / f64::from(1u32 << l);
                let order = &tree.order[node.points.clone()];
                assert!(order.windows(2).all(|w| w[0] < w[1]), "input order kept");
                for &i in order {
                    seen[i as usize] = true;
                    for (a, k) in [x, y, z].into_iter().enumerate() {
                        let v = p.world(a, xyz[i as usize][a]);
                        let lo = tree.center[a] - tree.halfsize + side * f64::from(k);
                        assert!(lo <= v && v < lo + side);
                    }
                }
            }
            assert!(seen.iter().all(|&s| s));
        }
    }
}
