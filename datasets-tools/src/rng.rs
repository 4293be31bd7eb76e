//! Deterministic pseudo-random numbers: xoshiro256++ seeded through splitmix64.
//!
//! Written here instead of taken from `rand` so that the bytes this tool writes depend only on
//! this file: a dependency upgrade can never change the test data (same args → same bytes).

/// One step of splitmix64: the finaliser also serves to hash keys (see [`Rng::for_key`]).
fn splitmix64(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// xoshiro256++ (Blackman and Vigna): fast, small state, good statistical quality.
#[derive(Clone, Debug)]
pub struct Rng {
    s: [u64; 4],
}

impl Rng {
    /// A generator whose whole stream is fixed by `seed`.
    pub fn new(seed: u64) -> Self {
        let mut sm = seed;
        let s = [
            splitmix64(&mut sm),
            splitmix64(&mut sm),
            splitmix64(&mut sm),
            splitmix64(&mut sm),
        ];
        Rng { s }
    }

    /// A generator for one cell of a hashed grid: the stream depends on the seed and the key
    /// only, so a cell's content can be recomputed anywhere without storing it.
    pub fn for_key(seed: u64, key: &[i64]) -> Self {
        let mut h = seed;
        let mut acc = splitmix64(&mut h);
        for &k in key {
            let mut s = acc ^ (k as u64);
            acc = splitmix64(&mut s);
        }
        Rng::new(acc)
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        let s = &mut self.s;
        let result = s[0].wrapping_add(s[3]).rotate_left(23).wrapping_add(s[0]);
        let t = s[1] << 17;
        s[2] ^= s[0];
        s[3] ^= s[1];
        s[1] ^= s[2];
        s[0] ^= s[3];
        s[2] ^= t;
        s[3] = s[3].rotate_left(45);
        result
    }

    /// Uniform in [0, 1), with 53 random bits.
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in [lo, hi).
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.next_f64()
    }

    /// True with probability `p`.
    pub fn chance(&mut self, p: f64) -> bool {
        self.next_f64() < p
    }

    /// Standard normal, by Marsaglia's polar method: no trigonometry, which keeps the
    /// terrain's per-point noise cheap.
    pub fn normal(&mut self) -> f64 {
        loop {
            let u = self.uniform(-1.0, 1.0);
            let v = self.uniform(-1.0, 1.0);
            let s = u * u + v * v;
            if s > 0.0 && s < 1.0 {
                return u * (-2.0 * s.ln() / s).sqrt();
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_stream() {
        let mut a = Rng::new(7);
        let mut b = Rng::new(7);
        for _ in 0..100 {
            assert_eq!(a.next_u64(), b.next_u64());
        }
        assert_ne!(Rng::new(1).next_u64(), Rng::new(2).next_u64());
    }

    #[test]
    fn keys_give_distinct_streams() {
        let a = Rng::for_key(1, &[0, 1]).next_u64();
        let b = Rng::for_key(1, &[1, 0]).next_u64();
        let c = Rng::for_key(2, &[0, 1]).next_u64();
        assert!(a != b && a != c && b != c);
        assert_eq!(a, Rng::for_key(1, &[0, 1]).next_u64());
    }

    #[test]
    fn uniform_and_normal_moments() {
        let mut rng = Rng::new(3);
        let n = 20_000;
        let (mut sum_u, mut sum_n, mut sum_n2) = (0.0, 0.0, 0.0);
        for _ in 0..n {
            let u = rng.next_f64();
            assert!((0.0..1.0).contains(&u));
            sum_u += u;
            let z = rng.normal();
            sum_n += z;
            sum_n2 += z * z;
        }
        let n = n as f64;
        assert!((sum_u / n - 0.5).abs() < 0.01);
        assert!((sum_n / n).abs() < 0.03);
        assert!((sum_n2 / n - 1.0).abs() < 0.05);
    }
}
