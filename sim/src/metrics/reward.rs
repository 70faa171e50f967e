//! The reward's specification: [`RewardSpec`] (eq. (7) of the paper and the delay and fuel
//! terms), the [`Deviation`] its w3 multiplies, and the default weights. The reward itself is
//! [`super::step::StepMetrics::reward`].

use serde::{Deserialize, Serialize};

/// Reward weights [w1, w2, w3] when `[control] reward_weights` is not given.
pub const DEFAULT_REWARD_WEIGHTS: [f64; 3] = [0.2, 0.3, 0.5];

/// The reward's deviation term: which measure of speed spread `w3` multiplies.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Deviation {
    /// The standard deviation of speed across vehicles ([`super::StepMetrics::speed_std`], from the
    /// vehicle labels of [`crate::vehicles`]), the reading Stern et al. (2018) report.
    #[default]
    Std,
    /// The total variation of the speed field over the road, sum_j |v_{j+1} - v_j|.
    Tv,
}

impl Deviation {
    /// "std" or "tv", as written in `[control] deviation`.
    pub fn as_str(&self) -> &'static str {
        match self {
            Deviation::Std => "std",
            Deviation::Tv => "tv",
        }
    }
}

impl std::fmt::Display for Deviation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for Deviation {
    type Err = String;
    fn from_str(s: &str) -> Result<Deviation, String> {
        match s {
            "std" => Ok(Deviation::Std),
            "tv" => Ok(Deviation::Tv),
            _ => Err(format!(
                "deviation `{s}`: expected \"std\" (standard deviation of speed across vehicles) or \"tv\" (total variation)"
            )),
        }
    }
}

/// Which reward each agent gets (`[control] reward`, agent observation only).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum AgentReward {
    /// Every agent gets the road's step reward ([`super::StepMetrics::reward`]).
    #[default]
    Global,
    /// The same terms over the cells of the AV's window [y - behind, y + ahead], with its own
    /// speed as V_ego (`crate::agents::local_reward`; no fuel term).
    Local,
}

impl AgentReward {
    /// "global" or "local", as written in `[control] reward`.
    pub fn as_str(&self) -> &'static str {
        match self {
            AgentReward::Global => "global",
            AgentReward::Local => "local",
        }
    }
}

/// Everything the reward depends on: r = w1 Phi + w2 V_ego - w3 Dev - w_delay Delay - w_fuel Fuel
/// (eq. (7) of the paper for the first three terms; `[control]` keys `reward_weights`,
/// `deviation`, `delay_weight`, `fuel_weight`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct RewardSpec {
    /// [w1, w2, w3].
    pub weights: [f64; 3],
    /// What w3 multiplies.
    #[serde(default)]
    pub deviation: Deviation,
    /// Weight of the normalized delay rate [`super::StepMetrics::delay`].
    #[serde(default)]
    pub delay: f64,
    /// Weight of the normalized fuel rate [`super::StepMetrics::fuel`].
    #[serde(default)]
    pub fuel: f64,
}

impl Default for RewardSpec {
    fn default() -> RewardSpec {
        RewardSpec::from_weights(DEFAULT_REWARD_WEIGHTS)
    }
}

impl RewardSpec {
    /// Weights [w1, w2, w3] with the default deviation (std) and no delay or fuel term.
    pub fn from_weights(weights: [f64; 3]) -> RewardSpec {
        RewardSpec {
            weights,
            deviation: Deviation::Std,
            delay: 0.0,
            fuel: 0.0,
        }
    }
}

impl std::fmt::Display for RewardSpec {
    /// `[w1, w2, w3] deviation=std` plus `delay=..`, `fuel=..` when nonzero.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let [a, b, c] = self.weights;
        write!(f, "[{a}, {b}, {c}] deviation={}", self.deviation)?;
        if self.delay != 0.0 {
            write!(f, " delay={}", self.delay)?;
        }
        if self.fuel != 0.0 {
            write!(f, " fuel={}", self.fuel)?;
        }
        Ok(())
    }
}
