//! Non-cryptographic hashing helpers: the crate's one place for them.
//!
//! [`KeyHasher`] hashes small integer keys (tile keys in the tiler's id table, grid cells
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
