//! Small vector kernels for the coding and learning loops, and run-time dispatch to an
//! AVX2 build of the hot loops.
//!
//! Rust's default x86-64 target has only SSE2. The hot loops are written once, as plain
//! Rust with explicit lanes, and compiled twice: as is, and inside a
//! `#[target_feature(enable = "avx2")]` function chosen at run time when the CPU has it.
//! No fused multiply-add is used and every reduction has a fixed lane structure, so both
//! builds compute the same bits: these loops do not depend on the CPU, the thread count or
//! which build ran. (The GEMMs come from matrixmultiply, which picks FMA kernels by CPU, so
//! a machine of another kind may differ in the last bits; on one machine results repeat.)

/// Lanes of every reduction below (a fixed order of additions, whatever the vector width).
pub const LANES: usize = 16;

/// True when the AVX2 builds can run here.
#[inline]
pub fn has_avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Defines `$name`, which runs `$body` compiled for AVX2 when the CPU has it and for the
/// baseline otherwise. The body is an `#[inline(always)]` function, so everything it calls
/// that is also `#[inline(always)]` is compiled for the same target.
macro_rules! multiversion {
    ($(#[$m:meta])* $vis:vis fn $name:ident($($arg:ident : $t:ty),* $(,)?) $(-> $ret:ty)? => $body:path) => {
        $(#[$m])*
        $vis fn $name($($arg: $t),*) $(-> $ret)? {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx2")]
                unsafe fn avx2($($arg: $t),*) $(-> $ret)? {
                    $body($($arg),*)
                }
                if $crate::dict::simd::has_avx2() {
                    // SAFETY: `avx2` only requires the AVX2 instructions, whose presence
                    // was just checked at run time.
                    return unsafe { avx2($($arg),*) };
                }
            }
            $body($($arg),*)
        }
    };
}
pub(crate) use multiversion;

/// y += a·x (f32).
#[inline(always)]
pub fn axpy_f32(y: &mut [f32], a: f32, x: &[f32]) {
    for (y, &x) in y.iter_mut().zip(x) {
        *y += a * x;
    }
}

/// y += a·x (f64).
#[inline(always)]
pub fn axpy_f64(y: &mut [f64], a: f64, x: &[f64]) {
    for (y, &x) in y.iter_mut().zip(x) {
        *y += a * x;
    }
}

/// y += a·x for f32 x, in f64.
#[inline(always)]
pub fn axpy_f64_f32(y: &mut [f64], a: f64, x: &[f32]) {
    for (y, &x) in y.iter_mut().zip(x) {
        *y += a * x as f64;
    }
}

/// max |x_i| (0 for an empty slice). The maximum is exact, so the AVX2 path and the lane
/// loop give the same value; the compiler does not vectorise the loop's select at
/// opt-level 2, hence the explicit path.
#[inline(always)]
pub fn max_abs(x: &[f32]) -> f32 {
    #[cfg(target_arch = "x86_64")]
    if has_avx2() {
        // SAFETY: AVX2 (which implies AVX) was just detected on this CPU.
        return unsafe { avx2::max_abs(x) };
    }
    max_abs_lanes(x)
}

#[inline(always)]
fn max_abs_lanes(x: &[f32]) -> f32 {
    let mut m = [0f32; LANES];
    let mut chunks = x.chunks_exact(LANES);
    for c in &mut chunks {
        for l in 0..LANES {
            let v = c[l].abs();
            m[l] = if v > m[l] { v } else { m[l] };
        }
    }
    let mut best = 0f32;
    for &v in m.iter().chain(chunks.remainder().iter()) {
        let v = v.abs();
        best = if v > best { v } else { best };
    }
    best
}

/// The first index of a largest |x_i| when the caller knows that maximum `best` (from
/// [`max_abs`] or [`omp_update_max`]); `None` when `best` ≤ `floor` or is NaN. Picks what
/// [`argmax_abs`] picks.
#[inline(always)]
pub fn argmax_abs_known(x: &[f32], best: f32, floor: f32) -> Option<usize> {
    if best <= floor || best.is_nan() {
        return None;
    }
    #[cfg(target_arch = "x86_64")]
    if has_avx2() {
        // SAFETY: AVX2 (which implies AVX) was just detected on this CPU.
        return Some(unsafe { avx2::first_abs_eq(x, best) });
    }
    Some(x.iter().position(|v| v.abs() == best).unwrap_or(0))
}

/// The first index of the largest |x_i|, and that value; `None` when every |x_i| ≤ `floor`.
/// Two passes, both vectorisable: the maximum by lanes ([`max_abs`]), then the first chunk
/// holding a value of that size. That picks what a scalar "first strictly greater" scan
/// picks (NaNs are never chosen: no comparison with one holds).
#[inline(always)]
pub fn argmax_abs(x: &[f32], floor: f32) -> Option<(usize, f32)> {
    let best = max_abs(x);
    if best <= floor || best.is_nan() {
        return None;
    }
    #[cfg(target_arch = "x86_64")]
    if has_avx2() {
        // SAFETY: AVX2 (which implies AVX) was just detected on this CPU.
        return Some((unsafe { avx2::first_abs_eq(x, best) }, best));
    }
    Some((x.iter().position(|v| v.abs() == best).unwrap_or(0), best))
}

/// Batch-OMP's correlation update in one pass: α_i = α⁰_i + Σ_r a_r·G[sel_r, i], then
/// α_i = 0 where `keep_i` is 0, and returns max_i |α_i| (0 when `k` is 0).
///
/// Each α_i gets exactly the operations of a copy of α⁰ followed by one [`axpy_f32`] per
/// selected row in `sel`'s order and the zeroing of the selected entries (a multiply then an
/// add, no FMA), so the bits equal that sequence's; the maximum is exact, so its order does
/// not matter. One pass instead of `sel.len() + 2` keeps α in registers (§II.C: OMP, eq. 1).
///
/// `g` is K × K row-major (`k` its side); `keep` is 0 or `u32::MAX` per entry.
#[inline(always)]
pub fn omp_update_max(
    alpha: &mut [f32],
    alpha0: &[f32],
    a: &[f32],
    g: &[f32],
    k: usize,
    sel: &[usize],
    keep: &[u32],
) -> f32 {
    assert!(alpha.len() == k && alpha0.len() == k && keep.len() == k && g.len() >= k * k);
    assert!(a.len() == sel.len() && sel.iter().all(|&j| j < k));
    #[cfg(target_arch = "x86_64")]
    if has_avx2() {
        // SAFETY: AVX2 was just detected; the shapes were checked above.
        return unsafe { avx2::omp_update_max(alpha, alpha0, a, g, k, sel, keep) };
    }
    for i in 0..k {
        let mut v = alpha0[i];
        for (&ar, &j) in a.iter().zip(sel) {
            v += ar * g[j * k + i];
        }
        alpha[i] = if keep[i] != 0 { v } else { 0.0 };
    }
    max_abs_lanes(alpha)
}

/// Explicit AVX kernels for the loops above whose results are exact (maxima and
/// comparisons), so that they equal the plain loops bit for bit.
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::*;

    /// |x| of 8 lanes: the sign bit cleared.
    #[inline]
    #[target_feature(enable = "avx2")]
    fn abs8(v: __m256) -> __m256 {
        _mm256_andnot_ps(_mm256_set1_ps(-0.0), v)
    }

    /// max |x_i|, 0 for an empty slice. `_mm256_max_ps(v, m)` is `v > m ? v : m` per lane,
    /// the plain loop's rule (a NaN is never taken).
    #[target_feature(enable = "avx2")]
    pub(super) fn max_abs(x: &[f32]) -> f32 {
        let mut m0 = _mm256_setzero_ps();
        let mut m1 = _mm256_setzero_ps();
        let mut chunks = x.chunks_exact(16);
        for c in &mut chunks {
            // SAFETY: `c` holds 16 f32s; unaligned loads of 8 from offsets 0 and 8.
            let (a, b) = unsafe {
                (
                    _mm256_loadu_ps(c.as_ptr()),
                    _mm256_loadu_ps(c.as_ptr().add(8)),
                )
            };
            m0 = _mm256_max_ps(abs8(a), m0);
            m1 = _mm256_max_ps(abs8(b), m1);
        }
        let m = _mm256_max_ps(m1, m0);
        let mut lanes = [0f32; 8];
        // SAFETY: `lanes` has room for 8 f32s.
        unsafe { _mm256_storeu_ps(lanes.as_mut_ptr(), m) };
        let mut best = 0f32;
        for &v in lanes.iter().chain(chunks.remainder()) {
            let v = v.abs();
            best = if v > best { v } else { best };
        }
        best
    }

    /// [`super::omp_update_max`] in lanes of 8, four vectors at a time.
    ///
    /// # Safety
    /// The CPU has AVX2; `alpha`, `alpha0` and `keep` hold `k` values, `g` at least `k·k`,
    /// `a` as many as `sel`, and every `sel` entry is below `k`.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn omp_update_max(
        alpha: &mut [f32],
        alpha0: &[f32],
        a: &[f32],
        g: &[f32],
        k: usize,
        sel: &[usize],
        keep: &[u32],
    ) -> f32 {
        let mut m = _mm256_setzero_ps();
        let (gp, a0, out, kp) = (
            g.as_ptr(),
            alpha0.as_ptr(),
            alpha.as_mut_ptr(),
            keep.as_ptr(),
        );
        let mut i = 0;
        // SAFETY (the whole body): every offset read or written is below `k` in `alpha`,
        // `alpha0` and `keep`, and below `j·k + k ≤ k·k` in `g`, by the caller's contract.
        unsafe {
            while i + 32 <= k {
                let mut v0 = _mm256_loadu_ps(a0.add(i));
                let mut v1 = _mm256_loadu_ps(a0.add(i + 8));
                let mut v2 = _mm256_loadu_ps(a0.add(i + 16));
                let mut v3 = _mm256_loadu_ps(a0.add(i + 24));
                for (&ar, &j) in a.iter().zip(sel) {
                    let c = _mm256_set1_ps(ar);
                    let row = gp.add(j * k + i);
                    v0 = _mm256_add_ps(v0, _mm256_mul_ps(c, _mm256_loadu_ps(row)));
                    v1 = _mm256_add_ps(v1, _mm256_mul_ps(c, _mm256_loadu_ps(row.add(8))));
                    v2 = _mm256_add_ps(v2, _mm256_mul_ps(c, _mm256_loadu_ps(row.add(16))));
                    v3 = _mm256_add_ps(v3, _mm256_mul_ps(c, _mm256_loadu_ps(row.add(24))));
                }
                for (q, v) in [v0, v1, v2, v3].into_iter().enumerate() {
                    let mask = _mm256_castsi256_ps(_mm256_loadu_si256(kp.add(i + 8 * q).cast()));
                    let v = _mm256_and_ps(v, mask);
                    _mm256_storeu_ps(out.add(i + 8 * q), v);
                    m = _mm256_max_ps(abs8(v), m);
                }
                i += 32;
            }
            while i + 8 <= k {
                let mut v = _mm256_loadu_ps(a0.add(i));
                for (&ar, &j) in a.iter().zip(sel) {
                    let c = _mm256_set1_ps(ar);
                    v = _mm256_add_ps(v, _mm256_mul_ps(c, _mm256_loadu_ps(gp.add(j * k + i))));
                }
                let mask = _mm256_castsi256_ps(_mm256_loadu_si256(kp.add(i).cast()));
                let v = _mm256_and_ps(v, mask);
                _mm256_storeu_ps(out.add(i), v);
                m = _mm256_max_ps(abs8(v), m);
                i += 8;
            }
        }
        let mut lanes = [0f32; 8];
        // SAFETY: `lanes` has room for 8 f32s.
        unsafe { _mm256_storeu_ps(lanes.as_mut_ptr(), m) };
        let mut best = 0f32;
        for &v in &lanes {
            best = if v > best { v } else { best };
        }
        for i in i..k {
            let mut v = alpha0[i];
            for (&ar, &j) in a.iter().zip(sel) {
                v += ar * g[j * k + i];
            }
            let v = if keep[i] != 0 { v } else { 0.0 };
            alpha[i] = v;
            let v = v.abs();
            best = if v > best { v } else { best };
        }
        best
    }

    /// The first i with |x_i| == `best`, which the caller knows exists (0 otherwise).
    #[target_feature(enable = "avx2")]
    pub(super) fn first_abs_eq(x: &[f32], best: f32) -> usize {
        let b = _mm256_set1_ps(best);
        let mut chunks = x.chunks_exact(8);
        for (ci, c) in (&mut chunks).enumerate() {
            // SAFETY: `c` holds 8 f32s.
            let v = unsafe { _mm256_loadu_ps(c.as_ptr()) };
            let hit = _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_EQ_OQ>(abs8(v), b));
            if hit != 0 {
                return ci * 8 + hit.trailing_zeros() as usize;
            }
        }
        let base = x.len() - chunks.remainder().len();
        chunks
            .remainder()
            .iter()
            .position(|v| v.abs() == best)
            .map_or(0, |p| base + p)
    }
}

/// Σ x_i² in f64.
#[inline(always)]
pub fn sum_sq_f32(x: &[f32]) -> f64 {
    let mut s = [0f64; LANES];
    let mut chunks = x.chunks_exact(LANES);
    for c in &mut chunks {
        for l in 0..LANES {
            s[l] += c[l] as f64 * c[l] as f64;
        }
    }
    let mut t: f64 = s.iter().sum();
    for &v in chunks.remainder() {
        t += v as f64 * v as f64;
    }
    t
}

/// ‖x + Σ_t a_t·d_t‖² in f64, d_t being row `idx_t` of the K × n row-major `atoms`: a
/// code's residual norm in one pass. Bit for bit the same as copying x, one [`axpy_f32`]
/// per t in order, then [`sum_sq_f32`]: each entry gets the same operations, and the squares
/// go into the same 16 lanes in the same order.
#[inline(always)]
pub fn residual_sq(x: &[f32], a: &[f32], atoms: &[f32], idx: &[u32]) -> f64 {
    let n = x.len();
    assert!(a.len() == idx.len() && idx.iter().all(|&j| (j as usize + 1) * n <= atoms.len()));
    let mut s = [0f64; LANES];
    let full = n / LANES * LANES;
    for base in (0..full).step_by(LANES) {
        let mut v = [0f32; LANES];
        v.copy_from_slice(&x[base..base + LANES]);
        for (&ar, &j) in a.iter().zip(idx) {
            let d = &atoms[j as usize * n + base..j as usize * n + base + LANES];
            for l in 0..LANES {
                v[l] += ar * d[l];
            }
        }
        for l in 0..LANES {
            s[l] += v[l] as f64 * v[l] as f64;
        }
    }
    let mut t: f64 = s.iter().sum();
    for p in full..n {
        let mut v = x[p];
        for (&ar, &j) in a.iter().zip(idx) {
            v += ar * atoms[j as usize * n + p];
        }
        t += v as f64 * v as f64;
    }
    t
}

/// Σ x_i y_i in f64.
#[inline(always)]
pub fn dot_f64(x: &[f64], y: &[f64]) -> f64 {
    let mut s = [0f64; LANES];
    let mut cx = x.chunks_exact(LANES);
    let mut cy = y.chunks_exact(LANES);
    for (a, b) in (&mut cx).zip(&mut cy) {
        for l in 0..LANES {
            s[l] += a[l] * b[l];
        }
    }
    let mut t: f64 = s.iter().sum();
    for (a, b) in cx.remainder().iter().zip(cy.remainder()) {
        t += a * b;
    }
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reductions_match_plain_sums() {
        let x: Vec<f32> = (0..37).map(|i| (i as f32 - 18.0) * 0.25).collect();
        assert_eq!(max_abs(&x), 4.5);
        let s: f64 = x.iter().map(|&v| v as f64 * v as f64).sum();
        assert!((sum_sq_f32(&x) - s).abs() < 1e-12);
        let a: Vec<f64> = x.iter().map(|&v| v as f64).collect();
        assert!((dot_f64(&a, &a) - s).abs() < 1e-12);
        assert_eq!(max_abs(&[]), 0.0);
        // First of equal maxima, in lanes and in the remainder.
        let mut y = vec![0f32; 40];
        y[35] = -3.0;
        y[20] = 3.0;
        y[5] = 2.0;
        assert_eq!(argmax_abs(&y, 0.0), Some((20, 3.0)));
        y[3] = 3.0;
        assert_eq!(argmax_abs(&y, 0.0), Some((3, 3.0)));
        assert_eq!(argmax_abs(&y, 3.0), None);
        let z = [0f32, 1.0, -1.0];
        assert_eq!(argmax_abs(&z, 0.0), Some((1, 1.0)));
    }

    /// The one-pass OMP update and residual against the sequences of plain kernels they
    /// replace, bit for bit, on lengths around the lane widths, with NaNs among the inputs.
    #[test]
    fn fused_update_and_residual_equal_the_plain_sequences() {
        let mut st = 11u64;
        let mut next = |nan: bool| {
            st = crate::hash::lcg(st);
            if nan && st >> 58 == 0 {
                f32::NAN
            } else {
                ((st >> 40) as f32 / (1u64 << 24) as f32) - 0.5
            }
        };
        for k in [1usize, 7, 8, 9, 31, 32, 33, 64, 100, 256] {
            for len in [0usize, 1, 3, 8] {
                let g: Vec<f32> = (0..k * k).map(|_| next(false)).collect();
                let alpha0: Vec<f32> = (0..k).map(|_| next(true)).collect();
                let sel: Vec<usize> = (0..len).map(|r| (r * 7 + 3) % k).collect();
                let a: Vec<f32> = (0..len).map(|_| next(false)).collect();
                let mut keep = vec![u32::MAX; k];
                let mut want = alpha0.clone();
                for (&ar, &j) in a.iter().zip(&sel) {
                    axpy_f32(&mut want, ar, &g[j * k..(j + 1) * k]);
                }
                for &j in &sel {
                    keep[j] = 0;
                    want[j] = 0.0;
                }
                let mut got = vec![f32::NAN; k];
                let best = omp_update_max(&mut got, &alpha0, &a, &g, k, &sel, &keep);
                let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&got), bits(&want), "k {k} len {len}");
                assert_eq!(best, max_abs_lanes(&want), "k {k} len {len}");
                assert_eq!(
                    argmax_abs_known(&got, best, 0.0),
                    argmax_abs(&want, 0.0).map(|p| p.0)
                );
                // The residual: x − Σ v_t d_t over rows of a k × n matrix (n = k here).
                let x: Vec<f32> = (0..k).map(|_| next(false)).collect();
                let idx: Vec<u32> = sel.iter().map(|&j| j as u32).collect();
                let mut r = x.clone();
                for (&ar, &j) in a.iter().zip(&sel) {
                    axpy_f32(&mut r, ar, &g[j * k..(j + 1) * k]);
                }
                let want = sum_sq_f32(&r);
                let got = residual_sq(&x, &a, &g, &idx);
                assert_eq!(got.to_bits(), want.to_bits(), "k {k} len {len}");
            }
        }
    }

    /// The dispatched kernels (AVX2 where the CPU has it) against plain scalar scans, on
    /// lengths around the lane widths, with ties, signed zeros and NaNs.
    #[test]
    fn dispatched_max_and_argmax_match_scalar_scans() {
        let mut st = 7u64;
        for len in [0usize, 1, 7, 8, 9, 15, 16, 17, 31, 33, 256, 257] {
            for trial in 0..20 {
                let x: Vec<f32> = (0..len)
                    .map(|_| {
                        st = crate::hash::lcg(st);
                        match st >> 60 {
                            0 => f32::NAN,
                            1 => -0.0,
                            2 => 0.5,
                            3 => -0.5,
                            _ => ((st >> 40) as f32 / (1u64 << 24) as f32) - 0.5,
                        }
                    })
                    .collect();
                let mut best = 0f32;
                for &v in &x {
                    let v = v.abs();
                    best = if v > best { v } else { best };
                }
                assert_eq!(max_abs(&x), best, "len {len} trial {trial}");
                assert_eq!(max_abs_lanes(&x), best, "len {len} trial {trial}");
                for floor in [0.0f32, 0.25, 0.5] {
                    let (mut b, mut at) = (floor, None);
                    for (i, &v) in x.iter().enumerate() {
                        if v.abs() > b {
                            b = v.abs();
                            at = Some((i, b));
                        }
                    }
                    assert_eq!(
                        argmax_abs(&x, floor),
                        at,
                        "len {len} trial {trial} floor {floor}"
                    );
                }
            }
        }
    }
}
