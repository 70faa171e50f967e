//! What an evaluation measures: the [`Metric`]s of one episode in table order (the learner's
//! one list, [`learner::EPISODE_METRICS`]), and a
//! controller's episodes on the held-out seeds ([`ControllerEval`]) with their mean and
//! standard deviation. Shared by the evaluation ([`super`]) and its tables ([`super::report`]).

use sim::EpisodeSummary;

/// The metric vocabulary is the learner's, written once ([`learner::Metric`]: JSON name, CSV
/// key, label, unit, which way is better); [`METRICS`] is its table order, Table 1's first.
pub use learner::{Better, Metric, Unit};

/// Every metric in table order ([`learner::EPISODE_METRICS`]).
pub const METRICS: [Metric; Metric::COUNT] = learner::EPISODE_METRICS;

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
