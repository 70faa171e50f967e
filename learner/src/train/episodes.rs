//! The per-episode metric vocabulary, written once: [`Metric`] (what `sim::EpisodeSummary`
//! measures that training reports and evaluations tabulate, with its JSON name, label, unit and
//! which way is better), [`EPISODE_METRICS`] in table order, and [`EpisodeMeans`], the means of
//! a set of episodes that updates.jsonl, status.json and summary.json carry.
//!
//! All three come from the one list in the `episode_metrics!` invocation below: its order is the
//! order of [`EpisodeMeans`]'s fields (and so of their JSON keys, which the dashboard and the
//! tests read); each entry's `column` is its place in [`EPISODE_METRICS`]. A new metric of
//! `EpisodeSummary` is one more entry there.

use serde::{Deserialize, Serialize};
use sim::EpisodeSummary;

/// What a metric's value is measured in.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Unit {
    /// The scenario's reward (the return under the reward the run states).
    Reward,
    /// Normalized flux: a fraction of `V_max rho_max` (Greenshields' capacity is 0.25).
    Flux,
    /// Normalized speed: a fraction of `V_max`.
    Speed,
    /// Vehicles x time, in the scenario's units.
    VehicleTime,
    /// Vehicles, in the scenario's units.
    Vehicles,
    /// Vehicles per time unit, in the scenario's units.
    VehiclesPerTime,
    /// Litres (the `[physical]` scales).
    Litres,
    /// Litres per 100 vehicle-km.
    LitresPer100Km,
}

impl Unit {
    /// A short symbol for a column title (empty for normalized and reward units).
    pub const fn symbol(self) -> &'static str {
        match self {
            Unit::Reward | Unit::Flux | Unit::Speed => "",
            Unit::VehicleTime => "veh x time",
            Unit::Vehicles => "veh",
            Unit::VehiclesPerTime => "veh / time",
            Unit::Litres => "L",
            Unit::LitresPer100Km => "L/100 km",
        }
    }

    /// The unit in words, for a table's caption.
    pub const fn description(self) -> &'static str {
        match self {
            Unit::Reward => "reward units",
            Unit::Flux => "normalized flux (fraction of V_max rho_max)",
            Unit::Speed => "normalized speed (fraction of V_max)",
            Unit::VehicleTime => "vehicles x time (scenario units)",
            Unit::Vehicles => "vehicles (scenario units)",
            Unit::VehiclesPerTime => "vehicles per time unit (scenario units)",
            Unit::Litres => "litres",
            Unit::LitresPer100Km => "litres per 100 vehicle-km",
        }
    }
}

/// Which way a metric improves.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Better {
    /// Larger values are better (flux, speed, throughput, the return).
    Higher,
    /// Smaller values are better (speed deviations, travel time, delay, queue, fuel).
    Lower,
}

/// Generates [`Metric`], its accessors, [`EPISODE_METRICS`] and [`EpisodeMeans`] (fields,
/// accumulation, mean) from one list. Each entry: doc line(s), the serde attributes of the
/// `EpisodeMeans` field, `Variant => field { key, label, unit, better, column }`, where `field`
/// names both the `EpisodeSummary` field and the `EpisodeMeans` field (its JSON key).
macro_rules! episode_metrics {
    ($(
        $(#[doc = $doc:literal])+
        $(#[serde($($serde:tt)*)])?
        $variant:ident => $field:ident {
            key: $key:literal,
            label: $label:literal,
            unit: $unit:ident,
            better: $better:ident,
            column: $column:literal $(,)?
        }
    )*) => {
        /// One per-episode metric of [`EpisodeSummary`] (and the mean of it in
        /// [`EpisodeMeans`]). [`EPISODE_METRICS`] lists them in table order.
        #[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
        pub enum Metric {
            $(
                $(#[doc = $doc])+
                $variant,
            )*
        }

        impl Metric {
            /// How many metrics there are.
            pub const COUNT: usize = [$(Metric::$variant),*].len();

            /// Every metric in the list's order, which is [`EpisodeMeans`]'s field order.
            const IN_FIELD_ORDER: [Metric; Metric::COUNT] = [$(Metric::$variant),*];

            /// The field's name in [`EpisodeSummary`] and [`EpisodeMeans`] (the JSON key in
            /// updates.jsonl, status.json and summary.json).
            pub const fn name(self) -> &'static str {
                match self {
                    $(Metric::$variant => stringify!($field),)*
                }
            }

            /// The column name in CSV files: the JSON name, except `return` for the return.
            pub const fn key(self) -> &'static str {
                match self {
                    $(Metric::$variant => $key,)*
                }
            }

            /// The column title in Markdown tables.
            pub const fn label(self) -> &'static str {
                match self {
                    $(Metric::$variant => $label,)*
                }
            }

            /// What the value is measured in.
            pub const fn unit(self) -> Unit {
                match self {
                    $(Metric::$variant => Unit::$unit,)*
                }
            }

            /// Which way the metric improves.
            pub const fn better(self) -> Better {
                match self {
                    $(Metric::$variant => Better::$better,)*
                }
            }

            /// Smaller values are better.
            pub const fn lower_is_better(self) -> bool {
                matches!(self.better(), Better::Lower)
            }

            /// The place of the metric in [`EPISODE_METRICS`] (table order), from 1.
            const fn column(self) -> usize {
                match self {
                    $(Metric::$variant => $column,)*
                }
            }

            /// The metric's value in one episode's summary.
            pub fn get(self, summary: &EpisodeSummary) -> f64 {
                match self {
                    $(Metric::$variant => summary.$field,)*
                }
            }

            /// The metric's mean in `means`.
            pub fn get_mean(self, means: &EpisodeMeans) -> f64 {
                match self {
                    $(Metric::$variant => means.$field,)*
                }
            }
        }

        /// Means of a set of episodes (all zero for none: see [`EpisodeMeans::of_finished`] for
        /// an `Option`), e.g. those that finished in one update's batches. Its fields are the
        /// [`Metric`]s, in the order of their list (the JSON order).
        #[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
        pub struct EpisodeMeans {
            /// Episodes averaged.
            pub episodes: usize,
            $(
                #[doc = concat!("Mean of `", stringify!($field), "`:")]
                $(#[doc = $doc])+
                $(#[serde($($serde)*)])?
                pub $field: f64,
            )*
        }

        impl EpisodeMeans {
            /// Means of `episodes` (all zero for none).
            pub fn of<'a>(episodes: impl IntoIterator<Item = &'a EpisodeSummary>) -> EpisodeMeans {
                let mut m = EpisodeMeans::default();
                for e in episodes {
                    m.episodes += 1;
                    $(m.$field += e.$field;)*
                }
                if m.episodes > 0 {
                    let n = m.episodes as f64;
                    $(m.$field /= n;)*
                }
                m
            }
        }
    };
}

episode_metrics! {
    /// The episode return: the sum of the step rewards, under the reward the run states.
    Return => episode_return {
        key: "return", label: "Return", unit: Reward, better: Higher, column: 19,
    }
    /// Mean over steps of the spatial mean flux (Table 1's "Avg. flux").
    AvgFlux => avg_flux {
        key: "avg_flux", label: "Avg. flux", unit: Flux, better: Higher, column: 1,
    }
    /// Mean over steps of min_x f (the reward's Phi).
    MinFlux => min_flux {
        key: "min_flux", label: "Min flux", unit: Flux, better: Higher, column: 2,
    }
    /// Mean over steps of the AVs' speed (Table 1's "Ego speed").
    EgoSpeed => ego_speed {
        key: "ego_speed", label: "Ego speed", unit: Speed, better: Higher, column: 3,
    }
    /// Mean over steps of the speed of all vehicles, sum rho v / sum rho (Table 1's "Avg. speed").
    AvgSpeed => avg_speed {
        key: "avg_speed", label: "Avg. speed", unit: Speed, better: Higher, column: 4,
    }
    /// Mean over steps of the total variation of speed.
    SpeedTv => speed_tv {
        key: "speed_tv", label: "Speed TV", unit: Speed, better: Lower, column: 7,
    }
    /// Mean over steps of the standard deviation of speed across vehicles (Table 1's "Avg.
    /// deviation", Stern et al.'s reading).
    #[serde(default)]
    SpeedStd => speed_std {
        key: "speed_std", label: "Avg. deviation (std)", unit: Speed, better: Lower, column: 5,
    }
    /// Mean over steps of the cell-based (density-weighted) standard deviation of speed.
    #[serde(default, alias = "vehicle_speed_std")]
    CellSpeedStd => cell_speed_std {
        key: "cell_speed_std", label: "Speed std (cells)", unit: Speed, better: Lower, column: 6,
    }
    /// Total travel time: vehicles on the road and in the entrance queue, integrated over the
    /// episode (vehicles x time, scenario units).
    #[serde(default)]
    TravelTime => travel_time {
        key: "travel_time", label: "Travel time", unit: VehicleTime, better: Lower, column: 10,
    }
    /// Delay against free flow, queue included (vehicles x time, scenario units).
    #[serde(default)]
    Delay => delay {
        key: "delay", label: "Delay", unit: VehicleTime, better: Lower, column: 11,
    }
    /// Vehicles that left through the downstream end (on a ring: crossed x = L), scenario units.
    #[serde(default)]
    VehiclesServed => vehicles_served {
        key: "vehicles_served", label: "Served", unit: Vehicles, better: Higher, column: 12,
    }
    /// Fuel burnt over the episode, per vehicle (litres).
    #[serde(default)]
    Fuel => fuel {
        key: "fuel", label: "Fuel [L]", unit: Litres, better: Lower, column: 14,
    }
    /// Fuel burnt over the episode, from the fields (litres).
    #[serde(default)]
    CellFuel => cell_fuel {
        key: "cell_fuel", label: "Fuel, cells [L]", unit: Litres, better: Lower, column: 16,
    }
    /// Mean over steps of the spatial (unweighted) standard deviation of the speed field.
    #[serde(default)]
    SpatialSpeedStd => spatial_speed_std {
        key: "spatial_speed_std", label: "Speed std (spatial)", unit: Speed, better: Lower,
        column: 8,
    }
    /// Mean over steps of the downstream (detector) flux: the flux through the exit.
    #[serde(default)]
    Throughput => throughput {
        key: "throughput", label: "Throughput", unit: Flux, better: Higher, column: 9,
    }
    /// The entrance queue at the end of the episode (vehicles, scenario units).
    #[serde(default)]
    QueueEnd => queue_end {
        key: "queue_end", label: "Queue (end)", unit: Vehicles, better: Lower, column: 13,
    }
    /// Queue growth: (entrance queue at the end - at the start) / the episode's duration
    /// (vehicles per time unit, scenario units).
    #[serde(default)]
    QueueGrowth => queue_growth {
        key: "queue_growth", label: "Queue growth", unit: VehiclesPerTime, better: Lower,
        column: 18,
    }
    /// `fuel` per distance travelled (litres per 100 vehicle-km, per vehicle).
    #[serde(default)]
    FuelPer100km => fuel_per_100km {
        key: "fuel_per_100km", label: "Fuel [L/100 km]", unit: LitresPer100Km, better: Lower,
        column: 15,
    }
    /// `cell_fuel` per distance travelled (litres per 100 vehicle-km, from the fields).
    #[serde(default)]
    CellFuelPer100km => cell_fuel_per_100km {
        key: "cell_fuel_per_100km", label: "Fuel, cells [L/100 km]", unit: LitresPer100Km,
        better: Lower, column: 17,
    }
}

/// Every [`Metric`] in table order: Table 1's (avg. flux, min flux, ego speed, avg. speed,
/// deviation) first, then the other speed deviations, throughput, travel time and delay, served
/// and queue, fuel, and the return last. Evaluation tables and CSV columns iterate this.
pub const EPISODE_METRICS: [Metric; Metric::COUNT] = TABLE_ORDER;

/// [`Metric::IN_FIELD_ORDER`] sorted by [`Metric::column`]; compiling it checks that the columns
/// are 1..=COUNT, each once.
const TABLE_ORDER: [Metric; Metric::COUNT] = {
    let mut all = Metric::IN_FIELD_ORDER;
    let mut i = 0;
    while i < all.len() {
        let mut j = i + 1;
        while j < all.len() {
            if all[j].column() < all[i].column() {
                let t = all[i];
                all[i] = all[j];
                all[j] = t;
            }
            j += 1;
        }
        assert!(
            all[i].column() == i + 1,
            "episode_metrics!: the columns must be 1..=COUNT, each once"
        );
        i += 1;
    }
    all
};

impl EpisodeMeans {
    /// Means of `episodes`, `None` for none.
    pub fn of_finished<'a>(
        episodes: impl IntoIterator<Item = &'a EpisodeSummary>,
    ) -> Option<EpisodeMeans> {
        Some(EpisodeMeans::of(episodes)).filter(|m| m.episodes > 0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sim::EpisodeSummary;

    fn summary(ret: f64, min_flux: f64, avg_speed: f64, speed_tv: f64) -> EpisodeSummary {
        EpisodeSummary {
            episode_return: ret,
            length: 40,
            avg_flux: 2.0 * min_flux,
            min_flux,
            ego_speed: 0.5,
            avg_speed,
            speed_tv,
            ..EpisodeSummary::default()
        }
    }

    #[test]
    fn episode_means_average_the_finished_episodes() {
        let eps = [
            summary(1.0, 0.1, 0.4, 0.2),
            summary(3.0, 0.2, 0.6, 0.4),
            summary(-1.0, 0.15, 0.8, 0.0),
        ];
        let m = EpisodeMeans::of_finished(&eps).unwrap();
        assert_eq!(m.episodes, 3);
        let close = |a: f64, b: f64| (a - b).abs() < 1e-12;
        assert!(close(m.episode_return, 1.0), "{m:?}");
        assert!(close(m.min_flux, 0.15), "{m:?}");
        assert!(close(m.avg_flux, 0.3), "{m:?}");
        assert!(close(m.avg_speed, 0.6), "{m:?}");
        assert!(close(m.speed_tv, 0.2), "{m:?}");
        assert!(close(m.ego_speed, 0.5), "{m:?}");
        assert_eq!(EpisodeMeans::of_finished(&[]), None);
        assert_eq!(EpisodeMeans::of(&[]), EpisodeMeans::default());
        assert_eq!(EpisodeMeans::of(&eps[..1]).episode_return, 1.0);
    }

    /// A summary whose every metric has a value of its own.
    fn distinct() -> EpisodeSummary {
        EpisodeSummary {
            episode_return: -3.5,
            length: 40,
            avg_flux: 0.21,
            min_flux: 0.12,
            ego_speed: 0.55,
            avg_speed: 0.47,
            speed_tv: 1.25,
            speed_std: 0.08,
            throughput: 0.19,
            cell_speed_std: 0.07,
            travel_time: 310.0,
            delay: 42.0,
            vehicles_served: 88.0,
            queue: 2.5,
            queue_end: 3.0,
            queue_growth: 0.04,
            fuel: 0.61,
            fuel_per_100km: 7.9,
            spatial_speed_std: 0.09,
            cell_fuel: 0.66,
            cell_fuel_per_100km: 8.1,
            mean_travel_time: 12.0,
            mean_delay: 1.5,
            timed_vehicles: 17,
        }
    }

    /// updates.jsonl, status.json and summary.json carry these keys in this order (the
    /// dashboard and the tests read them); the list of metrics must not change them.
    #[test]
    fn episode_means_serialise_as_they_always_have() {
        let m = EpisodeMeans {
            episodes: 3,
            episode_return: 1.0,
            avg_flux: 2.0,
            min_flux: 3.0,
            ego_speed: 4.0,
            avg_speed: 5.0,
            speed_tv: 6.0,
            speed_std: 7.0,
            cell_speed_std: 8.0,
            travel_time: 9.0,
            delay: 10.0,
            vehicles_served: 11.0,
            fuel: 12.0,
            cell_fuel: 13.0,
            spatial_speed_std: 14.0,
            throughput: 15.0,
            queue_end: 16.0,
            queue_growth: 16.5,
            fuel_per_100km: 17.0,
            cell_fuel_per_100km: 18.0,
        };
        let json = serde_json::to_string(&m).unwrap();
        assert_eq!(
            json,
            r#"{"episodes":3,"episode_return":1.0,"avg_flux":2.0,"min_flux":3.0,"ego_speed":4.0,"avg_speed":5.0,"speed_tv":6.0,"speed_std":7.0,"cell_speed_std":8.0,"travel_time":9.0,"delay":10.0,"vehicles_served":11.0,"fuel":12.0,"cell_fuel":13.0,"spatial_speed_std":14.0,"throughput":15.0,"queue_end":16.0,"queue_growth":16.5,"fuel_per_100km":17.0,"cell_fuel_per_100km":18.0}"#
        );
        assert_eq!(serde_json::from_str::<EpisodeMeans>(&json).unwrap(), m);
        // Lines of older runs: the later metrics default to 0, the old name of cell_speed_std
        // still reads; the first six are required.
        let old = r#"{"episodes":2,"episode_return":-1.0,"avg_flux":0.2,"min_flux":0.1,"ego_speed":0.5,"avg_speed":0.4,"speed_tv":0.3,"vehicle_speed_std":0.05}"#;
        let m: EpisodeMeans = serde_json::from_str(old).unwrap();
        assert_eq!((m.episodes, m.speed_tv, m.cell_speed_std), (2, 0.3, 0.05));
        assert_eq!(
            (m.speed_std, m.fuel, m.cell_fuel_per_100km),
            (0.0, 0.0, 0.0)
        );
        let no_tv = r#"{"episodes":2,"episode_return":-1.0,"avg_flux":0.2,"min_flux":0.1,"ego_speed":0.5,"avg_speed":0.4}"#;
        assert!(serde_json::from_str::<EpisodeMeans>(no_tv).is_err());
    }

    #[test]
    fn every_metric_reads_its_own_field_of_the_summary_and_of_the_means() {
        let s = distinct();
        let means = EpisodeMeans::of([&s, &s]);
        let json = serde_json::to_value(&means).unwrap();
        let mut seen = std::collections::HashSet::new();
        for m in EPISODE_METRICS {
            assert!(
                seen.insert(m.get(&s).to_bits()),
                "{m:?} reads another metric's field"
            );
            assert_eq!(m.get_mean(&means), m.get(&s), "{m:?}");
            assert_eq!(json[m.name()].as_f64(), Some(m.get(&s)), "{m:?}");
        }
        assert_eq!(
            (
                Metric::Return.get(&s),
                Metric::Return.name(),
                Metric::Return.key()
            ),
            (s.episode_return, "episode_return", "return")
        );
        // Every key but `episodes` is a metric.
        assert_eq!(json.as_object().unwrap().len(), 1 + Metric::COUNT);
    }

    /// The table order is the order the evaluation tables have always had (Table 1's metrics
    /// first, the return last), with `cell_fuel_per_100km` after `cell_fuel`.
    #[test]
    fn the_table_lists_every_metric_once_in_table_order() {
        let keys: Vec<&str> = EPISODE_METRICS.iter().map(|m| m.key()).collect();
        assert_eq!(
            keys,
            [
                "avg_flux",
                "min_flux",
                "ego_speed",
                "avg_speed",
                "speed_std",
                "cell_speed_std",
                "speed_tv",
                "spatial_speed_std",
                "throughput",
                "travel_time",
                "delay",
                "vehicles_served",
                "queue_end",
                "fuel",
                "fuel_per_100km",
                "cell_fuel",
                "cell_fuel_per_100km",
                "queue_growth",
                "return",
            ]
        );
        assert_eq!(Metric::SpeedStd.label(), "Avg. deviation (std)");
        assert_eq!(Metric::Fuel.unit(), Unit::Litres);
        assert!(Metric::SpeedStd.lower_is_better() && Metric::Fuel.lower_is_better());
        assert_eq!(Metric::MinFlux.better(), Better::Higher);
        assert!(!Metric::Return.lower_is_better());
    }
}
