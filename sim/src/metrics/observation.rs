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

/// Every observation entry lies in `[OBS_RANGE.0, OBS_RANGE.1]`: densities / rho_max, positions
/// / L and speeds / V_max (docs/scenarios.md). The learner bounds the observations and their
/// statistics that workers report by it.
pub const OBS_RANGE: (f32, f32) = (0.0, 1.0);
