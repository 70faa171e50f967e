//! Per-step metrics, the reward, the observation, and the per-episode summary.
//!
//! Per-step metrics ([`StepMetrics`]) are in *normalized* units (flux / (V_max rho_max), speed /
//! V_max, vehicles / (rho_max L)), whatever the scenario's units, as the paper's Table 1 reports
//! them. The episode totals a road operator reads ([`EpisodeSummary`]: travel time, delay,
//! vehicles served, queue, fuel) are in the scenario's own units (a vehicle count is density unit
//! x length unit) and, for fuel, in litres through the scenario's `[physical]` scales.
//!
//! The metrics are computed from a density field and a *speed field* ([`Field`]), so that any
//! traffic model can use them: the LWR path passes v_j = V_max (1 - rho_j / (c_j rho_max)) with c_j
//! the cell's capacity factor (1 off any capacity zone, [`lwr_speed_field`]); a second-order model
//! passes its own speed field. The acceleration the fuel model needs is the material derivative
//! a = v_t + v v_x of the speed field, from two successive control steps (backward difference in
//! time over one control interval, upwind difference in space since v >= 0; see [`measure`]).

use serde::{Deserialize, Serialize};

use crate::scenario::Config;

/// The reward's deviation term: which measure of speed spread `w3` multiplies.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Deviation {
    /// The standard deviation of speed across vehicles ([`StepMetrics::speed_std`], from the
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
    /// Weight of the normalized delay rate [`StepMetrics::delay`].
    #[serde(default)]
    pub delay: f64,
    /// Weight of the normalized fuel rate [`StepMetrics::fuel`].
    #[serde(default)]
    pub fuel: f64,
}

impl Default for RewardSpec {
    fn default() -> RewardSpec {
        RewardSpec::from_weights(crate::DEFAULT_REWARD_WEIGHTS)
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

/// What the scenario's units are in SI (`[physical]`), for the fuel model.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Physical {
    /// The scenario's V_max in m/s.
    pub v_max: f64,
    /// The road's length in m.
    pub length: f64,
    /// The scenario's rho_max in vehicles per m (all lanes).
    pub rho_max: f64,
}

impl Physical {
    /// Default V_max: 30 m/s (108 km/h, a highway).
    pub const DEFAULT_V_MAX: f64 = 30.0;
    /// Default length: one length unit is 1 km.
    pub const DEFAULT_M_PER_LENGTH_UNIT: f64 = 1000.0;
    /// Default jam density: one lane, 7.5 m per stopped vehicle.
    pub const DEFAULT_RHO_MAX: f64 = 1.0 / 7.5;
}

/// An instantaneous fuel consumption model f(v, a) in mL/s: the power-based model of Biggs &
/// Akcelik, "An energy-related model of instantaneous fuel consumption", Traffic Engineering and
/// Control 27(6), 320-325, 1986, in the form and with the light-vehicle parameters of Akcelik &
/// Besley, "Operating cost, fuel consumption, and emission models in aaSIDRA and aaMOTION",
/// CAITR 2003 (zero grade):
///
///   R_T = b1 + b2 v^2 + M a                       (total tractive force, kN)
///   f   = alpha + beta1 R_T v + [beta2 M a^2 v]_{a>0}   for R_T > 0,   f = alpha otherwise.
///
/// It needs only a speed and an acceleration, so it applies to a macroscopic speed field and its
/// material derivative, weighted by density (every vehicle in a cell drives at the cell's speed).
///
/// One departure, ours: in the quadratic term, a is capped at `accel_cap`. A first-order model's
/// speed jumps at shocks and at an AV are discontinuities, whose numerical acceleration grows as
/// 1 / dx, so an uncapped a^2 term would grow without bound under grid refinement. The linear
/// term is left uncapped: across a jump its integral is the vehicles' kinetic-energy change
/// (see `measure`), independent of the grid.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct FuelModel {
    /// Idle fuel rate alpha, mL/s.
    pub alpha: f64,
    /// Efficiency parameter beta1, mL/kJ.
    pub beta1: f64,
    /// Efficiency parameter beta2 for the acceleration term, mL/(kJ m/s^2).
    pub beta2: f64,
    /// Rolling resistance b1, kN.
    pub b1: f64,
    /// Aerodynamic drag b2, kN/(m/s)^2.
    pub b2: f64,
    /// Vehicle mass M, tonnes (so that M a is in kN).
    pub mass: f64,
    /// Cap on a in the quadratic term, m/s^2 (ours, not the published model's).
    pub accel_cap: f64,
}

impl FuelModel {
    /// The light vehicle of Akcelik & Besley (2003): alpha = 0.375 mL/s (1350 mL/h idle),
    /// beta1 = 0.09 mL/kJ, beta2 = 0.03 mL/(kJ m/s^2), b1 = 0.333 kN, b2 = 0.00108 kN/(m/s)^2,
    /// M = 1.4 t; the quadratic term's acceleration capped at 3 m/s^2 (a brisk acceleration of
    /// a passenger car).
    pub const LIGHT_VEHICLE: FuelModel = FuelModel {
        alpha: 0.375,
        beta1: 0.09,
        beta2: 0.03,
        b1: 0.333,
        b2: 0.00108,
        mass: 1.4,
        accel_cap: 3.0,
    };

    /// Fuel rate in mL/s at speed `v` (m/s, >= 0) and acceleration `a` (m/s^2).
    #[inline]
    pub fn rate(&self, v: f64, a: f64) -> f64 {
        let rt = self.b1 + self.b2 * v * v + self.mass * a;
        if rt <= 0.0 {
            return self.alpha;
        }
        let accel = if a > 0.0 {
            let a = a.min(self.accel_cap);
            self.beta2 * self.mass * a * a * v
        } else {
            0.0
        };
        self.alpha + self.beta1 * rt * v + accel
    }
}

/// Every observation entry lies in `[OBS_RANGE.0, OBS_RANGE.1]`: densities / rho_max, positions
/// / L and speeds / V_max (docs/scenarios.md). The learner bounds the observations and their
/// statistics that workers report by it.
pub const OBS_RANGE: (f32, f32) = (0.0, 1.0);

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
    /// labels of [`crate::vehicles`] (Biggs & Akcelik, [`FuelModel`], on each label's own speed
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

/// Summary of one episode: means over its control steps unless said otherwise.
#[derive(Clone, Copy, Debug, Default, serde::Serialize, serde::Deserialize, PartialEq)]
pub struct EpisodeSummary {
    /// Sum of the step rewards.
    pub episode_return: f64,
    /// Number of control steps.
    pub length: u32,
    /// Mean over steps of the spatial mean flux.
    pub avg_flux: f64,
    /// Mean over steps of min_x f(rho).
    pub min_flux: f64,
    /// Mean over steps of the AVs' speed.
    pub ego_speed: f64,
    /// Mean over steps of sum rho v / sum rho.
    pub avg_speed: f64,
    /// Mean over steps of the total variation of speed.
    pub speed_tv: f64,
    /// Mean over steps of the standard deviation of speed across vehicles
    /// ([`StepMetrics::speed_std`]; Stern et al.'s reading).
    pub speed_std: f64,
    /// Mean over steps of the downstream (detector) flux.
    pub throughput: f64,
    /// Mean over steps of the cell-based (density-weighted) standard deviation of speed
    /// ([`StepMetrics::cell_speed_std`]).
    #[serde(default, alias = "vehicle_speed_std")]
    pub cell_speed_std: f64,
    /// Total travel time: vehicles on the road and in the entrance queue, integrated over the
    /// episode (vehicles x time, scenario units).
    #[serde(default)]
    pub travel_time: f64,
    /// Delay against free flow: travel time minus the distance travelled at V_max
    /// (vehicles x time, scenario units), queue included.
    #[serde(default)]
    pub delay: f64,
    /// Vehicles that left through the downstream end (on a ring: crossed x = L), scenario units.
    #[serde(default)]
    pub vehicles_served: f64,
    /// Mean over steps of the entrance queue (vehicles, scenario units).
    #[serde(default)]
    pub queue: f64,
    /// The entrance queue at the end of the episode (vehicles, scenario units).
    #[serde(default)]
    pub queue_end: f64,
    /// Fuel burnt over the episode, per vehicle ([`StepMetrics::fuel`]), litres
    /// ([`FuelModel`], `[physical]` scales).
    #[serde(default)]
    pub fuel: f64,
    /// `fuel` per distance travelled, litres per 100 vehicle-km.
    #[serde(default)]
    pub fuel_per_100km: f64,
    /// Mean over steps of the spatial (unweighted) standard deviation of the speed field.
    #[serde(default)]
    pub spatial_speed_std: f64,
    /// Fuel burnt over the episode from the fields ([`StepMetrics::cell_fuel`]), litres.
    #[serde(default)]
    pub cell_fuel: f64,
    /// `cell_fuel` per distance travelled, litres per 100 vehicle-km.
    #[serde(default)]
    pub cell_fuel_per_100km: f64,
    /// Mean travel time of the vehicles (labels) that both arrived and left during the episode,
    /// from the count curves at the entrance and the exit (scenario time units; 0 when none, and
    /// on a ring).
    #[serde(default)]
    pub mean_travel_time: f64,
    /// Their mean delay: travel time minus L / V_max.
    #[serde(default)]
    pub mean_delay: f64,
    /// How many vehicle labels `mean_travel_time` and `mean_delay` cover.
    #[serde(default)]
    pub timed_vehicles: u64,
}

/// Constant factors from normalized step metrics to the scenario's units and to SI, computed once
/// per scenario.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Units {
    /// rho_max L: scenario vehicles per normalized vehicle.
    pub vehicles: f64,
    /// control interval, scenario time units.
    pub control_dt: f64,
    /// V_max rho_max: scenario flux per normalized flux.
    pub flux: f64,
    /// Litres per (normalized fuel rate x scenario time unit).
    pub fuel_litres: f64,
    /// Vehicle-metres per (normalized mean flux x scenario time unit).
    pub vkt_m: f64,
}

impl Units {
    pub fn new(
        fd: &crate::flux::Greenshields,
        length: f64,
        control_dt: f64,
        ph: &Physical,
    ) -> Units {
        // Seconds per scenario time unit: (metres per length unit) / (m/s per speed unit).
        let secs = (ph.length / length) / (ph.v_max / fd.v_max);
        let n_phys = ph.rho_max * ph.length; // vehicles on a jam-full road
        let f_ref = FuelModel::LIGHT_VEHICLE.rate(ph.v_max, 0.0); // mL/s
        Units {
            vehicles: fd.rho_max * length,
            control_dt,
            flux: fd.v_max * fd.rho_max,
            fuel_litres: n_phys * f_ref * secs / 1000.0,
            // mean flux (normalized) x rho_max V_max (SI) x length (m) = vehicle-metres per second.
            vkt_m: ph.rho_max * ph.v_max * ph.length * secs,
        }
    }
}

/// Running sums of one episode.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(crate) struct EpisodeAcc {
    ret: f64,
    n: u32,
    sums: StepMetrics,
    queue_end: f64,
}

impl EpisodeAcc {
    pub fn add(&mut self, m: &StepMetrics, reward: f64) {
        self.ret += reward;
        self.n += 1;
        let s = &mut self.sums;
        s.min_flux += m.min_flux;
        s.mean_flux += m.mean_flux;
        s.ego_speed += m.ego_speed;
        s.avg_speed += m.avg_speed;
        s.speed_tv += m.speed_tv;
        s.speed_std += m.speed_std;
        s.throughput += m.throughput;
        s.cell_speed_std += m.cell_speed_std;
        s.vehicles += m.vehicles;
        s.queue += m.queue;
        s.delay += m.delay;
        s.fuel += m.fuel;
        s.spatial_speed_std += m.spatial_speed_std;
        s.cell_fuel += m.cell_fuel;
        self.queue_end = m.queue;
    }

    /// The summary, with the per-vehicle travel times `trips` of the episode.
    pub fn summary(&self, u: &Units, trips: &crate::vehicles::Trips) -> EpisodeSummary {
        let k = if self.n == 0 {
            0.0
        } else {
            1.0 / self.n as f64
        };
        let s = &self.sums;
        let dt = u.control_dt;
        let fuel = s.fuel * dt * u.fuel_litres;
        let cell_fuel = s.cell_fuel * dt * u.fuel_litres;
        let vkt_m = s.mean_flux * dt * u.vkt_m;
        let per_100km = |litres: f64| {
            if vkt_m > 0.0 {
                100.0 * litres / (vkt_m / 1000.0)
            } else {
                0.0
            }
        };
        EpisodeSummary {
            episode_return: self.ret,
            length: self.n,
            avg_flux: s.mean_flux * k,
            min_flux: s.min_flux * k,
            ego_speed: s.ego_speed * k,
            avg_speed: s.avg_speed * k,
            speed_tv: s.speed_tv * k,
            speed_std: s.speed_std * k,
            throughput: s.throughput * k,
            cell_speed_std: s.cell_speed_std * k,
            travel_time: s.vehicles * dt * u.vehicles,
            delay: s.delay * dt * u.vehicles,
            vehicles_served: s.throughput * dt * u.flux,
            queue: s.queue * k * u.vehicles,
            queue_end: self.queue_end * u.vehicles,
            fuel,
            fuel_per_100km: per_100km(fuel),
            spatial_speed_std: s.spatial_speed_std * k,
            cell_fuel,
            cell_fuel_per_100km: per_100km(cell_fuel),
            mean_travel_time: trips.mean_travel_time,
            mean_delay: trips.mean_delay,
            timed_vehicles: trips.count,
        }
    }
}

/// The fields one step's metrics are computed from: the model's density and speed fields on the
/// cells (any traffic model), and the speed field one control interval earlier.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Field<'a> {
    /// Cell densities, physical units.
    pub rho: &'a [f64],
    /// 1 / rho_max.
    pub inv_rho_max: f64,
    /// Cell speeds / V_max, this step.
    pub v: &'a [f64],
    /// Cell speeds / V_max at the end of the previous control step (at reset for the first).
    pub v_prev: &'a [f64],
}

/// What a step's metrics need besides the fields: all normalized.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct StepInputs {
    /// Mean AV speed / V_max over the step (None: no AV).
    pub ego: Option<f64>,
    /// Mean exit flux / (V_max rho_max) over the step.
    pub throughput: f64,
    /// Vehicles on the road and in the queue / (rho_max L), averaged over the step.
    pub vehicle_count: f64,
    /// Entrance queue / (rho_max L) at the end of the step.
    pub queue: f64,
    /// The per-vehicle speed spread and fuel of the step ([`crate::vehicles`]).
    pub vehicles: crate::vehicles::VehicleStep,
}

/// The LWR speed field v_j / V_max = max(0, 1 - rho_j / (c_j rho_max)) (Greenshields, with the
/// cell's capacity factor c_j; `cap` empty = no capacity zones).
pub(crate) fn lwr_speed_field(cfg: &Config, rho: &[f64], cap: &[f64], out: &mut [f64]) {
    let inv_rm = 1.0 / cfg.fd.rho_max;
    if cap.is_empty() {
        for (o, &r) in out.iter_mut().zip(rho) {
            *o = (1.0 - r * inv_rm).max(0.0);
        }
    } else {
        for ((o, &r), &c) in out.iter_mut().zip(rho).zip(cap) {
            *o = (1.0 - r * inv_rm / c).max(0.0);
        }
    }
}

/// Computes the metrics of one step from the fields `f` (see [`Field`]).
///
/// - Flux f_j = (rho_j / rho_max) v_j; avg_speed = sum rho v / (sum rho + queue);
///   cell_speed_std weighted by rho, the queue's vehicles at v = 0; spatial_speed_std over
///   cells; speed_tv = sum |v_{j+1} - v_j| (+ the wrap on a ring). `speed_std` and `fuel` are
///   the per-vehicle ones of `inp.vehicles`.
/// - Delay rate = sum_j rho_j (1 - v_j) dx / (rho_max L) + queue.
/// - Fuel: a_j = (v_j - v_prev_j) / dt_c + (v_j^2 - v_{j-1}^2) / (2 dx), the material derivative
///   v_t + (v^2 / 2)_x by a backward difference over the control interval dt_c and an upwind
///   (v >= 0) difference of v^2 / 2 in space (v_{-1} = v_0 on an open road, periodic on a ring),
///   converted to SI by the `[physical]` scales; cell_fuel rate = sum_j rho_j f(v_j, a_j) dx /
///   (rho_max L f(V_max, 0)). The conservative form v v_x = (v^2 / 2)_x makes the power M a v of
///   the vehicles crossing a steady speed jump from v_L to v_R equal to their kinetic-energy gain
///   rho v M (v_R^2 - v_L^2) / 2 per unit time, whatever the grid.
pub(crate) fn measure(cfg: &Config, f: &Field<'_>, inp: &StepInputs) -> StepMetrics {
    let n = f.rho.len();
    let ph = &cfg.physical;
    let fm = &FuelModel::LIGHT_VEHICLE;
    // SI scales: speed (m/s per normalized speed) and acceleration (m/s^2 per normalized unit
    // V_max^2 / L).
    let v_si = ph.v_max;
    let a_si = ph.v_max * ph.v_max / ph.length;
    // Normalized control interval and cell width (time unit L / V_max, length unit L).
    let dt_n = cfg.control_dt * cfg.fd.v_max / cfg.length;
    let inv_dt_n = 1.0 / dt_n;
    let inv_dx_n = n as f64;
    let fuel_ref = 1.0 / fm.rate(v_si, 0.0);
    let mut min_f = f64::INFINITY;
    let (mut sum_f, mut sum_r, mut sum_v, mut sum_v2, mut sum_rv2) = (0.0, 0.0, 0.0, 0.0, 0.0);
    let (mut tv, mut slow, mut fuel) = (0.0, 0.0, 0.0);
    let mut prev = if cfg.ring { f.v[n - 1] } else { f.v[0] };
    for j in 0..n {
        let rn = f.rho[j] * f.inv_rho_max;
        let v = f.v[j];
        let flux = rn * v;
        min_f = min_f.min(flux);
        sum_f += flux;
        sum_r += rn;
        sum_v += v;
        sum_v2 += v * v;
        sum_rv2 += flux * v;
        slow += rn * (1.0 - v).max(0.0);
        if j > 0 || cfg.ring {
            tv += (v - prev).abs();
        }
        let a = (v - f.v_prev[j]) * inv_dt_n + 0.5 * (v * v - prev * prev) * inv_dx_n;
        fuel += rn * fm.rate(v * v_si, a * a_si);
        prev = v;
    }
    let nf = n as f64;
    let mean_v = sum_v / nf;
    // Vehicles (normalized by rho_max L): on the road sum_r / n, and the entrance queue, whose
    // vehicles stand still (v = 0) and idle.
    let on_road = sum_r / nf;
    let all = on_road + inp.queue;
    let (avg_speed, vstd) = if all > 1e-12 {
        let a = (sum_f / nf) / all;
        (a, ((sum_rv2 / nf) / all - a * a).max(0.0).sqrt())
    } else {
        (1.0, 0.0)
    };
    StepMetrics {
        min_flux: min_f,
        mean_flux: sum_f / nf,
        ego_speed: inp.ego.unwrap_or(avg_speed),
        avg_speed,
        speed_tv: tv,
        speed_std: inp.vehicles.speed_std,
        throughput: inp.throughput,
        cell_speed_std: vstd,
        vehicles: inp.vehicle_count,
        queue: inp.queue,
        delay: slow / nf + inp.queue,
        fuel: inp.vehicles.fuel,
        spatial_speed_std: (sum_v2 / nf - mean_v * mean_v).max(0.0).sqrt(),
        cell_fuel: (fuel / nf + inp.queue * fm.alpha) * fuel_ref,
    }
}

/// Writes one observation row: `sensors` density bins (mean of rho / rho_max over the bin's
/// cells), then for each AV its position / L (wrapped on a ring, at most 1 on an open road) and
/// its speed / V_max. All entries are in [0, 1]. With `[control] frame = "av"` (rings only) the
/// bins are taken over the cells rotated so that bin 0 starts at the first AV's cell.
pub(crate) fn observe(cfg: &Config, rho: &[f64], av_y: &[f64], av_speed: &[f64], out: &mut [f32]) {
    let n = cfg.cells;
    let b = cfg.sensors;
    let inv_rm = 1.0 / cfg.fd.rho_max;
    let l = cfg.length;
    let offset = match (cfg.frame, av_y.first()) {
        (ObsFrame::Av, Some(&y)) => {
            let j = (y.rem_euclid(l) / l * n as f64).floor() as usize;
            j.min(n - 1)
        }
        _ => 0,
    };
    for (k, o) in out[..b].iter_mut().enumerate() {
        let lo = k * n / b;
        let hi = ((k + 1) * n / b).max(lo + 1).min(n);
        let s: f64 = if offset == 0 {
            rho[lo..hi].iter().sum()
        } else {
            (lo..hi).map(|j| rho[(j + offset) % n]).sum()
        };
        *o = ((s / (hi - lo) as f64) * inv_rm).clamp(0.0, 1.0) as f32;
    }
    for (i, (&y, &v)) in av_y.iter().zip(av_speed).enumerate() {
        let p = if cfg.ring {
            y.rem_euclid(l) / l
        } else {
            (y / l).min(1.0)
        };
        out[b + 2 * i] = p.clamp(0.0, 1.0) as f32;
        out[b + 2 * i + 1] = (v / cfg.fd.v_max).clamp(0.0, 1.0) as f32;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Scenario;

    /// A 4-cell open road, normalized units, control interval 0.25, 1 km and 30 m/s by default.
    fn four_cells() -> Scenario {
        let text = r#"
name = "four"
[road]
cells = 4
[initial]
segments = [ { from = 0.0, to = 1.0, rho = 0.5 } ]
[time]
horizon = 1.0
cfl = 0.9
[control]
interval = 0.25
"#;
        Scenario::from_toml_str(text, "four").unwrap()
    }

    #[test]
    fn standard_deviations_by_hand() {
        let sc = four_cells();
        let cfg = sc.config();
        // An empty cell (v = 1), two half-full ones (v = 0.5) and a jammed one (v = 0).
        let rho = [0.0, 0.5, 0.5, 1.0];
        let mut v = [0.0; 4];
        lwr_speed_field(cfg, &rho, &[], &mut v);
        assert_eq!(v, [1.0, 0.5, 0.5, 0.0]);
        let f = Field {
            rho: &rho,
            inv_rho_max: 1.0,
            v: &v,
            v_prev: &v,
        };
        let m = measure(cfg, &f, &StepInputs::default());
        // Vehicles: 0.5 at 0.5, 0.5 at 0.5, 1 at 0 => mean 0.25, variance
        // (0.5 * 0.0625 * 2 + 1 * 0.0625) / 2 = 0.0625 => std 0.25. The empty cell counts not.
        assert!((m.avg_speed - 0.25).abs() < 1e-15, "{m:?}");
        assert!((m.cell_speed_std - 0.25).abs() < 1e-15, "{m:?}");
        // Cells: mean 0.5, variance (0.25 + 0 + 0 + 0.25) / 4 => std sqrt(0.125).
        assert!(
            (m.spatial_speed_std - 0.125f64.sqrt()).abs() < 1e-15,
            "{m:?}"
        );
        // TV: 0.5 + 0 + 0.5.
        assert!((m.speed_tv - 1.0).abs() < 1e-15, "{m:?}");
        // Delay rate: (0.5 * 0.5 + 0.5 * 0.5 + 1 * 1) / 4 = 0.375.
        assert!((m.delay - 0.375).abs() < 1e-15, "{m:?}");
        assert!(m.cell_fuel > 0.0, "{m:?}");
        // With a queue of as many vehicles as the road holds (0.5 of rho_max L): they count at
        // speed 0. Mean (0.5 * 0.5 / 4 + 0.5 * 0.5 / 4) / 1 = 0.125; E[v^2] = 0.0625.
        let q = measure(
            cfg,
            &f,
            &StepInputs {
                queue: 0.5,
                ..StepInputs::default()
            },
        );
        assert!((q.avg_speed - 0.125).abs() < 1e-15, "{q:?}");
        let want = (0.0625f64 - 0.125 * 0.125).sqrt();
        assert!((q.cell_speed_std - want).abs() < 1e-15, "{q:?}");
        assert!((q.delay - (0.375 + 0.5)).abs() < 1e-15, "{q:?}");
        // Each queued vehicle idles: + 0.5 alpha / f(V_max, 0).
        let fm = FuelModel::LIGHT_VEHICLE;
        assert!((q.cell_fuel - m.cell_fuel - 0.5 * fm.alpha / fm.rate(30.0, 0.0)).abs() < 1e-15);
        // An empty road has no spread at all.
        let z = [0.0; 4];
        let one = [1.0; 4];
        let e = measure(
            cfg,
            &Field {
                rho: &z,
                inv_rho_max: 1.0,
                v: &one,
                v_prev: &one,
            },
            &StepInputs::default(),
        );
        assert_eq!(
            (e.cell_speed_std, e.avg_speed, e.cell_fuel),
            (0.0, 1.0, 0.0)
        );
    }

    #[test]
    fn fuel_by_hand_with_accelerations() {
        let sc = four_cells();
        let cfg = sc.config();
        let fm = FuelModel::LIGHT_VEHICLE;
        // Defaults: V_max 30 m/s, L 1000 m, rho_max 1/7.5 per m; time unit L / V_max = 33.3 s;
        // acceleration unit V_max^2 / L = 0.9 m/s^2; control interval 0.25 (normalized).
        let rho = [0.2, 0.4, 0.4, 0.2];
        let v = [0.8, 0.6, 0.6, 0.8];
        let v_prev = [0.8, 0.7, 0.5, 0.8];
        let m = measure(
            cfg,
            &Field {
                rho: &rho,
                inv_rho_max: 1.0,
                v: &v,
                v_prev: &v_prev,
            },
            &StepInputs::default(),
        );
        // a_j = (v_j - v_prev_j) / 0.25 + (v_j^2 - v_{j-1}^2) / (2 / 4) (dx = 1/4, v_{-1} = v_0).
        let a = [
            0.0,
            (0.6 - 0.7) / 0.25 + (0.36 - 0.64) / 0.5,
            (0.6 - 0.5) / 0.25 + 0.0,
            0.0 + (0.64 - 0.36) / 0.5,
        ];
        let mut expected = 0.0;
        for j in 0..4 {
            let (vs, as_) = (v[j] * 30.0, a[j] * 0.9);
            // Biggs & Akcelik by hand: R_T = b1 + b2 v^2 + M a; f = alpha + beta1 R_T v +
            // beta2 M a^2 v (a > 0), or alpha when R_T <= 0.
            let rt = 0.333 + 0.00108 * vs * vs + 1.4 * as_;
            let f = if rt <= 0.0 {
                0.375
            } else {
                // The quadratic term's acceleration capped at 3 m/s^2.
                let ac = as_.min(3.0);
                0.375
                    + 0.09 * rt * vs
                    + if as_ > 0.0 {
                        0.03 * 1.4 * ac * ac * vs
                    } else {
                        0.0
                    }
            };
            assert!((fm.rate(vs, as_) - f).abs() < 1e-12);
            expected += rho[j] * f / 4.0;
        }
        let f_ref = 0.375 + 0.09 * (0.333 + 0.00108 * 900.0) * 30.0;
        assert!(
            (m.cell_fuel - expected / f_ref).abs() < 1e-12,
            "{} vs {}",
            m.cell_fuel,
            expected / f_ref
        );
        // Cell 1 decelerates hard (R_T < 0): only the idle rate.
        assert!(0.333 + 0.00108 * 18.0 * 18.0 + 1.4 * a[1] * 0.9 < 0.0);
        assert_eq!(fm.rate(18.0, a[1] * 0.9), 0.375);
    }

    #[test]
    fn fuel_of_a_uniform_field_is_the_model_at_that_speed() {
        let sc = four_cells();
        let cfg = sc.config();
        let rho = [0.3; 4];
        let v = [0.7; 4];
        let m = measure(
            cfg,
            &Field {
                rho: &rho,
                inv_rho_max: 1.0,
                v: &v,
                v_prev: &v,
            },
            &StepInputs::default(),
        );
        let fm = FuelModel::LIGHT_VEHICLE;
        let expected = 0.3 * fm.rate(21.0, 0.0) / fm.rate(30.0, 0.0);
        assert!(
            (m.cell_fuel - expected).abs() < 1e-14,
            "{} vs {expected}",
            m.cell_fuel
        );
        // And the episode totals: 40 vehicles (0.3 x 133.3) burning f(21, 0) mL/s each.
        let u = cfg.units;
        let mut acc = EpisodeAcc::default();
        acc.add(&m, 0.0);
        let s = acc.summary(&u, &crate::vehicles::Trips::default());
        let secs = 0.25 * 1000.0 / 30.0;
        let litres = 0.3 * (1000.0 / 7.5) * fm.rate(21.0, 0.0) * secs / 1000.0;
        assert!(
            (s.cell_fuel - litres).abs() < 1e-12 * litres,
            "{} vs {litres}",
            s.cell_fuel
        );
    }

    /// `[control] frame = "av"` rotates the ring so that bin 0 starts at the first AV's cell: the
    /// same traffic ahead of the AV reads the same wherever the AV is, and the road frame is the
    /// unrotated one. An open road refuses the AV frame, naming the field.
    #[test]
    fn av_frame_rotates_the_ring_to_the_av() {
        let text = |frame: &str| {
            format!(
                r#"
name = "frame"
[road]
cells = 8
boundary = "ring"
[initial]
segments = [ {{ from = 0.0, to = 1.0, rho = 0.5 }} ]
[[av]]
position = 0.3
alpha = 0.5
speed = 1.0
[time]
horizon = 1.0
cfl = 0.9
[control]
interval = 0.25
sensors = 4
frame = "{frame}"
"#
            )
        };
        let av = Scenario::from_toml_str(&text("av"), "frame").unwrap();
        let road = Scenario::from_toml_str(&text("road"), "frame").unwrap();
        assert_eq!(av.config().frame, ObsFrame::Av);
        let rho: Vec<f64> = (0..8).map(|j| j as f64 / 10.0).collect();
        let mut out = [0f32; 6];
        // The AV at x = 0.3 is in cell 2 (dx = 1/8): bins (2,3) (4,5) (6,7) (0,1).
        observe(av.config(), &rho, &[0.3], &[0.5], &mut out);
        let want = [0.25f32, 0.45, 0.65, 0.05, 0.3, 0.5];
        for (o, w) in out.iter().zip(want) {
            assert!((o - w).abs() < 1e-6, "{out:?}");
        }
        // Shift the field and the AV by the same three cells: the same bins.
        let shifted: Vec<f64> = (0..8).map(|j| rho[(j + 5) % 8]).collect();
        let mut out2 = [0f32; 6];
        observe(av.config(), &shifted, &[0.3 + 3.0 / 8.0], &[0.5], &mut out2);
        assert_eq!(out[..4], out2[..4]);
        // The road frame does not rotate.
        observe(road.config(), &rho, &[0.3], &[0.5], &mut out);
        assert!((out[0] - 0.05).abs() < 1e-6, "{out:?}");
        let open = text("av").replace("boundary = \"ring\"", "boundary = \"open\"");
        let err = Scenario::from_toml_str(&open, "frame")
            .unwrap_err()
            .to_string();
        assert!(err.contains("control.frame"), "{err}");
    }
}
