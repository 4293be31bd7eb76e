//! Gaussian RBF height fields (paper §II.B): a patch's heights h(u, v) above its tangent
//! plane are fitted by `Σ c_ij φ(‖(u, v) − x_ij‖)` over a G×G grid of centres `x_ij` spanning
//! `[−R, R]²`, and the G² coefficients are the patch's signal ("we use the resulting
//! coefficients as discrete representations").
//!
//! `φ(r) = exp(−(r/W)²)`, truncated to zero beyond `r > 2W` (where φ < 0.02), so a point
//! touches at most (4W/Δ + 1)² centres (25 at the default `W = Δ`, the grid spacing) and the
//! normal matrix `ΦᵀWΦ + (N/π)(κT + λI)` (T the thin-plate prior, see [`Fitter`]) is banded: two
//! centres that touch one point are at most 4W apart, so in row-major centre order its
//! half-bandwidth is `2s·(G + 1)` with `s = ⌈2W/Δ⌉`. It is solved by a banded Cholesky
//! factorisation in `O(G²·b²)` instead of the dense `O(G⁶)`.

use super::basis::{Banded, Basis};
use super::linalg::{factor_banded, phi_times, solve_banded, solve_dense_spd, substitute_banded};
use std::collections::HashMap;
use std::sync::{Arc, Mutex};

/// Supports of at most this many lattice nodes are fitted in the data space (Woodbury, see
/// [`Fitter`]); larger ones by the banded Cholesky factorisation of the G² system. The two
/// cost about the same near 140 nodes at G = 16 (≈ m³/6 + m² + 256m multiply-adds against
/// ≈ 0.6M); below it the data space wins by up to fifty times (m ≈ 30, a 1 m patch of a
/// 10 pts/m² scan).
pub const WOODBURY_MAX_POINTS: usize = 96;

/// The data-space solve is used up to this many centres (G = 16): its lattice tables are
/// about (2G − 1)⁴/2 + (2G − 1)²G² doubles (5.7 MB at G = 16, 79 MB at G = 32).
pub const WOODBURY_MAX_CENTRES: usize = 256;

/// Lattice nodes per centre spacing and axis: support positions are quantised to a lattice
/// of spacing Δ/2 (see [`Fitter`]).
pub const LATTICE_PER_STEP: usize = 2;

/// Bytes the fit's shared tables take in one run (the patch stage's memory check counts
/// them): the data-space lattice tables of one (κ, λ) at G ≤ 16, nothing beyond.
pub fn table_bytes(g: usize) -> u64 {
    if g * g <= WOODBURY_MAX_CENTRES {
        let nodes = lattice_side(g) * lattice_side(g);
        ((tri(nodes) + nodes * g * g) * 8) as u64
    } else {
        0
    }
}

/// Lattice nodes per axis over `[−1, 1]` for a G×G grid of centres.
fn lattice_side(g: usize) -> usize {
    LATTICE_PER_STEP * (g.max(2) - 1) + 1
}

/// The fitted signal of one patch.
#[derive(Debug, Clone, PartialEq)]
pub struct Fit {
    /// G² coefficients, row-major: index `j·G + i` is the centre at `u = −R + iΔ`,
    /// `v = −R + jΔ`, in the input's height units.
    pub coeffs: Vec<f32>,
    /// Root-mean-square residual of the fitted surface at the support's points (their
    /// true positions, not the lattice's), in input units.
    pub rmse: f64,
    /// The fraction of centres with a point within W.
    pub coverage: f64,
}

/// What every fit of a run shares, computed once: the basis in units of R, its thin-plate
/// energy over the square the centres span, and the data-space tables.
#[derive(Debug)]
pub struct Prior {
    basis: Basis,
    thin_plate: Banded,
    /// The lattice tables by the bits of (κ, λ), which are fixed in a run. Each is
    /// computed the same way whichever thread asks, so sharing them changes no bit.
    lattices: Mutex<Lattices>,
}

/// Lattice tables by the bits of (κ, λ).
type Lattices = HashMap<(u64, u64), Arc<Lattice>>;

/// With `B₀ = κT + λI` and Φ_L the basis at the lattice's nodes: `p = Φ_L B₀⁻¹` (one row
/// of G² a node) and the lower triangle of `q = Φ_L B₀⁻¹ Φ_Lᵀ` (symmetric, nodes × nodes;
/// row x at [`tri`]`(x)`), so the data-space solve reads its system instead of forming it
/// (see [`Fitter`]).
#[derive(Debug)]
struct Lattice {
    p: Vec<f64>,
    q: Vec<f64>,
}

/// Where row `x` of a packed lower triangle starts.
#[inline]
fn tri(x: usize) -> usize {
    x * (x + 1) / 2
}

impl Prior {
    /// For a `g`×`g` grid of width `w_over_r` = W/R.
    pub fn new(g: usize, w_over_r: f64) -> Prior {
        let basis = Basis::new(g, w_over_r);
        let thin_plate = basis.thin_plate();
        Prior {
            basis,
            thin_plate,
            lattices: Mutex::new(HashMap::new()),
        }
    }

    /// The basis.
    pub fn basis(&self) -> &Basis {
        &self.basis
    }

    /// The coordinate (units of R) of lattice index `a`.
    #[inline]
    fn node(&self, a: usize) -> f64 {
        -1.0 + a as f64 * self.basis.step() / LATTICE_PER_STEP as f64
    }

    /// The lattice index nearest to `x` (units of R), clamped to the lattice.
    #[inline]
    fn snap(&self, x: f64) -> usize {
        let l = lattice_side(self.basis.grid());
        let a = ((x + 1.0) * LATTICE_PER_STEP as f64 / self.basis.step()).round();
        if a <= 0.0 {
            0
        } else {
            (a as usize).min(l - 1)
        }
    }

    /// The lattice tables of `B₀ = κT + λI`, made on first use.
    fn lattice(&self, kappa: f64, lambda: f64) -> Arc<Lattice> {
        let key = (kappa.to_bits(), lambda.to_bits());
        if let Some(v) = self.lattices.lock().ok().and_then(|m| m.get(&key).cloned()) {
            return v;
        }
        let t = &self.thin_plate;
        let (n, bw) = (t.n, t.band + 1);
        let mut a: Vec<f64> = t.a.iter().map(|&v| kappa * v).collect();
        for k in 0..n {
            a[k * bw] += lambda;
        }
        factor_banded(&mut a, n, t.band);
        // B₀⁻¹ row by row (it is symmetric): row i solves B₀x = e_i.
        let mut inv = vec![0.0; n * n];
        let mut e = vec![0.0; n];
        for i in 0..n {
            e.fill(0.0);
            e[i] = 1.0;
            let x = substitute_banded(&a, &e, n, t.band);
            inv[i * n..(i + 1) * n].copy_from_slice(&x);
        }
        let side = lattice_side(self.basis.grid());
        let nodes = side * side;
        // Φ_L's rows, node by node (row-major: index b·side + a is (node a, node b)).
        let mut rows: Vec<(usize, f64)> = Vec::new();
        let mut starts = Vec::with_capacity(nodes + 1);
        for b in 0..side {
            for a in 0..side {
                starts.push(rows.len());
                self.basis
                    .each(self.node(a), self.node(b), |c, phi| rows.push((c, phi)));
            }
        }
        starts.push(rows.len());
        let mut p = vec![0.0; nodes * n];
        phi_times(&mut p, &rows, &starts, &inv, n);
        // The lower triangle of the symmetric q, row by row: row x holds y = 0..=x.
        let mut q = Vec::with_capacity(tri(nodes));
        for x in 0..nodes {
            let px = &p[x * n..(x + 1) * n];
            for y in 0..=x {
                let mut s = 0.0;
                for &(c, phi) in &rows[starts[y]..starts[y + 1]] {
                    s += px[c] * phi;
                }
                q.push(s);
            }
        }
        let lat = Arc::new(Lattice { p, q });
        if let Ok(mut m) = self.lattices.lock() {
            // One run has one (κ, λ); another on the same prior starts afresh rather than
            // outgrow the memory check.
            m.clear();
            m.insert(key, lat.clone());
        }
        lat
    }
}

/// A reusable fitter for one (G, R, W, λ, κ).
///
/// The fit minimises, in units of R (u, v divided by R; heights kept in input units),
///
/// ```text
/// Σ_p (f(ũ_p, ṽ_p) − h_p)²  +  (N/π)·(κ·∫_[−1,1]² (f_uu² + 2f_uv² + f_vv²)  +  λ‖c‖²),
/// ```
///
/// with N the support's points and (ũ, ṽ) a point's position quantised to the nearest
/// node of a lattice of spacing Δ/2 ([`LATTICE_PER_STEP`]), at most Δ/4 per axis from it
/// (W = Δ by default, so well inside the Gaussian's width). The data term is N/π times the
/// mean squared misfit per unit of disc area, so κ weighs the thin-plate energy and λ the
/// ridge against that mean whatever N and R: the rule is scale-free. The energy is taken
/// over the whole square of centres, not only the disc the signal is judged on: centres
/// beyond the rim are constrained by a few rim points at most, and with the energy counted
/// only inside the disc they were free to take up a rim point's noise as a spike (the spiky
/// atoms of the signals issue). A plane along the frame has zero heights, hence zero
/// coefficients. λ is a small ridge for the thin-plate energy's null space (the affine
/// surfaces) where no point constrains it.
///
/// Points on one node merge into one weighted datum (their count n_b and mean height h̄_b:
/// the same minimiser). With B = (N/π)B₀, B₀ = κT + λI, W = diag(n_b) and Φ the basis at
/// the m occupied nodes, the solution `(B + ΦᵀWΦ)⁻¹ΦᵀWh̄` equals
/// `B₀⁻¹Φᵀ(Φ B₀⁻¹ Φᵀ + (N/π)W⁻¹)⁻¹h̄` (the push-through identity). B₀ is one matrix a run,
/// and the nodes are a fixed set, so `Φ_L B₀⁻¹` and `Φ_L B₀⁻¹ Φ_Lᵀ` over every node are
/// tabulated once ([`Prior`]): a fit of m ≤ [`WOODBURY_MAX_POINTS`] nodes reads its m×m
/// system from the table, factorises it and sums m rows of the other. That is the
/// quantisation's purpose: forming ΦB⁻¹ from exact positions took most of a fit
/// (paper §II.B fits the same surface; the lattice only fixes where Φ is evaluated).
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
    /// Φ's rows (centre, φ) at the points' true positions and their starts: the coverage
    /// and the residual.
    rows: Vec<(usize, f64)>,
    starts: Vec<usize>,
    /// (node, point) of every point, sorted, and the occupied nodes (node, n_b, Σh).
    keys: Vec<(u32, u32)>,
    bins: Vec<(usize, f64, f64)>,
    /// (node, weight) of the solution's combination.
    rows_w: Vec<(usize, f64)>,
    k: Vec<f64>,
    /// This fitter's lattice tables, taken from the prior on first use (one lock a
    /// fitter, not one a fit).
    lattice: Option<Arc<Lattice>>,
    /// Supports of up to this many nodes take the data-space solve.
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
            keys: Vec::new(),
            bins: Vec::new(),
            rows_w: Vec::new(),
            k: Vec::new(),
            lattice: None,
            woodbury_max: if n <= WOODBURY_MAX_CENTRES {
                WOODBURY_MAX_POINTS
            } else {
                0
            },
        }
    }

    /// Calls `f(centre index, φ)` for every centre within 2W of `(u, v)` (input units).
    #[cfg(test)]
    fn each(&self, u: f64, v: f64, f: impl FnMut(usize, f64)) {
        self.prior.basis.each(u / self.r, v / self.r, f);
    }

    /// The coordinates (units of R) of lattice node `node`.
    #[inline]
    fn node_uv(&self, node: usize) -> (f64, f64) {
        let side = lattice_side(self.prior.basis.grid());
        (self.prior.node(node % side), self.prior.node(node / side))
    }

    /// Fits heights `h` at tangent coordinates `uv` (input units).
    pub fn fit(&mut self, uv: &[[f64; 2]], h: &[f64]) -> Fit {
        let n = self.prior.basis.len();
        let b = &self.prior.basis;
        self.covered.fill(false);
        // Φ's rows (centre, φ) at the true positions: the residual below needs them, and
        // the coverage comes from the same distances.
        self.rows.clear();
        self.starts.clear();
        for p in uv {
            self.starts.push(self.rows.len());
            let (rows, covered) = (&mut self.rows, &mut self.covered);
            b.each_within_separable(p[0] / self.r, p[1] / self.r, |c, phi, near| {
                rows.push((c, phi));
                covered[c] |= near;
            });
        }
        self.starts.push(self.rows.len());
        self.bin(uv, h);
        let c = if self.smoothness > 0.0 {
            self.solve_smooth(uv.len())
        } else {
            self.solve_ridge(uv.len())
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

    /// The occupied lattice nodes, ascending, each with its points' count and height sum
    /// (summed in point order, so the bits do not depend on anything but the support).
    fn bin(&mut self, uv: &[[f64; 2]], h: &[f64]) {
        let side = lattice_side(self.prior.basis.grid());
        self.keys.clear();
        for (i, p) in uv.iter().enumerate() {
            let (a, b) = (
                self.prior.snap(p[0] / self.r),
                self.prior.snap(p[1] / self.r),
            );
            self.keys.push(((b * side + a) as u32, i as u32));
        }
        self.keys.sort_unstable();
        self.bins.clear();
        for &(node, i) in &self.keys {
            let hv = h[i as usize];
            match self.bins.last_mut() {
                Some(last) if last.0 == node as usize => {
                    last.1 += 1.0;
                    last.2 += hv;
                }
                _ => self.bins.push((node as usize, 1.0, hv)),
            }
        }
    }

    /// `c = B₀⁻¹Φᵀ(ΦB₀⁻¹Φᵀ + (N/π)W⁻¹)⁻¹h̄` from the lattice tables, for `np` points.
    fn solve_data_space(&mut self, np: usize) -> Vec<f64> {
        let n = self.prior.basis.len();
        // Taken out and put back, so no reference count moves between the threads.
        let lat = match self.lattice.take() {
            Some(l) => l,
            None => self.prior.lattice(self.smoothness, self.lambda),
        };
        let scale = np as f64 / std::f64::consts::PI;
        let m = self.bins.len();
        // The lower triangle of K, which is all the factorisation reads.
        self.k.clear();
        self.k.resize(m * m, 0.0);
        // The nodes' mean heights, in the buffer the banded path's right-hand side uses.
        self.rhs.clear();
        for (x, &(node, count, sum)) in self.bins.iter().enumerate() {
            // The bins ascend, so every node of this row's triangle is ≤ this one.
            let qx = &lat.q[tri(node)..tri(node) + node + 1];
            let kx = &mut self.k[x * m..x * m + x + 1];
            for (kv, &(other, _, _)) in kx.iter_mut().zip(&self.bins) {
                *kv = qx[other];
            }
            kx[x] += scale / count;
            self.rhs.push(sum / count);
        }
        let w = solve_dense_spd(&mut self.k, &self.rhs, m);
        // c = B₀⁻¹Φᵀw: the rows of Φ_L B₀⁻¹ at the nodes, weighted.
        // That is one sparse row (node, w) times the table, the product `phi_times` makes.
        self.rows_w.clear();
        self.rows_w
            .extend(self.bins.iter().zip(&w).map(|(b, &wv)| (b.0, wv)));
        let mut c = vec![0.0; n];
        phi_times(&mut c, &self.rows_w, &[0, m], &lat.p, n);
        self.lattice = Some(lat);
        c
    }

    /// `(ΦᵀWΦ + (N/π)(κT + λI))c = ΦᵀWh̄` over all G² centres (the prior couples every
    /// centre), for `np` points.
    fn solve_smooth(&mut self, np: usize) -> Vec<f64> {
        if !self.bins.is_empty() && self.bins.len() <= self.woodbury_max {
            return self.solve_data_space(np);
        }
        let t = &self.prior.thin_plate;
        let (n, band) = (t.n, t.band);
        let bw = band + 1;
        let scale = np as f64 / std::f64::consts::PI;
        let (mu, ridge) = (scale * self.smoothness, scale * self.lambda);
        self.a.clear();
        self.a.extend(t.a.iter().map(|&v| mu * v));
        for k in 0..n {
            self.a[k * bw] += ridge;
        }
        self.rhs.clear();
        self.rhs.resize(n, 0.0);
        let mut idx: Vec<(usize, f64)> = Vec::with_capacity(64);
        for &(node, count, sum) in &self.bins {
            let (u, v) = self.node_uv(node);
            idx.clear();
            self.prior.basis.each(u, v, |c, phi| idx.push((c, phi)));
            for (x, &(ci, pi)) in idx.iter().enumerate() {
                self.rhs[ci] += pi * sum;
                for &(cj, pj) in &idx[x..] {
                    self.a[ci * bw + (cj - ci)] += count * pi * pj;
                }
            }
        }
        solve_banded(&mut self.a, &self.rhs, n, band)
    }

    /// `(ΦᵀWΦ + (N/π)λI)c = ΦᵀWh̄`, for `np` points. Only centres within 2W of some node
    /// enter the system: any other centre's row is the ridge on the diagonal with a zero
    /// right-hand side, so its coefficient is exactly 0. A sparse patch then solves a
    /// system of tens of unknowns instead of G².
    fn solve_ridge(&mut self, np: usize) -> Vec<f64> {
        let n = self.prior.basis.len();
        let ridge = np as f64 / std::f64::consts::PI * self.lambda;
        // Each node's Φ row, once.
        let mut rows: Vec<(usize, f64)> = Vec::new();
        let mut starts = Vec::with_capacity(self.bins.len() + 1);
        for &(node, _, _) in &self.bins {
            let (u, v) = self.node_uv(node);
            starts.push(rows.len());
            self.prior.basis.each(u, v, |c, phi| rows.push((c, phi)));
        }
        starts.push(rows.len());
        // Which centres are touched, and the band of the compacted system.
        let mut touched = vec![false; n];
        for &(c, _) in &rows {
            touched[c] = true;
        }
        let mut pos = vec![usize::MAX; n];
        let mut m = 0;
        for c in 0..n {
            if touched[c] {
                pos[c] = m;
                m += 1;
            }
        }
        let band = starts
            .windows(2)
            .filter(|w| w[1] > w[0])
            .map(|w| pos[rows[w[1] - 1].0] - pos[rows[w[0]].0])
            .max()
            .unwrap_or(0)
            .min(self.prior.basis.band());
        let bw = band + 1;
        self.a.clear();
        self.a.resize(m * bw, 0.0);
        self.rhs.clear();
        self.rhs.resize(m, 0.0);
        for k in 0..m {
            self.a[k * bw] = ridge;
        }
        for (w, &(_, count, sum)) in starts.windows(2).zip(&self.bins) {
            let idx = &rows[w[0]..w[1]];
            for (x, &(ci, pi)) in idx.iter().enumerate() {
                let pc = pos[ci];
                self.rhs[pc] += pi * sum;
                for &(cj, pj) in &idx[x..] {
                    // A row is ascending, so pos[cj] ≥ pc, within the band by construction.
                    self.a[pc * bw + (pos[cj] - pc)] += count * pi * pj;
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

    /// Solves `(a + ΦᵀΦ)x = Φᵀh` densely, with `f`'s truncated kernel at each point's
    /// lattice node, point by point (no merging): the reference the solves are checked
    /// against.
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
            let q = snapped(f, *p);
            assert!((q[0] - p[0]).abs() <= f.prior.basis.step() * f.r / 4.0 + 1e-12);
            assert!((q[1] - p[1]).abs() <= f.prior.basis.step() * f.r / 4.0 + 1e-12);
            f.each(q[0], q[1], |c, phi| row[c] = phi);
            for i in 0..n {
                b[i] += row[i] * hv;
                for j in 0..n {
                    a[(i, j)] += row[i] * row[j];
                }
            }
        }
        a.cholesky().unwrap().solve(&b)
    }

    /// `p` (input units) moved to its lattice node.
    fn snapped(f: &Fitter, p: [f64; 2]) -> [f64; 2] {
        let pr = &f.prior;
        [0, 1].map(|a| pr.node(pr.snap(p[a] / f.r)) * f.r)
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
        let scale = uv.len() as f64 / std::f64::consts::PI;
        let a = nalgebra::DMatrix::<f64>::identity(n, n) * (scale * l);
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
        for k in 0..60 {
            let (u, v) = (rnd() * r * 0.7, rnd() * r * 0.7);
            uv.push([u, v]);
            h.push(0.3 * (u * u - v) / r);
            if k % 3 == 0 {
                // A second point on the same node, with another height: merged into one
                // weighted datum, which must be the same minimiser.
                uv.push([u + 1e-7, v]);
                h.push(0.3 * (u * u - v) / r + 0.05);
            }
        }
        let fit = f.fit(&uv, &h);
        assert!(f.bins.len() < uv.len(), "{} nodes", f.bins.len());
        let n = g * g;
        let t = &prior.thin_plate;
        let scale = uv.len() as f64 / std::f64::consts::PI;
        let mu = kappa * scale;
        let mut a = nalgebra::DMatrix::<f64>::identity(n, n) * (scale * l);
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
