//! GAE over agents that enter and leave (issue 25): each AV's lifetime is its own trajectory.
//!
//! A multi-agent rollout is a flat list of agent-steps in collection order (time-major: every
//! agent-step of decision t before those of t + 1), each tagged with its agent's key. The key
//! must tell apart the agents of one rollout: on a `sim::VecEnv` the pair (env, AV id) packed
//! as `env << 32 | id` is unique within an episode, and an env's episode ends with a
//! `truncated` (or every agent's `terminated`) step, after which a key may be reused.
//!
//! For agent-step i of agent k, with V' its successor's value:
//! - `terminated[i]` (the AV left the road during the step, an absorbing exit: nothing it does
//!   afterwards earns reward): V' = 0, and the trajectory ends;
//! - `truncated[i]` (its env hit the time limit, not a terminal state): V' =
//!   `bootstrap[i]`, the value of its final observation, and the trajectory ends;
//! - otherwise, if k has a later agent-step j in the rollout: V' = `values[j]` (the next one)
//!   and the advantage carries over from j;
//! - otherwise (k is still on the road when the rollout ends): V' = `bootstrap[i]`, the value
//!   of its observation at the rollout's end, and nothing carries over.
//!
//! ```text
//! delta_i = r_i + gamma V' - V(s_i)
//! A_i     = delta_i + gamma lambda carry_i A_j        (carry_i = 1 only in the third case)
//! R_i     = A_i + V(s_i)
//! ```
//!
//! An exit is treated as a terminal state, not a truncation: an AV that leaves through the exit
//! no longer acts on the traffic, and the rewards its policy is judged by after that (the road's
//! or its window's) are no longer its doing. Bootstrapping past the exit would credit it with a
//! future it does not shape. With one agent per env present at every step this is exactly
//! [`compute_gae`](crate::rollout::compute_gae) (tested).

use std::collections::HashMap;

/// Why agent-steps cannot go through GAE (they may come from the network: never trust them).
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum AgentGaeError {
    /// A buffer's length is not the number of agent-steps.
    #[error(
        "agent-step buffer `{field}` has length {found}, expected {expected} (one per agent-step)"
    )]
    Length {
        /// Buffer name.
        field: &'static str,
        /// Length found.
        found: usize,
        /// The number of agent-steps (`keys.len()`).
        expected: usize,
    },
}

/// The agent-steps of one rollout, in collection order (module docs).
#[derive(Clone, Copy, Debug)]
pub struct AgentSteps<'a> {
    /// The agent of each step.
    pub keys: &'a [u64],
    /// V(s_i) of each step.
    pub values: &'a [f32],
    /// The AV left the road during the step.
    pub terminated: &'a [bool],
    /// Its env reached the time limit at the step.
    pub truncated: &'a [bool],
    /// The value to bootstrap from where the trajectory is cut (truncated, or the agent's last
    /// step in the rollout without an end); read nowhere else.
    pub bootstrap: &'a [f32],
}

impl AgentSteps<'_> {
    /// Checks the buffers' lengths. An agent-step both terminated and truncated (the AV left
    /// during the step at which its env hit the time limit) is terminal: no bootstrap.
    pub fn validate(&self) -> Result<(), AgentGaeError> {
        let n = self.keys.len();
        for (field, len) in [
            ("values", self.values.len()),
            ("terminated", self.terminated.len()),
            ("truncated", self.truncated.len()),
            ("bootstrap", self.bootstrap.len()),
        ] {
            if len != n {
                return Err(AgentGaeError::Length {
                    field,
                    found: len,
                    expected: n,
                });
            }
        }
        Ok(())
    }
}

/// GAE over `steps` (module docs) with `rewards` (one per agent-step; passed separately so that
/// scaled rewards can be used). Writes advantages and returns, one per agent-step.
pub fn compute_agent_gae(
    steps: &AgentSteps<'_>,
    rewards: &[f32],
    gamma: f64,
    lambda: f64,
    advantages: &mut [f32],
    returns: &mut [f32],
) -> Result<(), AgentGaeError> {
    steps.validate()?;
    let n = steps.keys.len();
    for (field, len) in [
        ("rewards", rewards.len()),
        ("advantages", advantages.len()),
        ("returns", returns.len()),
    ] {
        if len != n {
            return Err(AgentGaeError::Length {
                field,
                found: len,
                expected: n,
            });
        }
    }
    let (gamma, lambda) = (gamma as f32, lambda as f32);
    // Per agent, backwards: (its successor's value, the advantage carried from it).
    let mut next: HashMap<u64, (f32, f32)> = HashMap::new();
    for i in (0..n).rev() {
        let key = steps.keys[i];
        let (next_value, carried) = if steps.terminated[i] {
            (0.0, 0.0)
        } else if steps.truncated[i] {
            (steps.bootstrap[i], 0.0)
        } else {
            match next.get(&key) {
                Some(&(v, a)) => (v, a),
                None => (steps.bootstrap[i], 0.0),
            }
        };
        let delta = rewards[i] + gamma * next_value - steps.values[i];
        let a = delta + gamma * lambda * carried;
        advantages[i] = a;
        returns[i] = a + steps.values[i];
        next.insert(key, (steps.values[i], a));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rollout::compute_gae;
    use crate::rollout::tests::scalar_rollout;

    #[allow(clippy::too_many_arguments)]
    fn run(
        keys: &[u64],
        r: &[f32],
        v: &[f32],
        term: &[bool],
        trunc: &[bool],
        boot: &[f32],
        gamma: f64,
        lambda: f64,
    ) -> (Vec<f32>, Vec<f32>) {
        let steps = AgentSteps {
            keys,
            values: v,
            terminated: term,
            truncated: trunc,
            bootstrap: boot,
        };
        let (mut a, mut ret) = (vec![0.0; keys.len()], vec![0.0; keys.len()]);
        compute_agent_gae(&steps, r, gamma, lambda, &mut a, &mut ret).unwrap();
        (a, ret)
    }

    fn close(a: &[f32], b: &[f64]) {
        assert_eq!(a.len(), b.len());
        for (x, y) in a.iter().zip(b) {
            assert!((*x as f64 - y).abs() < 1e-5, "{a:?} vs {b:?}");
        }
    }

    /// Three decisions, three agents, by hand (gamma 0.9, lambda 0.8):
    /// - agent 1 is on the road at t = 0 and 1 and exits during t = 1 (terminated);
    /// - agent 2 is there at t = 0, 1, 2 and still on the road at the end (bootstrap 5);
    /// - agent 3 enters at t = 1 and is there at t = 1, 2 (bootstrap 7 at the end).
    ///
    /// Collection order: t0: [1, 2]; t1: [3, 1, 2] (the newcomer first: upstream); t2: [3, 2].
    #[test]
    fn an_agent_that_exits_and_one_that_enters_by_hand() {
        let keys = [1, 2, 3, 1, 2, 3, 2];
        let r = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0];
        let v = [0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5];
        let term = [false, false, false, true, false, false, false];
        let trunc = [false; 7];
        let boot = [99.0, 99.0, 99.0, 99.0, 99.0, 7.0, 5.0];
        let (g, l) = (0.9, 0.8);
        let (a, ret) = run(&keys, &r, &v, &term, &trunc, &boot, g, l);
        // Agent 1: step 3 terminal: delta = 4 - 2 = 2, A = 2; step 0: delta = 1 + 0.9*2 - 0.5 =
        // 2.3, A = 2.3 + 0.72*2 = 3.74.
        // Agent 2: step 6 (last, bootstrap 5): delta = 7 + 4.5 - 3.5 = 8, A = 8; step 4: delta =
        // 5 + 0.9*3.5 - 2.5 = 5.65, A = 5.65 + 0.72*8 = 11.41; step 1: delta = 2 + 0.9*2.5 - 1 =
        // 3.25, A = 3.25 + 0.72*11.41 = 11.4652.
        // Agent 3: step 5 (last, bootstrap 7): delta = 6 + 6.3 - 3 = 9.3; step 2: delta = 3 +
        // 0.9*3 - 1.5 = 4.2, A = 4.2 + 0.72*9.3 = 10.896.
        let want = [3.74, 11.4652, 10.896, 2.0, 11.41, 9.3, 8.0];
        close(&a, &want);
        let want_ret: Vec<f64> = want.iter().zip(&v).map(|(a, v)| a + *v as f64).collect();
        close(&ret, &want_ret);
    }

    /// The time limit truncates with bootstrap from the final observation's value, and the key
    /// may be reused by the next episode's agent (auto-reset): no carry across the cut.
    #[test]
    fn truncation_bootstraps_and_a_reused_key_does_not_carry() {
        // Agent 4 at t = 0, 1 (truncated at 1, final value 10), then the new episode's agent 4
        // at t = 2 (bootstrap 2 at the rollout's end).
        let keys = [4, 4, 4];
        let r = [1.0, 1.0, 1.0];
        let v = [0.0, 0.0, 0.0];
        let term = [false; 3];
        let trunc = [false, true, false];
        let boot = [99.0, 10.0, 2.0];
        let (a, _) = run(&keys, &r, &v, &term, &trunc, &boot, 0.5, 1.0);
        // t = 2: 1 + 0.5*2 = 2; t = 1: 1 + 0.5*10 = 6 (nothing from t = 2); t = 0: delta =
        // 1 + 0.5*0 - 0 = 1, A = 1 + 0.5*6 = 4.
        close(&a, &[4.0, 6.0, 2.0]);
    }

    /// One agent per env on every step is the single-agent GAE, bit for bit in f32.
    #[test]
    fn one_agent_always_present_is_the_single_agent_gae() {
        let r = [0.3, -0.2, 1.1, 0.4, 0.9];
        let v = [0.1, 0.2, 0.3, 0.4, 0.5];
        let term = [false, true, false, false, false];
        let trunc = [false, false, false, true, false];
        let trunc_v = [0.0, 0.0, 0.0, 1.7, 0.0];
        let rollout = scalar_rollout(&r, &v, &term, &trunc, &trunc_v, 0.8);
        let (mut a1, mut r1) = (vec![0.0; 5], vec![0.0; 5]);
        compute_gae(&rollout, &r, 0.99, 0.95, &mut a1, &mut r1);
        // The agent's bootstrap: the truncation value where truncated, the rollout's last value
        // at its end.
        let boot = [0.0, 0.0, 0.0, 1.7, 0.8];
        let (a2, r2) = run(&[0; 5], &r, &v, &term, &trunc, &boot, 0.99, 0.95);
        assert_eq!(a1, a2);
        assert_eq!(r1, r2);
    }

    #[test]
    fn bad_buffers_name_the_field() {
        let steps = AgentSteps {
            keys: &[1, 2],
            values: &[0.0],
            terminated: &[false, false],
            truncated: &[false, false],
            bootstrap: &[0.0, 0.0],
        };
        assert_eq!(
            steps.validate(),
            Err(AgentGaeError::Length {
                field: "values",
                found: 1,
                expected: 2
            })
        );
        let steps = AgentSteps {
            values: &[0.0, 0.0],
            ..steps
        };
        let (mut a, mut r) = (vec![0.0; 2], vec![0.0; 1]);
        let ok = AgentSteps {
            terminated: &[false, false],
            truncated: &[false, false],
            ..steps
        };
        assert_eq!(
            compute_agent_gae(&ok, &[0.0, 0.0], 0.9, 0.9, &mut a, &mut r),
            Err(AgentGaeError::Length {
                field: "returns",
                found: 1,
                expected: 2
            })
        );
    }
}
