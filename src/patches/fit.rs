//! Gaussian RBF height fields (paper §II.B): a patch's heights h(u, v) above its tangent
//! plane are fitted by `Σ c_ij φ(‖(u, v) − x_ij‖)` over a G×G grid of centres `x_ij` spanning
//! `[−R, R]²`, and the G² coefficients are the patch's signal ("we use the resulting
//! coefficients as discrete representations").
//!
//! `φ(r) = exp(−(r/W)²)`, truncated to zero beyond `r > 2W` (where φ < 0.02), so a point
//! touches at most (4W/Δ + 1)² centres (25 at the default `W = Δ`, the grid spacing) and the
//! normal matrix `ΦᵀΦ + λI` is banded: two centres that touch one point are at most 4W
//! apart, so in row-major centre order its half-bandwidth is `2s·(G + 1)` with
//! `s = ⌈2W/Δ⌉`. It is solved by a banded Cholesky factorisation in
//! `O(G²·b²)` instead of the dense `O(G⁶)`.

/// The fitted signal of one patch.
#[derive(Debug, Clone, PartialEq)]
pub struct Fit {
    /// G² coefficients, row-major: index `j·G + i` is the centre at `u = −R + iΔ`,
    /// `v = −R + jΔ`.
    pub coeffs: Vec<f32>,
    /// Root-mean-square residual of the fitted surface at the patch's points.
    pub rmse: f64,
    /// The fraction of centres with a point within W.
    pub coverage: f64,
}

/// A reusable fitter for one (G, R, W, λ).
#[derive(Debug, Clone)]
pub struct Fitter {
    g: usize,
    r: f64,
    w: f64,
    lambda: f64,
    step: f64,
    /// Support in grid steps.
    s: usize,
    /// Half-bandwidth of the normal matrix.
    band: usize,
    /// Banded normal matrix, row `i` holds `A[i][i..=i+band]`.
    a: Vec<f64>,
    rhs: Vec<f64>,
    covered: Vec<bool>,
}

impl Fitter {
    /// A fitter for a `g`×`g` grid over `[−r, r]²` with width `w` and ridge `lambda`.
    pub fn new(g: usize, r: f64, w: f64, lambda: f64) -> Fitter {
        let step = if g > 1 {
            2.0 * r / (g - 1) as f64
        } else {
            2.0 * r
        };
        let s = ((2.0 * w / step).ceil() as usize).min(g.saturating_sub(1));
        // Two centres that both touch one point are up to 4W apart: 2s steps per axis.
        let band = (2 * s * (g + 1)).min((g * g).saturating_sub(1));
        Fitter {
            g,
            r,
            w,
            lambda,
            step,
            s,
            band,
            a: Vec::new(),
            rhs: Vec::new(),
            covered: vec![false; g * g],
        }
    }

    /// The centre coordinate of grid index `i`.
    #[inline]
    fn centre(&self, i: usize) -> f64 {
        -self.r + i as f64 * self.step
    }

    /// The grid indices (per axis) whose centres may be within 2W of `x`.
    #[inline]
    fn span(&self, x: f64) -> std::ops::RangeInclusive<usize> {
        let f = ((x + self.r) / self.step).round() as i64;
        let lo = (f - self.s as i64).max(0) as usize;
        let hi = ((f + self.s as i64).max(0) as usize).min(self.g - 1);
        lo..=hi
    }

    /// Calls `f(centre index, φ)` for every centre within 2W of `(u, v)`.
    #[inline]
    fn each(&self, u: f64, v: f64, mut f: impl FnMut(usize, f64)) {
        let cut = 4.0 * self.w * self.w;
        let inv = 1.0 / (self.w * self.w);
        for j in self.span(v) {
            let dv = v - self.centre(j);
            for i in self.span(u) {
                let du = u - self.centre(i);
                let r2 = du * du + dv * dv;
                if r2 <= cut {
                    f(j * self.g + i, (-r2 * inv).exp());
                }
            }
        }
    }

    /// Fits heights `h` at tangent coordinates `uv`.
    ///
    /// Only centres within 2W of some point enter the system: any other centre's row of
    /// `ΦᵀΦ + λI` is `λ` on the diagonal with a zero right-hand side, so its coefficient
    /// is exactly 0. A sparse patch (a few points, as on aerial terrain) then solves a
    /// system of tens of unknowns instead of G².
    pub fn fit(&mut self, uv: &[[f64; 2]], h: &[f64]) -> Fit {
        let n = self.g * self.g;
        self.covered.fill(false);
        // Pass 1: which centres are touched, and by which point (first and last index).
        let mut touched = vec![false; n];
        let mut spans: Vec<(usize, usize)> = Vec::with_capacity(uv.len());
        let w2 = self.w * self.w;
        for p in uv {
            let (mut lo, mut hi) = (usize::MAX, 0);
            self.each(p[0], p[1], |c, _| {
                touched[c] = true;
                lo = lo.min(c);
                hi = hi.max(c);
            });
            spans.push((lo, hi));
            for j in self.span(p[1]) {
                for i in self.span(p[0]) {
                    let (du, dv) = (p[0] - self.centre(i), p[1] - self.centre(j));
                    if du * du + dv * dv <= w2 {
                        self.covered[j * self.g + i] = true;
                    }
                }
            }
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
            .min(self.band);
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
        let mut sse = 0.0;
        for (p, &hv) in uv.iter().zip(h) {
            let mut f = 0.0;
            self.each(p[0], p[1], |ci, phi| f += c[ci] * phi);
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
}

/// Solves the `n`×`n` banded SPD system whose row `i` holds `A[i][i..=i+band]` in
/// `a[i·(band+1)..]` (overwritten by its Cholesky factor `U = Lᵀ`), for right-hand side
/// `rhs`.
fn solve_banded(a: &mut [f64], rhs: &[f64], n: usize, band: usize) -> Vec<f64> {
    let bw = band + 1;
    for i in 0..n {
        let d = a[i * bw].max(f64::MIN_POSITIVE).sqrt();
        a[i * bw] = d;
        let last = (i + band).min(n.saturating_sub(1));
        for j in i + 1..=last {
            a[i * bw + (j - i)] /= d;
        }
        // The trailing rows k in (i, last]: A[k][j] −= U[i][k]·U[i][j].
        for k in i + 1..=last {
            let uik = a[i * bw + (k - i)];
            if uik == 0.0 {
                continue;
            }
            for j in k..=last {
                a[k * bw + (j - k)] -= uik * a[i * bw + (j - i)];
            }
        }
    }
    // Uᵀ y = rhs, then U x = y.
    let mut x = rhs.to_vec();
    for i in 0..n {
        let mut s = x[i];
        for k in i.saturating_sub(band)..i {
            s -= a[k * bw + (i - k)] * x[k];
        }
        x[i] = s / a[i * bw];
    }
    for i in (0..n).rev() {
        let last = (i + band).min(n - 1);
        let mut s = x[i];
        for j in i + 1..=last {
            s -= a[i * bw + (j - i)] * x[j];
        }
        x[i] = s / a[i * bw];
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn banded_solve_matches_dense() {
        let (g, r, w, l) = (6, 1.0, 0.4, 1e-3);
        let mut f = Fitter::new(g, r, w, l);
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
        let mut a = nalgebra::DMatrix::<f64>::identity(n, n) * l;
        let mut b = nalgebra::DVector::<f64>::zeros(n);
        for (p, &hv) in uv.iter().zip(&h) {
            let mut row = vec![0.0; n];
            f.each(p[0], p[1], |c, phi| row[c] = phi);
            for i in 0..n {
                b[i] += row[i] * hv;
                for j in 0..n {
                    a[(i, j)] += row[i] * row[j];
                }
            }
        }
        let x = a.cholesky().unwrap().solve(&b);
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
    fn plane_gives_zero_coefficients() {
        let mut f = Fitter::new(16, 0.5, 2.0 * 0.5 / 15.0, 1e-3);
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
