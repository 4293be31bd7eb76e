//! Batch-OMP sparse coding (Rubinstein, Zibulevsky & Elad 2008, as in OMP-Box): the paper's
//! eq. 1 sub-problem, min ‖f − Dx‖₂ s.t. ‖x‖₀ ≤ s, for many signals against one dictionary.
//!
//! Per dictionary the Gram matrix G = DᵀD is computed once; per block of signals the
//! correlations DᵀF come from one GEMM. Each signal then grows a Cholesky factor of G_II one
//! row per selected atom and updates its correlations as α = α⁰ − G_I·c, so the residual is
//! never formed inside the loop. Storage is f32; the Cholesky factor and the least-squares
//! solve run in f64, where cancellation would otherwise cost digits.
//!
//! Signals are cut into fixed blocks of [`BLOCK`] rows and each block is coded by exactly the
//! same arithmetic whichever thread runs it, so codes are identical for any thread count.

use super::gemm::Packed;
use super::simd::{self, multiversion};
use rayon::prelude::*;

/// Signals per GEMM block and per parallel task.
pub const BLOCK: usize = 256;
/// The most atoms a dictionary may have: codes store atom indices as u16.
pub const MAX_ATOMS: usize = 1 << 16;

/// A dictionary: `k` unit-norm atoms of dimension `n`, atom j at `atoms[j*n..(j+1)*n]`
/// (K × n, C order, the layout of `dictionary.npy`), with its Gram matrix.
#[derive(Debug, Clone)]
pub struct Dictionary {
    /// Signal dimension.
    pub n: usize,
    /// Number of atoms.
    pub k: usize,
    /// K × n, row-major.
    pub atoms: Vec<f32>,
    /// K × K, G = D Dᵀ in this layout (symmetric).
    pub gram: Vec<f32>,
    /// G's diagonal, in f64: read once per OMP step, where a row of G would be a cache miss.
    diag: Vec<f64>,
    /// Dᵀ packed once for the correlation GEMM of every block.
    packed: Packed,
}

impl Dictionary {
    /// Wraps K × n atoms and computes their Gram matrix.
    pub fn new(n: usize, k: usize, atoms: Vec<f32>) -> Dictionary {
        assert_eq!(atoms.len(), n * k, "dictionary shape");
        let mut gram = vec![0f32; k * k];
        // SAFETY: `atoms` is K×n row-major (row stride n, column stride 1) and is read as
        // both A (K×n) and Bᵀ (n×K: row stride 1, column stride n); `gram` is K×K row-major
        // with room for exactly k*k values. All strides stay inside the two buffers.
        unsafe {
            matrixmultiply::sgemm(
                k,
                n,
                k,
                1.0,
                atoms.as_ptr(),
                n as isize,
                1,
                atoms.as_ptr(),
                1,
                n as isize,
                0.0,
                gram.as_mut_ptr(),
                k as isize,
                1,
            );
        }
        let packed = Packed::new(n, k, &atoms);
        let diag = (0..k).map(|j| gram[j * k + j] as f64).collect();
        Dictionary {
            n,
            k,
            atoms,
            gram,
            diag,
            packed,
        }
    }

    /// Atom `j`.
    pub fn atom(&self, j: usize) -> &[f32] {
        &self.atoms[j * self.n..(j + 1) * self.n]
    }

    /// The largest |⟨d_i, d_j⟩| over i ≠ j, and a pair reaching it.
    pub fn max_coherence(&self) -> (f32, usize, usize) {
        let k = self.k;
        let mut best = (0f32, 0, 0);
        for i in 0..k {
            for j in i + 1..k {
                let g = self.gram[i * k + j].abs();
                if g > best.0 {
                    best = (g, i, j);
                }
            }
        }
        best
    }
}

/// The sparse codes of a run of signals: at most `s` (atom, value) pairs per signal.
#[derive(Debug, Clone, Default)]
pub struct Codes {
    /// The sparsity bound the slots were sized for.
    pub s: usize,
    /// Signal i's atoms are `atoms[i*s .. i*s + nnz[i]]`.
    pub atoms: Vec<u32>,
    /// The matching coefficients.
    pub values: Vec<f32>,
    /// How many slots of each signal are used.
    pub nnz: Vec<u16>,
    /// ‖f − Dx‖² of each signal, computed from the stored f32 values.
    pub residual2: Vec<f64>,
}

impl Codes {
    /// Room for `m` signals of sparsity `s`.
    pub fn resize(&mut self, m: usize, s: usize) {
        self.s = s;
        self.atoms.resize(m * s, 0);
        self.values.resize(m * s, 0.0);
        self.nnz.resize(m, 0);
        self.residual2.resize(m, 0.0);
    }

    /// Number of signals held.
    pub fn len(&self) -> usize {
        self.nnz.len()
    }

    /// True when no signal is held.
    pub fn is_empty(&self) -> bool {
        self.nnz.is_empty()
    }

    /// Signal i's (atoms, values).
    pub fn get(&self, i: usize) -> (&[u32], &[f32]) {
        let a = i * self.s;
        let e = a + self.nnz[i] as usize;
        (&self.atoms[a..e], &self.values[a..e])
    }

    /// Bytes held per signal of sparsity `s`.
    pub fn bytes_per_signal(s: usize) -> u64 {
        (s * 8 + 2 + 8) as u64
    }
}

/// Per-task scratch: the block's correlations and one signal's working set. Sized by K
/// and s, never by the number of signals.
struct Scratch {
    corr: Vec<f32>,
    alpha: Vec<f32>,
    chol: Vec<f64>,
    w: Vec<f64>,
    c: Vec<f64>,
    /// L⁻¹ α⁰_I, grown one entry per step.
    z: Vec<f64>,
    /// 1 / L_rr: divisions are slow and serial, so each diagonal is inverted once.
    inv: Vec<f64>,
    sel: Vec<usize>,
    /// −c as f32, the update's coefficients.
    coef: Vec<f32>,
    /// `u32::MAX` per atom, 0 while it is selected: the update zeroes those correlations.
    keep: Vec<u32>,
}

impl Scratch {
    fn new(k: usize, s: usize) -> Scratch {
        Scratch {
            corr: vec![0.0; BLOCK * k],
            alpha: vec![0.0; k],
            chol: vec![0.0; s * s],
            w: vec![0.0; s],
            c: vec![0.0; s],
            z: vec![0.0; s],
            inv: vec![0.0; s],
            sel: Vec::with_capacity(s),
            coef: Vec::with_capacity(s),
            keep: vec![u32::MAX; k],
        }
    }
}

/// Bytes of scratch one coding task holds.
pub fn scratch_bytes(k: usize, s: usize) -> u64 {
    ((BLOCK * k + 2 * k + s) * 4 + (s * s + 4 * s) * 8 + s * 8) as u64
}

/// Codes `signals` (m × n, row-major) with at most `s` atoms each into `codes`, in
/// parallel on the current rayon pool.
pub fn encode(dict: &Dictionary, signals: &[f32], s: usize, codes: &mut Codes) {
    let n = dict.n;
    let m = signals.len() / n;
    codes.resize(m, s);
    let s = s.min(dict.k);
    let slots = codes.s;
    signals
        .par_chunks(BLOCK * n)
        .zip(codes.atoms.par_chunks_mut(BLOCK * slots))
        .zip(codes.values.par_chunks_mut(BLOCK * slots))
        .zip(codes.nnz.par_chunks_mut(BLOCK))
        .zip(codes.residual2.par_chunks_mut(BLOCK))
        .for_each_init(
            || Scratch::new(dict.k, s.max(1)),
            |scr, ((((f, atoms), values), nnz), r2)| {
                encode_block(dict, f, s, slots, scr, atoms, values, nnz, r2);
            },
        );
}

multiversion! {
    #[allow(clippy::too_many_arguments)]
    fn encode_block(
        dict: &Dictionary,
        f: &[f32],
        s: usize,
        slots: usize,
        scr: &mut Scratch,
        atoms: &mut [u32],
        values: &mut [f32],
        nnz: &mut [u16],
        r2: &mut [f64],
    ) => encode_block_impl
}

#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn encode_block_impl(
    dict: &Dictionary,
    f: &[f32],
    s: usize,
    slots: usize,
    scr: &mut Scratch,
    atoms: &mut [u32],
    values: &mut [f32],
    nnz: &mut [u16],
    r2: &mut [f64],
) {
    let (n, k) = (dict.n, dict.k);
    let rows = f.len() / n;
    dict.packed
        .correlate(&dict.atoms, f, &mut scr.corr[..rows * k]);
    for i in 0..rows {
        let x = &f[i * n..(i + 1) * n];
        let got = omp_one(
            dict,
            i,
            s,
            scr,
            &mut atoms[i * slots..(i + 1) * slots],
            &mut values[i * slots..(i + 1) * slots],
        );
        nnz[i] = got as u16;
        // The residual from the stored f32 values, so that it is the error a reader of the
        // codes will see (n·s flops, small beside the GEMM's n·K), in one pass.
        scr.coef.clear();
        scr.coef
            .extend(values[i * slots..i * slots + got].iter().map(|&v| -v));
        let idx = &atoms[i * slots..i * slots + got];
        r2[i] = simd::residual_sq(x, &scr.coef, &dict.atoms, idx);
    }
}

/// Batch-OMP for the block's signal `i`, whose correlations α⁰ are row i of `scr.corr`.
/// Returns the number of atoms selected.
#[inline(always)]
fn omp_one(
    dict: &Dictionary,
    i: usize,
    s: usize,
    scr: &mut Scratch,
    atoms: &mut [u32],
    values: &mut [f32],
) -> usize {
    let k = dict.k;
    let g = &dict.gram;
    let Scratch {
        corr,
        alpha,
        chol,
        w,
        c,
        z,
        inv,
        sel,
        coef,
        keep,
        ..
    } = scr;
    let alpha0 = &corr[i * k..(i + 1) * k];
    alpha.copy_from_slice(alpha0);
    sel.clear();
    // The largest |α|, kept from the update that computed α.
    let mut best = simd::max_abs(alpha0);
    // Tiny-correlation exit: below this the signal is represented to f32 precision.
    let tiny = best * 1e-6;
    for step in 0..s {
        let Some(j) = simd::argmax_abs_known(alpha, best, tiny) else {
            break;
        };
        let gjj = dict.diag[j];
        if step == 0 {
            if gjj <= 0.0 {
                break;
            }
            chol[0] = gjj.sqrt();
        } else {
            // Solve L w = G_{I,j}; the new row of L is [wᵀ, sqrt(G_jj − wᵀw)].
            for r in 0..step {
                let row = &chol[r * s..r * s + r];
                let mut v = g[sel[r] * k + j] as f64;
                for (l, wq) in row.iter().zip(w.iter()) {
                    v -= l * wq;
                }
                w[r] = v * inv[r];
            }
            let ww: f64 = w[..step].iter().map(|v| v * v).sum();
            let d2 = gjj - ww;
            // Dependent on the atoms already chosen: adding it cannot lower the error.
            if d2 <= 1e-7 * gjj {
                break;
            }
            chol[step * s..step * s + step].copy_from_slice(&w[..step]);
            chol[step * s + step] = d2.sqrt();
        }
        inv[step] = 1.0 / chol[step * s + step];
        sel.push(j);
        let len = step + 1;
        // c = (L Lᵀ)⁻¹ α⁰_I. The forward half z = L⁻¹ α⁰_I only gains an entry per step
        // (L only gains a row); the back half is solved afresh.
        let mut v = alpha0[j] as f64;
        for (l, zq) in chol[step * s..step * s + step].iter().zip(z.iter()) {
            v -= l * zq;
        }
        z[step] = v * inv[step];
        for r in (0..len).rev() {
            let mut v = z[r];
            for q in r + 1..len {
                v -= chol[q * s + r] * c[q];
            }
            c[r] = v * inv[r];
        }
        if len == s {
            break;
        }
        // α = α⁰ − G_I c (G's rows are its columns: it is symmetric), with the selected
        // atoms' correlations zeroed, in one pass that also finds the next max |α|.
        keep[j] = 0;
        coef.clear();
        coef.extend(c[..len].iter().map(|&v| -(v as f32)));
        best = simd::omp_update_max(alpha, alpha0, coef, g, k, sel, keep);
    }
    for (r, &j) in sel.iter().enumerate() {
        atoms[r] = j as u32;
        values[r] = c[r] as f32;
        keep[j] = u32::MAX;
    }
    sel.len()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A tiny deterministic generator for test data.
    pub(crate) struct Lcg(pub u64);
    impl Lcg {
        pub(crate) fn next(&mut self) -> f64 {
            self.0 = crate::hash::lcg(self.0);
            crate::hash::unit(self.0)
        }
        pub(crate) fn normal(&mut self) -> f64 {
            let (u, v) = (self.next().max(1e-300), self.next());
            (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
        }
    }

    fn random_dict(n: usize, k: usize, rng: &mut Lcg) -> Dictionary {
        let mut a = vec![0f32; n * k];
        for j in 0..k {
            let col: Vec<f64> = (0..n).map(|_| rng.normal()).collect();
            let norm = col.iter().map(|v| v * v).sum::<f64>().sqrt();
            for i in 0..n {
                a[j * n + i] = (col[i] / norm) as f32;
            }
        }
        Dictionary::new(n, k, a)
    }

    /// Plain OMP with an explicit residual and a fresh least-squares solve per step.
    fn naive_omp(d: &Dictionary, x: &[f32], s: usize) -> (Vec<usize>, Vec<f64>) {
        let n = d.n;
        let mut sel: Vec<usize> = Vec::new();
        let mut coef = Vec::new();
        let mut r: Vec<f64> = x.iter().map(|&v| v as f64).collect();
        for _ in 0..s {
            let (mut j, mut best) = (0, -1.0);
            for t in 0..d.k {
                if sel.contains(&t) {
                    continue;
                }
                let c: f64 = d.atom(t).iter().zip(&r).map(|(&a, b)| a as f64 * b).sum();
                if c.abs() > best {
                    best = c.abs();
                    j = t;
                }
            }
            sel.push(j);
            let m = nalgebra::DMatrix::from_fn(n, sel.len(), |i, c| d.atom(sel[c])[i] as f64);
            let b = nalgebra::DVector::from_fn(n, |i, _| x[i] as f64);
            let sol = m.clone().svd(true, true).solve(&b, 1e-12).expect("lstsq");
            coef = sol.iter().copied().collect();
            let fit = m * sol;
            r = (0..n).map(|i| x[i] as f64 - fit[i]).collect();
        }
        (sel, coef)
    }

    #[test]
    fn matches_naive_least_squares_omp() {
        let mut rng = Lcg(42);
        for &(n, k, s) in &[(20usize, 50usize, 3usize), (64, 128, 8), (16, 32, 6)] {
            let d = random_dict(n, k, &mut rng);
            let m = 300;
            let f: Vec<f32> = (0..m * n).map(|_| rng.normal() as f32).collect();
            let mut codes = Codes::default();
            encode(&d, &f, s, &mut codes);
            for i in 0..m {
                let x = &f[i * n..(i + 1) * n];
                let (sel, coef) = naive_omp(&d, x, s);
                let (atoms, values) = codes.get(i);
                let full = atoms.len() == s.min(n);
                assert!(full, "signal {i}: {} atoms of {s}", atoms.len());
                let mut a: Vec<(u32, f32)> = atoms.iter().copied().zip(values.to_vec()).collect();
                let mut b: Vec<(u32, f64)> =
                    sel.iter().map(|&j| j as u32).zip(coef.clone()).collect();
                a.sort_by_key(|p| p.0);
                b.sort_by_key(|p| p.0);
                for (p, q) in a.iter().zip(&b) {
                    assert_eq!(p.0, q.0, "signal {i}: atoms differ ({n}x{k}, s={s})");
                    assert!(
                        (p.1 as f64 - q.1).abs() < 2e-4 * (1.0 + q.1.abs()),
                        "signal {i} ({n}x{k}, s={s}): {} vs {}",
                        p.1,
                        q.1
                    );
                }
                // The residual it reports is the real one.
                let mut r2 = 0.0;
                for (t, &xt) in x.iter().enumerate() {
                    let mut v = xt as f64;
                    for (&j, &c) in atoms.iter().zip(values) {
                        v -= c as f64 * d.atom(j as usize)[t] as f64;
                    }
                    r2 += v * v;
                }
                assert!((r2 - codes.residual2[i]).abs() < 1e-4 * (1.0 + r2));
            }
        }
    }

    #[test]
    fn recovers_noiseless_sparse_signals_exactly() {
        let mut rng = Lcg(7);
        let (n, k, s) = (128usize, 256usize, 5usize);
        let d = random_dict(n, k, &mut rng);
        let m = 500;
        let mut f = vec![0f32; m * n];
        let mut truth = Vec::new();
        for i in 0..m {
            let mut sup: Vec<u32> = Vec::new();
            while sup.len() < s {
                let j = (rng.next() * k as f64) as u32 % k as u32;
                if !sup.contains(&j) {
                    sup.push(j);
                }
            }
            let vals: Vec<f64> = (0..s)
                .map(|_| (1.0 + rng.next()) * if rng.next() < 0.5 { -1.0 } else { 1.0 })
                .collect();
            for (&j, &v) in sup.iter().zip(&vals) {
                for t in 0..n {
                    f[i * n + t] += (v * d.atom(j as usize)[t] as f64) as f32;
                }
            }
            sup.sort();
            truth.push(sup);
        }
        let mut codes = Codes::default();
        encode(&d, &f, s, &mut codes);
        let mut exact = 0;
        for (i, sup) in truth.iter().enumerate() {
            let mut got = codes.get(i).0.to_vec();
            got.sort();
            if &got == sup {
                exact += 1;
                assert!(codes.residual2[i] < 1e-8, "{}", codes.residual2[i]);
            }
        }
        assert_eq!(exact, m, "every support recovered");
    }

    #[test]
    fn zero_and_dependent_signals_stop_early() {
        let mut rng = Lcg(3);
        let d0 = random_dict(8, 4, &mut rng);
        // Atom 3 duplicates atom 0: once 0 is chosen, 3 is dependent.
        let mut a = d0.atoms.clone();
        let first: Vec<f32> = d0.atom(0).to_vec();
        a[24..32].copy_from_slice(&first);
        let d = Dictionary::new(8, 4, a);
        let mut f = vec![0f32; 16];
        f[8..].copy_from_slice(&first);
        let mut codes = Codes::default();
        encode(&d, &f, 4, &mut codes);
        assert_eq!(codes.nnz[0], 0, "a zero signal takes no atom");
        assert_eq!(codes.nnz[1], 1, "an atom's own signal takes one");
        assert!(codes.residual2[1] < 1e-10);
    }

    #[test]
    fn identical_for_any_thread_count() {
        let mut rng = Lcg(9);
        let d = random_dict(32, 64, &mut rng);
        let f: Vec<f32> = (0..1000 * 32).map(|_| rng.normal() as f32).collect();
        let run = |t: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(t)
                .build()
                .expect("pool");
            let mut c = Codes::default();
            pool.install(|| encode(&d, &f, 6, &mut c));
            c
        };
        let (a, b) = (run(1), run(3));
        assert_eq!(a.atoms, b.atoms);
        assert_eq!(a.values, b.values);
        assert_eq!(a.residual2, b.residual2);
    }
}
