//! [`VecEnv`]: many environments of one scenario, stepped together, with auto-reset.
//!
//! All state is struct-of-arrays (see [`crate::state::Batch`]) and every output buffer
//! (`obs`, `final_obs`, `rewards`, `terminated`, `truncated`, `finished`) is allocated once in
//! [`VecEnv::new`]; [`VecEnv::step`] allocates nothing (tested with a counting allocator).
//!
//! Seeds: episode k of env e starts from `episode_seed(seed, e, k)`, a SplitMix64 mix, so a
//! `VecEnv` built with the same seed and fed the same actions is bit-identical.

use crate::agents::{AgentBuf, AgentStep, Agents};
use crate::arrivals::Overflow;
use crate::env::{self, ActionError};
use crate::metrics::episode::{EpisodeAcc, EpisodeSummary};
use crate::metrics::observe::observe;
use crate::metrics::step::StepMetrics;
use crate::scenario::validated::Scenario;
use crate::solver;
use crate::state::Batch;
use crate::vehicles::curve::State;
use crate::vehicles::labels::Vehicles;

/// The golden-ratio increment of SplitMix64 (Steele, Lea & Flood, "Fast splittable
/// pseudorandom number generators", OOPSLA 2014).
pub const SPLITMIX64_GAMMA: u64 = 0x9E37_79B9_7F4A_7C15;

/// The SplitMix64 output function (Steele, Lea & Flood 2014): a bijective mix of 64 bits.
#[inline]
pub fn splitmix64_mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// One SplitMix64 step from state `z`: the mix of `z + gamma`. Every seed derivation of the
/// workspace (episode seeds here, the local trainer's, the service's per-worker seeds) uses it.
#[inline]
pub fn splitmix64(z: u64) -> u64 {
    splitmix64_mix(z.wrapping_add(SPLITMIX64_GAMMA))
}

/// The reset seed of episode `k` of env `e` in a [`VecEnv`] built with `seed`.
pub fn episode_seed(seed: u64, env: usize, k: u64) -> u64 {
    splitmix64(splitmix64(seed ^ splitmix64(env as u64)) ^ k)
}

/// Many environments of one scenario, with auto-reset.
#[derive(Clone, Debug)]
pub struct VecEnv {
    scenario: Scenario,
    seed: u64,
    batch: Batch,
    /// `[n_envs]` the vehicle labels of each env.
    vehicles: Vec<Vehicles>,
    obs_dim: usize,
    act_dim: usize,
    /// `[n_envs * obs_dim]`; for an env that just ended, the first obs of its next episode.
    obs: Vec<f32>,
    /// `[n_envs * obs_dim]`; the last obs of the episode that just ended (where done).
    final_obs: Vec<f32>,
    /// `[n_envs]`
    rewards: Vec<f32>,
    /// `[n_envs]`, always false (no terminal states).
    terminated: Vec<bool>,
    /// `[n_envs]`, true where the time limit was reached in the last step.
    truncated: Vec<bool>,
    /// Episodes that ended in the last step; capacity n_envs, never reallocated.
    finished: Vec<(usize, EpisodeSummary)>,
    /// `[n_envs]` metrics of the last step.
    metrics: Vec<StepMetrics>,
    /// `[n_envs]` running sums of the current episodes.
    acc: Vec<EpisodeAcc>,
    /// `[n_envs]` control steps taken in the current episodes.
    steps: Vec<u32>,
    /// `[n_envs]` index of the current episode of each env.
    episode: Vec<u64>,
    /// The agents view and the last `step_agents` rows (`[control] observation = "agent"`).
    agents: AgentBuf,
}

impl VecEnv {
    /// `n_envs` environments of `scenario`, reset with seeds derived from `seed`.
    pub fn new(scenario: &Scenario, n_envs: usize, seed: u64) -> VecEnv {
        let cfg = scenario.config();
        let obs_dim = scenario.obs_dim();
        let act_dim = scenario.act_dim();
        let mut v = VecEnv {
            scenario: scenario.clone(),
            seed,
            batch: Batch::new(cfg, n_envs),
            vehicles: (0..n_envs).map(|_| Vehicles::new(cfg)).collect(),
            obs_dim,
            act_dim,
            obs: vec![0.0; n_envs * obs_dim],
            final_obs: vec![0.0; n_envs * obs_dim],
            rewards: vec![0.0; n_envs],
            terminated: vec![false; n_envs],
            truncated: vec![false; n_envs],
            finished: Vec::with_capacity(n_envs),
            metrics: vec![StepMetrics::default(); n_envs],
            acc: vec![EpisodeAcc::default(); n_envs],
            steps: vec![0; n_envs],
            episode: vec![0; n_envs],
            agents: AgentBuf::new(cfg, n_envs),
        };
        for e in 0..n_envs {
            v.reset_env(e);
        }
        v.agents.collect(cfg, &v.batch);
        v
    }

    fn reset_env(&mut self, e: usize) {
        let cfg = self.scenario.config();
        let seed = episode_seed(self.seed, e, self.episode[e]);
        let mut s = self.batch.env(cfg, e);
        solver::reset(cfg, &mut s, seed);
        self.vehicles[e].reset(cfg, &State::of(&s));
        observe(
            cfg,
            s.rho,
            s.av.ys(),
            s.av.speeds(),
            s.av.ids(),
            &mut self.obs[e * self.obs_dim..(e + 1) * self.obs_dim],
        );
        self.acc[e] = EpisodeAcc::starting(*s.queue / (cfg.fd.rho_max * cfg.length));
        self.steps[e] = 0;
    }

    /// Number of environments.
    pub fn n_envs(&self) -> usize {
        self.batch.n
    }

    /// Observation length of one env.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// Action length of one env (one desired speed per AV).
    pub fn act_dim(&self) -> usize {
        self.act_dim
    }

    /// Starts a new episode (the env's next seed) in every environment whose current episode
    /// has taken a step; an env that is already at the start of an episode keeps it, so
    /// `VecEnv::new(..)` followed by `reset()` starts from the episode-0 seeds. Returns `obs`.
    pub fn reset(&mut self) -> &[f32] {
        for e in 0..self.batch.n {
            if self.steps[e] > 0 {
                self.episode[e] += 1;
                self.reset_env(e);
            }
        }
        self.finished.clear();
        self.terminated.fill(false);
        self.truncated.fill(false);
        self.agents.collect(self.scenario.config(), &self.batch);
        &self.obs
    }

    /// Restarts every environment from episode 0 of a new `seed`, as `VecEnv::new(scenario,
    /// n_envs, seed)` would, without reallocating any buffer (so views of `obs()` and the other
    /// outputs stay valid). Returns `obs`.
    pub fn reset_with_seed(&mut self, seed: u64) -> &[f32] {
        self.seed = seed;
        self.episode.fill(0);
        for e in 0..self.batch.n {
            self.reset_env(e);
        }
        self.finished.clear();
        self.terminated.fill(false);
        self.truncated.fill(false);
        self.agents.collect(self.scenario.config(), &self.batch);
        &self.obs
    }

    /// Steps every env by one control step with `actions` `[n_envs * act_dim]` (fractions of
    /// V_max, one per fixed AV, `[[av]]`; NaN/inf rejected before anything moves, out of [0, 1]
    /// clamped). Envs that reach the time limit are truncated, their summary pushed to
    /// `finished`, their last observation written to `final_obs`, and they are reset: `obs`
    /// holds their next episode's first obs.
    ///
    /// With AV arrivals (`[inflow] av_share`), more than `[inflow] max_avs` arriving AVs on the
    /// road at once is [`ActionError::MaxAvsExceeded`]: before anything moves when a warm-up
    /// overflowed, else in the middle of the step (the envs before the failing one have
    /// stepped): call `reset_with_seed` after raising `max_avs`.
    pub fn step(&mut self, actions: &[f32]) -> Result<(), ActionError> {
        env::check_actions(actions, self.batch.n, self.act_dim)?;
        let cfg = self.scenario.config();
        if let Some(e) = (0..self.batch.n).find(|&e| self.batch.overflow[e].is_finite()) {
            let time = self.batch.overflow[e];
            return Err(ActionError::overflow(cfg, e, Overflow { time }));
        }
        self.finished.clear();
        let ad = self.act_dim;
        for e in 0..self.batch.n {
            let (_, done) = self.step_env(e, &actions[e * ad..(e + 1) * ad])?;
            if done {
                self.end_episode(e);
            }
        }
        self.agents.collect(self.scenario.config(), &self.batch);
        Ok(())
    }

    /// One control step of env `e` with the fixed AVs' `actions` (checked): its reward,
    /// metrics, episode sums, step count, road observation and truncation flag. Returns (the
    /// reward, whether the episode reached its time limit); the env is not reset.
    fn step_env(&mut self, e: usize, actions: &[f32]) -> Result<(f64, bool), ActionError> {
        let cfg = self.scenario.config();
        let od = self.obs_dim;
        let mut s = self.batch.env(cfg, e);
        let m = env::control_step(cfg, &mut s, &mut self.vehicles[e], actions, |_, _| {})
            .map_err(|o| ActionError::overflow(cfg, e, o))?;
        let reward = m.reward(&cfg.reward);
        self.rewards[e] = reward as f32;
        self.metrics[e] = m;
        self.acc[e].add(&m, reward);
        self.steps[e] += 1;
        self.terminated[e] = false;
        let obs = &mut self.obs[e * od..(e + 1) * od];
        observe(cfg, s.rho, s.av.ys(), s.av.speeds(), s.av.ids(), obs);
        let done = self.steps[e] >= cfg.episode_steps;
        self.truncated[e] = done;
        Ok((reward, done))
    }

    /// Env `e` reached its time limit: its last observation to `final_obs`, its summary to
    /// `finished`, and its next episode started.
    fn end_episode(&mut self, e: usize) {
        let cfg = self.scenario.config();
        let od = self.obs_dim;
        self.final_obs[e * od..(e + 1) * od].copy_from_slice(&self.obs[e * od..(e + 1) * od]);
        let trips = self.vehicles[e].trips();
        self.finished
            .push((e, self.acc[e].summary(&cfg.units, &trips)));
        self.episode[e] += 1;
        self.reset_env(e);
    }

    /// Length of one agent's observation row (`[control] observation = "agent"`; 0 with the
    /// road observation).
    pub fn agent_obs_dim(&self) -> usize {
        self.agents.obs_dim()
    }

    /// The most agents at once: n_envs x the scenario's AV capacity (fixed + `max_avs`).
    pub fn agent_capacity(&self) -> usize {
        self.batch.n * self.scenario.av_capacity()
    }

    /// The agents present (`[control] observation = "agent"`; empty with the road
    /// observation): one row per AV on the road, in env order then road order (upstream
    /// first), with its env, id and observation. After a step it lists the agents present
    /// after the auto-resets, new arrivals included.
    pub fn agents(&self) -> Agents<'_> {
        self.agents.agents()
    }

    /// Steps every env by one control step, each agent of the current [`VecEnv::agents`] view
    /// driving at its action (`actions[r]`: row r's desired speed, a fraction of V_max; NaN or
    /// infinite rejected before anything moves, out of [0, 1] clamped). AVs that are not
    /// agents keep their commands. Returns one row per row of that view: reward, terminated
    /// (the AV left the road), truncated (its env reached the time limit; the env then
    /// auto-resets as in [`VecEnv::step`], with `finished`, `final_obs` and the road outputs
    /// updated as there) and its observation after the step. Allocates nothing.
    ///
    /// Errors: [`ActionError::NotAgentMode`] with the road observation,
    /// [`ActionError::WrongAgentCount`], [`ActionError::NotFinite`] (naming the env and the
    /// AV id), [`ActionError::MaxAvsExceeded`] as in [`VecEnv::step`].
    pub fn step_agents(&mut self, actions: &[f32]) -> Result<&AgentStep, ActionError> {
        let cfg = self.scenario.config();
        if self.agents.obs_dim() == 0 {
            return Err(ActionError::NotAgentMode);
        }
        if let Some(e) = (0..self.batch.n).find(|&e| self.batch.overflow[e].is_finite()) {
            let time = self.batch.overflow[e];
            return Err(ActionError::overflow(cfg, e, Overflow { time }));
        }
        self.agents.apply(cfg, &mut self.batch, actions)?;
        self.agents.begin_step();
        self.finished.clear();
        for e in 0..self.batch.n {
            // The agents' commands are set: no fixed-AV action overrides them.
            let (reward, done) = self.step_env(e, &[])?;
            let cfg = self.scenario.config();
            self.agents
                .finish_env(cfg, &self.batch, e, reward as f32, done);
            if done {
                self.end_episode(e);
            }
        }
        self.agents.collect(self.scenario.config(), &self.batch);
        Ok(self.agents.last_step())
    }

    /// `[n_envs * obs_dim]` current observations.
    pub fn obs(&self) -> &[f32] {
        &self.obs
    }

    /// `[n_envs * obs_dim]`; row e is meaningful only where `terminated[e] || truncated[e]`.
    pub fn final_obs(&self) -> &[f32] {
        &self.final_obs
    }

    /// `[n_envs]` rewards of the last step.
    pub fn rewards(&self) -> &[f32] {
        &self.rewards
    }

    /// `[n_envs]` (always false).
    pub fn terminated(&self) -> &[bool] {
        &self.terminated
    }

    /// `[n_envs]` time-limit truncations of the last step.
    pub fn truncated(&self) -> &[bool] {
        &self.truncated
    }

    /// Episodes that ended in the last step: (env index, summary).
    pub fn finished(&self) -> &[(usize, EpisodeSummary)] {
        &self.finished
    }

    /// `[n_envs]` metrics of the last step.
    pub fn metrics(&self) -> &[StepMetrics] {
        &self.metrics
    }

    /// Cell densities of env `e`, physical units.
    pub fn density(&self, e: usize) -> &[f64] {
        let n = self.scenario.cells();
        &self.batch.rho[e * n..(e + 1) * n]
    }

    /// Positions of the AVs present in env `e`, in road order (upstream first; see
    /// [`crate::Simulation::av_positions`]).
    pub fn av_positions(&self, e: usize) -> &[f64] {
        self.batch.av_ys(e)
    }

    /// The id of each AV of [`VecEnv::av_positions`] (unique within the env's episode: the
    /// `[[av]]` AVs 0..n, the arriving ones from n on in the order they entered).
    pub fn av_ids(&self, e: usize) -> &[u64] {
        self.batch.av_ids(e)
    }

    /// The time each AV of [`VecEnv::av_positions`] entered the road (negative: during the
    /// warm-up).
    pub fn av_entry_times(&self, e: usize) -> &[f64] {
        self.batch.av_entries(e)
    }

    /// The vehicle labels of env `e` (`sim::vehicles`).
    pub fn vehicles(&self, e: usize) -> &Vehicles {
        &self.vehicles[e]
    }

    /// Control steps taken in env `e`'s current episode.
    pub fn episode_steps_taken(&self, e: usize) -> u32 {
        self.steps[e]
    }

    /// The scenario.
    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    /// Heap bytes held by this VecEnv's buffers (state and outputs).
    pub fn heap_bytes(&self) -> usize {
        use std::mem::size_of;
        self.batch.heap_bytes()
            + self
                .vehicles
                .iter()
                .map(Vehicles::heap_bytes)
                .sum::<usize>()
            + self.vehicles.capacity() * size_of::<Vehicles>()
            + (self.obs.capacity() + self.final_obs.capacity() + self.rewards.capacity())
                * size_of::<f32>()
            + self.terminated.capacity()
            + self.truncated.capacity()
            + self.finished.capacity() * size_of::<(usize, EpisodeSummary)>()
            + self.metrics.capacity() * size_of::<StepMetrics>()
            + self.acc.capacity() * size_of::<EpisodeAcc>()
            + self.steps.capacity() * size_of::<u32>()
            + self.episode.capacity() * size_of::<u64>()
            + self.agents.heap_bytes()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The reference outputs of SplitMix64 from state 0 (Vigna's splitmix64.c): the state
    /// advances by gamma and each output is the mix of the state.
    #[test]
    fn splitmix64_matches_the_reference_sequence() {
        assert_eq!(splitmix64(0), 0xE220_A839_7B1D_CDAF);
        assert_eq!(splitmix64(SPLITMIX64_GAMMA), 0x6E78_9E6A_A1B9_65F4);
        assert_eq!(
            splitmix64_mix(SPLITMIX64_GAMMA.wrapping_mul(3)),
            0x06C4_5D18_8009_454F
        );
    }
}
