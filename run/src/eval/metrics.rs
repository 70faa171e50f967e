//! What an evaluation measures: the [`Metric`]s of one episode in table order, and a
//! controller's episodes on the held-out seeds ([`ControllerEval`]) with their mean and
//! standard deviation. Shared by the evaluation ([`super`]) and its tables ([`super::report`]).

use sim::EpisodeSummary;

/// One metric of [`EpisodeSummary`], in the order tables show them.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Metric {
    /// Mean over steps of the spatial mean flux (Table 1's "Avg. flux").
    AvgFlux,
    /// Mean over steps of min_x f (the reward's Phi).
    MinFlux,
    /// Mean AV speed (Table 1's "Ego speed").
    EgoSpeed,
    /// Speed of all vehicles, sum rho v / sum rho (Table 1's "Avg. speed").
    AvgSpeed,
    /// Standard deviation of speed across vehicles (Table 1's "Avg. deviation", std reading).
    SpeedStd,
    /// Cell-based (density-weighted) standard deviation of speed.
    CellSpeedStd,
    /// Total variation of speed.
    SpeedTv,
    /// Spatial (unweighted) standard deviation of speed.
    SpatialSpeedStd,
    /// Downstream (detector) flux.
    Throughput,
    /// Total travel time, road and entrance queue (vehicles x time, scenario units).
    TravelTime,
    /// Delay against free flow (vehicles x time, scenario units).
    Delay,
    /// Vehicles through the downstream end (scenario units).
    VehiclesServed,
    /// Entrance queue at the end of the episode (vehicles, scenario units).
    QueueEnd,
    /// Fuel burnt, per vehicle (litres).
    Fuel,
    /// Fuel per distance (litres per 100 vehicle-km).
    FuelPer100km,
    /// Fuel burnt, from the fields (litres).
    CellFuel,
    /// Episode return under the reward the table states.
    Return,
}

/// Every metric, Table 1's first.
pub const METRICS: [Metric; 17] = [
    Metric::AvgFlux,
    Metric::MinFlux,
    Metric::EgoSpeed,
    Metric::AvgSpeed,
    Metric::SpeedStd,
    Metric::CellSpeedStd,
    Metric::SpeedTv,
    Metric::SpatialSpeedStd,
    Metric::Throughput,
    Metric::TravelTime,
    Metric::Delay,
    Metric::VehiclesServed,
    Metric::QueueEnd,
    Metric::Fuel,
    Metric::FuelPer100km,
    Metric::CellFuel,
    Metric::Return,
];

impl Metric {
    /// Column name in CSV files.
    pub fn key(self) -> &'static str {
        match self {
            Metric::AvgFlux => "avg_flux",
            Metric::MinFlux => "min_flux",
            Metric::EgoSpeed => "ego_speed",
            Metric::AvgSpeed => "avg_speed",
            Metric::SpeedStd => "speed_std",
            Metric::CellSpeedStd => "cell_speed_std",
            Metric::SpeedTv => "speed_tv",
            Metric::SpatialSpeedStd => "spatial_speed_std",
            Metric::Throughput => "throughput",
            Metric::TravelTime => "travel_time",
            Metric::Delay => "delay",
            Metric::VehiclesServed => "vehicles_served",
            Metric::QueueEnd => "queue_end",
            Metric::Fuel => "fuel",
            Metric::FuelPer100km => "fuel_per_100km",
            Metric::CellFuel => "cell_fuel",
            Metric::Return => "return",
        }
    }

    /// Column title in Markdown tables.
    pub fn label(self) -> &'static str {
        match self {
            Metric::AvgFlux => "Avg. flux",
            Metric::MinFlux => "Min flux",
            Metric::EgoSpeed => "Ego speed",
            Metric::AvgSpeed => "Avg. speed",
            Metric::SpeedStd => "Avg. deviation (std)",
            Metric::CellSpeedStd => "Speed std (cells)",
            Metric::SpeedTv => "Speed TV",
            Metric::SpatialSpeedStd => "Speed std (spatial)",
            Metric::Throughput => "Throughput",
            Metric::TravelTime => "Travel time",
            Metric::Delay => "Delay",
            Metric::VehiclesServed => "Served",
            Metric::QueueEnd => "Queue (end)",
            Metric::Fuel => "Fuel [L]",
            Metric::FuelPer100km => "Fuel [L/100 km]",
            Metric::CellFuel => "Fuel, cells [L]",
            Metric::Return => "Return",
        }
    }

    /// The metric's value in one episode summary.
    pub fn get(self, s: &EpisodeSummary) -> f64 {
        match self {
            Metric::AvgFlux => s.avg_flux,
            Metric::MinFlux => s.min_flux,
            Metric::EgoSpeed => s.ego_speed,
            Metric::AvgSpeed => s.avg_speed,
            Metric::SpeedStd => s.speed_std,
            Metric::CellSpeedStd => s.cell_speed_std,
            Metric::SpeedTv => s.speed_tv,
            Metric::SpatialSpeedStd => s.spatial_speed_std,
            Metric::Throughput => s.throughput,
            Metric::TravelTime => s.travel_time,
            Metric::Delay => s.delay,
            Metric::VehiclesServed => s.vehicles_served,
            Metric::QueueEnd => s.queue_end,
            Metric::Fuel => s.fuel,
            Metric::FuelPer100km => s.fuel_per_100km,
            Metric::CellFuel => s.cell_fuel,
            Metric::Return => s.episode_return,
        }
    }
}

/// Mean and sample standard deviation (0 for fewer than two values; NaN mean when empty).
pub fn mean_std(xs: &[f64]) -> (f64, f64) {
    let n = xs.len() as f64;
    let mean = xs.iter().sum::<f64>() / n;
    if xs.len() < 2 {
        return (mean, 0.0);
    }
    let var = xs.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / (n - 1.0);
    (mean, var.sqrt())
}

/// One controller's episodes on the held-out seeds.
#[derive(Clone, Debug, PartialEq)]
pub struct ControllerEval {
    /// Row name: `no-control`, `constant-0.4`, `rule`, `ppo`, ...
    pub name: String,
    /// The reward weights it was trained with (None for baselines).
    pub weights: Option<[f64; 3]>,
    /// A one-line description.
    pub description: String,
    /// One summary per held-out episode, in seed order.
    pub episodes: Vec<EpisodeSummary>,
}

impl ControllerEval {
    /// Mean and standard deviation of `m` over the episodes.
    pub fn stats(&self, m: Metric) -> (f64, f64) {
        let xs: Vec<f64> = self.episodes.iter().map(|e| m.get(e)).collect();
        mean_std(&xs)
    }

    /// Mean of `m` over the episodes.
    pub fn mean(&self, m: Metric) -> f64 {
        self.stats(m).0
    }
}
