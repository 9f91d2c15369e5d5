//! Test helpers: mutation fuzzing on stable Rust (cargo-fuzz needs a nightly toolchain, which
//! this project's machines cannot fetch), with a fixed-seed generator so failures reproduce.

/// xorshift64: small, fast and deterministic.
pub struct XorShift(pub u64);

impl XorShift {
    /// The next value.
    pub fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
}

/// `rounds` mutants of `good`: a few bytes overwritten (never the first `keep`, so the magic or
/// header can survive and the decoder goes deeper), every fourth one also cut short.
pub fn mutants(
    good: &[u8],
    rounds: usize,
    keep: usize,
    seed: u64,
) -> impl Iterator<Item = Vec<u8>> + '_ {
    let mut rng = XorShift(seed);
    (0..rounds).map(move |round| {
        let mut b = good.to_vec();
        for _ in 0..1 + round % 12 {
            let r = rng.next();
            let i = keep + (r as usize) % (b.len() - keep);
            b[i] = (r >> 32) as u8;
        }
        if round % 4 == 0 {
            b.truncate((rng.next() as usize) % b.len());
        }
        b
    })
}
