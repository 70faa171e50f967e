//! The observation's specification: the [`ObsFrame`] its density bins are measured in and
//! [`OBS_RANGE`], the range of every entry. The row itself is written by
//! [`super::observe::observe`].

use serde::{Deserialize, Serialize};

/// Where the observation's density bins are measured from (`[control] frame`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ObsFrame {
    /// Bins in the road's own frame: bin 0 starts at x = 0 (the paper's observation).
    #[default]
    Road,
    /// On a ring, bins in the frame of the first AV: bin 0 starts at the AV's cell and the bins
    /// run downstream, once round the ring. The same traffic ahead of the AV then reads the same
    /// wherever the AV is, so a policy need not learn the ring's rotation symmetry.
    Av,
}

impl ObsFrame {
    /// "road" or "av", as written in `[control] frame`.
    pub fn as_str(&self) -> &'static str {
        match self {
            ObsFrame::Road => "road",
            ObsFrame::Av => "av",
        }
    }
}

impl std::fmt::Display for ObsFrame {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Which observation the scenario's policy reads (`[control] observation`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ObsKind {
    /// One row per environment over the whole road (density bins, then each fixed AV's
    /// position and speed): the paper's observation, and every scenario's default.
    #[default]
    Road,
    /// One row per AV present, in the AV's own frame (`crate::agents`): every AV, fixed or
    /// arriving, is an agent that picks its own desired speed.
    Agent,
}

impl ObsKind {
    /// "road" or "agent", as written in `[control] observation`.
    pub fn as_str(&self) -> &'static str {
        match self {
            ObsKind::Road => "road",
            ObsKind::Agent => "agent",
        }
    }
}

/// `[control] observation = "agent"`, validated: the window of the per-AV observation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct AgentSpec {
    /// Length of the window downstream of the AV (scenario length units), in (0, L].
    pub ahead: f64,
    /// Length of the window upstream of the AV, in [0, L] (0: no window behind).
    pub behind: f64,
    /// Bins per window, >= 1.
    pub bins: usize,
    /// Each agent's reward (`[control] reward`).
    pub reward: super::reward::AgentReward,
}

impl AgentSpec {
    /// Length of one agent's row: density and speed bins per window, then own speed, gap to
    /// the next AV ahead and position.
    pub fn obs_dim(&self) -> usize {
        let windows = if self.behind > 0.0 { 2 } else { 1 };
        2 * self.bins * windows + 3
    }
}

/// Every observation entry lies in `[OBS_RANGE.0, OBS_RANGE.1]`: densities / rho_max, positions
/// / L and speeds / V_max (docs/scenarios.md). The learner bounds the observations and their
/// statistics that workers report by it.
pub const OBS_RANGE: (f32, f32) = (0.0, 1.0);
