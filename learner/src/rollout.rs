//! [`Rollout`]: one batch of experience, and GAE over it.

use crate::normalize::RunningMeanStd;
use sim::EpisodeSummary;

/// Why a rollout was refused (they come from the network: never trust their shapes).
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum RolloutError {
    /// A dimension is zero or absurdly large.
    #[error("rollout dimension `{field}` = {value} is out of range")]
    Dimension {
        /// Field name.
        field: &'static str,
        /// Its value.
        value: usize,
    },
    /// A buffer's length does not match the dimensions.
    #[error("rollout buffer `{field}` has length {found}, expected {expected}")]
    Length {
        /// Buffer name.
        field: &'static str,
        /// Length found.
        found: usize,
        /// Length implied by n_steps, n_envs, obs_dim, act_dim.
        expected: usize,
    },
    /// A buffer holds NaN or infinity.
    #[error("rollout buffer `{field}` holds a non-finite value at index {index}")]
    NonFinite {
        /// Buffer name.
        field: &'static str,
        /// First offending index.
        index: usize,
    },
    /// The observation statistics do not summarise the rollout's observations (not computed, or
    /// of another number of samples).
    #[error(
        "rollout's observation statistics summarise {count} observations, it holds {samples}: they are derived from its observations by whoever holds its version's weights (Collector::collect, learner::trust::recompute)"
    )]
    Statistics {
        /// `obs_stats.count`.
        count: f64,
        /// `n_steps * n_envs`.
        samples: usize,
    },
    /// The agent layout contradicts itself: an agent-step of an env the batch does not have,
    /// an agent twice in one decision, an AV that vanishes without an exit or acts after its
    /// exit, rows of one env that disagree on its time limit.
    #[error("rollout agent layout: `{field}`: {detail}")]
    Lifetime {
        /// The field that says what cannot be (`agent_envs`, `agent_ids`, `terminated`,
        /// `truncated`).
        field: &'static str,
        /// What exactly.
        detail: String,
    },
    /// The batch was made for other dimensions than the learner's.
    #[error(
        "rollout has obs_dim {obs_dim}, act_dim {act_dim}; the learner expects {want_obs}, {want_act}"
    )]
    Mismatch {
        /// Rollout's obs_dim.
        obs_dim: usize,
        /// Rollout's act_dim.
        act_dim: usize,
        /// Learner's obs_dim.
        want_obs: usize,
        /// Learner's act_dim.
        want_act: usize,
    },
}

/// One batch of experience, struct of arrays, in one of two layouts.
///
/// - **Over envs** (the road observation, a fixed set of AVs per env and one joint action):
///   every per-sample buffer is `[steps, envs, ...]` row-major, `last_values` is `[envs]`, and
///   the three `agent_*` buffers are empty.
/// - **Over agents** (`[control] observation = "agent"`: AVs that enter and leave, one policy
///   row per AV, [`crate::agent_gae`]): a sample is an agent-step. `agent_counts[t]` agent-steps
///   belong to decision t, laid out decision after decision (time-major) in the env's row order
///   (`sim::VecEnv::agents`: env, then road order); `agent_envs` and `agent_ids` say whose
///   each one is. An agent's *lifetime* is the run of consecutive decisions its (env, id) acts
///   at: it starts at the batch's first decision or when the AV enters, and ends when the AV
///   leaves the road (`terminated`: its exit, terminal), when its env reaches the time limit
///   (`truncated`: bootstrapped from `truncation_values`, the value of its final observation),
///   or at the batch's last decision (bootstrapped from `truncation_values` too, the value of
///   its observation after that decision). [`Rollout::validate`] refuses a layout in which a
///   lifetime contradicts the steps. `last_values` is empty.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Rollout {
    /// Version of the policy that acted.
    pub policy_version: u64,
    /// Control steps per env.
    pub n_steps: usize,
    /// Envs stepped in lock-step.
    pub n_envs: usize,
    /// Observation length of one env.
    pub obs_dim: usize,
    /// Action length of one env.
    pub act_dim: usize,
    /// `[steps, envs, obs_dim]` normalised observations before the clip
    /// ([`crate::ActBatch::obs_scaled`]): the networks saw them clipped to `±obs_clip`, and the
    /// update clips them the same way; unclipped, they give back the raw observations exactly
    /// ([`crate::Policy::observation_stats`]).
    pub obs: Vec<f32>,
    /// `[steps, envs, act_dim]` raw Gaussian samples (log-probs are of these, not of the clipped ones).
    pub actions: Vec<f32>,
    /// `[steps, envs]` log pi_old(a | s).
    pub logprobs: Vec<f32>,
    /// `[steps, envs]` V_old(s).
    pub values: Vec<f32>,
    /// `[steps, envs]` rewards received after the step.
    pub rewards: Vec<f32>,
    /// `[steps, envs]` the episode reached a terminal state at this step (no bootstrap).
    pub terminated: Vec<bool>,
    /// `[steps, envs]` the episode hit its time limit at this step (bootstrap from truncation_values).
    pub truncated: Vec<bool>,
    /// `[steps, envs]` V(final obs) where truncated, else 0.
    pub truncation_values: Vec<f32>,
    /// `[envs]` V(obs after the last step); empty over agents (`truncation_values` holds
    /// each open lifetime's bootstrap).
    pub last_values: Vec<f32>,
    /// Over agents: `[steps]` the number of agent-steps of each decision (the agents on the
    /// road then). Empty over envs.
    pub agent_counts: Vec<u32>,
    /// Over agents: `[samples]` the env of each agent-step (< `n_envs`). Empty over envs.
    pub agent_envs: Vec<u32>,
    /// Over agents: `[samples]` the AV id of each agent-step (unique within its env's episode,
    /// `sim::Agents::ids`). Empty over envs.
    pub agent_ids: Vec<u64>,
    /// Episodes that ended during the batch.
    pub episodes: Vec<EpisodeSummary>,
    /// Statistics of the raw observations behind `obs`, derived from them by inverting the
    /// version's normaliser ([`crate::Policy::observation_stats`]): set by whoever holds the
    /// version's weights, the [`crate::Collector`] that acted or the learner re-scoring a batch
    /// from the network ([`crate::trust::recompute`]); empty (dimension 0, count 0) until then,
    /// as a batch arrives from the network (workers send none). The update merges them into the
    /// normaliser and refuses a rollout without them.
    pub obs_stats: RunningMeanStd,
}

const MAX_DIM: usize = 1 << 20;
pub(crate) const MAX_SAMPLES: usize = 1 << 26;

impl Rollout {
    /// Number of samples: (step, env) pairs over envs, agent-steps over agents.
    pub fn samples(&self) -> usize {
        if self.is_agents() {
            self.agent_ids.len()
        } else {
            self.n_steps * self.n_envs
        }
    }

    /// Whether the batch is laid out over agents (its `agent_counts` are set).
    pub fn is_agents(&self) -> bool {
        !self.agent_counts.is_empty()
    }

    /// The key of agent-step `i` in [`crate::agent_gae`]: its env and AV id, `env << 32 | id`
    /// (ids are below 2^32 within an episode: an env admits far fewer AVs).
    pub fn agent_key(&self, i: usize) -> u64 {
        (u64::from(self.agent_envs[i]) << 32) | (self.agent_ids[i] & 0xffff_ffff)
    }

    /// Whether sample `i` reads `truncation_values[i]`: it was truncated by the time limit
    /// (and not terminated), or, over agents, its lifetime is still open at the batch's last
    /// decision. The learner bounds exactly these ([`crate::trust::recompute`]).
    pub fn reads_bootstrap(&self, i: usize) -> bool {
        if self.terminated[i] {
            return false;
        }
        if self.truncated[i] {
            return true;
        }
        self.is_agents()
            && i >= self
                .samples()
                .saturating_sub(*self.agent_counts.last().unwrap_or(&0) as usize)
    }

    /// Checks shapes and finiteness of everything the update reads.
    pub fn validate(&self) -> Result<(), RolloutError> {
        for (field, value, max) in [
            ("n_steps", self.n_steps, MAX_SAMPLES),
            ("n_envs", self.n_envs, MAX_SAMPLES),
            ("obs_dim", self.obs_dim, MAX_DIM),
            ("act_dim", self.act_dim, MAX_DIM),
        ] {
            if value == 0 || value > max {
                return Err(RolloutError::Dimension { field, value });
            }
        }
        let n = if self.is_agents() {
            self.check_agent_lengths()?
        } else {
            for (field, found) in [
                ("agent_envs", self.agent_envs.len()),
                ("agent_ids", self.agent_ids.len()),
            ] {
                if found != 0 {
                    return Err(RolloutError::Length {
                        field,
                        found,
                        expected: 0,
                    });
                }
            }
            self.n_steps
                .checked_mul(self.n_envs)
                .filter(|&n| n <= MAX_SAMPLES)
                .ok_or(RolloutError::Dimension {
                    field: "n_steps * n_envs",
                    value: usize::MAX,
                })?
        };
        let n_last = if self.is_agents() { 0 } else { self.n_envs };
        let lens = [
            ("obs", self.obs.len(), n * self.obs_dim),
            ("actions", self.actions.len(), n * self.act_dim),
            ("logprobs", self.logprobs.len(), n),
            ("values", self.values.len(), n),
            ("rewards", self.rewards.len(), n),
            ("terminated", self.terminated.len(), n),
            ("truncated", self.truncated.len(), n),
            ("truncation_values", self.truncation_values.len(), n),
            ("last_values", self.last_values.len(), n_last),
        ];
        for (field, found, expected) in lens {
            if found != expected {
                return Err(RolloutError::Length {
                    field,
                    found,
                    expected,
                });
            }
        }
        for (field, buf) in [
            ("obs", &self.obs),
            ("actions", &self.actions),
            ("logprobs", &self.logprobs),
            ("values", &self.values),
            ("rewards", &self.rewards),
            ("truncation_values", &self.truncation_values),
            ("last_values", &self.last_values),
        ] {
            if let Some(index) = buf.iter().position(|x| !x.is_finite()) {
                return Err(RolloutError::NonFinite { field, index });
            }
        }
        if self.is_agents() {
            self.check_lifetimes(None)?;
        }
        // Statistics not derived yet (a batch from the network before its recomputation) are
        // empty; once there, they must fit the observations.
        let s = &self.obs_stats;
        if !(s.mean.is_empty() && s.var.is_empty() && s.count == 0.0) {
            for (field, found) in [("obs_stats", s.mean.len()), ("obs_stats.var", s.var.len())] {
                if found != self.obs_dim {
                    return Err(RolloutError::Length {
                        field,
                        found,
                        expected: self.obs_dim,
                    });
                }
            }
            if !s.is_valid() {
                return Err(RolloutError::NonFinite {
                    field: "obs_stats",
                    index: 0,
                });
            }
        }
        Ok(())
    }

    /// Checks that `obs_stats` summarise this rollout's observations (their count is the number
    /// of samples); [`Rollout::validate`] checked their shape. The update requires it.
    pub fn check_statistics(&self) -> Result<(), RolloutError> {
        if self.obs_stats.count != self.samples() as f64 || self.obs_stats.mean.is_empty() {
            return Err(RolloutError::Statistics {
                count: self.obs_stats.count,
                samples: self.samples(),
            });
        }
        Ok(())
    }
}

/// Generalised advantage estimation over one rollout, a plain backward loop.
///
/// For step t of env e, with `V' =` 0 if the episode terminated at t, `truncation_values[t]` if it
/// was truncated at t (a time limit is not a terminal state: the future is bootstrapped from the
/// value of the final observation), `last_values[e]` at the last step, else `values[t + 1]`:
///
/// ```text
/// delta_t = r_t + gamma V' - V(s_t)
/// A_t     = delta_t + gamma lambda (1 - ended_t) A_{t+1}        (ended = terminated or truncated)
/// R_t     = A_t + V(s_t)
/// ```
///
/// `rewards` (`[steps, envs]`) is passed separately so that scaled rewards can be used.
/// Writes advantages and returns, each `[steps, envs]`.
pub fn compute_gae(
    r: &Rollout,
    rewards: &[f32],
    gamma: f64,
    lambda: f64,
    advantages: &mut [f32],
    returns: &mut [f32],
) {
    let (t_len, n) = (r.n_steps, r.n_envs);
    let (gamma, lambda) = (gamma as f32, lambda as f32);
    for e in 0..n {
        let mut last_gae = 0.0f32;
        for t in (0..t_len).rev() {
            let i = t * n + e;
            let next_value = if r.terminated[i] {
                0.0
            } else if r.truncated[i] {
                r.truncation_values[i]
            } else if t + 1 == t_len {
                r.last_values[e]
            } else {
                r.values[i + n]
            };
            let carry = if r.terminated[i] || r.truncated[i] {
                0.0
            } else {
                1.0
            };
            let delta = rewards[i] + gamma * next_value - r.values[i];
            last_gae = delta + gamma * lambda * carry * last_gae;
            advantages[i] = last_gae;
            returns[i] = last_gae + r.values[i];
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A rollout with the given per-step scalars for `n_envs = 1`, obs_dim = act_dim = 1.
    pub(crate) fn scalar_rollout(
        rewards: &[f32],
        values: &[f32],
        term: &[bool],
        trunc: &[bool],
        trunc_v: &[f32],
        last: f32,
    ) -> Rollout {
        let t = rewards.len();
        Rollout {
            policy_version: 0,
            n_steps: t,
            n_envs: 1,
            obs_dim: 1,
            act_dim: 1,
            obs: vec![0.0; t],
            actions: vec![0.0; t],
            logprobs: vec![0.0; t],
            values: values.to_vec(),
            rewards: rewards.to_vec(),
            terminated: term.to_vec(),
            truncated: trunc.to_vec(),
            truncation_values: trunc_v.to_vec(),
            last_values: vec![last],
            agent_counts: vec![],
            agent_envs: vec![],
            agent_ids: vec![],
            episodes: vec![],
            obs_stats: RunningMeanStd::new(1),
        }
    }

    fn gae(r: &Rollout, gamma: f64, lambda: f64) -> (Vec<f32>, Vec<f32>) {
        let mut a = vec![0.0; r.samples()];
        let mut ret = vec![0.0; r.samples()];
        compute_gae(r, &r.rewards, gamma, lambda, &mut a, &mut ret);
        (a, ret)
    }

    fn close(a: &[f32], b: &[f64]) {
        for (x, y) in a.iter().zip(b) {
            assert!((*x as f64 - y).abs() < 1e-5, "{a:?} vs {b:?}");
        }
    }

    #[test]
    fn gae_by_hand_without_episode_end() {
        // gamma = 0.9, lambda = 0.5; V = [1, 2, 3], r = [1, 1, 1], V(s_3) = 4.
        let r = scalar_rollout(
            &[1.0, 1.0, 1.0],
            &[1.0, 2.0, 3.0],
            &[false; 3],
            &[false; 3],
            &[0.0; 3],
            4.0,
        );
        let (a, ret) = gae(&r, 0.9, 0.5);
        let d2 = 1.0 + 0.9 * 4.0 - 3.0; // 1.6
        let d1 = 1.0 + 0.9 * 3.0 - 2.0; // 1.7
        let d0 = 1.0 + 0.9 * 2.0 - 1.0; // 1.8
        let a2 = d2;
        let a1 = d1 + 0.45 * a2;
        let a0 = d0 + 0.45 * a1;
        close(&a, &[a0, a1, a2]);
        close(&ret, &[a0 + 1.0, a1 + 2.0, a2 + 3.0]);
    }

    #[test]
    fn gae_by_hand_with_termination() {
        // The episode terminates at step 1: no bootstrap there, and step 0 does not see step 2.
        let r = scalar_rollout(
            &[1.0, 2.0, 3.0],
            &[0.5, 0.5, 0.5],
            &[false, true, false],
            &[false; 3],
            &[0.0; 3],
            10.0,
        );
        let (a, _) = gae(&r, 0.9, 0.5);
        let a2 = 3.0 + 0.9 * 10.0 - 0.5;
        let a1 = 2.0 + 0.0 - 0.5;
        let a0 = (1.0 + 0.9 * 0.5 - 0.5) + 0.45 * a1;
        close(&a, &[a0, a1, a2]);
    }

    #[test]
    fn gae_by_hand_with_truncation() {
        // Truncated at step 1 with V(final obs) = 7: bootstrap from 7, but do not carry A_2 back.
        let r = scalar_rollout(
            &[1.0, 2.0, 3.0],
            &[0.5, 0.5, 0.5],
            &[false, false, false],
            &[false, true, false],
            &[0.0, 7.0, 0.0],
            10.0,
        );
        let (a, ret) = gae(&r, 0.9, 0.5);
        let a2 = 3.0 + 0.9 * 10.0 - 0.5;
        let a1 = 2.0 + 0.9 * 7.0 - 0.5;
        let a0 = (1.0 + 0.9 * 0.5 - 0.5) + 0.45 * a1;
        close(&a, &[a0, a1, a2]);
        close(&ret, &[a0 + 0.5, a1 + 0.5, a2 + 0.5]);
    }

    #[test]
    fn gae_keeps_envs_apart() {
        // Two envs interleaved [steps, envs]: each must equal its own single-env computation.
        let e0 = scalar_rollout(
            &[1.0, 0.0],
            &[0.2, 0.4],
            &[false, false],
            &[false, true],
            &[0.0, 3.0],
            1.0,
        );
        let e1 = scalar_rollout(
            &[0.5, 2.0],
            &[0.1, 0.3],
            &[true, false],
            &[false, false],
            &[0.0, 0.0],
            2.0,
        );
        let mut both = scalar_rollout(
            &[1.0, 0.5, 0.0, 2.0],
            &[0.2, 0.1, 0.4, 0.3],
            &[false, true, false, false],
            &[false, false, true, false],
            &[0.0, 0.0, 3.0, 0.0],
            0.0,
        );
        both.n_steps = 2;
        both.n_envs = 2;
        both.last_values = vec![1.0, 2.0];
        let (a, _) = gae(&both, 0.99, 0.95);
        let (a0, _) = gae(&e0, 0.99, 0.95);
        let (a1, _) = gae(&e1, 0.99, 0.95);
        assert_eq!(a, vec![a0[0], a1[0], a0[1], a1[1]]);
    }

    #[test]
    fn validate_rejects_bad_shapes_and_nan() {
        let mut r = scalar_rollout(
            &[1.0, 1.0],
            &[0.0, 0.0],
            &[false; 2],
            &[false; 2],
            &[0.0; 2],
            0.0,
        );
        r.validate().unwrap();
        r.values.push(1.0);
        assert!(matches!(
            r.validate(),
            Err(RolloutError::Length {
                field: "values",
                ..
            })
        ));
        r.values.pop();
        r.rewards[1] = f32::NAN;
        assert!(matches!(
            r.validate(),
            Err(RolloutError::NonFinite {
                field: "rewards",
                index: 1
            })
        ));
        r.rewards[1] = 0.0;
        r.n_envs = 0;
        assert!(r.validate().is_err());
    }
}
