//! Seed streams: every random consumer gets its own generator derived from (run seed, purpose),
//! so adding a consumer never shifts the numbers another one draws.

use rand::SeedableRng;
use rand_pcg::Pcg64;
use sha2::{Digest, Sha256};

/// The 64-bit seed of stream `purpose` under `seed`.
pub fn derive(seed: u64, purpose: &str) -> u64 {
    let digest = Sha256::new().chain_update(seed.to_le_bytes()).chain_update(purpose.as_bytes()).finalize();
    u64::from_le_bytes(digest[..8].try_into().expect("a SHA-256 digest has 32 bytes"))
}

pub fn rng(seed: u64, purpose: &str) -> Pcg64 {
    Pcg64::seed_from_u64(derive(seed, purpose))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_differ_by_purpose_and_seed_and_repeat_exactly() {
        assert_eq!(derive(1, "a"), derive(1, "a"));
        assert_ne!(derive(1, "a"), derive(1, "b"));
        assert_ne!(derive(1, "a"), derive(2, "a"));
    }
}
