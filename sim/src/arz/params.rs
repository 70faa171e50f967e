//! Validated parameters of the ARZ model with relaxation, the equilibrium diagram Q and the
//! linear-stability band.
//!
//! Units: rho_max and v_max scale everything. With s = rho / rho_max (normalized density),
//! - pressure p(rho) = beta v_max s, so p'(rho) = beta v_max / rho_max (`kp` below);
//! - equilibrium flux Q(rho) = v_max rho_max q(s) with the smooth "Newell-Daganzo-like" diagram of
//!   Seibold, Flynn, Kasimov & Rosales (Networks and Heterogeneous Media 8(3), 2013):
//!   q(s) = c (g(0) + (g(1) - g(0)) s - g(s)), g(s) = sqrt(1 + ((s - b) / lambda)^2),
//!   with c chosen so that q'(0) = 1 (free-flow speed v_max); q(0) = q(1) = 0, q concave;
//! - V_eq(rho) = Q(rho) / rho, written without cancellation as
//!   V_eq = v_max c ((g(1) - g(0)) + (2 b - s) / (lambda^2 (g(0) + g(s)))), V_eq(0) = v_max.
//!
//! Linear stability of uniform flow (rho, V_eq(rho)): the sub-characteristic condition
//! lambda_1 <= Q'(rho) <= lambda_2 (lambda_1 = v - rho p', lambda_2 = v) reduces to
//! -V_eq'(rho) <= p'(rho). Uniform flow is unstable where it fails: the band
//! `{ rho : -V_eq'(rho) > p'(rho) }` ([`ArzParams::unstable_band`]). With the defaults
//! (beta = 1.5, b = 1/3, lambda = 0.1, normalized units) the band computed by this code is
//! (0.31587, 0.56479), Q_max = 0.28209 at rho = 0.36783, and beta must be >= 1.26263
//! (see [`ArzParams::beta_min`]); the unit tests pin these figures.

use thiserror::Error;

/// A parameter of the ARZ model that is out of range.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ArzError {
    /// A value that is out of range or inconsistent.
    #[error("field `{field}` = {value}: expected {expected}")]
    Invalid {
        /// The field, e.g. `beta` or `av[0].alpha`.
        field: String,
        /// The offending value as given.
        value: String,
        /// What would have been accepted.
        expected: String,
    },
}

impl ArzError {
    fn invalid(field: &str, value: impl ToString, expected: &str) -> ArzError {
        ArzError::Invalid {
            field: field.to_string(),
            value: value.to_string(),
            expected: expected.to_string(),
        }
    }

    /// The same error as a scenario [`crate::ConfigError`] of file `origin`, with the field
    /// prefixed by `section` (e.g. `model`).
    pub fn into_config_error(self, origin: &str, section: &str) -> crate::ConfigError {
        match self {
            ArzError::Invalid {
                field,
                value,
                expected,
            } => crate::ConfigError::Invalid {
                origin: origin.to_string(),
                field: format!("{section}.{field}"),
                value,
                expected,
            },
        }
    }
}

/// Unvalidated ARZ parameters (the defaults of the module docs); turn into [`ArzParams`] with
/// [`ArzSpec::validate`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ArzSpec {
    /// Pressure coefficient: p(rho) = beta v_max rho / rho_max (> 0).
    pub beta: f64,
    /// Relaxation time tau (> 0; `f64::INFINITY` switches relaxation off).
    pub tau: f64,
    /// Location b of the kink of the equilibrium diagram, in (0, 1) (normalized density).
    pub b: f64,
    /// Smoothing width lambda of the equilibrium diagram (> 0).
    pub lambda: f64,
    /// Jam density rho_max (> 0).
    pub rho_max: f64,
    /// Free-flow speed v_max (> 0).
    pub v_max: f64,
    /// CFL number: dt max|lambda_k| / dx <= cfl, in (0, 1).
    pub cfl: f64,
}

impl Default for ArzSpec {
    fn default() -> ArzSpec {
        ArzSpec {
            beta: 1.5,
            tau: 0.1,
            b: 1.0 / 3.0,
            lambda: 0.1,
            rho_max: 1.0,
            v_max: 1.0,
            cfl: 0.9,
        }
    }
}

impl ArzSpec {
    /// Checks every field and precomputes the diagram constants.
    pub fn validate(&self) -> Result<ArzParams, ArzError> {
        let pos = |field: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(v)
            } else {
                Err(ArzError::invalid(field, v, "a finite number > 0"))
            }
        };
        let beta = pos("beta", self.beta)?;
        if self.tau.is_nan() || self.tau <= 0.0 {
            return Err(ArzError::invalid(
                "tau",
                self.tau,
                "a number > 0 (inf for no relaxation)",
            ));
        }
        let lambda = pos("lambda", self.lambda)?;
        let rho_max = pos("rho_max", self.rho_max)?;
        let v_max = pos("v_max", self.v_max)?;
        if !(self.b > 0.0 && self.b < 1.0) {
            return Err(ArzError::invalid("b", self.b, "a number in (0, 1)"));
        }
        if !(self.cfl > 0.0 && self.cfl < 1.0) {
            return Err(ArzError::invalid("cfl", self.cfl, "a number in (0, 1)"));
        }
        let g = |s: f64| (1.0 + ((s - self.b) / lambda).powi(2)).sqrt();
        let (g0, g1) = (g(0.0), g(1.0));
        let c = 1.0 / (g1 - g0 + self.b / (lambda * lambda * g0));
        let params = ArzParams {
            beta,
            tau: self.tau,
            b: self.b,
            lambda,
            rho_max,
            v_max,
            cfl: self.cfl,
            c,
            g0,
            g1,
            kp: beta * v_max / rho_max,
            inv_rho_max: 1.0 / rho_max,
            inv_lambda: 1.0 / lambda,
        };
        let beta_min = params.beta_min();
        if beta < beta_min {
            return Err(ArzError::invalid(
                "beta",
                beta,
                &format!(
                    "a number >= {beta_min:.6} for this diagram (equilibrium states must satisfy \
                     V_eq(rho) + p(rho) <= p(rho_max), which keeps rho <= rho_max)"
                ),
            ));
        }
        Ok(params)
    }
}

/// Validated ARZ parameters with the precomputed constants of the diagram. Build with
/// [`ArzSpec::validate`] (or [`ArzParams::default`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ArzParams {
    /// Pressure coefficient beta.
    pub beta: f64,
    /// Relaxation time tau (infinite: no relaxation).
    pub tau: f64,
    /// Kink location b (normalized).
    pub b: f64,
    /// Smoothing width lambda.
    pub lambda: f64,
    /// Jam density.
    pub rho_max: f64,
    /// Free-flow speed.
    pub v_max: f64,
    /// CFL number.
    pub cfl: f64,
    /// c with q'(0) = 1.
    pub c: f64,
    /// g(0).
    pub g0: f64,
    /// g(1).
    pub g1: f64,
    /// p'(rho) = beta v_max / rho_max (p is linear).
    pub kp: f64,
    /// 1 / rho_max and 1 / lambda (the hot loop multiplies).
    inv_rho_max: f64,
    inv_lambda: f64,
}

impl Default for ArzParams {
    fn default() -> ArzParams {
        ArzSpec::default().validate().expect("defaults are valid")
    }
}

/// The unstable band of uniform flow and the capacity point of Q.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Band {
    /// Lower edge (density) where -V_eq' = p'.
    pub lo: f64,
    /// Upper edge.
    pub hi: f64,
}

impl ArzParams {
    /// The smallest beta for which every equilibrium state (rho, V_eq(rho)) has
    /// w = V_eq + p(rho) <= p(rho_max): max over s in [0, 1) of V_eq(s) / (v_max (1 - s)) (a
    /// 4 000-point scan; V_eq / (1 - s) tends to -Q'(rho_max) / v_max at s = 1).
    pub fn beta_min(&self) -> f64 {
        let n = 4000;
        let mut m: f64 = -self.q_eq_prime(self.rho_max) / self.v_max;
        for k in 0..n {
            let s = k as f64 / n as f64;
            m = m.max(self.v_eq(s * self.rho_max) / (self.v_max * (1.0 - s)));
        }
        m
    }

    /// p(rho) = kp rho.
    #[inline]
    pub fn pressure(&self, rho: f64) -> f64 {
        self.kp * rho
    }

    /// g(s) = sqrt(1 + ((s - b) / lambda)^2).
    #[inline(always)]
    fn g(&self, s: f64) -> f64 {
        let u = (s - self.b) * self.inv_lambda;
        (1.0 + u * u).sqrt()
    }

    /// Equilibrium flux Q(rho).
    #[inline]
    pub fn q_eq(&self, rho: f64) -> f64 {
        rho * self.v_eq(rho)
    }

    /// Equilibrium speed V_eq(rho) = Q(rho) / rho (no cancellation; V_eq(0) = v_max), clamped
    /// at 0 beyond rho_max.
    #[inline(always)]
    pub fn v_eq(&self, rho: f64) -> f64 {
        let s = rho * self.inv_rho_max;
        let l2 = self.lambda * self.lambda;
        let v = self.c * ((self.g1 - self.g0) + (2.0 * self.b - s) / (l2 * (self.g0 + self.g(s))));
        (self.v_max * v).max(0.0)
    }

    /// The bits of every parameter [`ArzParams::v_eq`] reads: equal keys give bit-identical
    /// V_eq (the scheme's cache of V_eq relies on it; keep it in step with `v_eq`).
    pub(crate) fn v_eq_key(&self) -> [u64; 8] {
        [
            self.inv_rho_max,
            self.lambda,
            self.c,
            self.g1,
            self.g0,
            self.b,
            self.inv_lambda,
            self.v_max,
        ]
        .map(f64::to_bits)
    }

    /// Q'(rho).
    pub fn q_eq_prime(&self, rho: f64) -> f64 {
        let s = rho / self.rho_max;
        let gp = (s - self.b) / (self.lambda * self.lambda * self.g(s));
        self.v_max * self.c * ((self.g1 - self.g0) - gp)
    }

    /// V_eq'(rho) = (Q'(rho) - V_eq(rho)) / rho, and its limit at 0 (a one-sided difference).
    pub fn v_eq_prime(&self, rho: f64) -> f64 {
        if rho > 1e-6 * self.rho_max {
            (self.q_eq_prime(rho) - self.v_eq(rho)) / rho
        } else {
            let h = 1e-6 * self.rho_max;
            (self.v_eq(h) - self.v_eq(0.0)) / h
        }
    }

    /// The density of maximal equilibrium flux (Q' = 0, closed form) and Q there.
    pub fn capacity(&self) -> (f64, f64) {
        let r = self.density_of_slope(0.0);
        (r, self.q_eq(r))
    }

    /// The density rho in [0, rho_max] with Q'(rho) = `slope` (Q' decreases from v_max at 0 to
    /// Q'(rho_max) < 0). Closed form: with u = (s - b) / lambda, Q' = v_max c ((g1 - g0) -
    /// u / (lambda sqrt(1 + u^2))), so u / sqrt(1 + u^2) = lambda ((g1 - g0) - slope / (v_max c)).
    pub fn density_of_slope(&self, slope: f64) -> f64 {
        let r = self.lambda * ((self.g1 - self.g0) - slope / (self.v_max * self.c));
        let r = r.clamp(-1.0 + 1e-15, 1.0 - 1e-15);
        let u = r / (1.0 - r * r).sqrt();
        ((self.b + self.lambda * u) * self.rho_max).clamp(0.0, self.rho_max)
    }

    /// w_max = p(rho_max): the largest Lagrangian marker of the invariant domain
    /// {rho >= 0, v >= 0, w <= w_max}, which implies rho <= rho_max (v = w - p(rho) >= 0).
    #[inline]
    pub fn w_max(&self) -> f64 {
        self.kp * self.rho_max
    }

    /// An upper bound of |lambda_1|, |lambda_2| over the invariant domain: lambda_2 = v <= w_max,
    /// lambda_1 = w - 2 p(rho) >= -p(rho_max). Used for a fixed time step.
    #[inline]
    pub fn speed_bound(&self) -> f64 {
        self.w_max().max(self.v_max)
    }

    /// The fixed time step cfl dx / [`ArzParams::speed_bound`].
    pub fn fixed_dt(&self, dx: f64) -> f64 {
        self.cfl * dx / self.speed_bound()
    }

    /// Refuses a time step whose CFL number against [`ArzParams::speed_bound`] exceeds `cfl`.
    pub fn check_dt(&self, dt: f64, dx: f64) -> Result<(), ArzError> {
        let nu = dt * self.speed_bound() / dx;
        if dt.is_finite() && dt > 0.0 && nu <= self.cfl * (1.0 + 1e-12) {
            Ok(())
        } else {
            Err(ArzError::invalid(
                "dt",
                dt,
                &format!(
                    "0 < dt <= cfl dx / max|lambda| = {} (CFL number {nu} > cfl = {})",
                    self.fixed_dt(dx),
                    self.cfl
                ),
            ))
        }
    }

    /// The relaxation factor exp(-dt / tau) (1 without relaxation).
    #[inline]
    pub fn relax_factor(&self, dt: f64) -> f64 {
        if self.tau.is_finite() {
            (-dt / self.tau).exp()
        } else {
            1.0
        }
    }

    /// The unstable band {rho : -V_eq'(rho) > p'(rho)}, found by scanning [0, rho_max] on 2 000
    /// points and bisecting each sign change; `None` when uniform flow is stable everywhere.
    /// (For the smooth diagram the band is one interval around the kink b.)
    pub fn unstable_band(&self) -> Option<Band> {
        let h = |r: f64| -self.v_eq_prime(r) - self.kp;
        let n = 2000;
        let dr = self.rho_max / n as f64;
        let bisect = |mut a: f64, mut b: f64| {
            let sa = h(a) > 0.0;
            for _ in 0..100 {
                let m = 0.5 * (a + b);
                if (h(m) > 0.0) == sa {
                    a = m;
                } else {
                    b = m;
                }
            }
            0.5 * (a + b)
        };
        let (mut lo, mut hi) = (None, None);
        for k in 0..n {
            let (a, b) = (k as f64 * dr + 1e-9, (k + 1) as f64 * dr);
            let (ha, hb) = (h(a), h(b));
            if ha <= 0.0 && hb > 0.0 && lo.is_none() {
                lo = Some(bisect(a, b));
            }
            if ha > 0.0 && hb <= 0.0 {
                hi = Some(bisect(a, b));
            }
        }
        match (lo, hi) {
            (Some(lo), Some(hi)) => Some(Band { lo, hi }),
            _ => None,
        }
    }

    /// The growth rate Re(sigma) of the perturbation exp(i k x + sigma t) of uniform flow at
    /// density `rho` (linear theory). Linearizing rho_t + (rho v)_x = 0 and
    /// w_t + v w_x = (V_eq - v) / tau about (rho, V_eq(rho)) gives, with s = sigma + i k v,
    /// s^2 + s (1/tau - i k rho p') + i k rho V_eq' / tau = 0; the rate is the larger Re(s).
    /// Without relaxation the system is hyperbolic and neutral: 0.
    pub fn growth_rate(&self, rho: f64, k: f64) -> f64 {
        self.growth_root(rho, k).0
    }

    /// The root s = (re, im) of the dispersion relation with the larger real part (see
    /// [`ArzParams::growth_rate`]).
    pub fn growth_root(&self, rho: f64, k: f64) -> (f64, f64) {
        if !self.tau.is_finite() {
            return (0.0, -k * rho * self.kp);
        }
        let it = 1.0 / self.tau;
        // B = 1/tau - i k rho p', C = i k rho V' / tau; s = (-B +- sqrt(B^2 - 4C)) / 2.
        let (br, bi) = (it, -k * rho * self.kp);
        let (cr, ci) = (0.0, k * rho * self.v_eq_prime(rho) * it);
        let (dr, di) = (br * br - bi * bi - 4.0 * cr, 2.0 * br * bi - 4.0 * ci);
        let (sr, si) = csqrt(dr, di);
        let a = (0.5 * (-br + sr), 0.5 * (-bi + si));
        let b = (0.5 * (-br - sr), 0.5 * (-bi - si));
        if a.0 >= b.0 { a } else { b }
    }
}

/// Principal square root of the complex number re + i im.
fn csqrt(re: f64, im: f64) -> (f64, f64) {
    let m = (re * re + im * im).sqrt();
    let a = (0.5 * (m + re)).max(0.0).sqrt();
    let b = (0.5 * (m - re)).max(0.0).sqrt();
    (a, if im < 0.0 { -b } else { b })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn diagram_matches_the_published_figures() {
        let p = ArzParams::default();
        assert!(p.q_eq(0.0).abs() < 1e-15);
        assert!(p.q_eq(1.0).abs() < 1e-12, "{}", p.q_eq(1.0));
        assert!((p.v_eq(0.0) - 1.0).abs() < 1e-12);
        assert!((p.q_eq_prime(0.0) - 1.0).abs() < 1e-12);
        let (rc, qmax) = p.capacity();
        assert!((rc - 0.36783).abs() < 1e-5, "{rc}");
        assert!((qmax - 0.28209).abs() < 1e-5, "{qmax}");
        assert!(p.q_eq_prime(rc).abs() < 1e-10);
        // V_eq agrees with the direct formula Q / rho.
        for k in 1..100 {
            let s = k as f64 / 100.0;
            let g = |x: f64| (1.0 + ((x - p.b) / p.lambda).powi(2)).sqrt();
            let q = p.c * (g(0.0) + (g(1.0) - g(0.0)) * s - g(s));
            assert!((p.v_eq(s) * s - q).abs() < 1e-12);
            // Q' against a central difference.
            let h = 1e-6;
            let fd = (p.q_eq(s + h) - p.q_eq(s - h)) / (2.0 * h);
            assert!((p.q_eq_prime(s) - fd).abs() < 1e-6);
        }
    }

    #[test]
    fn band_of_the_defaults() {
        let p = ArzParams::default();
        let band = p
            .unstable_band()
            .expect("the defaults are unstable somewhere");
        assert!((band.lo - 0.31587).abs() < 1e-5, "{band:?}");
        assert!((band.hi - 0.56479).abs() < 1e-5, "{band:?}");
        // At the edges -V_eq' = p'; inside larger; outside smaller.
        assert!((-p.v_eq_prime(band.lo) - p.kp).abs() < 1e-8);
        assert!(-p.v_eq_prime(0.45) > p.kp);
        assert!(-p.v_eq_prime(0.2) < p.kp && -p.v_eq_prime(0.7) < p.kp);
        // Linear theory agrees: growth inside, decay outside.
        let k = 2.0 * std::f64::consts::PI / 10.0;
        assert!(p.growth_rate(0.45, k) > 0.0);
        assert!(p.growth_rate(0.2, k) < 0.0 && p.growth_rate(0.7, k) < 0.0);
        // A larger pressure stabilizes everything.
        let stiff = ArzSpec {
            beta: 20.0,
            ..ArzSpec::default()
        }
        .validate()
        .unwrap();
        assert_eq!(stiff.unstable_band(), None);
    }

    #[test]
    fn bad_parameters_name_field_and_value() {
        let cases: [(ArzSpec, &str, &str); 7] = [
            (
                ArzSpec {
                    beta: 0.0,
                    ..ArzSpec::default()
                },
                "beta",
                "0",
            ),
            (
                ArzSpec {
                    beta: -1.0,
                    ..ArzSpec::default()
                },
                "beta",
                "-1",
            ),
            (
                ArzSpec {
                    tau: 0.0,
                    ..ArzSpec::default()
                },
                "tau",
                "0",
            ),
            (
                ArzSpec {
                    tau: f64::NAN,
                    ..ArzSpec::default()
                },
                "tau",
                "NaN",
            ),
            (
                ArzSpec {
                    lambda: -0.1,
                    ..ArzSpec::default()
                },
                "lambda",
                "-0.1",
            ),
            (
                ArzSpec {
                    cfl: 1.0,
                    ..ArzSpec::default()
                },
                "cfl",
                "1",
            ),
            (
                ArzSpec {
                    b: 1.5,
                    ..ArzSpec::default()
                },
                "b",
                "1.5",
            ),
        ];
        let e = ArzSpec {
            beta: 1.0,
            ..ArzSpec::default()
        }
        .validate()
        .unwrap_err();
        assert!(
            e.to_string()
                .contains("`beta` = 1: expected a number >= 1.26"),
            "{e}"
        );
        for (spec, field, value) in cases {
            let e = spec.validate().unwrap_err();
            let ArzError::Invalid {
                field: f, value: v, ..
            } = &e;
            assert_eq!((f.as_str(), v.as_str()), (field, value), "{e}");
            assert!(e.to_string().contains(field), "{e}");
        }
        let p = ArzParams::default();
        assert!(p.check_dt(p.fixed_dt(0.01), 0.01).is_ok());
        let e = p.check_dt(0.01, 0.01).unwrap_err();
        assert!(e.to_string().contains("`dt` = 0.01"), "{e}");
        let c = e.into_config_error("ring.toml", "model");
        assert!(c.to_string().contains("ring.toml: field `model.dt`"), "{c}");
        // No relaxation is allowed.
        let free = ArzSpec {
            tau: f64::INFINITY,
            ..ArzSpec::default()
        }
        .validate()
        .unwrap();
        assert_eq!(free.relax_factor(1.0), 1.0);
    }

    /// Every field whose change changes V_eq changes [`ArzParams::v_eq_key`] (the scheme's
    /// cache of V_eq relies on it).
    #[test]
    fn the_v_eq_key_covers_every_field_v_eq_reads() {
        let base = ArzParams::default();
        type Nudge = fn(&mut ArzParams);
        let nudges: [(&str, Nudge); 13] = [
            ("beta", |q| q.beta *= 1.1),
            ("tau", |q| q.tau *= 1.1),
            ("b", |q| q.b *= 1.1),
            ("lambda", |q| q.lambda *= 1.1),
            ("rho_max", |q| q.rho_max *= 1.1),
            ("v_max", |q| q.v_max *= 1.1),
            ("cfl", |q| q.cfl *= 0.9),
            ("c", |q| q.c *= 1.1),
            ("g0", |q| q.g0 *= 1.1),
            ("g1", |q| q.g1 *= 1.1),
            ("kp", |q| q.kp *= 1.1),
            ("inv_rho_max", |q| q.inv_rho_max *= 1.1),
            ("inv_lambda", |q| q.inv_lambda *= 1.1),
        ];
        for (field, nudge) in nudges {
            let mut q = base;
            nudge(&mut q);
            let changes = (0..=20).any(|k| {
                let r = k as f64 * 0.05 * base.rho_max;
                q.v_eq(r).to_bits() != base.v_eq(r).to_bits()
            });
            if changes {
                assert_ne!(q.v_eq_key(), base.v_eq_key(), "{field} changes V_eq");
            }
        }
    }
}
