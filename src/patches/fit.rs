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
use crate::dict::simd::multiversion;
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

/// `y` += a₀x₀ + a₁x₁ + a₂x₂ + a₃x₃, each element's four products added in that order:
/// the bits of four AXPYs one after another, with one load and store of `y` instead of four
/// (an AXPY is bound by its stores).
///
/// With `FIRST`, `y` is not read: each element starts from 0 (`0 + a₀x₀`, the bits of an
/// AXPY into zeros, −0 included), so the caller need not zero it.
#[inline(always)]
fn axpy4<const FIRST: bool>(y: &mut [f64], a: [f64; 4], x: [&[f64]; 4]) {
    let [x0, x1, x2, x3] = x;
    for ((((y, &v0), &v1), &v2), &v3) in y.iter_mut().zip(x0).zip(x1).zip(x2).zip(x3) {
        let mut t = if FIRST { 0.0 } else { *y } + a[0] * v0;
        t += a[1] * v1;
        t += a[2] * v2;
        t += a[3] * v3;
        *y = t;
    }
}

multiversion! {
    /// `g` (N rows of `n`) = Φ·`m` for the sparse rows of Φ (`rows[starts[p]..starts[p + 1]]`
    /// for point p) and the dense `n`×`n` row-major `m`: N·(touched centres) AXPYs of `n`
    /// doubles into zeros, the data-space solve's main cost, run four centres at a time
    /// ([`axpy4`], the same bits). `g` is written, not read: its earlier contents do not
    /// matter. Compiled for AVX2 where the CPU has it (no FMA: the same bits either way).
    fn phi_times(g: &mut [f64], rows: &[(usize, f64)], starts: &[usize], m: &[f64], n: usize) => phi_times_body
}

#[inline(always)]
fn phi_times_body(g: &mut [f64], rows: &[(usize, f64)], starts: &[usize], m: &[f64], n: usize) {
    let row = |c: usize| &m[c * n..(c + 1) * n];
    for (gp, w) in g.chunks_exact_mut(n).zip(starts.windows(2)) {
        let mut quads = rows[w[0]..w[1]].chunks_exact(4);
        let mut first = true;
        for q in &mut quads {
            let a = [q[0].1, q[1].1, q[2].1, q[3].1];
            let x = [row(q[0].0), row(q[1].0), row(q[2].0), row(q[3].0)];
            if first {
                axpy4::<true>(gp, a, x);
                first = false;
            } else {
                axpy4::<false>(gp, a, x);
            }
        }
        for &(c, phi) in quads.remainder() {
            if first {
                for (y, &x) in gp.iter_mut().zip(row(c)) {
                    *y = 0.0 + phi * x;
                }
                first = false;
            } else {
                crate::dict::simd::axpy_f64(gp, phi, row(c));
            }
        }
        if first {
            gp.fill(0.0);
        }
    }
}

multiversion! {
    /// `c` += Σ_p `w[p]`·(row p of the row-major `g`, rows of `c.len()`): AXPYs of G²
    /// doubles, four rows at a time ([`axpy4`], the same bits), compiled for AVX2 where
    /// the CPU has it (no FMA: the same bits).
    fn combine_rows(c: &mut [f64], w: &[f64], g: &[f64]) => combine_rows_body
}

#[inline(always)]
fn combine_rows_body(c: &mut [f64], w: &[f64], g: &[f64]) {
    let n = c.len();
    let mut rows = g.chunks_exact(n);
    let mut weights = w.chunks_exact(4);
    for q in &mut weights {
        let (Some(r0), Some(r1), Some(r2), Some(r3)) =
            (rows.next(), rows.next(), rows.next(), rows.next())
        else {
            return;
        };
        axpy4::<false>(c, [q[0], q[1], q[2], q[3]], [r0, r1, r2, r3]);
    }
    for (&wp, row) in weights.remainder().iter().zip(rows) {
        crate::dict::simd::axpy_f64(c, wp, row);
    }
}

/// Solves the `n`×`n` banded SPD system whose row `i` holds `A[i][i..=i+band]` in
/// `a[i·(band+1)..]` (overwritten by its Cholesky factor `U = Lᵀ`), for right-hand side
/// `rhs`.
fn solve_banded(a: &mut [f64], rhs: &[f64], n: usize, band: usize) -> Vec<f64> {
    factor_banded(a, n, band);
    substitute_banded(a, rhs, n, band)
}

multiversion! {
    /// The banded Cholesky factorisation in place: `a` (row `i` holding
    /// `A[i][i..=i+band]`) becomes `U` with `UᵀU = A`. Its trailing updates are AXPYs of up
    /// to `band` doubles, compiled for AVX2 where the CPU has it (no FMA: the same bits).
    fn factor_banded(a: &mut [f64], n: usize, band: usize) => factor_banded_body
}

#[inline(always)]
fn factor_banded_body(a: &mut [f64], n: usize, band: usize) {
    let bw = band + 1;
    for i in 0..n {
        let d = a[i * bw].max(f64::MIN_POSITIVE).sqrt();
        a[i * bw] = d;
        let last = (i + band).min(n.saturating_sub(1));
        for j in i + 1..=last {
            a[i * bw + (j - i)] /= d;
        }
        // The trailing rows k in (i, last]: A[k][j] −= U[i][k]·U[i][j]. Row i's band and
        // row k's are disjoint slices, so the update is a plain vectorisable AXPY.
        let (head, tail) = a.split_at_mut((i + 1) * bw);
        let ui = &head[i * bw..];
        for k in i + 1..=last {
            let uik = ui[k - i];
            if uik == 0.0 {
                continue;
            }
            let src = &ui[k - i..=last - i];
            let off = (k - i - 1) * bw;
            let dst = &mut tail[off..off + src.len()];
            for (d, &u) in dst.iter_mut().zip(src) {
                *d -= uik * u;
            }
        }
    }
}

/// Solves `UᵀU x = rhs` with the factor from [`factor_banded`].
fn substitute_banded(a: &[f64], rhs: &[f64], n: usize, band: usize) -> Vec<f64> {
    let bw = band + 1;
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

/// Solves the `n`×`n` SPD system whose lower triangle is in `k` (row-major; overwritten
/// by its Cholesky factor L) for `rhs`.
///
/// The factorisation runs column by column (right-looking): once column c of L is known,
/// every later entry subtracts its term `L_ic·L_jc` at once, in independent, vectorisable
/// row updates. Each entry still subtracts its terms in ascending c from `a_ij` and then
/// divides by `L_jj`, exactly the operations of the row-by-row (left-looking) form, so the
/// bits are the same; the row form's entries waited on one another in a single chain of
/// dependent subtractions and divisions (`fit_kernel`: N = 96 fits about 15 % faster, N = 31
/// a few per cent). The forward substitution runs by columns for the same reason and with
/// the same bits.
fn solve_dense_spd(k: &mut [f64], rhs: &[f64], n: usize) -> Vec<f64> {
    let mut col = vec![0.0; n];
    for c in 0..n {
        let d = k[c * n + c].max(f64::MIN_POSITIVE).sqrt();
        k[c * n + c] = d;
        for i in c + 1..n {
            col[i] = k[i * n + c] / d;
            k[i * n + c] = col[i];
        }
        for i in c + 1..n {
            let lic = col[i];
            for (kij, &ljc) in k[i * n + c + 1..=i * n + i].iter_mut().zip(&col[c + 1..=i]) {
                *kij -= lic * ljc;
            }
        }
    }
    let mut x = rhs.to_vec();
    for m in 0..n {
        let xm = x[m] / k[m * n + m];
        x[m] = xm;
        for i in m + 1..n {
            x[i] -= k[i * n + m] * xm;
        }
    }
    for i in (0..n).rev() {
        let mut s = x[i];
        for m in i + 1..n {
            s -= k[m * n + i] * x[m];
        }
        x[i] = s / k[i * n + i];
    }
    x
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

    /// Uniform values in [−1, 1) from the LCG, seeded.
    fn uniform(seed: u64) -> impl FnMut() -> f64 {
        let mut st = seed;
        move || {
            st = crate::hash::lcg(st);
            crate::hash::unit(st) * 2.0 - 1.0
        }
    }

    /// The row-by-row (left-looking) Cholesky solve the column form replaced.
    fn row_form_spd(k: &mut [f64], rhs: &[f64], n: usize) -> Vec<f64> {
        for j in 0..n {
            let (done, rest) = k.split_at_mut(j * n);
            let row_j = &mut rest[..n];
            // L[j][i] for i < j, then L[j][j]. Four i at a time: their sums over m < i0 run as
            // four independent chains, then each finishes in order (every sum keeps its order
            // of terms, so the bits are those of the one-at-a-time loop).
            let mut i0 = 0;
            while i0 + 4 <= j {
                let mut s = [row_j[i0], row_j[i0 + 1], row_j[i0 + 2], row_j[i0 + 3]];
                for m in 0..i0 {
                    let v = row_j[m];
                    for (t, st) in s.iter_mut().enumerate() {
                        *st -= v * done[(i0 + t) * n + m];
                    }
                }
                for (t, &st) in s.iter().enumerate() {
                    let i = i0 + t;
                    let row_i = &done[i * n..i * n + i + 1];
                    let mut st = st;
                    for m in i0..i {
                        st -= row_j[m] * row_i[m];
                    }
                    row_j[i] = st / row_i[i];
                }
                i0 += 4;
            }
            for i in i0..j {
                let row_i = &done[i * n..i * n + i + 1];
                let mut s = row_j[i];
                for m in 0..i {
                    s -= row_j[m] * row_i[m];
                }
                row_j[i] = s / row_i[i];
            }
            let mut d = row_j[j];
            for v in &row_j[..j] {
                d -= v * v;
            }
            row_j[j] = d.max(f64::MIN_POSITIVE).sqrt();
        }
        let mut x = rhs.to_vec();
        for i in 0..n {
            let mut s = x[i];
            for m in 0..i {
                s -= k[i * n + m] * x[m];
            }
            x[i] = s / k[i * n + i];
        }
        for i in (0..n).rev() {
            let mut s = x[i];
            for m in i + 1..n {
                s -= k[m * n + i] * x[m];
            }
            x[i] = s / k[i * n + i];
        }
        x
    }

    /// The column-by-column factorisation and forward substitution against the row form,
    /// bit for bit, on random SPD systems of 1 to 40 unknowns, well and badly conditioned.
    #[test]
    fn the_column_cholesky_has_the_bits_of_the_row_form() {
        let mut rnd = uniform(5);
        for n in 1..=40 {
            for ridge in [1.0, 1e-9] {
                // A = I·ridge + XXᵀ over n + 3 random columns; the lower triangle is used.
                let x: Vec<f64> = (0..n * (n + 3)).map(|_| rnd()).collect();
                let mut a = vec![0.0; n * n];
                for i in 0..n {
                    for j in 0..=i {
                        let mut v = if i == j { ridge } else { 0.0 };
                        for t in 0..n + 3 {
                            v += x[i * (n + 3) + t] * x[j * (n + 3) + t];
                        }
                        a[i * n + j] = v;
                    }
                }
                let rhs: Vec<f64> = (0..n).map(|_| rnd()).collect();
                let (mut ka, mut kb) = (a.clone(), a);
                let want = row_form_spd(&mut ka, &rhs, n);
                let got = solve_dense_spd(&mut kb, &rhs, n);
                let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&got), bits(&want), "n {n} ridge {ridge}");
                for i in 0..n {
                    assert_eq!(
                        bits(&kb[i * n..=i * n + i]),
                        bits(&ka[i * n..=i * n + i]),
                        "n {n} row {i}"
                    );
                }
            }
        }
    }

    /// The four-at-a-time products against one AXPY per term into zeros, bit for bit:
    /// points with 0 to 25 centres (whole fours and remainders), −0 entries, G² not a
    /// multiple of 4, one column, no points; `phi_times` over a buffer of NaNs.
    #[test]
    fn four_term_products_have_the_bits_of_one_axpy_per_term() {
        let mut rnd = uniform(11);
        for (n, np) in [(256, 31), (100, 7), (49, 3), (16, 1), (1, 2), (36, 0)] {
            // Some −0 entries: 0 + φ·(−0) is +0, which the first terms must keep.
            let m: Vec<f64> = (0..n * n)
                .map(|i| if i % 5 == 2 { -0.0 } else { rnd() })
                .collect();
            let (mut rows, mut starts) = (Vec::new(), Vec::new());
            for p in 0..np {
                starts.push(rows.len());
                // Ascending centres, 1 to 25 of them, as Basis::each gives.
                let mut c = (p * 7) % n;
                // Point 3 touches no centre: its row of G is all zeros.
                for _ in 0..if p == 3 { 0 } else { 1 + (p * 5) % 25 } {
                    rows.push((c, rnd()));
                    c += 1 + p % 3;
                    if c >= n {
                        break;
                    }
                }
            }
            starts.push(rows.len());
            let mut want = vec![0.0; np * n];
            for (gp, w) in want.chunks_exact_mut(n).zip(starts.windows(2)) {
                for &(c, phi) in &rows[w[0]..w[1]] {
                    crate::dict::simd::axpy_f64(gp, phi, &m[c * n..(c + 1) * n]);
                }
            }
            let mut got = vec![f64::NAN; np * n];
            phi_times(&mut got, &rows, &starts, &m, n);
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&got), bits(&want), "phi_times n {n} np {np}");
            let w: Vec<f64> = (0..np).map(|_| rnd()).collect();
            let mut want_c = vec![0.0; n];
            for (&wp, row) in w.iter().zip(want.chunks_exact(n)) {
                crate::dict::simd::axpy_f64(&mut want_c, wp, row);
            }
            let mut got_c = vec![0.0; n];
            combine_rows(&mut got_c, &w, &want);
            assert_eq!(bits(&got_c), bits(&want_c), "combine_rows n {n} np {np}");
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
