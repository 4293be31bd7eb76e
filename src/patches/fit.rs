//! Gaussian RBF height fields (paper §II.B): a patch's heights h(u, v) above its tangent
//! plane are fitted by `Σ c_ij φ(‖(u, v) − x_ij‖)` over a G×G grid of centres `x_ij` spanning
//! `[−R, R]²`, and the G² coefficients are the patch's signal ("we use the resulting
//! coefficients as discrete representations").
//!
//! `φ(r) = exp(−(r/W)²)`, truncated to zero beyond `r > 2W` (where φ < 0.02), so a point
//! touches at most (4W/Δ + 1)² centres (25 at the default `W = Δ`, the grid spacing) and the
//! normal matrix `ΦᵀΦ + μT + λI` (T the thin-plate prior, see [`Fitter`]) is banded: two
//! centres that touch one point are at most 4W apart, so in row-major centre order its
//! half-bandwidth is `2s·(G + 1)` with `s = ⌈2W/Δ⌉`. It is solved by a banded Cholesky
//! factorisation in `O(G²·b²)` instead of the dense `O(G⁶)`.

use super::basis::{Banded, Basis};
use super::linalg::{
    combine_rows, factor_banded, phi_times, solve_banded, solve_dense_spd, substitute_banded,
};
use std::collections::HashMap;
use std::sync::{Arc, Mutex};

/// Supports of at most this many points are fitted in the data space (Woodbury, see
/// [`Fitter`]); larger ones by the banded Cholesky factorisation of the G² system. The two
/// cost about the same near 140 points at G = 16 (≈ 3.3k·N + 13N² + N³/6 multiply-adds
/// against ≈ 0.6M); below it the data space wins by up to ten times (N ≈ 30, a 1 m patch
/// of a 10 pts/m² scan).
pub const WOODBURY_MAX_POINTS: usize = 96;

/// The data-space solve is used up to this many centres (G = 16): each prior inverse is
/// G⁴ doubles (512 KiB at G = 16, 8 MiB at G = 32) and costs G² banded solves to make.
pub const WOODBURY_MAX_CENTRES: usize = 256;

/// Bytes the prior inverses of one run may take: one per support size up to
/// [`WOODBURY_MAX_POINTS`] (μ = κN/π; κ and λ are fixed in a run), at most 48 MiB at
/// G = 16. The patch stage's memory check counts them.
pub fn inverse_cache_bytes(g: usize) -> u64 {
    let n = (g * g) as u64;
    if g * g <= WOODBURY_MAX_CENTRES {
        WOODBURY_MAX_POINTS as u64 * n * n * 8
    } else {
        0
    }
}

/// The fitted signal of one patch.
#[derive(Debug, Clone, PartialEq)]
pub struct Fit {
    /// G² coefficients, row-major: index `j·G + i` is the centre at `u = −R + iΔ`,
    /// `v = −R + jΔ`, in the input's height units.
    pub coeffs: Vec<f32>,
    /// Root-mean-square residual of the fitted surface at the support's points, in input
    /// units.
    pub rmse: f64,
    /// The fraction of centres with a point within W.
    pub coverage: f64,
}

/// What every fit of a run shares, computed once: the basis in units of R and its
/// thin-plate energy over the square the centres span.
#[derive(Debug)]
pub struct Prior {
    basis: Basis,
    thin_plate: Banded,
    /// `(μT + λI)⁻¹`, dense row-major, by the bits of (μ, λ): μ = κN/π takes one value
    /// per support size N, so a run needs only as many as it meets sizes up to
    /// [`WOODBURY_MAX_POINTS`]. Each is computed the same way whichever thread asks, so
    /// the cache changes no bit.
    inverses: Mutex<Inverses>,
}

/// Prior inverses by the bits of (μ, λ).
type Inverses = HashMap<(u64, u64), Arc<Vec<f64>>>;

impl Prior {
    /// For a `g`×`g` grid of width `w_over_r` = W/R.
    pub fn new(g: usize, w_over_r: f64) -> Prior {
        let basis = Basis::new(g, w_over_r);
        let thin_plate = basis.thin_plate();
        Prior {
            basis,
            thin_plate,
            inverses: Mutex::new(HashMap::new()),
        }
    }

    /// `(μT + λI)⁻¹` as G² rows (the matrix is symmetric, so row i is also column i):
    /// row i solves `(μT + λI)x = e_i` by the banded factorisation.
    fn inverse(&self, mu: f64, lambda: f64) -> Arc<Vec<f64>> {
        let key = (mu.to_bits(), lambda.to_bits());
        if let Some(v) = self.inverses.lock().ok().and_then(|m| m.get(&key).cloned()) {
            return v;
        }
        let t = &self.thin_plate;
        let (n, bw) = (t.n, t.band + 1);
        let mut a: Vec<f64> = t.a.iter().map(|&v| mu * v).collect();
        for k in 0..n {
            a[k * bw] += lambda;
        }
        factor_banded(&mut a, n, t.band);
        let mut inv = vec![0.0; n * n];
        let mut e = vec![0.0; n];
        for i in 0..n {
            e.fill(0.0);
            e[i] = 1.0;
            let x = substitute_banded(&a, &e, n, t.band);
            inv[i * n..(i + 1) * n].copy_from_slice(&x);
        }
        let inv = Arc::new(inv);
        if let Ok(mut m) = self.inverses.lock() {
            // One run meets at most WOODBURY_MAX_POINTS values of μ; another (κ, λ) on the
            // same prior starts afresh rather than outgrow the memory check.
            if m.len() >= WOODBURY_MAX_POINTS {
                m.clear();
            }
            m.insert(key, inv.clone());
        }
        inv
    }

    /// The basis.
    pub fn basis(&self) -> &Basis {
        &self.basis
    }
}

/// A reusable fitter for one (G, R, W, λ, κ).
///
/// The fit minimises, in units of R (u, v divided by R; heights kept in input units),
///
/// ```text
/// Σ_p (f(u_p, v_p) − h_p)²  +  μ·∫_[−1,1]² (f_uu² + 2f_uv² + f_vv²)  +  λ‖c‖²,   μ = κ·N/π,
/// ```
///
/// with N the support's points. The data term is N/π times the mean squared misfit per
/// unit of disc area, so κ weighs the thin-plate energy against that mean whatever N and
/// R: the rule is scale-free. The energy is taken over the whole square of centres, not
/// only the disc the signal is judged on: centres beyond the rim are constrained by a few
/// rim points at most, and with the energy counted only inside the disc they were free to
/// take up a rim point's noise as a spike (the spiky atoms of the signals issue). A plane
/// along the frame has zero heights, hence zero coefficients. λ is a small ridge for the
/// thin-plate energy's null space (the affine surfaces) where no point constrains it.
///
/// With B = μT + λI, the solution `(B + ΦᵀΦ)⁻¹Φᵀh` equals `B⁻¹Φᵀ(I + ΦB⁻¹Φᵀ)⁻¹h` (the
/// push-through identity). A support of N points has N rows in Φ, and for N up to
/// [`WOODBURY_MAX_POINTS`] that N×N system, with G = ΦB⁻¹ from the cached B⁻¹ of this μ,
/// is much cheaper than factorising the G² system, which the prior fills whatever N.
#[derive(Debug, Clone)]
pub struct Fitter {
    prior: Arc<Prior>,
    r: f64,
    lambda: f64,
    smoothness: f64,
    /// Banded normal matrix, row `i` holds `A[i][i..=i+band]`.
    a: Vec<f64>,
    rhs: Vec<f64>,
    covered: Vec<bool>,
    /// The data-space solve's Φ rows (centre, φ) and their starts, G = ΦB⁻¹ and I + GΦᵀ.
    rows: Vec<(usize, f64)>,
    starts: Vec<usize>,
    g: Vec<f64>,
    k: Vec<f64>,
    /// Supports up to this size take the data-space solve.
    woodbury_max: usize,
}

impl Fitter {
    /// A fitter for patches of radius `r` with ridge `lambda` and thin-plate weight
    /// `smoothness` (κ; 0: ridge only).
    pub fn new(prior: Arc<Prior>, r: f64, lambda: f64, smoothness: f64) -> Fitter {
        let n = prior.basis.len();
        Fitter {
            prior,
            r,
            lambda,
            smoothness,
            a: Vec::new(),
            rhs: Vec::new(),
            covered: vec![false; n],
            rows: Vec::new(),
            starts: Vec::new(),
            g: Vec::new(),
            k: Vec::new(),
            woodbury_max: if n <= WOODBURY_MAX_CENTRES {
                WOODBURY_MAX_POINTS
            } else {
                0
            },
        }
    }

    /// Calls `f(centre index, φ)` for every centre within 2W of `(u, v)` (input units).
    #[inline]
    fn each(&self, u: f64, v: f64, f: impl FnMut(usize, f64)) {
        self.prior.basis.each(u / self.r, v / self.r, f);
    }

    /// Fits heights `h` at tangent coordinates `uv` (input units).
    pub fn fit(&mut self, uv: &[[f64; 2]], h: &[f64]) -> Fit {
        let n = self.prior.basis.len();
        let b = &self.prior.basis;
        self.covered.fill(false);
        // Φ's rows (centre, φ) once: the solves and the residual below all need them, and
        // the exponentials are a sizeable part of a small support's fit. The coverage
        // comes from the same distances.
        self.rows.clear();
        self.starts.clear();
        for p in uv {
            self.starts.push(self.rows.len());
            let (rows, covered) = (&mut self.rows, &mut self.covered);
            b.each_within(p[0] / self.r, p[1] / self.r, |c, phi, near| {
                rows.push((c, phi));
                covered[c] |= near;
            });
        }
        self.starts.push(self.rows.len());
        let c = if self.smoothness > 0.0 {
            self.solve_smooth(uv, h)
        } else {
            self.solve_ridge(uv, h)
        };
        let mut sse = 0.0;
        for (w, &hv) in self.starts.windows(2).zip(h) {
            let mut f = 0.0;
            for &(ci, phi) in &self.rows[w[0]..w[1]] {
                f += c[ci] * phi;
            }
            sse += (f - hv) * (f - hv);
        }
        Fit {
            coeffs: c.iter().map(|&v| v as f32).collect(),
            rmse: if uv.is_empty() {
                0.0
            } else {
                (sse / uv.len() as f64).sqrt()
            },
            coverage: self.covered.iter().filter(|c| **c).count() as f64 / n as f64,
        }
    }

    /// `c = B⁻¹Φᵀ(I + ΦB⁻¹Φᵀ)⁻¹h`, B = μT + λI, for a support of N points.
    fn solve_data_space(&mut self, uv: &[[f64; 2]], h: &[f64]) -> Vec<f64> {
        let n = self.prior.basis.len();
        let np = uv.len();
        let mu = self.smoothness * np as f64 / std::f64::consts::PI;
        let binv = self.prior.inverse(mu, self.lambda);
        // G = ΦB⁻¹, N × G², over whatever the buffer held (phi_times writes every entry).
        if self.g.len() < np * n {
            self.g.resize(np * n, 0.0);
        }
        let g = &mut self.g[..np * n];
        phi_times(g, &self.rows, &self.starts, &binv, n);
        // K = I + GΦᵀ (symmetric; the lower triangle is filled, then factorised). Column q
        // is made four rows at a time: four independent sums share each (centre, φ) of q,
        // instead of one chain of dependent additions; each sum keeps its own order.
        self.k.clear();
        self.k.resize(np * np, 0.0);
        for q in 0..np {
            let rq = &self.rows[self.starts[q]..self.starts[q + 1]];
            let mut p = q;
            while p + 4 <= np {
                let mut s = [0.0; 4];
                s[0] = f64::from(u8::from(p == q));
                for &(c, phi) in rq {
                    for (t, st) in s.iter_mut().enumerate() {
                        *st += self.g[(p + t) * n + c] * phi;
                    }
                }
                for (t, st) in s.iter().enumerate() {
                    self.k[(p + t) * np + q] = *st;
                }
                p += 4;
            }
            for p in p..np {
                let mut s = f64::from(u8::from(p == q));
                for &(c, phi) in rq {
                    s += self.g[p * n + c] * phi;
                }
                self.k[p * np + q] = s;
            }
        }
        let w = solve_dense_spd(&mut self.k, h, np);
        // c = B⁻¹Φᵀw = Gᵀw.
        let mut c = vec![0.0; n];
        combine_rows(&mut c, &w, &self.g[..np * n]);
        c
    }

    /// `(ΦᵀΦ + μT + λI)c = Φᵀh` over all G² centres (the prior couples every centre).
    fn solve_smooth(&mut self, uv: &[[f64; 2]], h: &[f64]) -> Vec<f64> {
        if !uv.is_empty() && uv.len() <= self.woodbury_max {
            return self.solve_data_space(uv, h);
        }
        let t = &self.prior.thin_plate;
        let (n, band) = (t.n, t.band);
        let bw = band + 1;
        let mu = self.smoothness * uv.len() as f64 / std::f64::consts::PI;
        self.a.clear();
        self.a.extend(t.a.iter().map(|&v| mu * v));
        for k in 0..n {
            self.a[k * bw] += self.lambda;
        }
        self.rhs.clear();
        self.rhs.resize(n, 0.0);
        for (w, &hv) in self.starts.windows(2).zip(h) {
            let idx = &self.rows[w[0]..w[1]];
            for (x, &(ci, pi)) in idx.iter().enumerate() {
                self.rhs[ci] += pi * hv;
                for &(cj, pj) in &idx[x..] {
                    self.a[ci * bw + (cj - ci)] += pi * pj;
                }
            }
        }
        solve_banded(&mut self.a, &self.rhs, n, band)
    }

    /// `(ΦᵀΦ + λI)c = Φᵀh`. Only centres within 2W of some point enter the system: any
    /// other centre's row is `λ` on the diagonal with a zero right-hand side, so its
    /// coefficient is exactly 0. A sparse patch then solves a system of tens of unknowns
    /// instead of G².
    fn solve_ridge(&mut self, uv: &[[f64; 2]], h: &[f64]) -> Vec<f64> {
        let n = self.prior.basis.len();
        // Pass 1: which centres are touched, and by which point (first and last index).
        let mut touched = vec![false; n];
        let mut spans: Vec<(usize, usize)> = Vec::with_capacity(uv.len());
        for p in uv {
            let (mut lo, mut hi) = (usize::MAX, 0);
            self.each(p[0], p[1], |c, _| {
                touched[c] = true;
                lo = lo.min(c);
                hi = hi.max(c);
            });
            spans.push((lo, hi));
        }
        let mut pos = vec![usize::MAX; n];
        let mut m = 0;
        for c in 0..n {
            if touched[c] {
                pos[c] = m;
                m += 1;
            }
        }
        let band = spans
            .iter()
            .filter(|(lo, _)| *lo != usize::MAX)
            .map(|&(lo, hi)| pos[hi] - pos[lo])
            .max()
            .unwrap_or(0)
            .min(self.prior.basis.band());
        let bw = band + 1;
        self.a.clear();
        self.a.resize(m * bw, 0.0);
        self.rhs.clear();
        self.rhs.resize(m, 0.0);
        for k in 0..m {
            self.a[k * bw] = self.lambda;
        }
        // Pass 2: accumulate the compact banded normal equations.
        let mut idx: Vec<(usize, f64)> = Vec::with_capacity(64);
        for (p, &hv) in uv.iter().zip(h) {
            idx.clear();
            self.each(p[0], p[1], |c, phi| idx.push((pos[c], phi)));
            for (x, &(ci, pi)) in idx.iter().enumerate() {
                self.rhs[ci] += pi * hv;
                for &(cj, pj) in &idx[x..] {
                    // idx is ascending, so cj ≥ ci, and cj − ci ≤ band by construction.
                    self.a[ci * bw + (cj - ci)] += pi * pj;
                }
            }
        }
        let x = solve_banded(&mut self.a, &self.rhs, m, band);
        let mut c = vec![0.0f64; n];
        for k in 0..n {
            if pos[k] != usize::MAX {
                c[k] = x[pos[k]];
            }
        }
        c
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Solves `(a + ΦᵀΦ)x = Φᵀh` densely, with `f`'s truncated kernel: the reference the
    /// banded solves are checked against.
    fn dense_solve(
        f: &Fitter,
        uv: &[[f64; 2]],
        h: &[f64],
        mut a: nalgebra::DMatrix<f64>,
    ) -> nalgebra::DVector<f64> {
        let n = a.nrows();
        let mut b = nalgebra::DVector::<f64>::zeros(n);
        for (p, &hv) in uv.iter().zip(h) {
            let mut row = vec![0.0; n];
            f.each(p[0], p[1], |c, phi| row[c] = phi);
            for i in 0..n {
                b[i] += row[i] * hv;
                for j in 0..n {
                    a[(i, j)] += row[i] * row[j];
                }
            }
        }
        a.cholesky().unwrap().solve(&b)
    }

    #[test]
    fn banded_solve_matches_dense() {
        let (g, r, w, l) = (6, 1.0, 0.4, 1e-3);
        let mut f = Fitter::new(Arc::new(Prior::new(g, w / r)), r, l, 0.0);
        let mut uv = Vec::new();
        let mut h = Vec::new();
        let mut s = 7u64;
        for _ in 0..200 {
            let mut rnd = || {
                s = crate::hash::lcg(s);
                crate::hash::unit(s) * 2.0 - 1.0
            };
            let (u, v) = (rnd(), rnd());
            uv.push([u, v]);
            h.push((u * 2.0).sin() + v * v);
        }
        let fit = f.fit(&uv, &h);
        // Dense reference with the same truncated kernel.
        let n = g * g;
        let a = nalgebra::DMatrix::<f64>::identity(n, n) * l;
        let x = dense_solve(&f, &uv, &h, a);
        for i in 0..n {
            assert!(
                (x[i] as f32 - fit.coeffs[i]).abs() < 1e-4,
                "{i}: {} vs {}",
                x[i],
                fit.coeffs[i]
            );
        }
        assert!(fit.rmse < 0.05, "{}", fit.rmse);
    }

    #[test]
    fn smooth_fit_matches_a_dense_solve_with_the_prior() {
        let (g, r, l, kappa) = (8, 2.0, 1e-3, 1e-3);
        let prior = Arc::new(Prior::new(g, 2.0 / (g - 1) as f64));
        let mut f = Fitter::new(prior.clone(), r, l, kappa);
        let mut s = 3u64;
        let mut rnd = || {
            s = crate::hash::lcg(s);
            crate::hash::unit(s) * 2.0 - 1.0
        };
        let mut uv = Vec::new();
        let mut h = Vec::new();
        for _ in 0..60 {
            let (u, v) = (rnd() * r * 0.7, rnd() * r * 0.7);
            uv.push([u, v]);
            h.push(0.3 * (u * u - v) / r);
        }
        let fit = f.fit(&uv, &h);
        let n = g * g;
        let t = &prior.thin_plate;
        let mu = kappa * uv.len() as f64 / std::f64::consts::PI;
        let mut a = nalgebra::DMatrix::<f64>::identity(n, n) * l;
        for i in 0..n {
            for j in i..(i + t.band + 1).min(n) {
                let v = mu * t.a[i * (t.band + 1) + (j - i)];
                a[(i, j)] += v;
                if j != i {
                    a[(j, i)] += v;
                }
            }
        }
        let x = dense_solve(&f, &uv, &h, a);
        for i in 0..n {
            assert!((x[i] as f32 - fit.coeffs[i]).abs() < 1e-4, "{i}");
        }
        // Unlike the ridge-only fit, centres far from every point follow the surface.
        assert!(fit.coeffs.iter().filter(|c| c.abs() > 1e-3).count() > n / 2);
    }

    #[test]
    fn a_noisy_plane_renders_within_three_sigma_everywhere_on_the_disc() {
        // Issue acceptance: σ = 0.01 R; a dense patch like a demo ball (~120 points).
        let r = 1.5;
        let sigma = 0.01 * r;
        let prior = Arc::new(Prior::new(16, 2.0 / 15.0));
        let mut f = Fitter::new(
            prior.clone(),
            r,
            1e-3,
            super::super::params::DEFAULT_SMOOTHNESS,
        );
        let mut s = 11u64;
        let mut next = || {
            s = crate::hash::lcg(s);
            crate::hash::unit(s)
        };
        let (mut uv, mut h) = (Vec::new(), Vec::new());
        while uv.len() < 120 {
            let (u, v) = (next() * 2.0 - 1.0, next() * 2.0 - 1.0);
            if u * u + v * v > 1.0 {
                continue;
            }
            // Box–Muller.
            let z =
                (-2.0 * next().max(1e-300).ln()).sqrt() * (std::f64::consts::TAU * next()).cos();
            uv.push([u * r, v * r]);
            h.push(sigma * z);
        }
        let fit = f.fit(&uv, &h);
        let worst = prior
            .basis()
            .render(&fit.coeffs, 64)
            .into_iter()
            .filter(|v| v.is_finite())
            .fold(0.0f64, |m, v| m.max(v.abs()));
        assert!(worst < 3.0 * sigma, "worst {worst} vs 3σ = {}", 3.0 * sigma);
    }

    #[test]
    fn the_data_space_solve_equals_the_banded_one() {
        let prior = Arc::new(Prior::new(16, 2.0 / 15.0));
        let mut s = 5u64;
        let mut next = || {
            s = crate::hash::lcg(s);
            crate::hash::unit(s)
        };
        for np in [1, 16, 31, 64, WOODBURY_MAX_POINTS] {
            let (mut uv, mut h) = (Vec::new(), Vec::new());
            while uv.len() < np {
                let (u, v) = (next() * 2.0 - 1.0, next() * 2.0 - 1.0);
                if u * u + v * v <= 1.0 {
                    uv.push([u * 1.5, v * 1.5]);
                    h.push(0.2 * (u * u - 0.5 * v) + 0.01 * (next() - 0.5));
                }
            }
            let mut a = Fitter::new(prior.clone(), 1.5, 1e-3, 4e-5);
            let mut b = Fitter::new(prior.clone(), 1.5, 1e-3, 4e-5);
            b.woodbury_max = 0;
            let (fa, fb) = (a.fit(&uv, &h), b.fit(&uv, &h));
            let scale = fb.coeffs.iter().fold(0f32, |m, c| m.max(c.abs())).max(1e-6);
            for (x, y) in fa.coeffs.iter().zip(&fb.coeffs) {
                assert!((x - y).abs() <= 1e-5 * scale, "{np} points: {x} vs {y}");
            }
            assert!(
                (fa.rmse - fb.rmse).abs() <= 1e-6 * fb.rmse.max(1e-9),
                "{np}"
            );
        }
    }

    #[test]
    fn plane_gives_zero_coefficients() {
        let mut f = Fitter::new(Arc::new(Prior::new(16, 2.0 / 15.0)), 0.5, 1e-3, 1e-4);
        let uv: Vec<[f64; 2]> = (0..400)
            .map(|k| {
                [
                    ((k % 20) as f64 / 19.0 - 0.5) * 0.7,
                    ((k / 20) as f64 / 19.0 - 0.5) * 0.7,
                ]
            })
            .collect();
        let fit = f.fit(&uv, &vec![0.0; uv.len()]);
        assert!(fit.coeffs.iter().all(|c| *c == 0.0));
        assert_eq!(fit.rmse, 0.0);
        assert!(fit.coverage > 0.3 && fit.coverage < 1.0, "{}", fit.coverage);
    }
}
