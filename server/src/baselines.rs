//! The baseline controllers every trained policy is compared with.
//!
//! - **No control**: every AV commands V_max (action 1.0). The AV is then a human-like vehicle
//!   that only follows traffic (its speed is min(V_max, v(rho ahead)) = v(rho ahead)), which is
//!   the paper's "No control" row.
//! - **Constant speed**: every AV commands the same fraction of V_max all episode long.
//! - **Density rule**: a hand-written feedback law read off the observation. Each AV looks at the
//!   sensor bins of the `lookahead` fraction of the road directly downstream of it (the bins
//!   after the one it is in; on a ring they wrap around, on an open road they stop at the end) and
//!   takes the *largest* density among them. While that density is above `threshold` (a fraction
//!   of rho_max) the AV commands `slow` (a fraction of V_max); otherwise it commands V_max. The
//!   idea is the paper's mechanism in its simplest form: brake before reaching a jam, so that a
//!   low-density gap opens ahead of the traffic behind the AV, and let the jam drain into it.
//!
//! All three read the observation layout of `sim` (DESIGN section 2): `sensors` density bins
//! (rho / rho_max, bin k covers cells k n / b .. (k + 1) n / b, i.e. the road's k-th fraction),
//! then for each AV its position / L and its speed / V_max.

use sim::Scenario;

/// Default constant speed of the constant-speed baseline, as a fraction of V_max.
///
/// On the shockwave benchmark the arriving traffic drives at about 0.55-0.65 V_max and the
/// discharge at 0.5, so 0.4 constrains the AV for most of the episode without stopping it.
pub const DEFAULT_CONSTANT_SPEED: f64 = 0.4;

/// Parameters of the density rule (see the module documentation).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RuleParams {
    /// Fraction of the road length looked at downstream of the AV, in (0, 1].
    pub lookahead: f64,
    /// Density (fraction of rho_max) above which the AV slows down, in [0, 1].
    pub threshold: f64,
    /// Speed commanded while slowing down, as a fraction of V_max, in [0, 1].
    pub slow: f64,
}

impl Default for RuleParams {
    /// 30% of the road ahead, threshold 0.8 rho_max, slow to 0.05 V_max: the best minimum flux
    /// of a small grid (lookahead 0.1-0.3, threshold 0.5-0.8, slow 0.05-0.3) on the shockwave
    /// benchmark, measured on the training runs' evaluation seeds (1 000 000..), not the held-out
    /// ones. It raises the minimum flux (~+10%) and the average speed (~+2%) and roughly doubles
    /// the speed deviation: an almost stopped AV is a sharp speed jump (see docs/results.md).
    fn default() -> Self {
        RuleParams {
            lookahead: 0.3,
            threshold: 0.8,
            slow: 0.05,
        }
    }
}

/// A baseline parameter out of its range.
#[derive(Debug, thiserror::Error)]
#[error("{flag} = {value}: expected {expected}")]
pub struct BaselineError {
    /// The flag or field name.
    pub flag: &'static str,
    /// The value given.
    pub value: f64,
    /// What would have been accepted.
    pub expected: &'static str,
}

impl RuleParams {
    /// Checks every field's range; the error names the flag.
    pub fn validate(&self) -> Result<(), BaselineError> {
        let check = |flag, value: f64, ok: bool, expected| {
            if value.is_finite() && ok {
                Ok(())
            } else {
                Err(BaselineError {
                    flag,
                    value,
                    expected,
                })
            }
        };
        check(
            "--rule-lookahead",
            self.lookahead,
            self.lookahead > 0.0 && self.lookahead <= 1.0,
            "a fraction of the road in (0, 1]",
        )?;
        check(
            "--rule-threshold",
            self.threshold,
            (0.0..=1.0).contains(&self.threshold),
            "a density fraction in [0, 1]",
        )?;
        check(
            "--rule-slow",
            self.slow,
            (0.0..=1.0).contains(&self.slow),
            "a speed fraction in [0, 1]",
        )
    }
}

/// Checks a constant-speed baseline's speed (a fraction of V_max).
pub fn validate_constant(speed: f64) -> Result<(), BaselineError> {
    if speed.is_finite() && (0.0..=1.0).contains(&speed) {
        Ok(())
    } else {
        Err(BaselineError {
            flag: "--constant-speed",
            value: speed,
            expected: "a speed fraction in [0, 1]",
        })
    }
}

/// A controller as `sim::run_episode` and `learner::evaluate` call it: `(obs, actions)`.
pub type Controller<'a> = Box<dyn FnMut(&[f32], &mut [f32]) + Send + 'a>;

/// One of the hand-made controllers.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Baseline {
    /// Every AV at V_max: it only follows traffic.
    NoControl,
    /// Every AV at this fraction of V_max.
    Constant(f64),
    /// The density rule.
    Rule(RuleParams),
}

impl Baseline {
    /// The name used in tables and file names: `no-control`, `constant-0.4`, `rule`.
    pub fn name(&self) -> String {
        match self {
            Baseline::NoControl => "no-control".to_string(),
            Baseline::Constant(v) => format!("constant-{v}"),
            Baseline::Rule(_) => "rule".to_string(),
        }
    }

    /// A one-line description for reports.
    pub fn describe(&self) -> String {
        match self {
            Baseline::NoControl => "AV commands V_max (follows traffic)".to_string(),
            Baseline::Constant(v) => format!("AV commands a constant {v} V_max"),
            Baseline::Rule(p) => format!(
                "AV commands {} V_max while the largest density in the {} L ahead exceeds {} rho_max, else V_max",
                p.slow, p.lookahead, p.threshold
            ),
        }
    }

    /// The controller `(obs, actions)` for `scenario` (one env: `obs` of length `obs_dim`,
    /// `actions` of length `n_avs`), as `sim::run_episode` and `learner::evaluate` call it.
    pub fn controller(&self, scenario: &Scenario) -> Controller<'static> {
        match *self {
            Baseline::NoControl => Box::new(|_obs: &[f32], actions: &mut [f32]| actions.fill(1.0)),
            Baseline::Constant(v) => {
                let v = v as f32;
                Box::new(move |_obs: &[f32], actions: &mut [f32]| actions.fill(v))
            }
            Baseline::Rule(p) => {
                let sensors = scenario.sensors();
                let ring = scenario.is_ring();
                Box::new(move |obs: &[f32], actions: &mut [f32]| {
                    for (i, a) in actions.iter_mut().enumerate() {
                        let ahead = max_density_ahead(obs, sensors, i, p.lookahead, ring);
                        *a = if ahead > p.threshold {
                            p.slow as f32
                        } else {
                            1.0
                        };
                    }
                })
            }
        }
    }
}

/// The largest sensor density in the `lookahead` fraction of the road downstream of AV `av`
/// (0 when no bin lies ahead, e.g. at the end of an open road).
pub fn max_density_ahead(
    obs: &[f32],
    sensors: usize,
    av: usize,
    lookahead: f64,
    ring: bool,
) -> f64 {
    let Some(&pos) = obs.get(sensors + 2 * av) else {
        return 0.0;
    };
    let own = ((pos as f64 * sensors as f64) as usize).min(sensors.saturating_sub(1));
    let n_ahead = ((lookahead * sensors as f64).ceil() as usize).max(1);
    let mut best = 0.0f64;
    for k in 1..=n_ahead {
        let bin = own + k;
        let bin = if ring {
            bin % sensors
        } else if bin < sensors {
            bin
        } else {
            break;
        };
        best = best.max(obs[bin] as f64);
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    fn obs(bins: &[f32], pos: f32) -> Vec<f32> {
        let mut o = bins.to_vec();
        o.extend([pos, 0.5]);
        o
    }

    #[test]
    fn looks_only_downstream_and_wraps_on_a_ring() {
        let bins = [0.9, 0.1, 0.2, 0.3, 0.95];
        // AV in bin 1; lookahead 0.4 of 5 bins = bins 2 and 3.
        assert_eq!(
            max_density_ahead(&obs(&bins, 0.3), 5, 0, 0.4, false),
            0.3f32 as f64
        );
        // AV in the last bin: nothing ahead on an open road, bin 0 on a ring.
        assert_eq!(max_density_ahead(&obs(&bins, 0.99), 5, 0, 0.2, false), 0.0);
        assert_eq!(
            max_density_ahead(&obs(&bins, 0.99), 5, 0, 0.2, true),
            0.9f32 as f64
        );
    }

    #[test]
    fn parameters_are_checked_with_the_flag_named() {
        assert!(RuleParams::default().validate().is_ok());
        let err = RuleParams {
            threshold: 1.5,
            ..RuleParams::default()
        }
        .validate()
        .unwrap_err();
        assert!(err.to_string().contains("--rule-threshold = 1.5"), "{err}");
        assert!(validate_constant(f64::NAN).is_err());
        assert!(validate_constant(0.5).is_ok());
    }
}
