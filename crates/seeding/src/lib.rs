//! Deterministic random streams for training and deployment.
//!
//! Every random draw in this project (flow-matching noise, augmentation, sample order, the
//! control loop's per-chunk sampler seeds, RDP's posterior samples) comes from its own generator,
//! seeded by [`seed`]: the FNV-1a 64-bit hash of the byte strings that name the draw (the run's
//! seed, the step or chunk counter, a label). A draw therefore depends on nothing but its name,
//! so a resumed run, a data-parallel shard or a replayed control loop repeats exactly what the
//! uninterrupted run drew, whatever else was drawn before it.
//!
//! ```
//! use rand::Rng;
//! let seed = 42u64;
//! let a = seeding::rng(&[&seed.to_le_bytes(), &7u64.to_le_bytes(), b"noise"]).random::<u32>();
//! let b = seeding::rng(&[&seed.to_le_bytes(), &7u64.to_le_bytes(), b"noise"]).random::<u32>();
//! assert_eq!(a, b);
//! // The parts hash as their concatenation.
//! assert_eq!(seeding::seed(&[b"ab", b"c"]), seeding::seed(&[b"abc"]));
//! ```

use std::hash::Hasher;

use rand::SeedableRng;
pub use rand_chacha::ChaCha8Rng;

/// The seed named by `parts`: FNV-1a 64 over their concatenation.
pub fn seed(parts: &[&[u8]]) -> u64 {
    let mut h = fnv::FnvHasher::default();
    for p in parts {
        h.write(p);
    }
    h.finish()
}

/// The generator of the draw named by `parts` (ChaCha8 seeded with [`seed`]).
pub fn rng(parts: &[&[u8]]) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed(parts))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeds_are_fnv1a_64_of_the_concatenated_parts() {
        // FNV-1a 64's published test vectors: "" and "a" and "foobar".
        assert_eq!(seed(&[]), 0xcbf2_9ce4_8422_2325);
        assert_eq!(seed(&[b"a"]), 0xaf63_dc4c_8601_ec8c);
        assert_eq!(seed(&[b"foo", b"bar"]), 0x8594_4171_f739_67e8);
        assert_ne!(seed(&[b"ab"]), seed(&[b"ba"]));
    }
}
