//! Exponential backoff with full jitter for reconnecting to the learner.
//!
//! tonic reconnects a channel immediately and forever; a fleet of workers hammering a restarting
//! learner in lock-step is what jitter prevents. Delay n is drawn uniformly from
//! `[base/2, base]` with `base = min(max, initial * 2^n)`.

use std::time::Duration;

use rand::{Rng, SeedableRng, rngs::StdRng};

/// Reconnection delays.
#[derive(Clone, Debug)]
pub struct Backoff {
    /// First delay's upper bound.
    pub initial: Duration,
    /// Largest delay.
    pub max: Duration,
    attempt: u32,
    /// Jitter only decorrelates workers, so it is seeded from the OS rather than the run's seed.
    rng: StdRng,
}

impl Backoff {
    /// A schedule from `initial` doubling up to `max`.
    pub fn new(initial: Duration, max: Duration) -> Backoff {
        Backoff::with_rng(initial, max, StdRng::from_os_rng())
    }

    /// Same with an explicit generator (tests).
    pub fn with_rng(initial: Duration, max: Duration, rng: StdRng) -> Backoff {
        Backoff {
            initial,
            max: max.max(initial),
            attempt: 0,
            rng,
        }
    }

    /// The next delay; each call doubles the base until `max`.
    pub fn next_delay(&mut self) -> Duration {
        let factor = 2u32.saturating_pow(self.attempt.min(20));
        let base = self.initial.saturating_mul(factor).min(self.max);
        self.attempt = self.attempt.saturating_add(1);
        let jitter: f64 = self.rng.random_range(0.5..=1.0);
        base.mul_f64(jitter)
    }

    /// Back to the first delay (after a session that worked).
    pub fn reset(&mut self) {
        self.attempt = 0;
    }

    /// Failed attempts since the last reset.
    pub fn attempts(&self) -> u32 {
        self.attempt
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grows_to_the_cap_with_jitter_and_resets() {
        let mut b = Backoff::with_rng(
            Duration::from_millis(100),
            Duration::from_secs(2),
            StdRng::seed_from_u64(1),
        );
        let d: Vec<Duration> = (0..8).map(|_| b.next_delay()).collect();
        assert!(d[0] >= Duration::from_millis(50) && d[0] <= Duration::from_millis(100));
        assert!(d[3] >= Duration::from_millis(400) && d[3] <= Duration::from_millis(800));
        assert!(d.iter().all(|x| *x <= Duration::from_secs(2)));
        assert!(d[7] >= Duration::from_secs(1));
        b.reset();
        assert!(b.next_delay() <= Duration::from_millis(100));
    }
}
