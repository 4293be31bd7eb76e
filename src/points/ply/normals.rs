//! Area-weighted vertex normals for PLY meshes that have faces but no normals, out of core.
//!
//! The paper's patches use vertex normals (§II.A: the local plane comes from the averaged
//! normals), and a mesh's faces give better normals than a point neighbourhood. A face's
//! contribution is its area vector (half the cross product of two edges, summed over a fan
//! for polygons), added to each of its vertices, so large faces weigh more.
//!
//! Faces index vertices at random, so the positions and the running sums must be randomly
//! accessible without a `Vec` sized to the vertex count: both live in an unlinked scratch
//! file, mapped with `memmap2`. Positions are first written sequentially as the vertex
//! element streams past (the file grows with what is really there, never with what a header
//! claims), then the file is extended by the accumulator and mapped.

use super::body::{check_face, truncated, Body};
use super::header::{Header, VertexLayout};
use crate::error::{Error, Result};
use crate::points::PointChunk;
use nalgebra::Vector3;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

/// Bytes per vertex in each of the two regions (three f64).
const SLOT: usize = 24;

/// Vertex normals computed from the faces, held in a mapped scratch file.
pub(super) struct FaceNormals {
    /// `[positions | sums]`, each `vertices × 3 × f64`, little endian.
    map: memmap2::MmapMut,
    vertices: u64,
}

/// Reads the three little-endian f64 at byte `at`. Byte copies, not casts: no alignment or
/// endianness assumption about the map.
fn get3(map: &[u8], at: usize) -> Vector3<f64> {
    let f = |k: usize| {
        let mut b = [0u8; 8];
        b.copy_from_slice(&map[at + 8 * k..at + 8 * k + 8]);
        f64::from_le_bytes(b)
    };
    Vector3::new(f(0), f(1), f(2))
}

fn put3(map: &mut [u8], at: usize, v: &Vector3<f64>) {
    for (k, c) in v.iter().enumerate() {
        map[at + 8 * k..at + 8 * k + 8].copy_from_slice(&c.to_le_bytes());
    }
}

impl FaceNormals {
    /// Walks the whole body once: vertices to the scratch file, then every face into the
    /// sums. Checks face indices on the way.
    pub(super) fn compute(
        path: &Path,
        header: &Header,
        layout: &VertexLayout,
        scratch_dir: &Option<PathBuf>,
    ) -> Result<FaceNormals> {
        let dir = scratch_dir.clone().unwrap_or_else(std::env::temp_dir);
        let file = tempfile::tempfile_in(&dir)
            .map_err(|e| Error::io(&dir, "cannot create a scratch file in", e))?;
        let scratch_err = |e| Error::io(&dir, "cannot write the normal scratch file in", e);
        let mut body = Body::new(path, header)?;
        for el in &header.elements[..header.vertex] {
            body.skip_element(el)?;
        }

        // Positions, streamed in chunks.
        let vertex_el = &header.elements[header.vertex];
        let mut w = BufWriter::with_capacity(1 << 20, &file);
        let (mut chunk, mut bytes) = (PointChunk::default(), Vec::new());
        let mut done = 0u64;
        while done < vertex_el.count {
            let n = (vertex_el.count - done).min(1 << 16) as usize;
            chunk.clear();
            let got = body.vertices(vertex_el, layout, n, &mut bytes, &mut chunk)?;
            for i in 0..got {
                for c in [chunk.x[i], chunk.y[i], chunk.z[i]] {
                    w.write_all(&c.to_le_bytes()).map_err(scratch_err)?;
                }
            }
            done += got as u64;
            if got < n {
                return Err(truncated(path, vertex_el, done));
            }
        }
        w.flush().map_err(scratch_err)?;
        drop(w);
        let region = usize::try_from(done)
            .ok()
            .and_then(|v| v.checked_mul(SLOT))
            .ok_or_else(|| Error::Usage(format!("{done} vertices do not fit in memory maps")))?;
        file.set_len(2 * region as u64).map_err(scratch_err)?;
        // SAFETY: the file is an unlinked temporary that only this process can reach, so no
        // one else can truncate or change it while mapped.
        let mut map = unsafe { memmap2::MmapMut::map_mut(&file) }
            .map_err(|e| Error::io(&dir, "cannot map the normal scratch file in", e))?;

        for el in &header.elements[header.vertex + 1..] {
            if el.name != "face" {
                body.skip_element(el)?;
                continue;
            }
            body.walk_element(el, el.index_list(), |face, items| {
                check_face(path, face, items, done)?;
                if items.len() < 3 {
                    return Ok(());
                }
                let p = |i: u64| get3(&map, i as usize * SLOT);
                // Fan triangulation relative to the first corner: exact area vector for
                // planar polygons, and no cancellation for coordinates far from the origin.
                let p0 = p(items[0]);
                let mut area = Vector3::zeros();
                for w in items[1..].windows(2) {
                    area += 0.5 * (p(w[0]) - p0).cross(&(p(w[1]) - p0));
                }
                for &i in items {
                    let at = region + i as usize * SLOT;
                    let sum = get3(&map, at) + area;
                    put3(&mut map, at, &sum);
                }
                Ok(())
            })?;
        }
        Ok(FaceNormals {
            map,
            vertices: done,
        })
    }

    /// Appends the unit normals of vertices `first .. first + n` to `out`. A vertex that no
    /// face with area touches gets the zero vector.
    pub(super) fn fill(&self, first: u64, n: usize, out: &mut PointChunk) {
        let region = self.vertices as usize * SLOT;
        for i in first as usize..first as usize + n {
            let s = get3(&self.map, region + i * SLOT);
            let len = s.norm();
            let k = if len > 0.0 { 1.0 / len } else { 0.0 };
            out.nx.push((s.x * k) as f32);
            out.ny.push((s.y * k) as f32);
            out.nz.push((s.z * k) as f32);
        }
    }
}
