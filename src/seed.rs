//! Derived seeds: each Monte Carlo run's and each Koopman training trajectory's, from a base
//! seed, so that their random numbers do not depend on which thread or shard draws them.

/// The seed of run `index` of stream `stream` (SplitMix64 of the base seed, the stream and
/// the index). Stream 0 is an experiment's only stream when it has one.
pub fn derive(seed: u64, stream: u64, index: usize) -> u64 {
    let mut z = seed
        .wrapping_add(stream.wrapping_mul(0xD1B5_4A32_D192_ED03))
        .wrapping_add((index as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}
