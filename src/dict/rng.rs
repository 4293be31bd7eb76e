//! Seeded hashing and a small generator: everything random in training is a pure function
//! of `--seed` and the data, so runs repeat exactly and a checkpoint can hold the state.

/// SplitMix64's finaliser: a bijective, well-mixed map of 64-bit words.
pub fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58476d1ce4e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d049bb133111eb);
    z ^ (z >> 31)
}

/// The hash of (file name, row) under `seed`, used to pick held-out rows and initial atoms.
pub fn row_hash(seed: u64, name_hash: u64, row: u64) -> u64 {
    mix64(mix64(seed ^ name_hash).wrapping_add(row.wrapping_mul(0x9e3779b97f4a7c15)))
}

/// XXH64 of a file name.
pub fn name_hash(name: &str) -> u64 {
    twox_hash::XxHash64::oneshot(0, name.as_bytes())
}

/// SplitMix64: one u64 of state, which a checkpoint stores.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SplitMix(pub u64);

impl SplitMix {
    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e3779b97f4a7c15);
        mix64(self.0)
    }

    /// Uniform in `0..n` (n > 0), by rejection so that it is unbiased.
    pub fn below(&mut self, n: u64) -> u64 {
        let zone = u64::MAX - u64::MAX % n;
        loop {
            let v = self.next_u64();
            if v < zone {
                return v % n;
            }
        }
    }
}
