//! The correlation GEMM of Batch-OMP, C = F·Dᵀ (rows × K), with the dictionary packed once.
//!
//! Every block of 256 signals multiplies against the same Dᵀ. A general GEMM
//! (matrixmultiply) repacks both operands on every call, which cost about as much as a
//! third of its kernel here (perf, `patchdict encode` on 100k signals, n = K = 256). This
//! one packs Dᵀ once per dictionary, in panels of [`NR`] atoms, and reads the signals in
//! place: a 6 × 16 FMA kernel broadcasts each signal's entries straight from its row.
//!
//! **Bits.** Each C entry is the FMA chain Σₚ f_p·d_p from zero in p's order, cut into
//! chunks of `KC` = 256 terms whose sums are added in order. That is the arithmetic of
//! matrixmultiply's FMA kernel at its default KC, so on a CPU with FMA the codes keep the
//! bits they had with matrixmultiply; `tests` compare the two bit for bit. Without FMA the
//! GEMM is matrixmultiply's, as before.

/// Atoms per packed panel: two AVX vectors.
pub const NR: usize = 16;
/// Signals per kernel call.
const MR: usize = 6;
/// Terms per FMA chain (matrixmultiply's default `MATMUL_SGEMM_KC` for f32).
const KC: usize = 256;

/// Dᵀ in panels: panel q holds atoms `16q .. 16q + 16` as n rows of 16 (zero past K).
#[derive(Debug, Clone)]
pub struct Packed {
    n: usize,
    k: usize,
    panels: Vec<f32>,
}

impl Packed {
    /// Packs K × n row-major atoms.
    pub fn new(n: usize, k: usize, atoms: &[f32]) -> Packed {
        assert_eq!(atoms.len(), n * k, "dictionary shape");
        let np = k.div_ceil(NR);
        let mut panels = vec![0f32; np * n * NR];
        for (j, a) in atoms.chunks_exact(n.max(1)).enumerate().take(k) {
            let (q, l) = (j / NR, j % NR);
            let panel = &mut panels[q * n * NR..(q + 1) * n * NR];
            for (p, &v) in a.iter().enumerate() {
                panel[p * NR + l] = v;
            }
        }
        Packed { n, k, panels }
    }

    /// Bytes held.
    pub fn bytes(n: usize, k: usize) -> u64 {
        (k.div_ceil(NR) * n * NR * 4) as u64
    }

    /// True when [`Packed::correlate`] runs the FMA kernel here (else it is matrixmultiply's).
    pub fn has_kernel() -> bool {
        #[cfg(target_arch = "x86_64")]
        {
            std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            false
        }
    }

    /// C = F·Dᵀ: `f` is rows × n row-major, `c` receives rows × K row-major (its first
    /// rows·K values). `atoms` is the same dictionary unpacked, for the fallback.
    pub fn correlate(&self, atoms: &[f32], f: &[f32], c: &mut [f32]) {
        let (n, k) = (self.n, self.k);
        let rows = f.len().checked_div(n).unwrap_or(0);
        assert!(f.len() == rows * n && c.len() >= rows * k && atoms.len() == n * k);
        // n = 0 gives no rows: nothing to write.
        if rows == 0 || k == 0 {
            return;
        }
        #[cfg(target_arch = "x86_64")]
        if Packed::has_kernel() {
            // SAFETY: AVX2 and FMA were just detected; the shapes were checked above.
            unsafe { fma::correlate(f.as_ptr(), rows, n, &self.panels, k, c.as_mut_ptr()) };
            return;
        }
        unpacked(atoms, f, rows, n, k, c);
    }
}

/// C = F·Dᵀ by matrixmultiply from the unpacked K × n atoms: the fallback, and the
/// reference the kernel's bits are tested against.
fn unpacked(atoms: &[f32], f: &[f32], rows: usize, n: usize, k: usize, c: &mut [f32]) {
    assert!(f.len() >= rows * n && atoms.len() >= n * k && c.len() >= rows * k);
    // SAFETY: `f` is rows×n row-major (strides n, 1); `atoms` K×n row-major read as
    // Dᵀ, n×K (strides 1, n); `c` holds at least rows×K values written with strides
    // (K, 1). Every index touched lies inside its buffer.
    unsafe {
        matrixmultiply::sgemm(
            rows,
            n,
            k,
            1.0,
            f.as_ptr(),
            n as isize,
            1,
            atoms.as_ptr(),
            1,
            n as isize,
            0.0,
            c.as_mut_ptr(),
            k as isize,
            1,
        );
    }
}

#[cfg(target_arch = "x86_64")]
mod fma {
    use super::{KC, MR, NR};
    use std::arch::x86_64::*;

    /// See [`super::Packed::correlate`].
    ///
    /// # Safety
    /// AVX2 and FMA are present; `f` points at rows × n values, `panels` holds
    /// ⌈K/16⌉·n·16 values, `c` has room for rows × K; rows, n and K are positive.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn correlate(
        f: *const f32,
        rows: usize,
        n: usize,
        panels: &[f32],
        k: usize,
        c: *mut f32,
    ) {
        // Signals outer, panels inner: six signals (6 KiB at n = 256) stay in L1 while the
        // packed dictionary streams past them in order, which the prefetcher follows.
        let np = k.div_ceil(NR);
        let mut i = 0;
        // SAFETY (the whole loop): row i + r < rows of `f` and `c`, column q·16 + l < K for
        // the stored l < cols, by the caller's contract.
        unsafe {
            while i < rows {
                let r = MR.min(rows - i);
                let a = f.add(i * n);
                for q in 0..np {
                    let b = panels[q * n * NR..(q + 1) * n * NR].as_ptr();
                    let cols = NR.min(k - q * NR);
                    let cc = c.add(i * k + q * NR);
                    match r {
                        MR => tile::<MR>(a, n, b, cc, k, cols),
                        1 => tile::<1>(a, n, b, cc, k, cols),
                        2 => tile::<2>(a, n, b, cc, k, cols),
                        3 => tile::<3>(a, n, b, cc, k, cols),
                        4 => tile::<4>(a, n, b, cc, k, cols),
                        _ => tile::<5>(a, n, b, cc, k, cols),
                    }
                }
                i += r;
            }
        }
    }

    /// R signals against one panel: C[r][0..cols] for r < R.
    ///
    /// # Safety
    /// As [`correlate`]: `a` starts R rows of n values, `b` a panel of n × 16, `c` R rows
    /// of stride `ldc` with `cols` ≤ 16 writable values each.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn tile<const R: usize>(
        a: *const f32,
        n: usize,
        b: *const f32,
        c: *mut f32,
        ldc: usize,
        cols: usize,
    ) {
        let mut p0 = 0;
        while p0 < n {
            let p1 = (p0 + KC).min(n);
            let mut acc = [[_mm256_setzero_ps(); 2]; R];
            // SAFETY: p < n indexes row r < R of `a` and row p of the panel.
            unsafe {
                for p in p0..p1 {
                    let b0 = _mm256_loadu_ps(b.add(p * NR));
                    let b1 = _mm256_loadu_ps(b.add(p * NR + 8));
                    for (r, acc) in acc.iter_mut().enumerate() {
                        let x = _mm256_broadcast_ss(&*a.add(r * n + p));
                        acc[0] = _mm256_fmadd_ps(x, b0, acc[0]);
                        acc[1] = _mm256_fmadd_ps(x, b1, acc[1]);
                    }
                }
            }
            for (r, acc) in acc.iter().enumerate() {
                let mut out = [0f32; NR];
                // SAFETY: `out` holds 16 values.
                unsafe {
                    _mm256_storeu_ps(out.as_mut_ptr(), acc[0]);
                    _mm256_storeu_ps(out.as_mut_ptr().add(8), acc[1]);
                }
                // SAFETY: row r of `c` has `cols` writable values from here.
                let row = unsafe { std::slice::from_raw_parts_mut(c.add(r * ldc), cols) };
                if p0 == 0 {
                    row.copy_from_slice(&out[..cols]);
                } else {
                    // Later chunks are added to the sum so far, as matrixmultiply's β = 1.
                    for (y, &v) in row.iter_mut().zip(&out) {
                        *y += v;
                    }
                }
            }
            p0 = p1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn data(len: usize, seed: u64) -> Vec<f32> {
        let mut st = seed;
        (0..len)
            .map(|_| {
                st = crate::hash::lcg(st);
                ((st >> 40) as f32 / (1u64 << 24) as f32) - 0.5
            })
            .collect()
    }

    /// The packed kernel against matrixmultiply, bit for bit, over shapes around the
    /// kernel's tile sizes and the chunk length (n ≤ 256 and beyond).
    #[test]
    fn equals_matrixmultiply_bit_for_bit() {
        for &(rows, n, k) in &[
            (1, 1, 1),
            (5, 3, 7),
            (6, 16, 16),
            (7, 17, 33),
            (256, 256, 256),
            (13, 255, 64),
            (250, 64, 100),
            (11, 257, 31),
            (9, 600, 48),
            (256, 512, 256),
        ] {
            let atoms = data(n * k, (rows * 1000 + n * 10 + k) as u64);
            let f = data(rows * n, 7 + n as u64);
            let p = Packed::new(n, k, &atoms);
            let mut got = vec![f32::NAN; rows * k];
            p.correlate(&atoms, &f, &mut got);
            let mut want = vec![0f32; rows * k];
            unpacked(&atoms, &f, rows, n, k, &mut want);
            let diff = got
                .iter()
                .zip(&want)
                .filter(|(a, b)| a.to_bits() != b.to_bits())
                .count();
            assert_eq!(diff, 0, "rows {rows} n {n} K {k}: {diff} entries differ");
        }
    }
}
