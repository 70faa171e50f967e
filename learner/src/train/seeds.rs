//! Seed derivation: the environment and action-noise seeds of each collection stream, shared by
//! [`LocalSource`](super::LocalSource) and the learner service's workers.

/// The environment and action-noise seeds of collection stream `index` of a run with master
/// seed `seed` that (re)started at policy version `start_version`. Stream 0 is the run's base
/// stream, `(splitmix64(seed ^ splitmix64(v)), splitmix64((seed + 1) ^ splitmix64(v + 7)))`
/// (the seeds single-process training has always used, so its results reproduce); stream
/// `i > 0` is the SplitMix64 output function of each base seed xor `i` times the generator's
/// gamma (`sim::splitmix64_mix`). The learner service gives the worker that joined i-th stream
/// i, [`LocalSource`](super::LocalSource) its i-th collector; a resumed run (a later
/// `start_version`) does not replay the episodes the run began with. Action noise is a
/// `ChaCha8Rng` on both paths.
pub fn stream_seeds(seed: u64, start_version: u64, index: u64) -> (u64, u64) {
    let env = sim::splitmix64(seed ^ sim::splitmix64(start_version));
    let action =
        sim::splitmix64(seed.wrapping_add(1) ^ sim::splitmix64(start_version.wrapping_add(7)));
    if index == 0 {
        return (env, action);
    }
    let offspring =
        |base: u64| sim::splitmix64_mix(base ^ index.wrapping_mul(sim::SPLITMIX64_GAMMA));
    (offspring(env), offspring(action))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stream_zero_is_the_single_process_seeds_and_the_others_differ() {
        use sim::splitmix64 as sm;
        assert_eq!(stream_seeds(7, 0, 0), (sm(7 ^ sm(0)), sm(8 ^ sm(7))));
        assert_eq!(stream_seeds(7, 5, 0), (sm(7 ^ sm(5)), sm(8 ^ sm(12))));
        let mut all = std::collections::HashSet::new();
        for v in [0, 5] {
            for i in 0..4 {
                let (e, a) = stream_seeds(7, v, i);
                assert!(
                    all.insert(e) && all.insert(a),
                    "stream {i} at version {v} repeats a seed"
                );
            }
        }
    }
}
