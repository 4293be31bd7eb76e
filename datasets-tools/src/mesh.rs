//! UV-sphere meshes without normals, so that readers must derive normals from the faces.
//!
//! Vertices: the north pole, `rings` latitude rings of about `2·rings` vertices each (top to
//! bottom, longitudes counter-clockwise seen from +z), then the south pole. Faces are wound
//! counter-clockwise seen from outside, so (b − a) × (c − a) points outward.

use crate::geometry::{spherical, Vec3};
use crate::ply::{xyz_properties, Element, Encoding, PlyWriter, Property, ScalarType};
use crate::surface::Surface;
use std::f64::consts::{PI, TAU};
use std::io::{self, Write};

/// The smallest mesh: two rings of four vertices plus the poles.
pub const MIN_VERTICES: u64 = 10;

/// Largest vertex count asked for: half the `int` index range, leaving room for rounding.
pub const MAX_VERTICES: u64 = 1 << 30;

/// A latitude/longitude grid on a [`Surface`].
#[derive(Clone, Debug)]
pub struct UvSphere {
    /// Shown in the PLY comment.
    pub kind: &'static str,
    pub surface: Surface,
    /// Latitude rings between the poles (at least 2).
    rings: u32,
    /// Vertices per ring (at least 4).
    longitudes: u32,
    /// Body faces as quads (caps stay triangles) instead of two triangles each.
    pub quads: bool,
    pub seed: u64,
}

impl UvSphere {
    /// The grid whose vertex count rings·longitudes + 2 is closest to `vertices`, with about
    /// twice as many longitudes as rings so that cells are nearly square at the equator.
    pub fn new(
        kind: &'static str,
        surface: Surface,
        vertices: u64,
        quads: bool,
        seed: u64,
    ) -> Self {
        let body = (vertices.max(MIN_VERTICES) - 2) as f64;
        let rings = ((body / 2.0).sqrt().round() as u32).max(2);
        let longitudes = ((body / f64::from(rings)).round() as u32).max(4);
        UvSphere {
            kind,
            surface,
            rings,
            longitudes,
            quads,
            seed,
        }
    }

    pub fn vertex_count(&self) -> u64 {
        u64::from(self.rings) * u64::from(self.longitudes) + 2
    }

    pub fn face_count(&self) -> u64 {
        let lon = u64::from(self.longitudes);
        let bands = u64::from(self.rings - 1);
        let per_cell = if self.quads { 1 } else { 2 };
        2 * lon + per_cell * lon * bands
    }

    /// Vertex `j` of ring `r` (both from 0); longitudes wrap around.
    fn ring_index(&self, r: u32, j: u32) -> i32 {
        let lon = self.longitudes;
        // No overflow: clap keeps --points ≤ MAX_VERTICES = 2^30, far below 2^31.
        (1 + r * lon + j % lon) as i32
    }

    /// The unit direction of ring `r`, longitude `j`.
    fn direction(&self, r: u32, j: u32) -> Vec3 {
        let theta = PI * f64::from(r + 1) / f64::from(self.rings + 1);
        let phi = TAU * f64::from(j) / f64::from(self.longitudes);
        spherical(theta, phi)
    }

    /// Streams the mesh: `element vertex` (x y z float) then `element face`
    /// (`property list uchar int vertex_indices`).
    pub fn write<W: Write>(&self, out: W, encoding: Encoding) -> io::Result<W> {
        let elements = [
            Element {
                name: "vertex",
                count: self.vertex_count(),
                properties: xyz_properties(),
            },
            Element {
                name: "face",
                count: self.face_count(),
                properties: vec![Property::List(
                    ScalarType::Uchar,
                    ScalarType::Int,
                    "vertex_indices",
                )],
            },
        ];
        let comment = format!(
            "made by datasets-tools {}: mesh {}, {} vertices, {}, seed {}",
            env!("CARGO_PKG_VERSION"),
            self.kind,
            self.vertex_count(),
            if self.quads { "quads" } else { "triangles" },
            self.seed
        );
        let mut ply = PlyWriter::new(out, encoding, &[comment], &elements)?;
        self.write_vertices(&mut ply)?;
        self.write_faces(&mut ply)?;
        ply.finish()
    }

    fn write_vertices<W: Write>(&self, ply: &mut PlyWriter<W>) -> io::Result<()> {
        let mut vertex = |u: Vec3| -> io::Result<()> {
            ply.f32x3(self.surface.point_and_normal(u).0.to_f32())?;
            ply.end_row()
        };
        vertex(Vec3::new(0.0, 0.0, 1.0))?;
        for r in 0..self.rings {
            for j in 0..self.longitudes {
                vertex(self.direction(r, j))?;
            }
        }
        vertex(Vec3::new(0.0, 0.0, -1.0))
    }

    fn write_faces<W: Write>(&self, ply: &mut PlyWriter<W>) -> io::Result<()> {
        let mut face = |corners: &[i32]| -> io::Result<()> {
            ply.index_list(corners)?;
            ply.end_row()
        };
        let north = 0;
        let south = (self.vertex_count() - 1) as i32;
        let last = self.rings - 1;
        for j in 0..self.longitudes {
            face(&[north, self.ring_index(0, j), self.ring_index(0, j + 1)])?;
        }
        for r in 0..last {
            for j in 0..self.longitudes {
                // Down the meridian, then east: θ̂ × φ̂ = r̂, outward.
                let a = self.ring_index(r, j);
                let b = self.ring_index(r + 1, j);
                let c = self.ring_index(r + 1, j + 1);
                let d = self.ring_index(r, j + 1);
                if self.quads {
                    face(&[a, b, c, d])?;
                } else {
                    face(&[a, b, c])?;
                    face(&[a, c, d])?;
                }
            }
        }
        for j in 0..self.longitudes {
            face(&[
                south,
                self.ring_index(last, j + 1),
                self.ring_index(last, j),
            ])?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::surface::BumpySphere;

    /// Parses an ascii mesh into vertices and faces.
    fn parse(text: &str) -> (Vec<Vec3>, Vec<Vec<usize>>) {
        let mut lines = text.split("end_header\n").nth(1).unwrap().lines();
        let count = |key: &str| -> usize {
            let line = text.lines().find(|l| l.starts_with(key)).unwrap();
            line.rsplit(' ').next().unwrap().parse().unwrap()
        };
        let (nv, nf) = (count("element vertex"), count("element face"));
        let vertices = (&mut lines)
            .take(nv)
            .map(|l| {
                let c: Vec<f64> = l.split(' ').map(|t| t.parse().unwrap()).collect();
                Vec3::new(c[0], c[1], c[2])
            })
            .collect();
        let faces: Vec<Vec<usize>> = lines
            .map(|l| l.split(' ').skip(1).map(|t| t.parse().unwrap()).collect())
            .collect();
        assert_eq!(faces.len(), nf);
        (vertices, faces)
    }

    fn check_closed_and_outward(mesh: &UvSphere) {
        let bytes = mesh.write(Vec::new(), Encoding::Ascii).unwrap();
        let (v, faces) = parse(std::str::from_utf8(&bytes).unwrap());
        assert_eq!(v.len() as u64, mesh.vertex_count());
        let mut edges = std::collections::HashMap::new();
        for f in &faces {
            assert!(f.len() == 3 || (mesh.quads && f.len() == 4));
            // Area-weighted normal of the polygon (fan from the first corner).
            let mut n = Vec3::new(0.0, 0.0, 0.0);
            for k in 1..f.len() - 1 {
                n = n + (v[f[k]] - v[f[0]]).cross(v[f[k + 1]] - v[f[0]]);
            }
            let centroid = f.iter().fold(Vec3::new(0.0, 0.0, 0.0), |s, &i| s + v[i]);
            assert!(n.dot(centroid) > 0.0, "face {f:?} points inward");
            for k in 0..f.len() {
                *edges.entry((f[k], f[(k + 1) % f.len()])).or_insert(0) += 1;
            }
        }
        // Closed and consistently oriented: each directed edge once, its reverse once.
        for (&(a, b), &n) in &edges {
            assert_eq!(n, 1);
            assert_eq!(edges.get(&(b, a)), Some(&1));
        }
    }

    #[test]
    fn vertex_count_is_close_to_request() {
        let m = UvSphere::new("sphere", Surface::Sphere, 5500, false, 1);
        assert!((m.vertex_count() as i64 - 5500).abs() < 60);
        assert_eq!(
            UvSphere::new("sphere", Surface::Sphere, 1, false, 1).vertex_count(),
            10
        );
    }

    #[test]
    fn sphere_meshes_are_closed_and_outward() {
        for quads in [false, true] {
            check_closed_and_outward(&UvSphere::new("sphere", Surface::Sphere, 300, quads, 1));
            let bumpy = Surface::Bumpy(BumpySphere::from_seed(3));
            check_closed_and_outward(&UvSphere::new("bumpy", bumpy, 300, quads, 3));
        }
    }

    #[test]
    fn quads_have_four_corners_in_binary() {
        let m = UvSphere::new("sphere", Surface::Sphere, 10, true, 1);
        let bytes = m.write(Vec::new(), Encoding::BinaryLittleEndian).unwrap();
        let end = b"end_header\n";
        let start = bytes.windows(end.len()).position(|w| w == end).unwrap() + end.len();
        // 10 vertices × 12 B, then 8 cap triangles (13 B) and 4 quads (17 B).
        assert_eq!(m.face_count(), 12);
        assert_eq!(bytes.len() - start, 10 * 12 + 8 * 13 + 4 * 17);
    }
}
