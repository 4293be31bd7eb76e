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

/// max |x_i| (0 for an empty slice).
#[inline(always)]
pub fn max_abs(x: &[f32]) -> f32 {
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

/// The first index of the largest |x_i|, and that value; `None` when every |x_i| ≤ `floor`.
/// Each chunk of [`LANES`] values gets its maximum by a lane reduction (no index tracking
/// in the hot loop); the first chunk holding the overall maximum is then searched. That
/// picks what a scalar "first strictly greater" scan picks.
#[inline(always)]
pub fn argmax_abs(x: &[f32], floor: f32) -> Option<(usize, f32)> {
    let (mut best, mut at) = (floor, usize::MAX);
    let mut chunks = x.chunks_exact(LANES);
    for (ci, c) in (&mut chunks).enumerate() {
        let mut m = [0f32; LANES];
        for l in 0..LANES {
            m[l] = c[l].abs();
        }
        let mut w = LANES / 2;
        while w > 0 {
            for l in 0..w {
                m[l] = if m[l + w] > m[l] { m[l + w] } else { m[l] };
            }
            w /= 2;
        }
        if m[0] > best {
            best = m[0];
            at = ci;
        }
    }
    let mut found = (at != usize::MAX).then(|| {
        let c = &x[at * LANES..(at + 1) * LANES];
        let p = c.iter().position(|v| v.abs() == best).unwrap_or(0);
        (at * LANES + p, best)
    });
    let base = x.len() - chunks.remainder().len();
    for (t, &v) in chunks.remainder().iter().enumerate() {
        let v = v.abs();
        if v > best {
            best = v;
            found = Some((base + t, v));
        }
    }
    found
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
}
