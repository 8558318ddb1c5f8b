//! Per-world random streams: episode `e` of global world `w` in a run with
//! seed `s` draws everything from one generator seeded by `(s, w, e)` only,
//! so a world's episodes do not depend on how many worlds run or on which
//! thread steps them.

use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;

/// The random generator type of the worlds.
pub type WorldRng = Pcg64Mcg;

/// SplitMix64 finaliser: a bijective 64-bit mix.
#[inline]
pub fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The generator of episode `episode` of global world `world` under `seed`.
pub fn episode_rng(seed: u64, world: u64, episode: u64) -> WorldRng {
    let h = splitmix64(splitmix64(splitmix64(seed) ^ world) ^ episode.rotate_left(32));
    WorldRng::seed_from_u64(h)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    #[test]
    fn streams_differ_by_every_coordinate_and_repeat_exactly() {
        let draw = |s, w, e| {
            let mut r = episode_rng(s, w, e);
            (0..4).map(|_| r.random::<u64>()).collect::<Vec<_>>()
        };
        assert_eq!(draw(1, 2, 3), draw(1, 2, 3));
        assert_ne!(draw(1, 2, 3), draw(2, 2, 3));
        assert_ne!(draw(1, 2, 3), draw(1, 3, 3));
        assert_ne!(draw(1, 2, 3), draw(1, 2, 4));
        assert_ne!(draw(0, 1, 0), draw(0, 0, 1));
    }
}
