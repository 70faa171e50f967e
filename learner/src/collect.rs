//! [`Collector`]: steps a `sim::VecEnv` with a [`Policy`] and fills a [`Rollout`].
//!
//! All buffers (the rollout's and the policy's scratch) are sized on the first call and reused:
//! the step loop allocates nothing once warm. Episodes continue across calls (the env is not
//! reset between batches), as in CleanRL.

use crate::policy::{ActBatch, ActMode, Policy, PolicyError};
use crate::rollout::Rollout;
use rand::Rng;
use sim::{Scenario, VecEnv};

/// Why collection failed.
#[derive(Debug, thiserror::Error)]
pub enum CollectError {
    /// The simulator refused an action (cannot happen with a finite policy; reported, not hidden).
    #[error("simulator refused the actions: {0}")]
    Action(#[from] sim::ActionError),
    /// The policy refused an observation.
    #[error(transparent)]
    Policy(#[from] PolicyError),
    /// The policy was built for another scenario.
    #[error(
        "policy has obs_dim {policy_obs}, act_dim {policy_act}; the scenario has {env_obs}, {env_act}"
    )]
    Mismatch {
        /// Policy's obs_dim.
        policy_obs: usize,
        /// Policy's act_dim.
        policy_act: usize,
        /// Env's obs_dim.
        env_obs: usize,
        /// Env's act_dim.
        env_act: usize,
    },
    /// `n_steps` was 0.
    #[error("a rollout needs at least one step")]
    NoSteps,
}

/// A `VecEnv` plus reused buffers.
pub struct Collector {
    env: VecEnv,
    /// Policy outputs for the current step, `[n_envs, ...]`.
    act: ActBatch,
    /// Values of final observations / of the last observations.
    val: ActBatch,
    /// Raw final observations of truncated envs, `[n_truncated, obs_dim]`.
    final_rows: Vec<f32>,
    /// Indices of truncated envs in this step.
    final_idx: Vec<usize>,
}

impl Collector {
    /// `n_envs` environments of `scenario`, seeded from `seed` (see `sim::episode_seed`).
    pub fn new(scenario: &Scenario, n_envs: usize, seed: u64) -> Collector {
        let env = VecEnv::new(scenario, n_envs, seed);
        let od = env.obs_dim();
        Collector {
            env,
            act: ActBatch::new(),
            val: ActBatch::new(),
            final_rows: Vec::with_capacity(n_envs * od),
            final_idx: Vec::with_capacity(n_envs),
        }
    }

    /// Number of environments.
    pub fn n_envs(&self) -> usize {
        self.env.n_envs()
    }
    /// Observation length of one policy row: of one env, or of one agent over agents
    /// (`sim::Scenario::policy_obs_dim`).
    pub fn obs_dim(&self) -> usize {
        self.env.scenario().policy_obs_dim()
    }
    /// Action length of one policy row (`sim::Scenario::policy_act_dim`).
    pub fn act_dim(&self) -> usize {
        self.env.scenario().policy_act_dim()
    }

    /// Runs `n_steps` control steps of every env with `policy` (stochastic) into `out`.
    pub fn collect(
        &mut self,
        policy: &Policy,
        n_steps: usize,
        rng: &mut impl Rng,
        out: &mut Rollout,
    ) -> Result<(), CollectError> {
        let (ne, od, ad) = (self.env.n_envs(), self.obs_dim(), self.act_dim());
        if policy.obs_dim() != od || policy.act_dim() != ad {
            return Err(CollectError::Mismatch {
                policy_obs: policy.obs_dim(),
                policy_act: policy.act_dim(),
                env_obs: od,
                env_act: ad,
            });
        }
        if n_steps == 0 {
            return Err(CollectError::NoSteps);
        }
        if self.env.scenario().is_agent_mode() {
            return self.collect_agents(policy, n_steps, rng, out);
        }
        out.agent_counts.clear();
        out.agent_envs.clear();
        out.agent_ids.clear();
        let n = n_steps * ne;
        out.policy_version = policy.version();
        out.n_steps = n_steps;
        out.n_envs = ne;
        out.obs_dim = od;
        out.act_dim = ad;
        out.obs.resize(n * od, 0.0);
        out.actions.resize(n * ad, 0.0);
        out.logprobs.resize(n, 0.0);
        out.values.resize(n, 0.0);
        out.rewards.resize(n, 0.0);
        out.terminated.resize(n, false);
        out.truncated.resize(n, false);
        out.truncation_values.resize(n, 0.0);
        out.last_values.resize(ne, 0.0);
        out.episodes.clear();

        for t in 0..n_steps {
            let rows = t * ne..(t + 1) * ne;
            policy.act(self.env.obs(), ActMode::Stochastic, rng, &mut self.act)?;
            out.obs[rows.start * od..rows.end * od].copy_from_slice(&self.act.obs_scaled);
            out.actions[rows.start * ad..rows.end * ad].copy_from_slice(&self.act.actions);
            out.logprobs[rows.clone()].copy_from_slice(&self.act.logprobs);
            out.values[rows.clone()].copy_from_slice(&self.act.values);

            self.env.step(&self.act.env_actions)?;
            out.rewards[rows.clone()].copy_from_slice(self.env.rewards());
            out.terminated[rows.clone()].copy_from_slice(self.env.terminated());
            out.truncated[rows.clone()].copy_from_slice(self.env.truncated());
            out.truncation_values[rows.clone()].fill(0.0);
            out.episodes
                .extend(self.env.finished().iter().map(|(_, s)| *s));

            // V(final obs) of truncated envs, batched (a truncation is bootstrapped, see GAE).
            self.final_idx.clear();
            self.final_rows.clear();
            for (e, (&tr, &te)) in self
                .env
                .truncated()
                .iter()
                .zip(self.env.terminated())
                .enumerate()
            {
                if tr && !te {
                    self.final_idx.push(e);
                    self.final_rows
                        .extend_from_slice(&self.env.final_obs()[e * od..(e + 1) * od]);
                }
            }
            if !self.final_idx.is_empty() {
                policy.values(&self.final_rows, &mut self.val)?;
                for (k, &e) in self.final_idx.iter().enumerate() {
                    out.truncation_values[rows.start + e] = self.val.values[k];
                }
            }
        }
        policy.values(self.env.obs(), &mut self.val)?;
        out.last_values.copy_from_slice(&self.val.values);
        // The observation statistics the learner merges, from the normalised observations by
        // the same inversion the learner applies to a batch from the network
        // (`trust::recompute`), so both paths train on the same normaliser, bit for bit.
        policy.observation_stats(&out.obs, &mut out.obs_stats)?;
        Ok(())
    }

    /// [`Collector::collect`] over agents (`[control] observation = "agent"`): at every
    /// decision, every AV on the road acts on its own row with the one shared policy, and each
    /// agent-step becomes a sample (the layout over agents of [`Rollout`]). The bootstrap of a
    /// truncated agent-step, and of one whose AV is still on the road after the last decision,
    /// is the critic's value of its observation after the step (`sim::AgentStep::final_obs`);
    /// an exit is terminal (no bootstrap, [`crate::agent_gae`]).
    fn collect_agents(
        &mut self,
        policy: &Policy,
        n_steps: usize,
        rng: &mut impl Rng,
        out: &mut Rollout,
    ) -> Result<(), CollectError> {
        let (ne, od) = (self.env.n_envs(), self.obs_dim());
        out.policy_version = policy.version();
        out.n_steps = n_steps;
        out.n_envs = ne;
        out.obs_dim = od;
        out.act_dim = 1;
        for v in [
            &mut out.obs,
            &mut out.actions,
            &mut out.logprobs,
            &mut out.values,
            &mut out.rewards,
            &mut out.truncation_values,
            &mut out.last_values,
        ] {
            v.clear();
        }
        out.terminated.clear();
        out.truncated.clear();
        out.agent_counts.clear();
        out.agent_envs.clear();
        out.agent_ids.clear();
        out.episodes.clear();
        for t in 0..n_steps {
            let agents = self.env.agents();
            let start = out.agent_ids.len();
            out.agent_counts.push(agents.len() as u32);
            out.agent_envs.extend_from_slice(agents.envs());
            out.agent_ids.extend_from_slice(agents.ids());
            policy.act(agents.obs(), ActMode::Stochastic, rng, &mut self.act)?;
            out.obs.extend_from_slice(&self.act.obs_scaled);
            out.actions.extend_from_slice(&self.act.actions);
            out.logprobs.extend_from_slice(&self.act.logprobs);
            out.values.extend_from_slice(&self.act.values);

            let step = self.env.step_agents(&self.act.env_actions)?;
            out.rewards.extend_from_slice(step.rewards());
            out.terminated.extend_from_slice(step.terminated());
            out.truncated.extend_from_slice(step.truncated());
            out.truncation_values.resize(out.agent_ids.len(), 0.0);
            // V(final obs) where GAE bootstraps: a truncation, or the last decision's open
            // lifetimes; batched.
            let last = t + 1 == n_steps;
            self.final_idx.clear();
            self.final_rows.clear();
            for (r, (&te, &tr)) in step.terminated().iter().zip(step.truncated()).enumerate() {
                if !te && (tr || last) {
                    self.final_idx.push(start + r);
                    self.final_rows.extend_from_slice(step.final_row(r));
                }
            }
            if !self.final_idx.is_empty() {
                policy.values(&self.final_rows, &mut self.val)?;
                for (k, &i) in self.final_idx.iter().enumerate() {
                    out.truncation_values[i] = self.val.values[k];
                }
            }
            out.episodes
                .extend(self.env.finished().iter().map(|(_, s)| *s));
        }
        policy.observation_stats(&out.obs, &mut out.obs_stats)?;
        Ok(())
    }
}
