//! Per-step metrics, the reward, the observation, and the per-episode summary.
//!
//! Per-step metrics ([`StepMetrics`]) are in *normalized* units (flux / (V_max rho_max), speed /
//! V_max, vehicles / (rho_max L)), whatever the scenario's units, as the paper's Table 1 reports
//! them. The episode totals a road operator reads ([`EpisodeSummary`]: travel time, delay,
//! vehicles served, queue, fuel) are in the scenario's own units (a vehicle count is density unit
//! x length unit) and, for fuel, in litres through the scenario's `[physical]` scales.
//!
//! The metrics are computed from a density field and a *speed field* (`measure::Field`), so that
//! any traffic model can use them: the LWR path passes v_j = V_max (1 - rho_j / (c_j rho_max))
//! with c_j the cell's capacity factor (1 off any capacity zone, `crate::lwr::speed`); a
//! second-order model passes its own speed field. The acceleration the fuel model needs is the
//! material derivative a = v_t + v v_x of the speed field, from two successive control steps
//! (backward difference in time over one control interval, upwind difference in space since
//! v >= 0; see `measure::measure`).
//!
//! # Layout
//! - `reward`: the reward's specification ([`RewardSpec`], [`Deviation`], the default weights);
//! - `observation`: the observation's specification ([`ObsFrame`], [`OBS_RANGE`]); `observe`:
//!   the row itself;
//! - `step`: [`StepMetrics`] and the reward computed from them; `measure`: one step's metrics
//!   from the fields;
//! - `episode`: the operator's metrics of an episode ([`EpisodeSummary`]);
//! - `fuel`: the fuel model ([`FuelModel`]); `units`: [`Physical`] and the unit factors.
//!
//! The specifications (`reward`, `observation`, `units`, `fuel`) are plain data that the
//! runtime configuration holds; the rest reads that configuration.

pub(crate) mod episode;
pub(crate) mod fuel;
pub(crate) mod measure;
pub(crate) mod observation;
pub(crate) mod observe;
pub(crate) mod reward;
pub(crate) mod step;
pub(crate) mod units;

pub use episode::EpisodeSummary;
pub use fuel::FuelModel;
pub use observation::{OBS_RANGE, ObsFrame, ObsKind};
pub use reward::{AgentReward, Deviation, RewardSpec};
pub use step::StepMetrics;
pub use units::Physical;
