//! Small 3D vector algebra, the Fibonacci lattice and random rotations.

use crate::rng::Rng;
use std::f64::consts::TAU;
use std::ops::{Add, Mul, Neg, Sub};

/// A point or direction in 3D, in f64 so that the f32 we write is rounded once, at the end.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Vec3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

impl Vec3 {
    pub const fn new(x: f64, y: f64, z: f64) -> Self {
        Vec3 { x, y, z }
    }

    pub fn dot(self, o: Vec3) -> f64 {
        self.x * o.x + self.y * o.y + self.z * o.z
    }

    pub fn cross(self, o: Vec3) -> Vec3 {
        Vec3::new(
            self.y * o.z - self.z * o.y,
            self.z * o.x - self.x * o.z,
            self.x * o.y - self.y * o.x,
        )
    }

    pub fn norm(self) -> f64 {
        self.dot(self).sqrt()
    }

    /// The unit vector along `self`; callers never pass the zero vector.
    pub fn normalized(self) -> Vec3 {
        self * (1.0 / self.norm())
    }

    /// The components rounded to f32, as written to PLY files.
    pub fn to_f32(self) -> [f32; 3] {
        [self.x as f32, self.y as f32, self.z as f32]
    }
}

impl Add for Vec3 {
    type Output = Vec3;
    fn add(self, o: Vec3) -> Vec3 {
        Vec3::new(self.x + o.x, self.y + o.y, self.z + o.z)
    }
}

impl Sub for Vec3 {
    type Output = Vec3;
    fn sub(self, o: Vec3) -> Vec3 {
        Vec3::new(self.x - o.x, self.y - o.y, self.z - o.z)
    }
}

impl Mul<f64> for Vec3 {
    type Output = Vec3;
    fn mul(self, s: f64) -> Vec3 {
        Vec3::new(self.x * s, self.y * s, self.z * s)
    }
}

impl Neg for Vec3 {
    type Output = Vec3;
    fn neg(self) -> Vec3 {
        Vec3::new(-self.x, -self.y, -self.z)
    }
}

/// The golden angle π(3 − √5): successive lattice points turn by it, which spreads them evenly.
const GOLDEN_ANGLE: f64 = 2.399_963_229_728_653;

/// Point `i` of the `n`-point Fibonacci lattice on the unit sphere.
///
/// Heights are the midpoints of `n` equal bands, z = 1 − (2i + 1)/n, so every point covers the
/// same area (Archimedes); longitudes advance by the golden angle, so no two points line up.
pub fn fibonacci_point(i: u64, n: u64) -> Vec3 {
    let z = 1.0 - (2 * i + 1) as f64 / n as f64;
    let r = (1.0 - z * z).max(0.0).sqrt();
    let phi = (i as f64 * GOLDEN_ANGLE) % TAU;
    Vec3::new(r * phi.cos(), r * phi.sin(), z)
}

/// A uniformly random unit vector.
pub fn random_direction(rng: &mut Rng) -> Vec3 {
    let z = rng.uniform(-1.0, 1.0);
    let phi = rng.uniform(0.0, TAU);
    let r = (1.0 - z * z).max(0.0).sqrt();
    Vec3::new(r * phi.cos(), r * phi.sin(), z)
}

/// A rotation matrix, applied as `m · v`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rotation([[f64; 3]; 3]);

impl Rotation {
    pub const IDENTITY: Rotation = Rotation([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]);

    /// A uniformly random rotation (Shoemake's unit quaternion from three uniforms).
    pub fn random(rng: &mut Rng) -> Rotation {
        let (u1, u2, u3) = (rng.next_f64(), rng.next_f64(), rng.next_f64());
        let (a, b) = ((1.0 - u1).sqrt(), u1.sqrt());
        let (x, y) = (a * (TAU * u2).sin(), a * (TAU * u2).cos());
        let (z, w) = (b * (TAU * u3).sin(), b * (TAU * u3).cos());
        Rotation([
            [
                1.0 - 2.0 * (y * y + z * z),
                2.0 * (x * y - z * w),
                2.0 * (x * z + y * w),
            ],
            [
                2.0 * (x * y + z * w),
                1.0 - 2.0 * (x * x + z * z),
                2.0 * (y * z - x * w),
            ],
            [
                2.0 * (x * z - y * w),
                2.0 * (y * z + x * w),
                1.0 - 2.0 * (x * x + y * y),
            ],
        ])
    }

    pub fn apply(&self, v: Vec3) -> Vec3 {
        let m = &self.0;
        Vec3::new(
            m[0][0] * v.x + m[0][1] * v.y + m[0][2] * v.z,
            m[1][0] * v.x + m[1][1] * v.y + m[1][2] * v.z,
            m[2][0] * v.x + m[2][1] * v.y + m[2][2] * v.z,
        )
    }
}

/// The unit vector at polar angle `theta` from +z and longitude `phi` from +x towards +y.
pub fn spherical(theta: f64, phi: f64) -> Vec3 {
    let s = theta.sin();
    Vec3::new(s * phi.cos(), s * phi.sin(), theta.cos())
}

/// Angle between two unit vectors, accurate near 0 and π (unlike `acos` of the dot product).
pub fn angle_between(a: Vec3, b: Vec3) -> f64 {
    a.cross(b).norm().atan2(a.dot(b))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn fibonacci_points_are_unit_and_spread() {
        let n = 5500;
        let mut centroid = Vec3::new(0.0, 0.0, 0.0);
        for i in 0..n {
            let p = fibonacci_point(i, n);
            assert!((p.norm() - 1.0).abs() < 1e-12);
            centroid = centroid + p;
        }
        // An even lattice is balanced: its centroid is (almost) the centre.
        assert!(centroid.norm() / (n as f64) < 1e-3);
    }

    #[test]
    fn random_rotation_is_orthonormal() {
        let r = Rotation::random(&mut Rng::new(5));
        let (ex, ey) = (Vec3::new(1.0, 0.0, 0.0), Vec3::new(0.0, 1.0, 0.0));
        let (a, b) = (r.apply(ex), r.apply(ey));
        assert!((a.norm() - 1.0).abs() < 1e-12 && (b.norm() - 1.0).abs() < 1e-12);
        assert!(a.dot(b).abs() < 1e-12);
        // Proper rotation: right-handed frames stay right-handed.
        let c = r.apply(Vec3::new(0.0, 0.0, 1.0));
        assert!((a.cross(b).dot(c) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn angle_between_is_stable() {
        let a = Vec3::new(0.0, 0.0, 1.0);
        assert!(angle_between(a, a).abs() < 1e-15);
        assert!((angle_between(a, -a) - PI).abs() < 1e-15);
        assert!((angle_between(a, spherical(0.3, 1.0)) - 0.3).abs() < 1e-12);
    }
}
