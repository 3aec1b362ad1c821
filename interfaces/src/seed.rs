//! Seeds for independent random streams.
//!
//! Every consumer of randomness (each robot's wheel noise, each laser, each
//! particle filter) draws from its own stream, derived from the stack's seed
//! and a stable name. Adding a robot then does not shift another robot's
//! noise, and nothing depends on iteration order or on `std`'s randomly keyed
//! hasher.

/// The seed of stream `name` under the stack seed `seed`: FNV-1a over the
/// name, mixed with the seed by SplitMix64's finaliser.
pub fn stream_seed(seed: u64, name: &str) -> u64 {
    let mut hash: u64 = 0xcbf2_9ce4_8422_2325;
    for byte in name.bytes() {
        hash ^= u64::from(byte);
        hash = hash.wrapping_mul(0x0000_0100_0000_01b3);
    }
    let mut z = seed ^ hash;
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_are_stable_and_distinct() {
        assert_ne!(stream_seed(0, "f1/wheels"), stream_seed(0, "f2/wheels"));
        assert_ne!(stream_seed(1, "f1/wheels"), stream_seed(2, "f1/wheels"));
        // Pinned (computed independently): a change here changes every recording.
        assert_eq!(stream_seed(7, "f1/laser"), 0x63a6_62fd_822f_af68);
    }
}
