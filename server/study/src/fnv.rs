//! FNV-1a over 128 bits: the study's content digests (of checkpoints, cache keys and, in
//! `build.rs`, of the code the evaluation cache depends on). Not a cryptographic hash: the cache
//! guards against stale entries, not against an attacker who writes into its folder.

/// FNV-1a over 128 bits.
pub struct Fnv(pub u128);

impl Default for Fnv {
    fn default() -> Self {
        Self(0x6c62272e07bb014262b821756295c58d)
    }
}

impl Fnv {
    /// Hashes `bytes` into the state.
    pub fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 ^= b as u128;
            self.0 = self.0.wrapping_mul(0x0000000001000000000000000000013B);
        }
    }

    /// Hashes a length-prefixed field, so that ("ab", "c") and ("a", "bc") differ.
    pub fn field(&mut self, bytes: &[u8]) {
        self.write(&(bytes.len() as u64).to_le_bytes());
        self.write(bytes);
    }
}
