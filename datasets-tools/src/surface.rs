//! Closed test surfaces given as radial graphs over the unit sphere: p(u) = r(u)·u.
//!
//! The unit sphere has the same patch everywhere; the bumpy sphere adds Gaussian bumps so that
//! patches differ (caps, skirts, saddles between bumps), which a learned dictionary must
//! tell apart.

use crate::geometry::{angle_between, random_direction, Vec3};
use crate::rng::Rng;

/// How many bumps [`BumpySphere::from_seed`] places.
pub const BUMP_COUNT: usize = 16;
/// Range of bump heights, in units of the sphere's radius.
pub const BUMP_AMPLITUDE: (f64, f64) = (0.10, 0.15);
/// Range of bump angular widths (standard deviation, radians).
pub const BUMP_WIDTH: (f64, f64) = (0.20, 0.30);

/// One Gaussian bump: height `amplitude`·exp(−θ²/(2·`width`²)) at angle θ from `direction`.
#[derive(Clone, Copy, Debug)]
pub struct Bump {
    pub direction: Vec3,
    pub amplitude: f64,
    pub width: f64,
}

/// The unit sphere displaced along its normal by a sum of Gaussian bumps:
///
/// r(u) = 1 + Σₖ aₖ · exp(−θₖ(u)² / (2·wₖ²)),   θₖ(u) = angle between u and dₖ,
///
/// with [`BUMP_COUNT`] bumps whose directions dₖ are uniform on the sphere and whose heights
/// aₖ and widths wₖ are uniform in [`BUMP_AMPLITUDE`] and [`BUMP_WIDTH`], all drawn from the
/// seed in that order (direction, amplitude, width per bump).
#[derive(Clone, Debug)]
pub struct BumpySphere {
    bumps: Vec<Bump>,
}

impl BumpySphere {
    pub fn from_seed(seed: u64) -> Self {
        let mut rng = Rng::new(seed);
        let bumps = (0..BUMP_COUNT)
            .map(|_| Bump {
                direction: random_direction(&mut rng),
                amplitude: rng.uniform(BUMP_AMPLITUDE.0, BUMP_AMPLITUDE.1),
                width: rng.uniform(BUMP_WIDTH.0, BUMP_WIDTH.1),
            })
            .collect();
        BumpySphere { bumps }
    }

    /// r(u) and its surface gradient ∇r(u) on the unit sphere (a tangent vector at u).
    ///
    /// For one bump f(θ) = a·exp(−θ²/2w²), df/dθ = −θ/w²·f, and θ decreases fastest towards
    /// d along t = d − (u·d)u, with |∇θ| = 1, so ∇f = f·θ/w² · t/|t|.
    pub fn radius_and_gradient(&self, u: Vec3) -> (f64, Vec3) {
        let mut r = 1.0;
        let mut grad = Vec3::new(0.0, 0.0, 0.0);
        for b in &self.bumps {
            let theta = angle_between(u, b.direction);
            let f = b.amplitude * (-theta * theta / (2.0 * b.width * b.width)).exp();
            r += f;
            let t = b.direction - u * u.dot(b.direction);
            let s = t.norm();
            // At θ = 0 the gradient vanishes (t = 0); at θ = π it does too, as f ≈ 1e-24 there.
            if s > 0.0 {
                grad = grad + t * (f * theta / (b.width * b.width * s));
            }
        }
        (r, grad)
    }
}

/// A closed surface, sampled by unit direction.
#[derive(Clone, Debug)]
pub enum Surface {
    Sphere,
    Bumpy(BumpySphere),
}

impl Surface {
    /// The surface point along unit direction `u` and its outward unit normal.
    ///
    /// For p(u) = r(u)·u the implicit form |x| − r(x/|x|) = 0 has gradient u − ∇r/r at the
    /// surface, which is outward (its dot with u is 1) and only needs normalising.
    pub fn point_and_normal(&self, u: Vec3) -> (Vec3, Vec3) {
        match self {
            Surface::Sphere => (u, u),
            Surface::Bumpy(b) => {
                let (r, grad) = b.radius_and_gradient(u);
                (u * r, (u - grad * (1.0 / r)).normalized())
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{fibonacci_point, spherical};

    /// The normal from the analytic gradient must match the cross product of finite
    /// differences of the parameterisation p(θ, φ) = r(u(θ, φ))·u(θ, φ).
    #[test]
    fn bumpy_normals_match_finite_differences() {
        let surface = Surface::Bumpy(BumpySphere::from_seed(1));
        let h = 1e-6;
        for i in 0..200 {
            let theta = 0.1 + 2.9 * (i as f64 / 200.0);
            let phi = i as f64 * 0.7;
            let p = |t: f64, f: f64| surface.point_and_normal(spherical(t, f)).0;
            let dt = (p(theta + h, phi) - p(theta - h, phi)) * (0.5 / h);
            let dp = (p(theta, phi + h) - p(theta, phi - h)) * (0.5 / h);
            let fd = dt.cross(dp).normalized();
            let (_, n) = surface.point_and_normal(spherical(theta, phi));
            assert!((n.norm() - 1.0).abs() < 1e-12);
            assert!((n - fd).norm() < 1e-5, "θ={theta} φ={phi}: {n:?} vs {fd:?}");
        }
    }

    #[test]
    fn bumps_are_in_documented_range_and_outward() {
        let b = BumpySphere::from_seed(9);
        assert_eq!(b.bumps.len(), BUMP_COUNT);
        let surface = Surface::Bumpy(b.clone());
        let mut max_r: f64 = 0.0;
        for i in 0..2000 {
            let u = fibonacci_point(i, 2000);
            let (r, _) = b.radius_and_gradient(u);
            max_r = max_r.max(r);
            let (p, n) = surface.point_and_normal(u);
            assert!(r >= 1.0 && n.dot(p) > 0.0);
        }
        assert!(
            max_r > 1.0 + BUMP_AMPLITUDE.0 * 0.9,
            "bumps too flat: {max_r}"
        );
    }
}
