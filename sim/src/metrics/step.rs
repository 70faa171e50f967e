//! [`StepMetrics`]: the metrics of one control step, in normalized units, and the reward
//! computed from them.

use serde::{Deserialize, Serialize};

use super::reward::{Deviation, RewardSpec};

/// Metrics of one control step, measured on the state at the end of the step (the ego speed, the
/// throughput and `vehicles` are averages over the step).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct StepMetrics {
    /// min_x f(rho(t, x)): Phi(t) of the reward.
    pub min_flux: f64,
    /// Spatial mean of f(rho(t, x)).
    pub mean_flux: f64,
    /// Mean over AVs of the AV's actual speed over the step; with no AV, `avg_speed`.
    pub ego_speed: f64,
    /// Speed of all vehicles, those waiting in the entrance queue (at speed 0) included:
    /// sum rho v dx / (sum rho dx + q) (1 on an empty road).
    pub avg_speed: f64,
    /// Total variation of the speed field over the road, sum |v_{j+1} - v_j| (on a ring the
    /// wrap-around jump is included).
    pub speed_tv: f64,
    /// Standard deviation of speed across vehicles: of v_k / V_max over the live vehicle labels
    /// of [`crate::vehicles`] (queued ones at 0), each label's speed its displacement over
    /// `[vehicles] speed_interval` (0 when no vehicle is live).
    pub speed_std: f64,
    /// Flux through the downstream end (on a ring: through the detector at x = 0 = L), averaged
    /// over the step.
    pub throughput: f64,
    /// Cell-based (density-weighted) standard deviation of speed, sqrt(sum rho (v - v_avg)^2 /
    /// sum rho) with v_avg = `avg_speed` (0 on an empty road): every vehicle of a cell at the
    /// cell's speed; empty cells count as no vehicle, queued vehicles as vehicles at speed 0.
    #[serde(default, alias = "vehicle_speed_std")]
    pub cell_speed_std: f64,
    /// Vehicles on the road and in the entrance queue, / (rho_max L), averaged over the step
    /// (exactly: the count is linear in time within each PDE step). Its integral over time is the
    /// total travel time.
    #[serde(default)]
    pub vehicles: f64,
    /// Entrance queue at the end of the step, / (rho_max L).
    #[serde(default)]
    pub queue: f64,
    /// Delay rate against free flow, (sum_j rho_j (1 - v_j / V_max) dx + queue) / (rho_max L): the
    /// vehicle-time lost per unit time, against every vehicle driving at V_max.
    #[serde(default)]
    pub delay: f64,
    /// Fuel rate of all vehicles, per vehicle: sum_k Delta f(v_k, a_k) over the live vehicle
    /// labels of [`crate::vehicles`] (Biggs & Akcelik, [`super::FuelModel`], on each label's own speed
    /// and acceleration; queued labels idle at alpha), divided by rho_max L f(V_max, 0), the
    /// rate of a jam-full road cruising at V_max.
    #[serde(default)]
    pub fuel: f64,
    /// Spatial standard deviation of the speed field (cells weighted equally, empty ones too).
    #[serde(default)]
    pub spatial_speed_std: f64,
    /// Fuel rate of the fields, sum_j rho_j f(v_j, a_j) dx on the road (a_j the material
    /// derivative of the speed field, see `measure`) plus the idle rate alpha of each queued
    /// vehicle, normalized like `fuel`.
    #[serde(default)]
    pub cell_fuel: f64,
}

impl StepMetrics {
    /// The deviation term selected by `d`.
    #[inline]
    pub fn deviation(&self, d: Deviation) -> f64 {
        match d {
            Deviation::Std => self.speed_std,
            Deviation::Tv => self.speed_tv,
        }
    }

    /// The reward r = w1 Phi + w2 V_ego - w3 Dev - w_delay Delay - w_fuel Fuel (eq. (7) of the
    /// paper for the first three terms; Dev is the std across vehicles or the TV).
    #[inline]
    pub fn reward(&self, spec: &RewardSpec) -> f64 {
        let w = &spec.weights;
        w[0] * self.min_flux + w[1] * self.ego_speed
            - w[2] * self.deviation(spec.deviation)
            - spec.delay * self.delay
            - spec.fuel * self.fuel
    }

    /// Bounds `[lo, hi]` of [`StepMetrics::reward`] over every state a road of `cells` cells can
    /// reach, from the range of each term: Phi in [0, 1] (f / (V_max rho_max) <= c / 4 <= 1/4
    /// for the Greenshields flux; 1 leaves room for other models), V_ego in [0, 1], TV(v) in
    /// [0, cells] (at most `cells` jumps of at most V_max). Conservative on purpose: the learner
    /// refuses a batch with a reward outside it, so it must hold every honest reward. A new
    /// reward term must add its own (weight, range) pair here.
    pub fn reward_range(w: &[f64; 3], cells: usize) -> (f64, f64) {
        let terms = [
            (w[0], 0.0, 1.0),
            (w[1], 0.0, 1.0),
            (-w[2], 0.0, cells as f64),
        ];
        terms.iter().fold((0.0, 0.0), |(lo, hi), &(wk, a, b)| {
            let (x, y) = (wk * a, wk * b);
            (lo + x.min(y), hi + x.max(y))
        })
    }
}
