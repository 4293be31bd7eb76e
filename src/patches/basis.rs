//! The Gaussian RBF basis of a patch's height field (paper §II.B), in units of R: the
//! disc of the patch is the unit disc, the G×G centres span `[−1, 1]²` with spacing
//! `Δ = 2/(G − 1)`, and `φ(r) = exp(−(r/w)²)` with `w = W/R`, truncated to zero beyond
//! `r > 2w` (where φ < 0.02). A signal `c` (G² coefficients, in the input's height units)
//! is the surface `f(u, v) = Σ c_ij φ(‖(u, v) − x_ij‖)`.
//!
//! Everything that judges a signal as a *surface* lives here, computed once per (G, w):
//! the thin-plate energy over the disc (the fit's smoothness prior), the Gram matrix over
//! the disc (the squared L² norm of a surface, so `‖Φe‖/‖Φx‖` is the relative surface
//! error), and rendering on a fine grid for pictures and correlations. Both matrices are
//! integrals over the unit disc by a midpoint rule on a grid of [`QUADRATURE_PER_STEP`]
//! nodes per centre spacing, and both are banded like the fit's normal matrix: two
//! truncated Gaussians overlap only when their centres are within 4w, i.e. at most
//! `2s(G + 1)` apart in row-major order with `s = ⌈2w/Δ⌉`.

/// Quadrature nodes per centre spacing and axis. The integrands are smooth on the scale of
/// w ≥ Δ/2; 8 nodes per Δ make the matrices exact to about 1e-4 relative, far below the
/// weights' own tolerance.
pub const QUADRATURE_PER_STEP: usize = 8;

/// The most grid indices per axis that [`Basis::each_within_separable`] takes from its
/// factors (a span of 2⌈2w/Δ⌉ + 1; wider bases take the direct path).
const MAX_SPAN: usize = 17;

/// A G×G basis of width `w` (in units of R).
#[derive(Debug, Clone, PartialEq)]
pub struct Basis {
    g: usize,
    w: f64,
    step: f64,
    s: usize,
    band: usize,
}

/// A symmetric banded `n×n` matrix: row `i` holds `A[i][i..=i+band]` at
/// `a[i·(band+1)..]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Banded {
    /// Rows and columns.
    pub n: usize,
    /// Half-bandwidth.
    pub band: usize,
    /// The upper band, row by row.
    pub a: Vec<f64>,
}

impl Banded {
    /// `xᵀ A y`.
    pub fn form(&self, x: &[f64], y: &[f64]) -> f64 {
        let bw = self.band + 1;
        let mut s = 0.0;
        for i in 0..self.n {
            let row = &self.a[i * bw..(i + 1) * bw];
            s += row[0] * x[i] * y[i];
            let last = (i + self.band).min(self.n - 1);
            for j in i + 1..=last {
                let v = row[j - i];
                s += v * (x[i] * y[j] + x[j] * y[i]);
            }
        }
        s
    }
}

impl Basis {
    /// The basis of a `g`×`g` grid with width `w` in units of R (`g ≥ 2`, `w > 0`).
    pub fn new(g: usize, w: f64) -> Basis {
        let step = 2.0 / (g.max(2) - 1) as f64;
        let s = ((2.0 * w / step).ceil() as usize).min(g.saturating_sub(1));
        // Two centres that both touch one point are up to 4w apart: 2s steps per axis.
        let band = (2 * s * (g + 1)).min((g * g).saturating_sub(1));
        Basis {
            g,
            w,
            step,
            s,
            band,
        }
    }

    /// G.
    pub fn grid(&self) -> usize {
        self.g
    }

    /// G², the signal's length.
    pub fn len(&self) -> usize {
        self.g * self.g
    }

    /// Never: a basis has at least 2×2 centres.
    pub fn is_empty(&self) -> bool {
        self.g == 0
    }

    /// w = W/R.
    pub fn width(&self) -> f64 {
        self.w
    }

    /// The centre spacing Δ in units of R.
    pub fn step(&self) -> f64 {
        self.step
    }

    /// The half-bandwidth of every matrix over this basis, in row-major centre order.
    pub fn band(&self) -> usize {
        self.band
    }

    /// Grid steps per axis within which a centre may touch a point (⌈2w/Δ⌉).
    pub fn reach(&self) -> usize {
        self.s
    }

    /// The centre coordinate of grid index `i`.
    #[inline]
    pub fn centre(&self, i: usize) -> f64 {
        -1.0 + i as f64 * self.step
    }

    /// The grid indices (per axis) whose centres may be within 2w of `x`.
    #[inline]
    pub fn span(&self, x: f64) -> std::ops::RangeInclusive<usize> {
        let f = ((x + 1.0) / self.step).round() as i64;
        let lo = (f - self.s as i64).max(0) as usize;
        let hi = ((f + self.s as i64).max(0) as usize).min(self.g - 1);
        lo..=hi
    }

    /// Calls `f(centre index, du, dv, r²)` for every centre within 2w of `(u, v)`, in
    /// ascending index order (`du = u − centre`).
    #[inline]
    fn each_near(&self, u: f64, v: f64, mut f: impl FnMut(usize, f64, f64, f64)) {
        let cut = 4.0 * self.w * self.w;
        for j in self.span(v) {
            let dv = v - self.centre(j);
            for i in self.span(u) {
                let du = u - self.centre(i);
                let r2 = du * du + dv * dv;
                if r2 <= cut {
                    f(j * self.g + i, du, dv, r2);
                }
            }
        }
    }

    /// Calls `f(centre index, φ)` for every centre within 2w of `(u, v)`, in ascending
    /// index order.
    #[inline]
    pub fn each(&self, u: f64, v: f64, mut f: impl FnMut(usize, f64)) {
        self.each_within(u, v, |i, phi, _| f(i, phi));
    }

    /// [`Basis::each`], also telling whether the centre lies within w of `(u, v)` (what a
    /// fit's coverage counts), from the same squared distance.
    #[inline]
    pub fn each_within(&self, u: f64, v: f64, mut f: impl FnMut(usize, f64, bool)) {
        let w2 = self.w * self.w;
        let inv = 1.0 / w2;
        self.each_near(u, v, |i, _, _, r2| f(i, (-r2 * inv).exp(), r2 <= w2));
    }

    /// [`Basis::each_within`] with φ formed as `exp(−du²/w²)·exp(−dv²/w²)`: the same
    /// function to rounding, from the factors of each grid column and row of the span
    /// (`axis_factors`, two exponentials an axis) instead of one exponential per
    /// centre (about 21 at the default width). What a fit's residual and coverage use,
    /// where the exponentials were a fifth of a small fit.
    #[inline]
    pub fn each_within_separable(&self, u: f64, v: f64, mut f: impl FnMut(usize, f64, bool)) {
        let (su, sv) = (self.span(u), self.span(v));
        let mut eu = [(0.0, 0.0); MAX_SPAN];
        let mut ev = [(0.0, 0.0); MAX_SPAN];
        if !self.axis_factors(u, su.clone(), &mut eu) || !self.axis_factors(v, sv.clone(), &mut ev)
        {
            return self.each_within(u, v, f);
        }
        let w2 = self.w * self.w;
        let cut = 4.0 * w2;
        let (u0, v0) = (*su.start(), *sv.start());
        for j in sv {
            let (dv2, fv) = ev[j - v0];
            for i in su.clone() {
                let (du2, fu) = eu[i - u0];
                let r2 = du2 + dv2;
                if r2 <= cut {
                    f(j * self.g + i, fu * fv, r2 <= w2);
                }
            }
        }
    }

    /// `(d², exp(−d²/w²))` for the offsets `d = x − centre(i)` of the indices in `span`,
    /// into `out`, by the ratio of consecutive factors: `e_{k+1} = e_k·r_k` with
    /// `r_k = exp((2d_kΔ − Δ²)/w²)` and `r_{k+1} = r_k·exp(−2Δ²/w²)`, so two exponentials
    /// and a constant instead of one each (relative error a few ulp per step). False (and
    /// `out` unusable) for a span longer than [`MAX_SPAN`] or ratios that could overflow (a
    /// width far below the spacing).
    #[inline]
    fn axis_factors(
        &self,
        x: f64,
        span: std::ops::RangeInclusive<usize>,
        out: &mut [(f64, f64); MAX_SPAN],
    ) -> bool {
        let (lo, hi) = (*span.start(), *span.end());
        if hi < lo || hi - lo >= MAX_SPAN {
            return hi < lo;
        }
        let inv = 1.0 / (self.w * self.w);
        let step = self.step;
        let d0 = x - self.centre(lo);
        let t = (2.0 * d0 * step - step * step) * inv;
        if t.abs() > 600.0 || d0 * d0 * inv > 600.0 {
            return false;
        }
        let mut e = (-d0 * d0 * inv).exp();
        let mut r = t.exp();
        let q = (-2.0 * step * step * inv).exp();
        for (k, o) in out.iter_mut().take(hi - lo + 1).enumerate() {
            let d = x - self.centre(lo + k);
            *o = (d * d, e);
            e *= r;
            r *= q;
        }
        true
    }

    /// Calls `f(centre index, [φ_uu, φ_uv, φ_vv])` for every centre within 2w of `(u, v)`.
    fn each_second(&self, u: f64, v: f64, mut f: impl FnMut(usize, [f64; 3])) {
        let inv = 1.0 / (self.w * self.w);
        // ∂²/∂u² exp(−(u²+v²)/w²) = (4u²/w⁴ − 2/w²)·φ, and so on.
        let a = 4.0 * inv * inv;
        self.each_near(u, v, |i, du, dv, r2| {
            let p = (-r2 * inv).exp();
            f(
                i,
                [
                    (a * du * du - 2.0 * inv) * p,
                    a * du * dv * p,
                    (a * dv * dv - 2.0 * inv) * p,
                ],
            );
        });
    }

    /// The surface of `c` at `(u, v)`.
    pub fn eval(&self, c: &[f32], u: f64, v: f64) -> f64 {
        let mut f = 0.0;
        self.each(u, v, |i, p| f += f64::from(c[i]) * p);
        f
    }

    /// The midpoint-rule nodes `(u, v)` inside the unit disc and their common weight.
    pub fn disc_nodes(&self) -> (Vec<[f64; 2]>, f64) {
        self.nodes(false)
    }

    /// The midpoint-rule nodes over `[−1, 1]²` (`square`) or inside the unit disc.
    fn nodes(&self, square: bool) -> (Vec<[f64; 2]>, f64) {
        let m = QUADRATURE_PER_STEP * (self.g - 1);
        let h = 2.0 / m as f64;
        let mut nodes = Vec::new();
        for j in 0..m {
            let v = -1.0 + (j as f64 + 0.5) * h;
            for i in 0..m {
                let u = -1.0 + (i as f64 + 0.5) * h;
                if square || u * u + v * v <= 1.0 {
                    nodes.push([u, v]);
                }
            }
        }
        (nodes, h * h)
    }

    fn accumulate(
        &self,
        square: bool,
        mut add: impl FnMut(&Basis, f64, f64, &mut Vec<(usize, [f64; 4])>),
        weights: [f64; 4],
    ) -> Banded {
        let n = self.len();
        let bw = self.band + 1;
        let mut a = vec![0.0; n * bw];
        let (nodes, weight) = self.nodes(square);
        let mut terms = Vec::with_capacity(64);
        for [u, v] in nodes {
            terms.clear();
            add(self, u, v, &mut terms);
            for (x, &(i, pi)) in terms.iter().enumerate() {
                for &(j, pj) in &terms[x..] {
                    // `each` visits centres in ascending order, so j ≥ i.
                    let mut e = 0.0;
                    for k in 0..4 {
                        e += weights[k] * pi[k] * pj[k];
                    }
                    a[i * bw + (j - i)] += weight * e;
                }
            }
        }
        Banded {
            n,
            band: self.band,
            a,
        }
    }

    /// The thin-plate energy over `[−1, 1]²`, the square the centres span, `cᵀTc = ∫ f_uu² +
    /// 2f_uv² + f_vv²`: the fit's smoothness prior ([`crate::patches::fit::Fitter`] says why
    /// the square and not the disc). Planes (and so a patch whose plane is its frame) cost 0.
    pub fn thin_plate(&self) -> Banded {
        self.accumulate(
            true,
            |b, u, v, t| b.each_second(u, v, |i, d| t.push((i, [d[0], d[1], d[2], 0.0]))),
            [1.0, 2.0, 1.0, 0.0],
        )
    }

    /// The Gram matrix over the unit disc, `cᵀGc = ∫ f²`: the squared L² norm of the
    /// surface in (height units)² × R⁻²-normalised area.
    pub fn gram(&self) -> Banded {
        // Store φ in the first slot, zeros elsewhere, so one accumulator serves both.
        self.accumulate(
            false,
            |b, u, v, t| b.each(u, v, |i, p| t.push((i, [p, 0.0, 0.0, 0.0]))),
            [1.0, 0.0, 0.0, 0.0],
        )
    }

    /// The surface of `c` on an `m`×`m` grid over `[−1, 1]²` (row `j` is `v = −1 + …`,
    /// node centres), `NaN` outside the disc: what the pictures draw.
    pub fn render(&self, c: &[f32], m: usize) -> Vec<f64> {
        let h = 2.0 / m as f64;
        let mut out = Vec::with_capacity(m * m);
        for j in 0..m {
            let v = -1.0 + (j as f64 + 0.5) * h;
            for i in 0..m {
                let u = -1.0 + (i as f64 + 0.5) * h;
                out.push(if u * u + v * v <= 1.0 {
                    self.eval(c, u, v)
                } else {
                    f64::NAN
                });
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gram_integrates_the_square_of_a_surface_over_the_disc() {
        let b = Basis::new(16, 2.0 / 15.0);
        let g = b.gram();
        let c: Vec<f32> = (0..b.len()).map(|i| ((i * 7) % 5) as f32 - 2.0).collect();
        let cd: Vec<f64> = c.iter().map(|&v| f64::from(v)).collect();
        // A finer direct sum over the disc.
        let m = 400;
        let h = 2.0 / m as f64;
        let mut direct = 0.0;
        for j in 0..m {
            let v = -1.0 + (j as f64 + 0.5) * h;
            for i in 0..m {
                let u = -1.0 + (i as f64 + 0.5) * h;
                if u * u + v * v <= 1.0 {
                    direct += b.eval(&c, u, v).powi(2) * h * h;
                }
            }
        }
        let banded = g.form(&cd, &cd);
        assert!(
            (banded - direct).abs() < 2e-2 * direct,
            "{banded} vs {direct}"
        );
    }

    #[test]
    fn second_derivatives_match_finite_differences() {
        let b = Basis::new(10, 2.0 / 9.0);
        let k = 4 * 10 + 5;
        let mut c = vec![0.0f32; b.len()];
        c[k] = 1.0;
        let (cu, cv) = (b.centre(5), b.centre(4));
        let e = 1e-4;
        // Points well inside 2w of the centre, so no stencil crosses the truncation.
        for (du, dv) in [(0.0, 0.0), (0.1, -0.05), (-0.2, 0.15), (0.25, 0.25)] {
            let (u, v) = (cu + du, cv + dv);
            let f = |x: f64, y: f64| b.eval(&c, u + x, v + y);
            let fd = [
                (f(e, 0.0) - 2.0 * f(0.0, 0.0) + f(-e, 0.0)) / (e * e),
                (f(e, e) - f(e, -e) - f(-e, e) + f(-e, -e)) / (4.0 * e * e),
                (f(0.0, e) - 2.0 * f(0.0, 0.0) + f(0.0, -e)) / (e * e),
            ];
            let mut an = [0.0; 3];
            b.each_second(u, v, |i, d| {
                if i == k {
                    an = d;
                }
            });
            for q in 0..3 {
                assert!(
                    (an[q] - fd[q]).abs() < 1e-3 * (1.0 + an[q].abs()),
                    "{q}: {an:?} vs {fd:?}"
                );
            }
        }
    }

    #[test]
    fn separable_factors_equal_the_direct_kernel() {
        // Widths from a fraction of the spacing (the overflow guard) to beyond MAX_SPAN
        // (the direct path), points inside, on the edge of and outside the square.
        let mut st = 17u64;
        let mut rnd = || {
            st = crate::hash::lcg(st);
            crate::hash::unit(st) * 2.4 - 1.2
        };
        for (g, w_over_step) in [(16, 1.0), (16, 0.3), (16, 0.02), (9, 2.5), (16, 6.0)] {
            let b = Basis::new(g, w_over_step * 2.0 / (g - 1) as f64);
            for _ in 0..500 {
                let (u, v) = (rnd(), rnd());
                let mut direct = Vec::new();
                b.each_within(u, v, |i, phi, near| direct.push((i, phi, near)));
                let mut fast = Vec::new();
                b.each_within_separable(u, v, |i, phi, near| fast.push((i, phi, near)));
                assert_eq!(
                    direct.len(),
                    fast.len(),
                    "g {g} w/Δ {w_over_step} at ({u}, {v})"
                );
                for (a, c) in direct.iter().zip(&fast) {
                    assert_eq!((a.0, a.2), (c.0, c.2));
                    assert!(
                        (a.1 - c.1).abs() <= 1e-13 * a.1.abs().max(1e-300),
                        "g {g} w/Δ {w_over_step} centre {}: {} vs {}",
                        a.0,
                        a.1,
                        c.1
                    );
                }
            }
        }
    }

    #[test]
    fn the_quadrature_has_converged() {
        // Twice the nodes change the energy of a random surface (over the square, where the
        // prior takes it) by far less than the weights' tolerance.
        let b = Basis::new(10, 2.0 / 9.0);
        let c: Vec<f64> = (0..b.len())
            .map(|i| ((i * 5) % 7) as f64 * 0.3 - 1.0)
            .collect();
        let coarse = b.thin_plate().form(&c, &c);
        let mut fine = 0.0;
        let m = 2 * QUADRATURE_PER_STEP * 9;
        let h = 2.0 / m as f64;
        for j in 0..m {
            let v = -1.0 + (j as f64 + 0.5) * h;
            for i in 0..m {
                let u = -1.0 + (i as f64 + 0.5) * h;
                let mut d = [0.0; 3];
                b.each_second(u, v, |k, p| {
                    for q in 0..3 {
                        d[q] += c[k] * p[q];
                    }
                });
                fine += (d[0] * d[0] + 2.0 * d[1] * d[1] + d[2] * d[2]) * h * h;
            }
        }
        assert!((coarse - fine).abs() < 1e-2 * fine, "{coarse} vs {fine}");
    }
}
