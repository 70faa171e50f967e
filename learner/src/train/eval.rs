//! Fixed-seed evaluation: a controller's episodes on given seeds, the deterministic controller of
//! a policy, and the mean return that scores checkpoints.

use crate::policy::{ActBatch, Policy};
use sim::{EpisodeSummary, Scenario};

/// Runs every seed's episode with `controller(obs, actions)` and returns their summaries.
/// `actions` arrives pre-filled with each AV's configured speed (see `sim::run_episode`).
pub fn evaluate(
    scenario: &Scenario,
    controller: &mut dyn FnMut(&[f32], &mut [f32]),
    seeds: &[u64],
) -> Result<Vec<EpisodeSummary>, sim::ActionError> {
    seeds
        .iter()
        .map(|&s| sim::run_episode(scenario, s, controller).map(|r| r.summary))
        .collect()
}

/// Deterministic controller (action = the Gaussian's mean, clipped to [0, 1]) for [`evaluate`].
/// An observation the policy refuses (NaN) leaves the pre-filled default speeds.
pub fn deterministic_controller(policy: &Policy) -> impl FnMut(&[f32], &mut [f32]) + '_ {
    let mut buf = ActBatch::new();
    move |obs, actions| {
        if policy.mean_actions(obs, &mut buf).is_ok() {
            actions.copy_from_slice(&buf.env_actions);
        }
    }
}

/// Mean episode return of a set of summaries (NaN when empty).
pub fn mean_return(episodes: &[EpisodeSummary]) -> f64 {
    episodes.iter().map(|e| e.episode_return).sum::<f64>() / episodes.len() as f64
}
