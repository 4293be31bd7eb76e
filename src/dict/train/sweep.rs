//! The online learner's atom update: one Gauss–Seidel sweep of the K-SVD rank-1 step from
//! the statistics A and B, blocked so that most of its work is GEMM.

use crate::dict::simd::{self, multiversion};

/// Atoms per block of the sweep below.
const SWEEP_BLOCK: usize = 32;

/// C (m×n, row stride `ldc`) = β·C + A (m×k, row stride `lda`) · B (k×n, row stride `ldb`),
/// all row-major f64.
#[allow(clippy::too_many_arguments)]
fn dgemm(
    m: usize,
    k: usize,
    n: usize,
    a: &[f64],
    lda: usize,
    b: &[f64],
    ldb: usize,
    beta: f64,
    c: &mut [f64],
    ldc: usize,
) {
    if m == 0 || n == 0 {
        return;
    }
    assert!(a.len() >= (m - 1) * lda + k && b.len() >= k.saturating_sub(1) * ldb + n);
    assert!(c.len() >= (m - 1) * ldc + n);
    // SAFETY: the asserts above keep every element A[i*lda + p], B[p*ldb + j] and
    // C[i*ldc + j] (i < m, p < k, j < n) inside its slice; C does not alias A or B (it is
    // borrowed mutably while they are borrowed shared).
    unsafe {
        matrixmultiply::dgemm(
            m,
            k,
            n,
            1.0,
            a.as_ptr(),
            lda as isize,
            1,
            b.as_ptr(),
            ldb as isize,
            1,
            beta,
            c.as_mut_ptr(),
            ldc as isize,
            1,
        );
    }
}

/// One block-coordinate sweep of the K-SVD rank-1 step from the statistics,
/// d_j ← normalise(b_j − D a_j + d_j A_jj), atoms in order, each seeing the atoms updated
/// before it (Gauss–Seidel, as approximate K-SVD updates them).
///
/// P = A·D comes from one GEMM; after each block of [`SWEEP_BLOCK`] atoms the block's
/// changes reach the later rows of P through another GEMM, and within a block through a
/// few axpys. That is the same update as the plain per-atom loop with ~1/16 of its
/// scalar work.
pub(super) fn update_atoms(
    d: &mut [f64],
    a: &[f64],
    b: &[f64],
    k: usize,
    n: usize,
    p: &mut Vec<f64>,
) {
    p.resize(k * n, 0.0);
    dgemm(k, k, n, a, k, d, n, 0.0, p, n);
    let mut delta = vec![0f64; SWEEP_BLOCK * n];
    let mut j0 = 0;
    while j0 < k {
        let j1 = (j0 + SWEEP_BLOCK).min(k);
        sweep_block(d, a, b, k, n, p, &mut delta, j0, j1);
        if j1 < k {
            let (_, later) = p.split_at_mut(j1 * n);
            dgemm(
                k - j1,
                j1 - j0,
                n,
                &a[j1 * k + j0..],
                k,
                &delta,
                n,
                1.0,
                later,
                n,
            );
        }
        j0 = j1;
    }
}

multiversion! {
    #[allow(clippy::too_many_arguments)]
    fn sweep_block(
        d: &mut [f64],
        a: &[f64],
        b: &[f64],
        k: usize,
        n: usize,
        p: &mut [f64],
        delta: &mut [f64],
        j0: usize,
        j1: usize,
    ) => sweep_block_impl
}

#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn sweep_block_impl(
    d: &mut [f64],
    a: &[f64],
    b: &[f64],
    k: usize,
    n: usize,
    p: &mut [f64],
    delta: &mut [f64],
    j0: usize,
    j1: usize,
) {
    for j in j0..j1 {
        let pj = &mut p[j * n..(j + 1) * n];
        // Changes of this block's earlier atoms.
        for i in j0..j {
            let aji = a[j * k + i];
            if aji != 0.0 {
                simd::axpy_f64(pj, aji, &delta[(i - j0) * n..(i - j0 + 1) * n]);
            }
        }
        let dl = &mut delta[(j - j0) * n..(j - j0 + 1) * n];
        dl.iter_mut().for_each(|v| *v = 0.0);
        let ajj = a[j * k + j];
        if ajj <= 0.0 {
            // Unused since it was (re)set: keep it.
            continue;
        }
        let dj = &mut d[j * n..(j + 1) * n];
        // u = b_j − P_j + A_jj d_j, kept in delta's row until normalised.
        for ((u, (&bv, &pv)), &dv) in dl
            .iter_mut()
            .zip(b[j * n..].iter().zip(pj.iter()))
            .zip(dj.iter())
        {
            *u = bv - pv + ajj * dv;
        }
        let norm = simd::dot_f64(dl, dl).sqrt();
        if norm > 1e-12 && norm.is_finite() {
            for (u, dv) in dl.iter_mut().zip(dj.iter_mut()) {
                let new = *u / norm;
                *u = new - *dv;
                *dv = new;
            }
        } else {
            dl.iter_mut().for_each(|v| *v = 0.0);
        }
    }
}
