//! The streaming PLY reader: vertices in chunks, face normals filled in when computed, and
//! the elements after the vertices read through to the end.

use super::body::{check_face, truncated, Body};
use super::header::{Header, VertexLayout};
use super::normals::FaceNormals;
use crate::error::Result;
use crate::points::PointChunk;
use std::path::PathBuf;

/// Where a PLY stream's normals come from.
pub(super) enum Normals {
    /// None, or stored in the vertex element.
    Stored,
    /// To be computed from the faces on the first read.
    Pending(Option<PathBuf>),
    Computed(FaceNormals),
}

/// The streaming PLY reader.
pub(crate) struct PlyStream {
    pub(super) path: PathBuf,
    pub(super) header: Header,
    pub(super) layout: VertexLayout,
    pub(super) body: Option<Body>,
    pub(super) normals: Normals,
    pub(super) next: u64,
    pub(super) scratch: Vec<u8>,
    pub(super) finished: bool,
}

impl PlyStream {
    /// Reads up to `max` vertices into `out`; returns how many, 0 at the end.
    pub(crate) fn read_chunk(&mut self, max: usize, out: &mut PointChunk) -> Result<usize> {
        if self.finished {
            return Ok(0);
        }
        if let Normals::Pending(dir) = &self.normals {
            let computed = FaceNormals::compute(&self.path, &self.header, &self.layout, dir)?;
            self.normals = Normals::Computed(computed);
        }
        let body = match &mut self.body {
            Some(b) => b,
            None => {
                let mut b = Body::new(&self.path, &self.header)?;
                for el in &self.header.elements[..self.header.vertex] {
                    b.skip_element(el)?;
                }
                self.body.insert(b)
            }
        };
        let el = &self.header.elements[self.header.vertex];
        if self.next >= el.count {
            self.finish()?;
            return Ok(0);
        }
        let n = (max as u64).min(el.count - self.next) as usize;
        let got = body.vertices(el, &self.layout, n, &mut self.scratch, out)?;
        if let Normals::Computed(normals) = &self.normals {
            normals.fill(self.next, got, out);
        }
        self.next += got as u64;
        if got < n {
            return Err(truncated(&self.path, el, self.next));
        }
        Ok(got)
    }

    /// Reads the elements after the vertices to the end, checking face indices, unless the
    /// face-normal pass already did.
    fn finish(&mut self) -> Result<()> {
        self.finished = true;
        if matches!(self.normals, Normals::Computed(_)) {
            return Ok(());
        }
        let Some(body) = self.body.as_mut() else {
            return Ok(());
        };
        let vertices = self.header.elements[self.header.vertex].count;
        for el in &self.header.elements[self.header.vertex + 1..] {
            if el.name == "face" {
                let path = &self.path;
                body.walk_element(el, el.index_list(), |i, items| {
                    check_face(path, i, items, vertices)
                })?;
            } else {
                body.skip_element(el)?;
            }
        }
        Ok(())
    }
}
