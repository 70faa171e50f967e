//! Persistent noise: a seeded, smooth, stationary random forcing of the relaxation target.
//!
//! The relaxation drives v towards V_eq(rho) (1 + eta(x, t)) instead of V_eq(rho), with
//!     eta(x, t) = sum_{m=1..M} A_m(t) cos(2 pi m x / L) + B_m(t) sin(2 pi m x / L),
//! every coefficient an independent Ornstein-Uhlenbeck process of correlation time t_c and
//! standard deviation a / sqrt(M), advanced exactly:
//!     A <- A e^{-dt/t_c} + (a / sqrt(M)) sqrt(1 - e^{-2 dt/t_c}) N(0, 1).
//! So eta is stationary, statistically the same at every x, with standard deviation exactly
//! `amplitude` = a at every point and time (1% noise: a = 0.01), smooth in space (the M longest
//! modes of the road of length L, independent of the grid) and correlated over t_c in time (so
//! the forcing does not average out as the time step shrinks). A wave-free state is therefore
//! not an equilibrium that holds by itself: it must be held actively.
//!
//! Randomness is explicit: [`PersistentNoise::advance`] takes the RNG. The field is stored per
//! cell; the basis is tabulated once at construction, so advancing allocates nothing.

use rand::Rng;
use rand_distr::StandardNormal;

/// Documented amplitude and shape of the forcing (module docs).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NoiseSpec {
    /// Standard deviation a of eta at every point (relative perturbation of V_eq).
    pub amplitude: f64,
    /// Number M of Fourier modes.
    pub modes: usize,
    /// Correlation time t_c of the coefficients.
    pub corr_time: f64,
}

/// The forcing field eta and its state.
#[derive(Clone, Debug)]
pub struct PersistentNoise {
    spec: NoiseSpec,
    /// `[2 M]` coefficients A_1, B_1, ..., A_M, B_M.
    coef: Vec<f64>,
    /// `[2 M][cell]` cos / sin at the cell centres.
    basis: Vec<f64>,
    /// `[cell]` eta at the cell centres.
    eta: Vec<f64>,
}

impl PersistentNoise {
    /// A forcing on `cells` cells of a road of length `length`, coefficients drawn from their
    /// stationary law so the field has its documented amplitude from t = 0.
    pub fn new(spec: NoiseSpec, cells: usize, length: f64, rng: &mut impl Rng) -> PersistentNoise {
        let m = spec.modes.max(1);
        let sd = spec.amplitude / (m as f64).sqrt();
        let coef: Vec<f64> = (0..2 * m)
            .map(|_| sd * rng.sample::<f64, _>(StandardNormal))
            .collect();
        let mut basis = vec![0.0; 2 * m * cells];
        for k in 0..m {
            for j in 0..cells {
                let x = (j as f64 + 0.5) / cells as f64 * length;
                let ph = 2.0 * std::f64::consts::PI * (k + 1) as f64 * x / length;
                basis[2 * k * cells + j] = ph.cos();
                basis[(2 * k + 1) * cells + j] = ph.sin();
            }
        }
        let mut n = PersistentNoise {
            spec: NoiseSpec { modes: m, ..spec },
            coef,
            basis,
            eta: vec![0.0; cells],
        };
        n.refill();
        n
    }

    /// Redraws the coefficients from their stationary law (a new episode), without allocating.
    pub fn reseed(&mut self, rng: &mut impl Rng) {
        let sd = self.spec.amplitude / (self.spec.modes as f64).sqrt();
        for c in self.coef.iter_mut() {
            *c = sd * rng.sample::<f64, _>(StandardNormal);
        }
        self.refill();
    }

    /// The spec.
    pub fn spec(&self) -> NoiseSpec {
        self.spec
    }

    /// eta at the cell centres.
    pub fn field(&self) -> &[f64] {
        &self.eta
    }

    /// Advances the coefficients by `dt` (exact OU update) and recomputes the field.
    pub fn advance(&mut self, dt: f64, rng: &mut impl Rng) {
        let m = self.spec.modes;
        let sd = self.spec.amplitude / (m as f64).sqrt();
        let e = (-dt / self.spec.corr_time).exp();
        let s = sd * (1.0 - e * e).max(0.0).sqrt();
        for c in self.coef.iter_mut() {
            *c = *c * e + s * rng.sample::<f64, _>(StandardNormal);
        }
        self.refill();
    }

    fn refill(&mut self) {
        refill(&mut self.eta, &self.coef, &self.basis);
    }
}

crate::simd::multiversion! {
    /// eta_j = sum_k coef_k basis_k(x_j), summed in the order of k (so every instruction set
    /// gives the same bits, [`crate::simd`]).
    fn refill(eta: &mut [f64], coef: &[f64], basis: &[f64]) => refill_body;
}

#[inline(always)]
fn refill_body(eta: &mut [f64], coef: &[f64], basis: &[f64]) {
    let n = eta.len();
    eta.fill(0.0);
    for (k, &c) in coef.iter().enumerate() {
        let b = &basis[k * n..(k + 1) * n];
        for (e, &bj) in eta.iter_mut().zip(b) {
            *e += c * bj;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn amplitude_is_the_documented_standard_deviation_and_seeds_repeat() {
        let spec = NoiseSpec {
            amplitude: 0.01,
            modes: 4,
            corr_time: 5.0,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut n = PersistentNoise::new(spec, 50, 10.0, &mut rng);
        let (mut s2, mut cnt) = (0.0, 0.0);
        for _ in 0..20_000 {
            n.advance(1.0, &mut rng);
            for &e in n.field() {
                s2 += e * e;
                cnt += 1.0;
            }
        }
        let sd = (s2 / cnt).sqrt();
        assert!((sd - 0.01).abs() < 0.0005, "{sd}");
        let mut a = PersistentNoise::new(spec, 50, 10.0, &mut ChaCha8Rng::seed_from_u64(3));
        let mut b = PersistentNoise::new(spec, 50, 10.0, &mut ChaCha8Rng::seed_from_u64(3));
        let (mut ra, mut rb) = (ChaCha8Rng::seed_from_u64(4), ChaCha8Rng::seed_from_u64(4));
        a.advance(0.1, &mut ra);
        b.advance(0.1, &mut rb);
        assert_eq!(a.field(), b.field());
    }
}
