//! Fixed-seed evaluation: a controller's episodes on given seeds, the deterministic controller of
//! a policy, and the mean return that scores checkpoints.

use crate::policy::{ActBatch, Policy};
use sim::{Agents, EpisodeSummary, Scenario};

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

/// [`evaluate`] over agents: every seed's episode of a scenario observed per AV with
/// `controller(agents, actions)` (`sim::run_agent_episode`; `actions` pre-filled with the
/// arrival speed).
pub fn evaluate_agents(
    scenario: &Scenario,
    controller: &mut dyn FnMut(&Agents<'_>, &mut [f32]),
    seeds: &[u64],
) -> Result<Vec<EpisodeSummary>, sim::ActionError> {
    seeds
        .iter()
        .map(|&s| sim::run_agent_episode(scenario, s, controller).map(|r| r.summary))
        .collect()
}

/// No control on `scenario`: every AV commands V_max (it only follows traffic), one row per env
/// or per AV.
pub fn evaluate_no_control(
    scenario: &Scenario,
    seeds: &[u64],
) -> Result<Vec<EpisodeSummary>, sim::ActionError> {
    if scenario.is_agent_mode() {
        evaluate_agents(scenario, &mut |_, a: &mut [f32]| a.fill(1.0), seeds)
    } else {
        evaluate(scenario, &mut |_, a: &mut [f32]| a.fill(1.0), seeds)
    }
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

/// Deterministic controller of every agent present (one row per AV, the shared policy's mean
/// clipped to [0, 1]) for `sim::run_agent_episode`. Rows the policy refuses keep the
/// pre-filled arrival speed.
pub fn deterministic_agent_controller(policy: &Policy) -> impl FnMut(&Agents<'_>, &mut [f32]) + '_ {
    let mut buf = ActBatch::new();
    move |agents, actions| {
        if policy.mean_actions(agents.obs(), &mut buf).is_ok() {
            actions.copy_from_slice(&buf.env_actions);
        }
    }
}

/// `policy`'s deterministic episodes on `seeds`: one row per env with the road observation
/// ([`evaluate`], [`deterministic_controller`]), one row per AV over agents
/// (`sim::run_agent_episode`, [`deterministic_agent_controller`]).
pub fn evaluate_policy(
    scenario: &Scenario,
    policy: &Policy,
    seeds: &[u64],
) -> Result<Vec<EpisodeSummary>, sim::ActionError> {
    if scenario.is_agent_mode() {
        evaluate_agents(scenario, &mut deterministic_agent_controller(policy), seeds)
    } else {
        evaluate(scenario, &mut deterministic_controller(policy), seeds)
    }
}

/// Mean episode return of a set of summaries (NaN when empty).
pub fn mean_return(episodes: &[EpisodeSummary]) -> f64 {
    episodes.iter().map(|e| e.episode_return).sum::<f64>() / episodes.len() as f64
}
