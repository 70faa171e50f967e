//! The ARZ state of a batch of environments beyond `rho` and `y` ([`ArzBatch`]: the noise field
//! and its RNG, the scheme's scratch), and one environment's view of it ([`ArzEnvMut`]). The
//! batch itself is `crate::state::Batch`; `super::road` steps it.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::noise::PersistentNoise;
use super::scheme::{Av, Scratch};
use crate::scenario::config::{ArzModel, Config};

/// ARZ state of a batch of environments beyond `rho` and `y`.
#[derive(Clone, Debug)]
pub(crate) struct ArzBatch {
    /// `[env]` the noise field (empty without `[model.noise]`).
    pub noise: Vec<PersistentNoise>,
    /// `[env]` the noise's RNG, reseeded from the episode seed at every reset.
    pub rng: Vec<ChaCha8Rng>,
    /// Scratch of the scheme, shared by the envs (they are stepped one after the other).
    pub scratch: Scratch,
    /// Scratch: the AVs of the env being stepped.
    pub avs: Vec<Av>,
}

/// One environment's view of an [`ArzBatch`].
pub(crate) struct ArzEnvMut<'a> {
    pub noise: Option<&'a mut PersistentNoise>,
    pub rng: &'a mut ChaCha8Rng,
    pub scratch: &'a mut Scratch,
    pub avs: &'a mut Vec<Av>,
}

impl ArzBatch {
    /// Buffers for `n` environments of `cfg` (all allocated once).
    pub fn new(cfg: &Config, m: &ArzModel, n: usize) -> ArzBatch {
        let mut seed_rng = ChaCha8Rng::seed_from_u64(0);
        ArzBatch {
            noise: match m.noise {
                None => Vec::new(),
                Some(spec) => (0..n)
                    .map(|_| PersistentNoise::new(spec, cfg.cells, cfg.length, &mut seed_rng))
                    .collect(),
            },
            rng: (0..n).map(|_| ChaCha8Rng::seed_from_u64(0)).collect(),
            scratch: Scratch::new(cfg.cells, cfg.av_capacity),
            avs: Vec::with_capacity(cfg.av_capacity),
        }
    }

    /// Heap bytes held (for the memory benchmark).
    pub fn heap_bytes(&self, cells: usize) -> usize {
        let f = std::mem::size_of::<f64>();
        // The noise: basis, field, coefficients.
        let noise: usize = self
            .noise
            .iter()
            .map(|n| (2 * n.spec().modes * (cells + 1) + cells) * f)
            .sum();
        noise
            + self.rng.capacity() * std::mem::size_of::<ChaCha8Rng>()
            + self.scratch.heap_bytes()
            + self.avs.capacity() * std::mem::size_of::<Av>()
    }

    /// The view of environment `e`.
    pub fn env(&mut self, e: usize) -> ArzEnvMut<'_> {
        ArzEnvMut {
            noise: self.noise.get_mut(e),
            rng: &mut self.rng[e],
            scratch: &mut self.scratch,
            avs: &mut self.avs,
        }
    }
}
