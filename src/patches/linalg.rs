//! The RBF fit's linear algebra (paper §II.B, [`super::fit`]): banded Cholesky solves of
//! the G² normal equations, the dense Cholesky solve of the data-space m×m system, and the
//! sparse-times-dense product that makes the fit's lattice table Φ_L B₀⁻¹ and combines a
//! solution from its rows. Every kernel here keeps a
//! fixed order of operations per result (no FMA), so its AVX2 and plain builds give the same
//! bits. The column Cholesky and the four-term products are checked bit for bit against the
//! plain forms they replaced (the tests below).

use crate::dict::simd::multiversion;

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
    /// for row p, as (row of `m`, weight)) and the dense row-major `m` of rows
    /// of `n`: AXPYs of `n` doubles into zeros, run four rows of `m` at a time
    /// ([`axpy4`], the same bits). `g` is written, not read: its earlier contents do not
    /// matter. Compiled for AVX2 where the CPU has it (no FMA: the same bits either way).
    pub(super) fn phi_times(g: &mut [f64], rows: &[(usize, f64)], starts: &[usize], m: &[f64], n: usize) => phi_times_body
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

/// Solves the `n`×`n` banded SPD system whose row `i` holds `A[i][i..=i+band]` in
/// `a[i·(band+1)..]` (overwritten by its Cholesky factor `U = Lᵀ`), for right-hand side
/// `rhs`.
pub(super) fn solve_banded(a: &mut [f64], rhs: &[f64], n: usize, band: usize) -> Vec<f64> {
    factor_banded(a, n, band);
    substitute_banded(a, rhs, n, band)
}

multiversion! {
    /// The banded Cholesky factorisation in place: `a` (row `i` holding
    /// `A[i][i..=i+band]`) becomes `U` with `UᵀU = A`. Its trailing updates are AXPYs of up
    /// to `band` doubles, compiled for AVX2 where the CPU has it (no FMA: the same bits).
    pub(super) fn factor_banded(a: &mut [f64], n: usize, band: usize) => factor_banded_body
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
pub(super) fn substitute_banded(a: &[f64], rhs: &[f64], n: usize, band: usize) -> Vec<f64> {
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
/// The factorisation runs two columns at a time (right-looking): once columns c and c + 1
/// of L are known, every later entry subtracts both their terms in one pass, in
/// independent, vectorisable row updates. Each entry still subtracts its terms in ascending
/// c from `a_ij` and then divides by `L_jj`, exactly the operations of the row-by-row
/// (left-looking) form, so the bits are the same; the row form's entries waited on one
/// another in a single chain of dependent subtractions and divisions, and one column a pass
/// read and wrote the trailing triangle twice as often. The forward substitution runs by
/// columns for the same reason and with the same bits. Compiled for AVX2 where the CPU has
/// it (no FMA: the same bits).
pub(super) fn solve_dense_spd(k: &mut [f64], rhs: &[f64], n: usize) -> Vec<f64> {
    factor_dense(k, n);
    substitute_dense(k, rhs, n)
}

multiversion! {
    /// The Cholesky factor of [`solve_dense_spd`], in place.
    fn factor_dense(k: &mut [f64], n: usize) => factor_dense_body
}

#[inline(always)]
fn factor_dense_body(k: &mut [f64], n: usize) {
    let mut col = vec![0.0; n];
    let mut next = vec![0.0; n];
    let mut c = 0;
    while c < n {
        let d = k[c * n + c].max(f64::MIN_POSITIVE).sqrt();
        k[c * n + c] = d;
        for i in c + 1..n {
            col[i] = k[i * n + c] / d;
            k[i * n + c] = col[i];
        }
        let c1 = c + 1;
        if c1 == n {
            break;
        }
        // Column c's terms into column c + 1 (its diagonal included), then that column.
        for i in c1..n {
            k[i * n + c1] -= col[i] * col[c1];
        }
        let d1 = k[c1 * n + c1].max(f64::MIN_POSITIVE).sqrt();
        k[c1 * n + c1] = d1;
        for i in c1 + 1..n {
            next[i] = k[i * n + c1] / d1;
            k[i * n + c1] = next[i];
        }
        // Both columns' terms into the rest, column c's first.
        for i in c + 2..n {
            let (a, b) = (col[i], next[i]);
            let row = &mut k[i * n + c + 2..=i * n + i];
            for ((kij, &x), &y) in row.iter_mut().zip(&col[c + 2..=i]).zip(&next[c + 2..=i]) {
                *kij = (*kij - a * x) - b * y;
            }
        }
        c += 2;
    }
}

/// The two triangular solves of [`solve_dense_spd`] with its factor.
fn substitute_dense(k: &[f64], rhs: &[f64], n: usize) -> Vec<f64> {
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
        }
    }
}
