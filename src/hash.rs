//! Non-cryptographic hashing and the small generators: the crate's one place for them.
//!
//! - Seeded hashing and [`SplitMix`]: everything random in training is a pure function of
//!   `--seed` and the data, so runs repeat exactly and a checkpoint can hold the state.
//! - [`lcg`]: Knuth's MMIX linear congruential step, for test and benchmark data only
//!   (its low bits are weak; take the high ones, as [`fn@unit`] does).
//!
//! `KeyHasher` hashes small integer keys (tile keys in the tiler's id table, grid cells
//! in the patch stage's neighbour search) for `HashMap`s, much more cheaply than the
//! standard library's SipHash. It does not resist chosen keys: use it only for keys the
//! program computes itself. (File checksums are another matter: tile files and sealed
//! JSON use XXH64 from `twox-hash`.)

use std::hash::Hasher;

/// FxHash-style hasher for tile keys: the default SipHash costs more than the rest of the
/// per-point work.
#[derive(Default)]
pub(crate) struct KeyHasher(u64);

impl Hasher for KeyHasher {
    fn finish(&self) -> u64 {
        // A multiply moves entropy only upwards, and hashbrown picks buckets from the low
        // bits: finish with murmur3's fmix64 so small keys spread.
        let mut h = self.0;
        h ^= h >> 33;
        h = h.wrapping_mul(0xff51_afd7_ed55_8ccd);
        h ^= h >> 33;
        h = h.wrapping_mul(0xc4ce_b9fe_1a85_ec53);
        h ^ (h >> 33)
    }
    fn write(&mut self, bytes: &[u8]) {
        // `[i64; 3]` hashes as one 24-byte slice: take it 8 bytes at a time.
        let mut chunks = bytes.chunks_exact(8);
        for c in &mut chunks {
            let mut b = [0u8; 8];
            b.copy_from_slice(c);
            self.write_u64(u64::from_le_bytes(b));
        }
        for &b in chunks.remainder() {
            self.write_u64(u64::from(b));
        }
    }
    fn write_u64(&mut self, v: u64) {
        self.0 = (self.0.rotate_left(5) ^ v).wrapping_mul(0x51_7c_c1_b7_27_22_0a_95);
    }
    fn write_i64(&mut self, v: i64) {
        self.write_u64(v as u64);
    }
    fn write_usize(&mut self, v: usize) {
        self.write_u64(v as u64);
    }
}

/// The XXH64 (seed 0) of `bytes` as 16 lowercase hex digits, as manifests record it.
pub fn xxh64_hex(bytes: &[u8]) -> String {
    format!("{:016x}", twox_hash::XxHash64::oneshot(0, bytes))
}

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

/// One step of Knuth's MMIX LCG: cheap, reproducible test and benchmark data.
pub fn lcg(state: u64) -> u64 {
    state
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407)
}

/// The top 53 bits of `state` as a float in [0, 1).
pub fn unit(state: u64) -> f64 {
    (state >> 11) as f64 / (1u64 << 53) as f64
}

/// Uniform values in [0, 1) from the LCG, seeded: the tests' point clouds.
#[cfg(test)]
pub fn unit_source(seed: u64) -> impl FnMut() -> f64 {
    let mut st = seed;
    move || {
        st = lcg(st);
        unit(st)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;
    use std::hash::{BuildHasher, BuildHasherDefault, Hash};

    fn hash_of<T: Hash>(v: &T) -> u64 {
        let mut h = KeyHasher::default();
        v.hash(&mut h);
        h.finish()
    }

    #[test]
    fn equal_keys_hash_equal_in_every_hasher() {
        let k: [i64; 3] = [12, -7, 3];
        assert_eq!(hash_of(&k), hash_of(&k));
        let b = BuildHasherDefault::<KeyHasher>::default();
        assert_eq!(b.hash_one(k), b.hash_one([12i64, -7, 3]));
        assert_eq!(b.hash_one(k), hash_of(&k));
    }

    #[test]
    fn bytes_are_taken_eight_at_a_time_as_little_endian_words() {
        let mut a = KeyHasher::default();
        a.write(&[1u8, 0, 0, 0, 0, 0, 0, 0, 2, 0, 0, 0, 0, 0, 0, 0, 9]);
        let mut b = KeyHasher::default();
        b.write_u64(1);
        b.write_u64(2);
        b.write_u64(9);
        assert_eq!(a.finish(), b.finish());
    }

    #[test]
    fn neighbouring_keys_spread_over_the_low_bits() {
        let mut buckets = HashMap::new();
        for x in 0..16i64 {
            for y in 0..16i64 {
                *buckets.entry(hash_of(&[x, y, 0i64]) & 255).or_insert(0) += 1;
            }
        }
        // 256 keys into 256 buckets: a hasher leaving the low bits alone would use few.
        assert!(buckets.len() > 128, "{} buckets used", buckets.len());
    }
}
