//! Run ids and the runtime's one splitmix64. The simulator keeps its own
//! (`invs_sim::lidar::splitmix64`, the same function): sim cannot depend on runtime/, and its
//! copy fixes the simulated clouds bit for bit.

use crate::clock::mono_now_ns;

/// splitmix64's output function of `z` advanced by one step: a fast, well-mixed 64-bit hash
/// (also a generator: `z = splitmix64(z)`).
pub fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A fresh run id, never 0 (0 means "any run" to a subscriber): splitmix64 of wall time,
/// monotonic time and pid, unique enough per start (entropy, not a time reading: the system
/// clock whatever the run's clock).
pub fn new_run_id() -> u64 {
    let wall = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0);
    splitmix64(wall ^ mono_now_ns().rotate_left(17) ^ ((std::process::id() as u64) << 40)) | 1
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn splitmix64_matches_the_reference_sequence() {
        // The first outputs of the reference generator seeded with 1234567 (Vigna's
        // splitmix64.c: state += golden gamma, then the output function).
        let mut state = 1_234_567u64;
        let mut next = || {
            let out = splitmix64(state);
            state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
            out
        };
        assert_eq!(next(), 6_457_827_717_110_365_317);
        assert_eq!(next(), 3_203_168_211_198_807_973);
        assert_eq!(next(), 9_817_491_932_198_370_423);
    }

    #[test]
    fn run_ids_are_odd_and_differ() {
        let (a, b) = (new_run_id(), new_run_id());
        assert_eq!(a & 1, 1);
        assert_ne!(a, b);
    }
}
