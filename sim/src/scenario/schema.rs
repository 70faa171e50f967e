//! The TOML schema: a raw mirror of a scenario file, as serde reads it (`deny_unknown_fields`
//! everywhere), kept so that [`super::Scenario::to_toml_string`] round-trips. Validation
//! (`super::validate`) reads it once into the runtime configuration. The schema is documented
//! field by field in `docs/scenarios.md`.

use serde::{Deserialize, Serialize};

use crate::metrics::observation::{ObsFrame, ObsKind};
use crate::metrics::reward::{AgentReward, Deviation};

/// Substeps per control step when `[control] interval` is not given.
pub const DEFAULT_SUBSTEPS: usize = 10;
/// Sensor bins of the observation when `[control] sensors` is not given.
pub const DEFAULT_SENSORS: usize = 50;

/// Road boundary condition.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum BoundaryKind {
    /// An open road: transparent ends unless `[inflow]`/`[outflow]` are given.
    #[default]
    Open,
    /// A ring road (periodic), as in the Sugiyama experiment.
    Ring,
}

fn one() -> f64 {
    1.0
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawScenario {
    pub(super) name: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) description: Option<String>,
    pub(super) road: RawRoad,
    pub(super) initial: RawInitial,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub(super) av: Vec<RawAv>,
    pub(super) time: RawTime,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) control: Option<RawControl>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) inflow: Option<RawProfile>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) outflow: Option<RawProfile>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) capacity: Option<RawCapacity>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) physical: Option<RawPhysical>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) model: Option<RawModel>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) vehicles: Option<RawVehicles>,
}

/// `[vehicles]`: the vehicle labels of the per-vehicle metrics (`sim::vehicles`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub(super) struct RawVehicles {
    /// M, the number of labels (ring: over the road's mass; open road: over the initial road's).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) count: Option<i64>,
    /// h, the interval a vehicle's speed is measured over (scenario time units).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) speed_interval: Option<f64>,
}

/// The traffic model of `[model] kind`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum ModelKind {
    /// First-order LWR with the Greenshields flux (the default).
    #[default]
    Lwr,
    /// Second-order Aw-Rascle-Zhang with relaxation (`sim::arz`).
    Arz,
}

impl ModelKind {
    /// "lwr" or "arz", as written in `[model] kind`.
    pub fn as_str(&self) -> &'static str {
        match self {
            ModelKind::Lwr => "lwr",
            ModelKind::Arz => "arz",
        }
    }
}

/// `[model]`: which traffic model, and the ARZ parameters (docs/arz.md). Every ARZ key is
/// optional and defaults to the values of `sim::arz::ArzSpec::default()`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub(super) struct RawModel {
    #[serde(default)]
    pub(super) kind: ModelKind,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) beta: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) tau: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) b: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) lambda: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) order: Option<i64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) noise: Option<RawNoise>,
    /// The downstream end of an open road (`transparent` or `free`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) exit: Option<ArzExit>,
}

/// `[model] exit`: the downstream end of an open ARZ road.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum ArzExit {
    /// The ghost beyond the exit copies the last cell (the default): a congested state that
    /// reaches the exit passes only its own flux, and stays.
    #[default]
    Transparent,
    /// The road beyond the exit is empty: the exit passes the last cell's demand on its own
    /// w-curve (its flux when free; a congested state discharges at its curve's capacity).
    Free,
}

impl ArzExit {
    /// "transparent" or "free", as written in `[model] exit`.
    pub fn as_str(&self) -> &'static str {
        match self {
            ArzExit::Transparent => "transparent",
            ArzExit::Free => "free",
        }
    }
}

/// `[model.noise]`: the persistent forcing of the ARZ relaxation target (`sim::arz::noise`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawNoise {
    pub(super) amplitude: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) modes: Option<i64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) correlation_time: Option<f64>,
}

/// `[physical]`: what the scenario's units are in SI, for the fuel model (which needs speeds in
/// m/s, accelerations in m/s^2 and vehicle counts).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub(super) struct RawPhysical {
    /// The scenario's V_max in m/s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) v_max: Option<f64>,
    /// The road's length in m.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) length: Option<f64>,
    /// The scenario's rho_max in vehicles per m (all lanes).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) rho_max: Option<f64>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawRoad {
    #[serde(default = "one")]
    pub(super) length: f64,
    pub(super) cells: i64,
    #[serde(default = "one")]
    pub(super) v_max: f64,
    #[serde(default = "one")]
    pub(super) rho_max: f64,
    #[serde(default)]
    pub(super) boundary: BoundaryKind,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawInitial {
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub(super) segments: Vec<RawSegment>,
    /// An explicit profile: densities over equal bins tiling [0, length] (e.g. measured data).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) profile: Option<Vec<f64>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) shift_range: Option<[f64; 2]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) noise: Option<f64>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawSegment {
    pub(super) from: f64,
    pub(super) to: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) rho: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) rho_range: Option<[f64; 2]>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawAv {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) position: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) position_range: Option<[f64; 2]>,
    pub(super) alpha: f64,
    pub(super) speed: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawTime {
    pub(super) horizon: f64,
    pub(super) cfl: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) save_every: Option<f64>,
    /// Simulated time before the episode starts (AVs at their configured speed): waves form
    /// during it, and the episode judges control on them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) warmup: Option<f64>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub(super) struct RawControl {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) interval: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) sensors: Option<i64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) frame: Option<ObsFrame>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) reward_weights: Option<[f64; 3]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) deviation: Option<Deviation>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) delay_weight: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) fuel_weight: Option<f64>,
    /// `road` (the default) or `agent` (one row per AV, in its own frame).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) observation: Option<ObsKind>,
    /// Agent observation: the window downstream of the AV (length units).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) ahead: Option<f64>,
    /// Agent observation: the window upstream of the AV (length units; 0: none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) behind: Option<f64>,
    /// Agent observation: bins per window.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) bins: Option<i64>,
    /// Agent observation: each agent's reward, `global` or `local`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) reward: Option<AgentReward>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawProfile {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) points: Option<Vec<RawPoint>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) random: Option<RawRandom>,
    /// `initial = true`: a constant demand equal to the demand of the first cell's initial
    /// density (the arriving traffic keeps arriving at the rate it had at t = 0).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) initial: Option<bool>,
    /// `[inflow]` only: the share p of the admitted vehicles that are AVs (AV arrivals).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) av_share: Option<f64>,
    /// `[inflow]` only: which admitted vehicles are AVs (`random` or `regular`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) av_mode: Option<AvMode>,
    /// `[inflow]` only: the arriving AVs' lane fraction alpha.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) av_alpha: Option<f64>,
    /// `[inflow]` only: the arriving AVs' desired speed (as `[[av]] speed`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) av_speed: Option<f64>,
    /// `[inflow]` only: the most arriving AVs on the road at once.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) max_avs: Option<i64>,
}

/// `[inflow] av_mode`: which admitted vehicles are AVs (`sim::arrivals`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum AvMode {
    /// Vehicle k is an AV when a hash of (episode seed, k) falls below p: each vehicle
    /// independently with probability p, seeded per episode (the default).
    #[default]
    Random,
    /// Every 1/p-th vehicle: vehicle k is an AV when floor((k + 1) p) > floor(k p).
    Regular,
}

impl AvMode {
    /// "random" or "regular", as written in `[inflow] av_mode`.
    pub fn as_str(&self) -> &'static str {
        match self {
            AvMode::Random => "random",
            AvMode::Regular => "regular",
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawPoint {
    pub(super) t: f64,
    pub(super) flux: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawRandom {
    pub(super) every: f64,
    pub(super) min: f64,
    pub(super) max: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawCapacity {
    pub(super) zones: Vec<RawZone>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawZone {
    pub(super) from: f64,
    pub(super) to: f64,
    pub(super) factor: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) start: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) end: Option<f64>,
}
