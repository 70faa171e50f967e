//! The operator's metrics of one episode: [`EpisodeSummary`], in the scenario's units and
//! litres, from the running sums of its steps.

use super::step::StepMetrics;
use super::units::Units;
use crate::vehicles::trips::Trips;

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
    /// Queue growth: (queue at the end - queue at the start) / the episode's duration
    /// (vehicles per time unit, scenario units). > 0: demand the road does not serve.
    #[serde(default)]
    pub queue_growth: f64,
    /// Fuel burnt over the episode, per vehicle ([`StepMetrics::fuel`]), litres
    /// ([`super::FuelModel`], `[physical]` scales).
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

/// Running sums of one episode.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(crate) struct EpisodeAcc {
    ret: f64,
    n: u32,
    sums: StepMetrics,
    queue_end: f64,
    /// The queue at the episode's start (StepMetrics units).
    queue_start: f64,
}

impl EpisodeAcc {
    /// The sums of an episode that starts with `queue` vehicles (StepMetrics units: / (rho_max
    /// L)) in the entrance queue.
    pub fn starting(queue: f64) -> EpisodeAcc {
        EpisodeAcc {
            queue_start: queue,
            queue_end: queue,
            ..EpisodeAcc::default()
        }
    }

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
    pub fn summary(&self, u: &Units, trips: &Trips) -> EpisodeSummary {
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
            queue_growth: if self.n == 0 {
                0.0
            } else {
                (self.queue_end - self.queue_start) * u.vehicles / (self.n as f64 * dt)
            },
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
