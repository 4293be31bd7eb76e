//! Point clouds with normals: the Fibonacci lattice mapped onto a [`Surface`].

use crate::geometry::{fibonacci_point, Rotation};
use crate::ply::{normal_properties, xyz_properties, Element, Encoding, PlyWriter};
use crate::rng::Rng;
use crate::surface::{BumpySphere, Surface};
use std::io::{self, Write};

/// What to sample and how to write it.
#[derive(Clone, Debug)]
pub struct Cloud {
    /// Shown in the PLY comment, e.g. `sphere`.
    pub kind: &'static str,
    pub surface: Surface,
    /// Applied to the lattice directions before they are mapped onto the surface.
    pub rotation: Rotation,
    pub points: u64,
    pub seed: u64,
}

impl Cloud {
    /// The unit sphere. The lattice is rotated by a random rotation drawn from `seed`, so
    /// different seeds give different sample positions; seed 0 keeps the canonical lattice
    /// (poles on ±z).
    pub fn sphere(points: u64, seed: u64) -> Self {
        let rotation = match seed {
            0 => Rotation::IDENTITY,
            s => Rotation::random(&mut Rng::new(s)),
        };
        Cloud {
            kind: "sphere",
            surface: Surface::Sphere,
            rotation,
            points,
            seed,
        }
    }

    /// The bumpy sphere of [`BumpySphere::from_seed`] over the canonical lattice.
    pub fn bumpy(points: u64, seed: u64) -> Self {
        Cloud {
            kind: "bumpy-sphere",
            surface: Surface::Bumpy(BumpySphere::from_seed(seed)),
            rotation: Rotation::IDENTITY,
            points,
            seed,
        }
    }

    /// Streams the cloud as PLY: `x y z nx ny nz`, all float, one vertex per lattice point.
    pub fn write<W: Write>(&self, out: W, encoding: Encoding) -> io::Result<W> {
        let mut properties = xyz_properties();
        properties.extend(normal_properties());
        let vertex = Element {
            name: "vertex",
            count: self.points,
            properties,
        };
        let comment = format!(
            "made by datasets-tools {}: {}, {} points, seed {}",
            env!("CARGO_PKG_VERSION"),
            self.kind,
            self.points,
            self.seed
        );
        let mut ply = PlyWriter::new(out, encoding, &[comment], &[vertex])?;
        for i in 0..self.points {
            let u = self.rotation.apply(fibonacci_point(i, self.points));
            let (p, n) = self.surface.point_and_normal(u);
            ply.f32x3(p.to_f32())?;
            ply.f32x3(n.to_f32())?;
            ply.end_row()?;
        }
        ply.finish()
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// The body of a little-endian cloud as rows of six f32.
    pub(crate) fn rows(bytes: &[u8]) -> Vec<[f32; 6]> {
        let end = b"end_header\n";
        let start = bytes.windows(end.len()).position(|w| w == end).unwrap() + end.len();
        bytes[start..]
            .chunks_exact(24)
            .map(|r| {
                std::array::from_fn(|k| f32::from_le_bytes(r[4 * k..4 * k + 4].try_into().unwrap()))
            })
            .collect()
    }

    #[test]
    fn sphere_points_and_normals_are_unit_and_outward() {
        for seed in [0, 1] {
            let bytes = Cloud::sphere(500, seed)
                .write(Vec::new(), Encoding::BinaryLittleEndian)
                .unwrap();
            let rows = rows(&bytes);
            assert_eq!(rows.len(), 500);
            for r in rows {
                let (p, n) = ([r[0], r[1], r[2]], [r[3], r[4], r[5]]);
                let len = |v: [f32; 3]| (v.iter().map(|c| (*c as f64).powi(2)).sum::<f64>()).sqrt();
                assert!((len(p) - 1.0).abs() < 1e-6 && (len(n) - 1.0).abs() < 1e-6);
                let dot: f32 = (0..3).map(|k| p[k] * n[k]).sum();
                assert!(dot > 0.99);
            }
        }
    }

    #[test]
    fn seeds_rotate_the_sphere_lattice() {
        let a = Cloud::sphere(50, 0)
            .write(Vec::new(), Encoding::BinaryLittleEndian)
            .unwrap();
        let b = Cloud::sphere(50, 2)
            .write(Vec::new(), Encoding::BinaryLittleEndian)
            .unwrap();
        assert_ne!(rows(&a), rows(&b));
        // Canonical lattice: the first point sits just below the north pole.
        assert!(rows(&a)[0][2] > 0.95);
    }

    #[test]
    fn same_seed_same_bytes() {
        for encoding in [Encoding::Ascii, Encoding::BinaryBigEndian] {
            let a = Cloud::bumpy(300, 4).write(Vec::new(), encoding).unwrap();
            let b = Cloud::bumpy(300, 4).write(Vec::new(), encoding).unwrap();
            assert_eq!(a, b);
            let c = Cloud::bumpy(300, 5).write(Vec::new(), encoding).unwrap();
            assert_ne!(a, c);
        }
    }

    #[test]
    fn ascii_values_equal_binary_values() {
        let cloud = Cloud::bumpy(100, 1);
        let bin = rows(
            &cloud
                .write(Vec::new(), Encoding::BinaryLittleEndian)
                .unwrap(),
        );
        let text = String::from_utf8(cloud.write(Vec::new(), Encoding::Ascii).unwrap()).unwrap();
        let body = text.split("end_header\n").nth(1).unwrap();
        let parsed: Vec<Vec<f32>> = body
            .lines()
            .map(|l| l.split(' ').map(|t| t.parse().unwrap()).collect())
            .collect();
        assert_eq!(parsed.len(), bin.len());
        for (p, b) in parsed.iter().zip(&bin) {
            assert_eq!(p.as_slice(), b.as_slice());
        }
    }
}
