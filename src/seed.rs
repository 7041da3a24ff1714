//! Seeds: every random draw in the crate starts from a caller's seed and a stream number, so a
//! run is reproducible for a seed on any thread count, and no two purposes share a stream.

/// SplitMix64's finaliser over a seed and a stream number: independent, reproducible sub-seeds
/// (a fracture's attempts and samples, the shapes of a data set, the samples of a metric).
pub fn mix_seed(seed: u64, stream: u64) -> u64 {
    let mut z = seed
        ^ stream
            .wrapping_mul(0x9e37_79b9_7f4a_7c15)
            .wrapping_add(0x6a09_e667_f3bc_c909);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_and_seeds_give_distinct_well_mixed_values() {
        let values: Vec<u64> = (0..4)
            .flat_map(|seed| (0..64).map(move |stream| mix_seed(seed, stream)))
            .collect();
        let mut distinct = values.clone();
        distinct.sort_unstable();
        distinct.dedup();
        assert_eq!(distinct.len(), values.len());
        // Neighbouring streams differ in about half their bits.
        let flipped = (mix_seed(7, 1) ^ mix_seed(7, 2)).count_ones();
        assert!((16..=48).contains(&flipped), "{flipped}");
        assert_eq!(mix_seed(7, 1), mix_seed(7, 1));
    }
}
