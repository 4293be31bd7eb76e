//! Codes judged as surfaces (the signals issue): a signal is the height field
//! `Σ c_ij φ_ij` over the patch's unit disc, so the error of a code is the L² norm of the
//! surface it misses, relative to the surface's own: `‖Φ(x − x̂)‖ / ‖Φx‖`, with the Gram
//! matrix of the RBF basis over the disc ([`crate::patches::basis::Basis::gram`]). The
//! plane alone (x̂ = 0) scores 1; a coefficient RMSE has no such scale.
//!
//! The baseline a dictionary must beat is PCA with as many components as the code has
//! atoms, fitted on the training rows about the origin (the plane): [`Pca`].

use crate::dict::omp::Codes;
use crate::patches::basis::{Banded, Basis};
use rayon::prelude::*;

/// Rows per parallel chunk of [`SurfaceNorm::add_codes`]: fixed, so that the chunks' sums,
/// added in order, are the same bits for any thread count.
const CHUNK_ROWS: usize = 256;

/// The Gram matrix of one basis over the unit disc, stored by diagonals for its `quad` form.
#[derive(Debug, Clone)]
pub struct SurfaceNorm {
    n: usize,
    diagonals: Diagonals,
}

/// A symmetric matrix by its diagonals: `main[i]` = A[i][i], and for each offset k ≥ 1
/// (ascending) with a nonzero entry, `upper` holds `(k, d)` with `d[i]` = A[i][i + k].
/// The band of a G×G basis is about 4G + 4 wide, but two centres interact only when
/// their supports overlap (within 4W), so most of its diagonals are zero: at G = 16 only
/// 23 of the 69 hold a nonzero entry. Leaving those out drops additions of exact zeros,
/// which change no bit (a sum that starts at +0 never becomes −0, and the values are
/// finite).
#[derive(Debug, Clone)]
struct Diagonals {
    main: Vec<f64>,
    upper: Vec<(usize, Vec<f64>)>,
}

/// Sums of squared surface norms over rows, to divide at the end.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SurfaceError {
    /// Σ ‖Φ(x − x̂)‖².
    pub missed: f64,
    /// Σ ‖Φx‖².
    pub total: f64,
}

impl SurfaceError {
    /// `sqrt(missed / total)`: 0 for exact codes, 1 for the plane alone; NaN for no rows.
    pub fn relative(&self) -> f64 {
        if self.total > 0.0 {
            (self.missed / self.total).sqrt()
        } else {
            f64::NAN
        }
    }
}

impl SurfaceNorm {
    /// For a `grid`×`grid` basis of width `width` in units of R; `None` when the grid is
    /// not one the patch stage can write.
    pub fn new(grid: usize, width: f64) -> Option<SurfaceNorm> {
        if !(2..=crate::patches::params::MAX_GRID).contains(&grid)
            || !width.is_finite()
            || width <= 0.0
        {
            return None;
        }
        Some(SurfaceNorm::of(&Basis::new(grid, width).gram()))
    }

    fn of(gram: &Banded) -> SurfaceNorm {
        let (n, bw) = (gram.n, gram.band + 1);
        let diagonal = |k: usize| -> Vec<f64> { (0..n - k).map(|i| gram.a[i * bw + k]).collect() };
        let upper = (1..=gram.band.min(n.saturating_sub(1)))
            .map(|k| (k, diagonal(k)))
            .filter(|(_, d)| d.iter().any(|&v| v != 0.0))
            .collect();
        SurfaceNorm {
            n,
            diagonals: Diagonals {
                main: diagonal(0),
                upper,
            },
        }
    }

    /// Adds the rows `x` (row-major, `n` = G² each) and their reconstructions `xhat`.
    pub fn add(&self, x: &[f32], xhat: &[f64], acc: &mut SurfaceError) {
        let n = self.n;
        let mut e = vec![0.0; n];
        let mut xd = vec![0.0; n];
        let mut buf = vec![0.0; 2 * n];
        for (xr, hr) in x.chunks_exact(n).zip(xhat.chunks_exact(n)) {
            self.row(xr, hr, &mut xd, &mut e, &mut buf, acc);
        }
    }

    /// `‖Φx‖²` of one signal `x`.
    pub fn norm2(&self, x: &[f32]) -> f64 {
        let xd: Vec<f64> = x.iter().map(|&v| f64::from(v)).collect();
        let mut buf = vec![0.0; self.n];
        quad(&self.diagonals, &xd, &mut buf)
    }

    /// Adds the rows `x` and their codes (row i of `x` is code i) over the K×n `atoms`, in
    /// parallel on the current rayon pool; the sums do not depend on its size.
    pub fn add_codes(&self, atoms: &[f32], x: &[f32], codes: &Codes, acc: &mut SurfaceError) {
        let n = self.n;
        let parts: Vec<SurfaceError> = x
            .par_chunks(CHUNK_ROWS * n)
            .enumerate()
            .map(|(c, xs)| {
                let mut part = SurfaceError::default();
                let (mut xd, mut e, mut hr) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
                let mut buf = vec![0.0; 2 * n];
                for (r, xr) in xs.chunks_exact(n).enumerate() {
                    hr.iter_mut().for_each(|v| *v = 0.0);
                    let (ids, values) = codes.get(c * CHUNK_ROWS + r);
                    for (&a, &v) in ids.iter().zip(values) {
                        let atom = &atoms[a as usize * n..(a as usize + 1) * n];
                        for (o, &d) in hr.iter_mut().zip(atom) {
                            *o += f64::from(v) * f64::from(d);
                        }
                    }
                    self.row(xr, &hr, &mut xd, &mut e, &mut buf, &mut part);
                }
                part
            })
            .collect();
        for p in parts {
            acc.missed += p.missed;
            acc.total += p.total;
        }
    }

    fn row(
        &self,
        xr: &[f32],
        hr: &[f64],
        xd: &mut [f64],
        e: &mut [f64],
        buf: &mut [f64],
        acc: &mut SurfaceError,
    ) {
        for i in 0..xr.len() {
            xd[i] = f64::from(xr[i]);
            e[i] = xd[i] - hr[i];
        }
        let (missed, total) = quad2(&self.diagonals, e, xd, buf);
        acc.missed += missed;
        acc.total += total;
    }
}

crate::dict::simd::multiversion! {
    /// `(aᵀAa, bᵀAb)` with the bits of two [`quad`] calls, `buf` twice x's length. One
    /// pass over the diagonals serves both vectors, four diagonals at a time: each entry
    /// of the two sums stays in a register for four additions, in the order `quad` makes
    /// them (k ascending), so the loads and stores per product fall from four to about two.
    fn quad2(m: &Diagonals, a: &[f64], b: &[f64], buf: &mut [f64]) -> (f64, f64) => quad2_body
}

#[inline(always)]
fn quad2_body(m: &Diagonals, a: &[f64], b: &[f64], buf: &mut [f64]) -> (f64, f64) {
    let n = a.len();
    let b = &b[..n];
    let (sa, sb) = buf[..2 * n].split_at_mut(n);
    sa.iter_mut().for_each(|v| *v = 0.0);
    sb.iter_mut().for_each(|v| *v = 0.0);
    let mut quads = m.upper.chunks_exact(4);
    for q in &mut quads {
        let [(k0, d0), (k1, d1), (k2, d2), (k3, d3)] = [&q[0], &q[1], &q[2], &q[3]];
        let (k0, k1, k2, k3) = (*k0, *k1, *k2, *k3);
        // Entries 0..len meet all four diagonals (k3 is the largest offset); the entries
        // after meet only the first few.
        let len = n - k3;
        let (d0, d1, d2, d3) = (&d0[..len], &d1[..len], &d2[..len], &d3[..len]);
        let (a0, a1, a2, a3) = (
            &a[k0..k0 + len],
            &a[k1..k1 + len],
            &a[k2..k2 + len],
            &a[k3..k3 + len],
        );
        let (b0, b1, b2, b3) = (
            &b[k0..k0 + len],
            &b[k1..k1 + len],
            &b[k2..k2 + len],
            &b[k3..k3 + len],
        );
        let (ta, tb) = (&mut sa[..len], &mut sb[..len]);
        for i in 0..len {
            let mut va = ta[i];
            va += d0[i] * a0[i];
            va += d1[i] * a1[i];
            va += d2[i] * a2[i];
            va += d3[i] * a3[i];
            ta[i] = va;
            let mut vb = tb[i];
            vb += d0[i] * b0[i];
            vb += d1[i] * b1[i];
            vb += d2[i] * b2[i];
            vb += d3[i] * b3[i];
            tb[i] = vb;
        }
        for i in len..n - k0 {
            for (k, d) in q {
                if i + k < n {
                    sa[i] += d[i] * a[i + k];
                    sb[i] += d[i] * b[i + k];
                }
            }
        }
    }
    for (k, d) in quads.remainder() {
        for i in 0..n - k {
            sa[i] += d[i] * a[i + k];
            sb[i] += d[i] * b[i + k];
        }
    }
    for i in 0..n {
        sa[i] = m.main[i] * a[i] + 2.0 * sa[i];
        sb[i] = m.main[i] * b[i] + 2.0 * sb[i];
    }
    (
        crate::dict::simd::dot_f64(a, sa),
        crate::dict::simd::dot_f64(b, sb),
    )
}

crate::dict::simd::multiversion! {
    /// `xᵀAx` for the symmetric matrix A by its diagonals `m`, with `buf` (x's length) as
    /// scratch. By diagonals, every step is elementwise over a contiguous run
    /// (`buf[i] += A[i][i+k]·x[i+k]`), which vectorises at any width with the same bits;
    /// the row-by-row form (`Banded::form`) was one chain of dependent additions and took
    /// 87 % of `encode`'s CPU on a terrain's patches. Then `Σ x_i (A_ii x_i + 2 buf_i)` in
    /// the fixed lanes of [`crate::dict::simd::dot_f64`].
    fn quad(m: &Diagonals, x: &[f64], buf: &mut [f64]) -> f64 => quad_body
}

#[inline(always)]
fn quad_body(m: &Diagonals, x: &[f64], buf: &mut [f64]) -> f64 {
    let n = x.len();
    let buf = &mut buf[..n];
    buf.iter_mut().for_each(|v| *v = 0.0);
    for (k, d) in &m.upper {
        for ((b, &a), &xv) in buf[..n - k].iter_mut().zip(d).zip(&x[*k..]) {
            *b += a * xv;
        }
    }
    for ((b, &a), &xv) in buf.iter_mut().zip(&m.main).zip(x) {
        *b = a * xv + 2.0 * *b;
    }
    crate::dict::simd::dot_f64(x, buf)
}

crate::dict::simd::multiversion! {
    /// `row[j] += a·r[j]` for every term `(a, r)` in order: the second moments' inner loop,
    /// which was half of a one-epoch `train`'s CPU on 257k patch rows. Four terms per pass
    /// over `row`, each entry kept in a register and given the four additions in order, so
    /// the bits are those of one term at a time with a quarter of the loads and stores of
    /// `row`; elementwise, so every vector width gives them too.
    fn moments_row(row: &mut [f64], terms: &[(f64, &[f32])]) => moments_row_body
}

#[inline(always)]
fn moments_row_body(row: &mut [f64], terms: &[(f64, &[f32])]) {
    let len = row.len();
    let mut quads = terms.chunks_exact(4);
    for q in &mut quads {
        let [(a0, r0), (a1, r1), (a2, r2), (a3, r3)] = [q[0], q[1], q[2], q[3]];
        let (r0, r1, r2, r3) = (&r0[..len], &r1[..len], &r2[..len], &r3[..len]);
        for j in 0..len {
            let mut v = row[j];
            v += a0 * f64::from(r0[j]);
            v += a1 * f64::from(r1[j]);
            v += a2 * f64::from(r2[j]);
            v += a3 * f64::from(r3[j]);
            row[j] = v;
        }
    }
    for &(a, r) in quads.remainder() {
        for (v, &b) in row.iter_mut().zip(&r[..len]) {
            *v += a * f64::from(b);
        }
    }
}

/// The top `s` principal directions of the training rows about the origin.
#[derive(Debug, Clone)]
pub struct Pca {
    n: usize,
    /// `s` unit vectors of length n, row-major.
    components: Vec<f64>,
}

/// Streams the second-moment matrix Σ xxᵀ of rows, for [`Pca`].
#[derive(Debug, Clone)]
pub struct Moments {
    n: usize,
    m: Vec<f64>,
}

impl Moments {
    /// An empty sum for rows of length `n`.
    pub fn new(n: usize) -> Moments {
        Moments {
            n,
            m: vec![0.0; n * n],
        }
    }

    /// Adds the rows of `x` (row-major), in parallel on the current rayon pool over the
    /// rows of the sum: each entry adds the rows in order, so the bits do not depend on the
    /// pool's size.
    pub fn add(&mut self, x: &[f32]) {
        let n = self.n;
        // Blocks of rows small enough to stay in cache while every entry row reads them.
        for block in x.chunks(CHUNK_ROWS * n) {
            self.m
                .par_chunks_mut(n)
                .enumerate()
                .for_each_init(Vec::new, |terms, (i, row)| {
                    // The rows with a nonzero i-th entry, in order: those a·r terms are
                    // what each entry adds, one after another.
                    terms.clear();
                    terms.extend(
                        block
                            .chunks_exact(n)
                            .filter(|r| r[i] != 0.0)
                            .map(|r| (f64::from(r[i]), &r[i..])),
                    );
                    moments_row(&mut row[i..], terms);
                });
        }
    }

    /// The top `s` eigenvectors of the sum.
    pub fn pca(&self, s: usize) -> Pca {
        let n = self.n;
        let full = nalgebra::DMatrix::from_fn(n, n, |i, j| {
            if j >= i {
                self.m[i * n + j]
            } else {
                self.m[j * n + i]
            }
        });
        let eig = nalgebra::SymmetricEigen::new(full);
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
        let mut components = Vec::with_capacity(s * n);
        for &k in order.iter().take(s) {
            components.extend(eig.eigenvectors.column(k).iter().copied());
        }
        Pca { n, components }
    }
}

impl Pca {
    /// The projections of the rows of `x` onto the components.
    pub fn reconstruct(&self, x: &[f32]) -> Vec<f64> {
        let n = self.n;
        let mut out = vec![0.0; x.len()];
        for (xr, or) in x.chunks_exact(n).zip(out.chunks_exact_mut(n)) {
            for c in self.components.chunks_exact(n) {
                let dot: f64 = c.iter().zip(xr).map(|(a, &b)| a * f64::from(b)).sum();
                for (o, a) in or.iter_mut().zip(c) {
                    *o += dot * a;
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exact_codes_score_zero_and_the_plane_one() {
        let norm = SurfaceNorm::new(8, 2.0 / 7.0).unwrap();
        let x: Vec<f32> = (0..128).map(|i| ((i * 3) % 5) as f32 - 2.0).collect();
        let exact: Vec<f64> = x.iter().map(|&v| f64::from(v)).collect();
        let mut a = SurfaceError::default();
        norm.add(&x, &exact, &mut a);
        assert!(a.relative() < 1e-12);
        let mut b = SurfaceError::default();
        norm.add(&x, &vec![0.0; 128], &mut b);
        assert!((b.relative() - 1.0).abs() < 1e-12);
    }

    /// The by-diagonals form against the row-by-row one on the default grid's Gram matrix
    /// and on a small dense one, and its AVX2 build against the baseline, bit for bit.
    #[test]
    fn quad_is_the_band_form_and_the_same_bits_in_both_builds() {
        for (g, w) in [(16, 2.0 / 15.0), (3, 1.5), (5, 0.6), (4, 0.2)] {
            let gram = Basis::new(g, w).gram();
            let norm = SurfaceNorm::of(&gram);
            for seed in 0..4u64 {
                let x: Vec<f64> = (0..gram.n as u64)
                    .map(|i| ((i * 37 + seed * 11) % 17) as f64 / 8.0 - 1.0)
                    .collect();
                let mut buf = vec![7.0; gram.n];
                let fast = quad(&norm.diagonals, &x, &mut buf);
                let plain = quad_body(&norm.diagonals, &x, &mut buf);
                let rows = gram.form(&x, &x);
                assert_eq!(fast.to_bits(), plain.to_bits());
                // Every diagonal of the band, the zero ones included: the same bits.
                let bw = gram.band + 1;
                let every = Diagonals {
                    main: norm.diagonals.main.clone(),
                    upper: (1..=gram.band.min(gram.n - 1))
                        .map(|k| (k, (0..gram.n - k).map(|i| gram.a[i * bw + k]).collect()))
                        .collect(),
                };
                assert_eq!(quad(&every, &x, &mut buf).to_bits(), fast.to_bits());
                let y: Vec<f64> = x.iter().map(|v| v * v - 0.5).collect();
                let mut two = vec![3.0; 2 * gram.n];
                let single = (fast, quad(&norm.diagonals, &y, &mut buf));
                for pair in [
                    quad2(&norm.diagonals, &x, &y, &mut two),
                    quad2_body(&norm.diagonals, &x, &y, &mut two),
                ] {
                    assert_eq!(pair.0.to_bits(), single.0.to_bits());
                    assert_eq!(pair.1.to_bits(), single.1.to_bits());
                }
                assert!(
                    (fast - rows).abs() <= 1e-12 * rows.abs(),
                    "{fast} vs {rows}"
                );
            }
        }
    }

    /// The blocked second moments against one row at a time, bit for bit, with zeros in
    /// the rows (skipped) and a count of rows that is not a multiple of four.
    /// The default grid keeps 23 of its 69 diagonals, as the struct's comment says.
    #[test]
    fn the_default_grid_keeps_only_its_nonzero_diagonals() {
        let gram = Basis::new(16, 2.0 / 15.0).gram();
        let norm = SurfaceNorm::of(&gram);
        assert_eq!((gram.band, norm.diagonals.upper.len() + 1), (68, 23));
    }

    #[test]
    fn moments_have_the_bits_of_one_row_at_a_time() {
        let n = 19;
        let x: Vec<f32> = (0..n * 23)
            .map(|i| match i % 7 {
                0 => 0.0,
                k => ((i * 31 % 13) as f32 - 6.0) * 0.37 / k as f32,
            })
            .collect();
        let mut m = Moments::new(n);
        m.add(&x);
        let mut plain = vec![0.0f64; n * n];
        for r in x.chunks_exact(n) {
            for i in 0..n {
                let a = f64::from(r[i]);
                if a == 0.0 {
                    continue;
                }
                for j in i..n {
                    plain[i * n + j] += a * f64::from(r[j]);
                }
            }
        }
        for (a, b) in m.m.iter().zip(&plain) {
            assert_eq!(a.to_bits(), b.to_bits());
        }
    }

    #[test]
    fn pca_recovers_a_low_rank_set() {
        // Rows in the span of two directions: two components reconstruct them exactly.
        let n = 16;
        let (u, v): (Vec<f32>, Vec<f32>) = (0..n).map(|i| (i as f32, (i * i % 7) as f32)).unzip();
        let mut x = Vec::new();
        for k in 0..50 {
            let (a, b) = ((k % 7) as f32 - 3.0, (k % 5) as f32 - 2.0);
            x.extend((0..n).map(|i| a * u[i] + b * v[i]));
        }
        let mut m = Moments::new(n);
        m.add(&x);
        let r = m.pca(2).reconstruct(&x);
        for (a, b) in x.iter().zip(&r) {
            assert!(
                (f64::from(*a) - b).abs() < 1e-6 * (1.0 + b.abs()),
                "{a} vs {b}"
            );
        }
    }
}
