//! COPC (Cloud Optimized Point Cloud, COPC 1.0): a LAZ 1.4 file whose points are grouped
//! into the nodes of an octree, one LAZ chunk a node, with an info VLR (`copc`, record 1,
//! 160 bytes, the first VLR) and a hierarchy (`copc`, record 1000) of 32-byte entries
//! `{level, x, y, z: i32; offset: u64; byte_size: i32; point_count: i32}` in pages, where
//! `point_count = −1` points at a child page. The points read as any LAZ (issue 15); this
//! module reads and checks the octree, for `info` and for window reads (`copc_stream`).
//!
//! The hierarchy is untrusted input: pages are read from the file at their offsets, and
//! every offset, size, key and count is checked before use, with a visited set and a depth
//! bound, so a corrupt or cyclic hierarchy is an error naming the byte, never a panic, a
//! loop or an allocation the file cannot back.

use super::super::FileInfo;
use crate::error::{Error, Location, Result};
use serde::Serialize;
use std::collections::BTreeMap;
use std::io::{Read, Seek, SeekFrom};
use std::path::Path;

/// Bytes of the info VLR's payload.
const INFO_BYTES: usize = 160;
/// Bytes of one hierarchy entry.
const ENTRY_BYTES: u64 = 32;
/// The deepest octree level accepted (keys are i32 and a level-30 cube is 2^−30 of the root).
const MAX_LEVEL: i32 = 30;
/// The most pages followed, and the deepest chain of child pages.
const MAX_PAGES: usize = 1 << 20;
const MAX_PAGE_DEPTH: usize = 64;

/// What `info` says of a COPC file.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CopcInfo {
    /// The octree's centre.
    pub center: [f64; 3],
    /// Half the root cube's edge.
    pub halfsize: f64,
    /// The root level's point spacing.
    pub spacing: f64,
    /// The root hierarchy page: absolute offset and size.
    pub root_hier_offset: u64,
    /// Its size in bytes.
    pub root_hier_size: u64,
    /// GPS time range of the points.
    pub gpstime: [f64; 2],
    /// Hierarchy pages read.
    pub pages: u64,
    /// Nodes with points.
    pub nodes: u64,
    /// Per level: nodes with points and their points.
    pub levels: Vec<CopcLevel>,
}

/// One octree level.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct CopcLevel {
    /// The level (0 is the root).
    pub level: i32,
    /// Nodes holding points.
    pub nodes: u64,
    /// Their points.
    pub points: u64,
}

/// One hierarchy entry.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Entry {
    pub(crate) key: [i32; 4],
    pub(crate) offset: u64,
    pub(crate) byte_size: i32,
    pub(crate) point_count: i32,
}

fn f64_at(b: &[u8], at: usize) -> f64 {
    let mut a = [0u8; 8];
    a.copy_from_slice(&b[at..at + 8]);
    f64::from_le_bytes(a)
}

fn u64_at(b: &[u8], at: usize) -> u64 {
    let mut a = [0u8; 8];
    a.copy_from_slice(&b[at..at + 8]);
    u64::from_le_bytes(a)
}

fn i32_at(b: &[u8], at: usize) -> i32 {
    let mut a = [0u8; 4];
    a.copy_from_slice(&b[at..at + 4]);
    i32::from_le_bytes(a)
}

/// The COPC info of a LAS/LAZ file with the given header and the hierarchy's entries for
/// nodes (child-page pointers left out), or `None` when it is not COPC.
pub(crate) fn read(
    path: &Path,
    header: &las::Header,
    info: &FileInfo,
) -> Result<Option<(CopcInfo, Vec<Entry>)>> {
    let Some(vlr) = header
        .vlrs()
        .iter()
        .find(|v| v.user_id.trim_end_matches('\0') == "copc" && v.record_id == 1)
    else {
        return Ok(None);
    };
    let bad = |at: u64, what: String| Error::malformed(path, Location::Byte(at), what);
    if vlr.data.len() != INFO_BYTES {
        return Err(bad(
            0,
            format!(
                "its COPC info VLR holds {} bytes, expected {INFO_BYTES}",
                vlr.data.len()
            ),
        ));
    }
    let d = &vlr.data;
    let center = [f64_at(d, 0), f64_at(d, 8), f64_at(d, 16)];
    let halfsize = f64_at(d, 24);
    let spacing = f64_at(d, 32);
    let (root_hier_offset, root_hier_size) = (u64_at(d, 40), u64_at(d, 48));
    let gpstime = [f64_at(d, 56), f64_at(d, 64)];
    if !(halfsize.is_finite() && halfsize > 0.0) || center.iter().any(|c| !c.is_finite()) {
        return Err(bad(
            0,
            format!(
                "its COPC info VLR gives the octree centre {center:?} and half size {halfsize}; \
                 expected finite numbers and a positive half size"
            ),
        ));
    }
    let mut file = std::fs::File::open(path).map_err(|e| Error::io(path, "cannot open", e))?;
    let len = file
        .metadata()
        .map_err(|e| Error::io(path, "cannot stat", e))?
        .len();
    let mut read_at = |offset: u64, size: u64| -> Result<Vec<u8>> {
        file.seek(SeekFrom::Start(offset))
            .map_err(|e| Error::io(path, "cannot seek", e))?;
        let mut buf = vec![0u8; size as usize];
        file.read_exact(&mut buf)
            .map_err(|e| Error::io(path, "cannot read", e))?;
        Ok(buf)
    };
    let entries = hierarchy(root_hier_offset, root_hier_size, len, &mut read_at)
        .map_err(|(at, what)| bad(at, format!("its COPC hierarchy is corrupt: {what}")))?;
    let mut levels: BTreeMap<i32, (u64, u64)> = BTreeMap::new();
    let (mut nodes, mut points) = (0u64, 0u64);
    for e in &entries.1 {
        if e.point_count > 0 {
            let l = levels.entry(e.key[0]).or_default();
            l.0 += 1;
            l.1 += e.point_count as u64;
            nodes += 1;
            points += e.point_count as u64;
        }
    }
    if points != info.points {
        return Err(bad(
            root_hier_offset,
            format!(
                "its COPC hierarchy holds {points} points in {nodes} nodes, but the header \
                 says {}",
                info.points
            ),
        ));
    }
    let info = CopcInfo {
        center,
        halfsize,
        spacing,
        root_hier_offset,
        root_hier_size,
        gpstime,
        pages: entries.0,
        nodes,
        levels: levels
            .into_iter()
            .map(|(level, (nodes, points))| CopcLevel {
                level,
                nodes,
                points,
            })
            .collect(),
    };
    Ok(Some((info, entries.1)))
}

impl CopcInfo {
    /// The cube of the node `[level, x, y, z]`: its lower and upper corners.
    pub(crate) fn cube(&self, key: [i32; 4]) -> ([f64; 3], [f64; 3]) {
        let side = 2.0 * self.halfsize / f64::from(1u32 << key[0].clamp(0, MAX_LEVEL));
        let mut lo = [0.0; 3];
        let mut hi = [0.0; 3];
        for k in 0..3 {
            lo[k] = self.center[k] - self.halfsize + f64::from(key[k + 1]) * side;
            hi[k] = lo[k] + side;
        }
        (lo, hi)
    }
}

/// Every entry of the hierarchy rooted at the page `(offset, size)` of a file of `len`
/// bytes, with the number of pages, reading pages with `read_at`. Errors are `(byte, why)`.
pub(crate) fn hierarchy(
    offset: u64,
    size: u64,
    len: u64,
    read_at: &mut dyn FnMut(u64, u64) -> Result<Vec<u8>>,
) -> std::result::Result<(u64, Vec<Entry>), (u64, String)> {
    let mut stack = vec![(offset, size, 0usize)];
    let mut visited = std::collections::HashSet::new();
    let mut keys = std::collections::HashSet::new();
    let mut entries = Vec::new();
    let mut pages = 0u64;
    while let Some((at, size, depth)) = stack.pop() {
        if size == 0 || size % ENTRY_BYTES != 0 {
            return Err((
                at,
                format!("a page of {size} bytes, expected a multiple of 32"),
            ));
        }
        if at.checked_add(size).is_none_or(|end| end > len) {
            return Err((
                at,
                format!("a page of {size} bytes at byte {at} runs past the file's {len} bytes"),
            ));
        }
        if !visited.insert(at) {
            return Err((at, "two entries point at the same page (a cycle?)".into()));
        }
        if depth > MAX_PAGE_DEPTH || visited.len() > MAX_PAGES {
            return Err((
                at,
                format!("more than {MAX_PAGE_DEPTH} nested or {MAX_PAGES} pages"),
            ));
        }
        pages += 1;
        let page = read_at(at, size).map_err(|e| (at, e.to_string()))?;
        for (i, e) in page.chunks_exact(ENTRY_BYTES as usize).enumerate() {
            let here = at + i as u64 * ENTRY_BYTES;
            let key = [i32_at(e, 0), i32_at(e, 4), i32_at(e, 8), i32_at(e, 12)];
            let entry = Entry {
                key,
                offset: u64_at(e, 16),
                byte_size: i32_at(e, 24),
                point_count: i32_at(e, 28),
            };
            let [l, x, y, z] = key;
            if !(0..=MAX_LEVEL).contains(&l)
                || [x, y, z]
                    .iter()
                    .any(|&c| c < 0 || i64::from(c) >= 1i64 << l)
            {
                return Err((here, format!("entry key {key:?}: expected a level in 0..={MAX_LEVEL} and x, y, z in [0, 2^level)")));
            }
            if entry.point_count < -1 || entry.byte_size < 0 {
                return Err((
                    here,
                    format!(
                        "entry {key:?} has point count {} and byte size {}",
                        entry.point_count, entry.byte_size
                    ),
                ));
            }
            if entry
                .offset
                .checked_add(entry.byte_size as u64)
                .is_none_or(|end| end > len)
            {
                return Err((
                    here,
                    format!(
                        "entry {key:?}: {} bytes at byte {} run past the file's {len} bytes",
                        entry.byte_size, entry.offset
                    ),
                ));
            }
            if entry.point_count == -1 {
                stack.push((entry.offset, entry.byte_size as u64, depth + 1));
                continue;
            }
            if entry.point_count > 0 && entry.byte_size == 0 {
                return Err((
                    here,
                    format!(
                        "entry {key:?} holds {} points in 0 bytes",
                        entry.point_count
                    ),
                ));
            }
            if !keys.insert(key) {
                return Err((here, format!("node {key:?} appears twice")));
            }
            entries.push(entry);
        }
    }
    Ok((pages, entries))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entry(key: [i32; 4], offset: u64, size: i32, count: i32) -> Vec<u8> {
        let mut v = Vec::new();
        for k in key {
            v.extend_from_slice(&k.to_le_bytes());
        }
        v.extend_from_slice(&offset.to_le_bytes());
        v.extend_from_slice(&size.to_le_bytes());
        v.extend_from_slice(&count.to_le_bytes());
        v
    }

    fn walk(
        file: &[u8],
        at: u64,
        size: u64,
    ) -> std::result::Result<(u64, Vec<Entry>), (u64, String)> {
        let mut read_at = |o: u64, s: u64| Ok(file[o as usize..(o + s) as usize].to_vec());
        hierarchy(at, size, file.len() as u64, &mut read_at)
    }

    #[test]
    fn pages_and_child_pages_are_followed_and_every_corruption_is_an_error() {
        // A file: 100 bytes of "points", then the root page (2 nodes and a child page
        // pointer), then the child page (1 node).
        let mut f = vec![0u8; 100];
        let root_at = f.len() as u64;
        let child_at = root_at + 3 * 32;
        f.extend(entry([0, 0, 0, 0], 0, 40, 10));
        f.extend(entry([1, 1, 0, 0], 40, 30, 5));
        f.extend(entry([1, 0, 1, 0], child_at, 32, -1));
        f.extend(entry([2, 0, 3, 1], 70, 30, 7));
        let (pages, e) = walk(&f, root_at, 96).unwrap();
        assert_eq!(pages, 2);
        assert_eq!(e.iter().map(|e| e.point_count).sum::<i32>(), 22);
        let corrupt = |at: usize, bytes: &[u8], why: &str| {
            let mut g = f.clone();
            g[at..at + bytes.len()].copy_from_slice(bytes);
            let err = walk(&g, root_at, 96).unwrap_err();
            assert!(err.1.contains(why), "{why}: {err:?}");
        };
        let r = root_at as usize;
        corrupt(r, &31i32.to_le_bytes(), "level in 0..=30");
        corrupt(r + 4, &1i32.to_le_bytes(), "x, y, z in [0, 2^level)");
        corrupt(r + 28, &(-2i32).to_le_bytes(), "point count -2");
        corrupt(r + 16, &u64::MAX.to_le_bytes(), "run past the file");
        corrupt(r + 24, &0i32.to_le_bytes(), "10 points in 0 bytes");
        // The child pointer aimed back at the root page: a cycle.
        corrupt(r + 64 + 16, &root_at.to_le_bytes(), "same page");
        // The child pointer with a size that is not whole entries.
        corrupt(r + 64 + 24, &16i32.to_le_bytes(), "multiple of 32");
        // The second node repeating the first's key.
        corrupt(
            r + 32,
            &entry([0, 0, 0, 0], 40, 30, 5)[..16],
            "appears twice",
        );
        assert!(walk(&f, root_at, 95)
            .unwrap_err()
            .1
            .contains("multiple of 32"));
        assert!(walk(&f, root_at + 64, 96)
            .unwrap_err()
            .1
            .contains("past the file"));
    }
}
