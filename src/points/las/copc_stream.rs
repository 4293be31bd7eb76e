//! A window read of a COPC file (issue 15): only the octree nodes whose cube meets the
//! window are read and decoded. Each node is one LAZ chunk, so a node is decoded on its
//! own from its bytes, and a batch of nodes in parallel (`laz::par_decompress_selective`).
//!
//! The hierarchy says where each node's bytes are; it is checked against the LAZ chunk
//! table before any is used: the nodes with points, in file order, must be the table's
//! chunks one for one (same offset, bytes and points). That catches a damaged offset that
//! would otherwise decode another node's bytes as garbage. The selected nodes' sizes get
//! the same checks as a whole-file LAZ read (`laz.rs`), and the decoder runs under
//! `catch_unwind`, so a corrupt node is an error naming the file, not a panic.
//!
//! Points keep their file index (the node's first record is the sum of the points of the
//! nodes before it in the file), so the tiler's point provenance is the same as in a
//! whole-file read; the reader counts the points of skipped nodes as outside the window.

use super::copc::{CopcInfo, Entry};
use super::laz::{
    check_chunk_points, check_layer_sizes, decode_guarded, laz_selection, read_chunk_table,
};
use super::record::RecordLayout;
use crate::error::{Error, Location, Result};
use crate::points::window::Window;
use crate::points::PointChunk;
use serde::Serialize;
use std::collections::VecDeque;
use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

/// What a window read of a COPC file read, for the convert report and the benchmark.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct CopcWindowRead {
    /// Nodes with points in the file (each one LAZ chunk).
    pub nodes: u64,
    /// Nodes whose cube meets the window: the ones read and decoded.
    pub nodes_read: u64,
    /// Compressed bytes of all nodes.
    pub bytes: u64,
    /// Compressed bytes read.
    pub bytes_read: u64,
    /// Points decoded (the points of the nodes read).
    pub points_decoded: u64,
}

/// One node to read: where its chunk is and the file index of its first point.
#[derive(Debug, Clone, Copy)]
struct Node {
    offset: u64,
    bytes: u64,
    points: u64,
    first: u64,
}

/// Decodes the nodes of a COPC file that meet a window, in file order.
pub(crate) struct CopcStream {
    path: PathBuf,
    file: BufReader<File>,
    vlr: laz::LazVlr,
    selection: laz::DecompressionSelection,
    layout: RecordLayout,
    nodes: Vec<Node>,
    next: usize,
    compressed: Vec<u8>,
    decoded: Vec<u8>,
    /// Runs of consecutive file records in `decoded`: (file index, first record, count).
    runs: VecDeque<(u64, usize, usize)>,
    total: u64,
    stats: CopcWindowRead,
}

/// Whether a node's cube, widened by one grid step (a point is rounded to the grid, so it
/// may sit up to half a step outside its cube), meets the window.
fn meets(cube: ([f64; 3], [f64; 3]), w: &Window, step: [f64; 3]) -> bool {
    (0..3).all(|k| cube.0[k] - step[k] <= w.max[k] && w.min[k] <= cube.1[k] + step[k])
}

/// Sets up a window read. `entries` are the hierarchy's nodes (already checked by
/// `copc::read`); `data_offset` is where the point data starts.
#[allow(clippy::too_many_arguments)]
pub(super) fn copc_stream(
    path: &Path,
    mut read: BufReader<File>,
    header: &las::Header,
    layout: RecordLayout,
    data_offset: u64,
    file_len: u64,
    total: u64,
    copc: (&CopcInfo, &[Entry]),
    window: &Window,
    scale: [f64; 3],
) -> Result<CopcStream> {
    let (info, entries) = copc;
    let vlr = super::laz::laz_vlr(path, header, &layout)?;
    super::laz::check_chunk_table(path, &mut read, data_offset, file_len)?;
    let bad = |what: String| Error::malformed(path, Location::File, what);
    let table = read_chunk_table(path, &mut read, data_offset, &vlr)?.ok_or_else(|| {
        bad("its LAZ chunk table does not decode, so its COPC nodes cannot be located".into())
    })?;
    let mut nodes: Vec<&Entry> = entries.iter().filter(|e| e.point_count > 0).collect();
    nodes.sort_by_key(|e| e.offset);
    if nodes.len() != table.len() {
        return Err(bad(format!(
            "its COPC hierarchy has {} nodes with points, its LAZ chunk table {} chunks: \
             expected one chunk a node",
            nodes.len(),
            table.len()
        )));
    }
    let variable = vlr.uses_variable_size_chunks();
    let mut at = data_offset + 8;
    let mut first = 0u64;
    let step = scale.map(f64::abs);
    let mut selected = Vec::new();
    let mut stats = CopcWindowRead {
        nodes: nodes.len() as u64,
        ..CopcWindowRead::default()
    };
    for (i, (e, c)) in nodes.iter().zip(&table).enumerate() {
        let points = e.point_count as u64;
        // A fixed-size table gives every chunk the VLR's size, the last one included.
        let last = i + 1 == table.len();
        if e.offset != at
            || e.byte_size as u64 != c.byte_count
            || ((variable || !last) && points != c.point_count)
        {
            return Err(Error::malformed(
                path,
                Location::Byte(e.offset),
                format!(
                    "its COPC hierarchy is corrupt: node {:?} ({} points, {} bytes at byte {}) \
                     is not LAZ chunk {i} ({} points, {} bytes at byte {at})",
                    e.key, points, e.byte_size, e.offset, c.point_count, c.byte_count
                ),
            ));
        }
        stats.bytes += c.byte_count;
        if meets(info.cube(e.key), window, step) {
            check_chunk_points(path, &vlr, points, total, &format!("COPC node {:?}", e.key))?;
            selected.push((
                i,
                Node {
                    offset: e.offset,
                    bytes: c.byte_count,
                    points,
                    first,
                },
            ));
        }
        at = at.saturating_add(c.byte_count);
        first += points;
    }
    check_layer_sizes(
        path,
        &mut read,
        &vlr,
        selected.iter().map(|(i, n)| (*i, n.offset, n.bytes)),
    )?;
    stats.nodes_read = selected.len() as u64;
    Ok(CopcStream {
        path: path.to_path_buf(),
        file: read,
        vlr,
        selection: laz_selection(header.point_format().has_color),
        layout,
        nodes: selected.into_iter().map(|(_, n)| n).collect(),
        next: 0,
        compressed: Vec::new(),
        decoded: Vec::new(),
        runs: VecDeque::new(),
        total,
        stats,
    })
}

impl CopcStream {
    /// What was read so far.
    pub(crate) fn stats(&self) -> CopcWindowRead {
        self.stats
    }

    /// Decodes up to `max` consecutive file records into `out`; returns how many and the
    /// file index of the first, `(0, total)` at the end.
    pub(crate) fn read_chunk(&mut self, max: usize, out: &mut PointChunk) -> Result<(usize, u64)> {
        if self.runs.is_empty() {
            if self.next == self.nodes.len() {
                return Ok((0, self.total));
            }
            self.decode_batch(max)?;
        }
        let Some(run) = self.runs.front_mut() else {
            return Ok((0, self.total));
        };
        let (first, start) = (run.0, run.1);
        let n = run.2.min(max);
        let len = self.layout.len;
        self.layout
            .decode(&self.decoded[start * len..(start + n) * len], out);
        run.0 += n as u64;
        run.1 += n;
        run.2 -= n;
        if run.2 == 0 {
            self.runs.pop_front();
        }
        Ok((n, first))
    }

    /// Reads and decodes the next nodes, as many as fit in `max` points (at least one), in
    /// parallel, one chunk each.
    fn decode_batch(&mut self, max: usize) -> Result<()> {
        let start = self.next;
        let mut points = 0u64;
        while self.next < self.nodes.len()
            && (self.next == start || points + self.nodes[self.next].points <= max as u64)
        {
            points += self.nodes[self.next].points;
            self.next += 1;
        }
        let batch = &self.nodes[start..self.next];
        let io = |e| Error::io(&self.path, "cannot read", e);
        self.compressed.clear();
        let mut table = Vec::with_capacity(batch.len());
        for n in batch {
            let at = self.compressed.len();
            self.compressed.resize(at + n.bytes as usize, 0);
            self.file
                .seek(SeekFrom::Start(n.offset))
                .and_then(|_| self.file.read_exact(&mut self.compressed[at..]))
                .map_err(io)?;
            table.push(laz::laszip::ChunkTableEntry {
                point_count: n.points,
                byte_count: n.bytes,
            });
        }
        self.decoded.clear();
        self.decoded.resize(points as usize * self.layout.len, 0);
        let failed = decode_guarded(|| {
            laz::par_decompress_selective(
                &self.compressed,
                &mut self.decoded,
                &self.vlr,
                &table,
                self.selection,
            )
        });
        if let Some(detail) = failed {
            return Err(Error::Truncated {
                path: self.path.clone(),
                what: "point",
                read: batch[0].first,
                expected: self.total,
                detail: Some(format!(
                    "in the COPC nodes at bytes {}..{}: {detail}",
                    batch[0].offset,
                    batch[batch.len() - 1].offset + batch[batch.len() - 1].bytes
                )),
            });
        }
        let mut record = 0usize;
        for n in batch {
            match self.runs.back_mut() {
                Some(r) if r.0 + r.2 as u64 == n.first => r.2 += n.points as usize,
                _ => self.runs.push_back((n.first, record, n.points as usize)),
            }
            record += n.points as usize;
        }
        self.stats.bytes_read += batch.iter().map(|n| n.bytes).sum::<u64>();
        self.stats.points_decoded += points;
        Ok(())
    }
}
