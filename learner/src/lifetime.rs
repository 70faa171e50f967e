//! The agent layout of a [`Rollout`] over agents, checked: lengths, then lifetimes.
//!
//! A batch over agents may come from the network, and GAE over agents
//! ([`crate::agent_gae`]) trusts the successor relation the keys and flags describe, so every
//! contradiction is refused with the field named before anything reads it:
//!
//! - `agent_envs`: an env index the batch does not have;
//! - `agent_ids`: an AV with two agent-steps in one decision, or (when the episode ends are
//!   known, [`Rollout::check_lifetimes`]) one that acts again after it left the road in the
//!   same episode;
//! - `terminated`: an AV on the road after a decision (neither terminated nor truncated there)
//!   that has no agent-step at the next decision: an AV leaves only through the exit;
//! - `truncated`: agent-steps of one env and decision that disagree on the time limit (it is
//!   the env's), or, with known episode ends, a truncation where the episode does not end or
//!   none where it does.

use std::collections::HashMap;

use crate::rollout::{MAX_SAMPLES, Rollout, RolloutError};

/// Where an agent's lifetime stands after the decisions checked so far.
#[derive(Clone, Copy)]
struct Life {
    /// The last decision it acted at.
    last: usize,
    /// It left the road then.
    exited: bool,
}

impl Rollout {
    /// Over agents: `agent_counts` has one count per decision and `agent_envs`, `agent_ids`
    /// one entry per agent-step. Returns the number of agent-steps (at most the learner's
    /// sample limit, so the per-sample lengths it implies cannot overflow).
    pub fn check_agent_lengths(&self) -> Result<usize, RolloutError> {
        if self.agent_counts.len() != self.n_steps {
            return Err(RolloutError::Length {
                field: "agent_counts",
                found: self.agent_counts.len(),
                expected: self.n_steps,
            });
        }
        let n: u64 = self.agent_counts.iter().map(|&c| u64::from(c)).sum();
        if n > MAX_SAMPLES as u64 {
            return Err(RolloutError::Dimension {
                field: "agent_counts (their sum)",
                value: n as usize,
            });
        }
        let n = n as usize;
        for (field, found) in [
            ("agent_envs", self.agent_envs.len()),
            ("agent_ids", self.agent_ids.len()),
        ] {
            if found != n {
                return Err(RolloutError::Length {
                    field,
                    found,
                    expected: n,
                });
            }
        }
        Ok(n)
    }

    /// Over agents, after the lengths: the lifetimes (module docs). `episode_ends`, when
    /// known (the learner service knows from the steps it has judged on a stream where every
    /// env's episode ends), has one flag per decision: every env's episode ends at that
    /// decision (a stream's envs run their episodes in step). Then `truncated` must say exactly
    /// that, and an AV that left the road may not act again in the same episode (ids restart
    /// with each episode, so without the ends a reused id cannot be told from a lie).
    pub fn check_lifetimes(&self, episode_ends: Option<&[bool]>) -> Result<(), RolloutError> {
        let lifetime =
            |field: &'static str, detail: String| RolloutError::Lifetime { field, detail };
        let ne = self.n_envs;
        if let Some((i, &e)) = self
            .agent_envs
            .iter()
            .enumerate()
            .find(|&(_, &e)| e as usize >= ne)
        {
            return Err(lifetime(
                "agent_envs",
                format!("agent_envs[{i}] = {e}, but the batch has {ne} envs"),
            ));
        }
        if let Some((i, &id)) = self
            .agent_ids
            .iter()
            .enumerate()
            .find(|&(_, &id)| id > u64::from(u32::MAX))
        {
            return Err(lifetime(
                "agent_ids",
                format!(
                    "agent_ids[{i}] = {id}: AV ids count the AVs of one episode of one env, below 2^32"
                ),
            ));
        }
        if let Some(ends) = episode_ends
            && ends.len() != self.n_steps
        {
            return Err(lifetime(
                "truncated",
                format!(
                    "{} episode ends given for {} decisions",
                    ends.len(),
                    self.n_steps
                ),
            ));
        }
        let mut lives: HashMap<u64, Life> = HashMap::new();
        // Agent-steps of the previous decision whose AV was still on the road after it.
        let (mut open, mut next_open): (Vec<usize>, Vec<usize>) = (Vec::new(), Vec::new());
        // Per env at this decision: its agent-steps' `truncated`, once one is seen.
        let mut env_end: Vec<Option<bool>> = vec![None; ne];
        let mut start = 0usize;
        for (t, &count) in self.agent_counts.iter().enumerate() {
            let rows = start..start + count as usize;
            start = rows.end;
            env_end.iter_mut().for_each(|x| *x = None);
            next_open.clear();
            for i in rows {
                let (e, id, key) = (
                    self.agent_envs[i] as usize,
                    self.agent_ids[i],
                    self.agent_key(i),
                );
                let trunc = self.truncated[i];
                match env_end[e] {
                    Some(x) if x != trunc => {
                        return Err(lifetime(
                            "truncated",
                            format!(
                                "truncated[{i}] = {trunc} (AV {id} of env {e}, decision {t}), but another agent-step of env {e} at that decision says {x}: the time limit is the env's"
                            ),
                        ));
                    }
                    _ => env_end[e] = Some(trunc),
                }
                if let Some(due) = episode_ends.map(|ends| ends[t])
                    && trunc != due
                {
                    return Err(lifetime(
                        "truncated",
                        format!(
                            "truncated[{i}] = {trunc} (AV {id} of env {e}, decision {t}), but env {e}'s episode {} at that decision",
                            if due {
                                "reaches its time limit"
                            } else {
                                "goes on"
                            }
                        ),
                    ));
                }
                match lives.get(&key) {
                    Some(l) if l.last == t => {
                        return Err(lifetime(
                            "agent_ids",
                            format!(
                                "agent_ids[{i}] = {id}: AV {id} of env {e} has two agent-steps at decision {t}"
                            ),
                        ));
                    }
                    Some(l) if l.exited && episode_ends.is_some() => {
                        return Err(lifetime(
                            "agent_ids",
                            format!(
                                "agent_ids[{i}] = {id}: AV {id} of env {e} acts at decision {t}, after leaving the road at decision {} of the same episode",
                                l.last
                            ),
                        ));
                    }
                    _ => {}
                }
                let exited = self.terminated[i];
                lives.insert(key, Life { last: t, exited });
                if !exited && !trunc {
                    next_open.push(i);
                }
            }
            // Every AV on the road after decision t - 1 acts at decision t.
            if let Some(&i) = open.iter().find(|&&i| lives[&self.agent_key(i)].last != t) {
                return Err(lifetime(
                    "terminated",
                    format!(
                        "terminated[{i}] = false: AV {} of env {} was still on the road after decision {} (neither terminated nor truncated), but has no agent-step at decision {t}",
                        self.agent_ids[i],
                        self.agent_envs[i],
                        t - 1
                    ),
                ));
            }
            // An env whose episode ended at t starts a new one: its ids may come back.
            let ended =
                |e: usize| env_end[e] == Some(true) || episode_ends.is_some_and(|ends| ends[t]);
            if (0..ne).any(&ended) {
                lives.retain(|&k, _| !ended((k >> 32) as usize));
            }
            std::mem::swap(&mut open, &mut next_open);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::normalize::RunningMeanStd;

    /// A batch over agents of 2 envs and 3 decisions (obs_dim = act_dim = 1):
    /// - t0: env 0 AVs 1, 2; env 1 AV 0;
    /// - t1: env 0 AVs 1 (leaves during the step), 2; env 1 AV 0;
    /// - t2: env 0 AVs 3 (entered), 2; env 1 AV 0.
    pub(crate) fn agent_rollout() -> Rollout {
        let envs = vec![0, 0, 1, 0, 0, 1, 0, 0, 1];
        let ids = vec![1, 2, 0, 1, 2, 0, 3, 2, 0];
        let n = ids.len();
        let mut terminated = vec![false; n];
        terminated[3] = true;
        Rollout {
            policy_version: 0,
            n_steps: 3,
            n_envs: 2,
            obs_dim: 1,
            act_dim: 1,
            obs: vec![0.0; n],
            actions: vec![0.5; n],
            logprobs: vec![0.0; n],
            values: vec![0.0; n],
            rewards: vec![0.1; n],
            terminated,
            truncated: vec![false; n],
            truncation_values: vec![0.0; n],
            last_values: vec![],
            agent_counts: vec![3, 3, 3],
            agent_envs: envs,
            agent_ids: ids,
            episodes: vec![],
            obs_stats: RunningMeanStd::default(),
        }
    }

    fn lifetime_field(r: &Rollout, ends: Option<&[bool]>) -> (&'static str, String) {
        match r.validate().and_then(|()| r.check_lifetimes(ends)) {
            Err(RolloutError::Lifetime { field, detail }) => (field, detail),
            other => panic!("expected a lifetime error, got {other:?}"),
        }
    }

    #[test]
    fn an_honest_layout_passes_and_counts_its_agent_steps() {
        let r = agent_rollout();
        r.validate().unwrap();
        r.check_lifetimes(Some(&[false, false, false])).unwrap();
        assert_eq!(r.samples(), 9);
        assert!(r.is_agents());
        // GAE reads the bootstrap of the open lifetimes at the last decision only.
        let reads: Vec<bool> = (0..9).map(|i| r.reads_bootstrap(i)).collect();
        assert_eq!(
            reads,
            [false, false, false, false, false, false, true, true, true]
        );
    }

    #[test]
    fn lengths_name_the_field() {
        let mut r = agent_rollout();
        r.agent_counts = vec![3, 3];
        assert!(matches!(
            r.validate(),
            Err(RolloutError::Length {
                field: "agent_counts",
                found: 2,
                expected: 3
            })
        ));
        let mut r = agent_rollout();
        r.agent_ids.pop();
        assert!(matches!(
            r.validate(),
            Err(RolloutError::Length {
                field: "agent_ids",
                ..
            })
        ));
        let mut r = agent_rollout();
        r.agent_counts[2] = 4;
        assert!(matches!(
            r.validate(),
            Err(RolloutError::Length {
                field: "agent_envs",
                found: 9,
                expected: 10
            })
        ));
        let mut r = agent_rollout();
        r.agent_counts[0] = u32::MAX;
        r.agent_counts[1] = u32::MAX;
        assert!(matches!(r.validate(), Err(RolloutError::Dimension { .. })));
        // A batch over envs carries no agent layout.
        let mut r =
            crate::rollout::tests::scalar_rollout(&[0.0], &[0.0], &[false], &[false], &[0.0], 0.0);
        r.agent_ids = vec![1];
        assert!(matches!(
            r.validate(),
            Err(RolloutError::Length {
                field: "agent_ids",
                found: 1,
                expected: 0
            })
        ));
    }

    #[test]
    fn lifetimes_that_contradict_the_steps_are_refused() {
        // An env the batch does not have.
        let mut r = agent_rollout();
        r.agent_envs[2] = 2;
        let (f, d) = lifetime_field(&r, None);
        assert_eq!(f, "agent_envs");
        assert!(d.contains("agent_envs[2] = 2"), "{d}");
        // The same AV twice in one decision.
        let mut r = agent_rollout();
        r.agent_ids[1] = 1;
        assert_eq!(lifetime_field(&r, None).0, "agent_ids");
        // An AV that vanishes without an exit: AV 2 of env 0 missing at t2.
        let mut r = agent_rollout();
        r.agent_ids[7] = 4;
        let (f, d) = lifetime_field(&r, None);
        assert_eq!(f, "terminated");
        assert!(
            d.contains("AV 2 of env 0") && d.contains("decision 2"),
            "{d}"
        );
        // An AV that acts after its exit (AV 1 left at t1), caught when the ends are known.
        let mut r = agent_rollout();
        r.agent_ids[6] = 1;
        r.validate().unwrap();
        let (f, d) = lifetime_field(&r, Some(&[false, false, false]));
        assert_eq!(f, "agent_ids");
        assert!(d.contains("after leaving the road at decision 1"), "{d}");
        // ... but not when its env's episode ended in between (ids restart).
        let mut r = agent_rollout();
        r.agent_ids[6] = 1;
        for i in 3..6 {
            r.truncated[i] = true;
        }
        r.check_lifetimes(Some(&[false, true, false])).unwrap();
        // Rows of one env that disagree on the time limit.
        let mut r = agent_rollout();
        r.truncated[3] = true;
        let (f, d) = lifetime_field(&r, None);
        assert_eq!(f, "truncated");
        assert!(d.contains("the time limit is the env's"), "{d}");
        // A truncation where the episode goes on, or none where it ends.
        let mut r = agent_rollout();
        for i in 3..6 {
            r.truncated[i] = true;
        }
        r.validate().unwrap();
        assert_eq!(lifetime_field(&r, Some(&[false; 3])).0, "truncated");
        let r = agent_rollout();
        let (f, d) = lifetime_field(&r, Some(&[false, false, true]));
        assert_eq!(f, "truncated");
        assert!(d.contains("reaches its time limit"), "{d}");
        // An id beyond 2^32 (keys pack env and id).
        let mut r = agent_rollout();
        r.agent_ids[0] = 1 << 40;
        assert_eq!(lifetime_field(&r, None).0, "agent_ids");
    }
}
