//! What the learner believes of a rollout that came from the network, and what it recomputes.
//!
//! A rollout is tagged with the policy version that produced it, and the learner keeps that
//! version's weights while it still accepts the version. [`recompute`] then:
//!
//! 1. bounds every normalised observation (stored before the clip) by what this version's
//!    normaliser makes of raw entries in [`sim::OBS_RANGE`] ([`Policy::obs_scaled_bounds`]);
//! 2. re-scores every (observation, action) pair with the version's actor and critic
//!    ([`Policy::score`]) and refuses an action more than [`MAX_ACTION_Z`] standard deviations
//!    from the policy's mean (a Gaussian sample that far out has probability below 1e-15);
//! 3. compares the reported log-probabilities and values with the recomputed ones: beyond
//!    [`LOGPROB_TOLERANCE`] / [`VALUE_TOLERANCE`] (absolute plus relative) the rollout is
//!    [`Distrust::Inconsistent`]; within, the recomputed numbers replace the reported ones, so
//!    the update only ever sees the learner's own arithmetic;
//! 4. bounds the values it cannot recompute (`truncation_values` where GAE reads them
//!    ([`Rollout::reads_bootstrap`]: a truncation, or over agents a lifetime still open at the
//!    batch's end), `last_values`: the critic on observations the rollout does not carry) by
//!    the critic's range over every observation the version can see ([`Policy::value_range`]);
//! 5. derives the observation statistics the update merges into the normaliser from the batch's
//!    own observations, by inverting the version's normaliser ([`Policy::observation_stats`]):
//!    a worker reports no statistics (the protocol has no such field since version 2), so there
//!    is nothing to forge, and the normaliser moves exactly as the observations the update
//!    trains on say.
//!
//! Rewards and episode metrics are bounded by the scenario elsewhere
//! (`sim::Scenario::reward_range`), and the episode flags checked against its time limit (the
//! learner service's validation).

use crate::policy::{ActBatch, Policy, PolicyError};
use crate::rollout::Rollout;

/// Largest accepted `|a - mu| / sigma` of a raw action. P(|z| > 8) = 1.2e-15 per draw of a
/// standard normal: 1e8 env steps with 4 AVs refuse an honest batch with probability ~5e-7.
pub const MAX_ACTION_Z: f32 = 8.0;

/// `(absolute, relative)` tolerance between a reported and the recomputed log-probability. The
/// worker runs the same f32 code, so an honest batch agrees to the bit on the same build; this
/// leaves room for another compiler or CPU (fused multiply-add, vector widths), whose rounding
/// differs by a few ulps per layer.
pub const LOGPROB_TOLERANCE: (f32, f32) = (1e-3, 1e-4);
/// `(absolute, relative)` tolerance between a reported and the recomputed value.
pub const VALUE_TOLERANCE: (f32, f32) = (1e-3, 1e-4);

/// Why a rollout is not believed.
#[derive(Debug, thiserror::Error)]
pub enum Distrust {
    /// A number that the policy (or the environment behind it) cannot have produced.
    #[error("{0}")]
    OutOfRange(String),
    /// A reported log-probability or value that differs from the recomputed one.
    #[error("{0}")]
    Inconsistent(String),
    /// The rollout does not fit the policy (a shape checked earlier; a bug if it happens).
    #[error(transparent)]
    Shape(#[from] PolicyError),
}

/// What [`recompute`] found in an accepted rollout.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Recomputed {
    /// Largest |reported - recomputed| log-probability.
    pub max_logprob_diff: f32,
    /// Largest |reported - recomputed| value.
    pub max_value_diff: f32,
    /// Largest |a - mu| / sigma.
    pub max_action_z: f32,
}

fn close(reported: f32, recomputed: f32, (abs, rel): (f32, f32)) -> bool {
    (reported - recomputed).abs() <= abs + rel * recomputed.abs()
}

/// Checks `r` against `policy` (the weights of version `r.policy_version`), replaces its
/// log-probabilities and values with the recomputed ones and sets its observation statistics
/// from its observations ([`Policy::observation_stats`]). `scratch` is reused between calls.
/// Shapes must have been checked ([`Rollout::validate`]).
pub fn recompute(
    r: &mut Rollout,
    policy: &Policy,
    scratch: &mut ActBatch,
) -> Result<Recomputed, Distrust> {
    let od = r.obs_dim;
    let (lo, hi) = policy.obs_scaled_bounds();
    for (k, &x) in r.obs.iter().enumerate() {
        let i = k % od;
        let slack = 1e-4 * (1.0 + lo[i].abs().max(hi[i].abs()));
        if !(lo[i] - slack..=hi[i] + slack).contains(&x) {
            return Err(Distrust::OutOfRange(format!(
                "obs[{k}] = {x}: version {} normalises observation entry {i} to [{}, {}]",
                policy.version(),
                lo[i],
                hi[i]
            )));
        }
    }
    let (max_action_z, k) = policy.score(&r.obs, &r.actions, scratch)?;
    if max_action_z.is_nan() || max_action_z > MAX_ACTION_Z {
        return Err(Distrust::OutOfRange(format!(
            "actions[{k}] = {} lies {max_action_z:.1} standard deviations from the mean of version {} (at most {MAX_ACTION_Z})",
            r.actions[k],
            policy.version()
        )));
    }
    let mut out = Recomputed {
        max_action_z,
        ..Recomputed::default()
    };
    for (name, reported, recomputed, tol, worst) in [
        (
            "logprobs",
            &r.logprobs,
            &scratch.logprobs,
            LOGPROB_TOLERANCE,
            &mut out.max_logprob_diff,
        ),
        (
            "values",
            &r.values,
            &scratch.values,
            VALUE_TOLERANCE,
            &mut out.max_value_diff,
        ),
    ] {
        for (k, (&a, &b)) in reported.iter().zip(recomputed.iter()).enumerate() {
            if !close(a, b, tol) {
                return Err(Distrust::Inconsistent(format!(
                    "{name}[{k}] = {a}, but version {} gives {b} for that observation and action",
                    policy.version()
                )));
            }
            *worst = worst.max((a - b).abs());
        }
    }
    let (vlo, vhi) = policy.value_range();
    let slack = 1e-3 * (1.0 + vlo.abs().max(vhi.abs()));
    let within = |v: f32| (vlo - slack..=vhi + slack).contains(&(v as f64));
    for (k, &v) in r.truncation_values.iter().enumerate() {
        if r.reads_bootstrap(k) && !within(v) {
            return Err(Distrust::OutOfRange(format!(
                "truncation_values[{k}] = {v}: the critic of version {} only outputs values in [{vlo:.4}, {vhi:.4}]",
                policy.version()
            )));
        }
    }
    for (k, &v) in r.last_values.iter().enumerate() {
        if !within(v) {
            return Err(Distrust::OutOfRange(format!(
                "last_values[{k}] = {v}: the critic of version {} only outputs values in [{vlo:.4}, {vhi:.4}]",
                policy.version()
            )));
        }
    }
    r.logprobs.copy_from_slice(&scratch.logprobs);
    r.values.copy_from_slice(&scratch.values);
    policy.observation_stats(&r.obs, &mut r.obs_stats)?;
    Ok(out)
}
