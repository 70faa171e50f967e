//! The RL environment: [`Simulation`] (raw PDE access), [`Env`] (one Gymnasium-like
//! environment) and the control step they share with [`crate::VecEnv`].
//!
//! Action convention: one desired speed per `[[av]]` AV (action i drives the AV with id i; AVs
//! that arrive with the traffic drive at `[inflow] av_speed`) as a fraction of V_max, held for
//! one control interval. NaN or infinite entries are rejected with [`ActionError::NotFinite`]
//! before anything moves; finite entries outside [0, 1] are clamped to [0, 1].
//!
//! Episodes end only by the time limit (`truncated = true, terminated = false`): the road has no
//! terminal state, and the value should be bootstrapped at a truncation.

use crate::agents::{AgentBuf, AgentStep, Agents};
use crate::arrivals::Overflow;
use crate::metrics::episode::{EpisodeAcc, EpisodeSummary};
use crate::metrics::measure::{self, Field, StepInputs};
use crate::metrics::observe::observe;
use crate::metrics::step::StepMetrics;
use crate::scenario::config::Config;
use crate::scenario::validated::Scenario;
use crate::solver;
use crate::state::{Batch, EnvMut};
use crate::vehicles::curve::State;
use crate::vehicles::labels::Vehicles;

/// An action that cannot be applied.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ActionError {
    /// The action slice has the wrong length.
    #[error("expected {expected} action values (n_envs * act_dim), got {got}")]
    WrongLength {
        /// n_envs * act_dim.
        expected: usize,
        /// What was passed.
        got: usize,
    },
    /// A NaN or infinite desired speed.
    #[error(
        "env {env}, AV {av}: desired speed {value} is not finite (expected a fraction of V_max in [0, 1])"
    )]
    NotFinite {
        /// Environment index.
        env: usize,
        /// AV index (`step`: the fixed AV's index, its id; `step_agents`: the agent's AV id).
        av: usize,
        /// The value.
        value: f32,
    },
    /// `step_agents` with an action count other than the rows of `agents()`.
    #[error(
        "expected {expected} agent actions (one per row of agents(), the agents present before \
         the step), got {got}"
    )]
    WrongAgentCount {
        /// Rows of the agents view.
        expected: usize,
        /// What was passed.
        got: usize,
    },
    /// `step_agents` on a scenario with the road observation.
    #[error(
        "step_agents needs control.observation = \"agent\" in the scenario (this one observes \
         the road: use step)"
    )]
    NotAgentMode,
    /// `Env::step` after the episode's time limit; call `reset` first.
    #[error("the episode has ended (time limit); call reset before stepping again")]
    EpisodeOver,
    /// More AVs arrived (`[inflow] av_share`) than `[inflow] max_avs` arriving AVs may be on the
    /// road at once. The step stopped where the AV found no slot: reset the environment (a
    /// `VecEnv`: `reset_with_seed`) after raising `max_avs` in the scenario.
    #[error(
        "env {env}: inflow.max_avs = {max_avs} exceeded at t = {time}: an AV arrived while \
         {max_avs} arriving AVs were on the road; raise inflow.max_avs (docs/scenarios.md, \
         [inflow]) and reset"
    )]
    MaxAvsExceeded {
        /// Environment index.
        env: usize,
        /// The scenario's `[inflow] max_avs`.
        max_avs: usize,
        /// The episode time at which the AV arrived (negative: during the warm-up).
        time: f64,
    },
}

impl ActionError {
    /// The error of an arrival overflow in env `env` of `cfg`.
    pub(crate) fn overflow(cfg: &Config, env: usize, o: Overflow) -> ActionError {
        ActionError::MaxAvsExceeded {
            env,
            max_avs: cfg.arrivals.map_or(0, |a| a.max_avs),
            time: o.time,
        }
    }
}

/// Checks a joint action buffer `[n_envs * act_dim]`.
pub(crate) fn check_actions(
    actions: &[f32],
    n_envs: usize,
    act_dim: usize,
) -> Result<(), ActionError> {
    if actions.len() != n_envs * act_dim {
        return Err(ActionError::WrongLength {
            expected: n_envs * act_dim,
            got: actions.len(),
        });
    }
    if let Some(k) = actions.iter().position(|a| !a.is_finite()) {
        return Err(ActionError::NotFinite {
            env: k / act_dim.max(1),
            av: k % act_dim.max(1),
            value: actions[k],
        });
    }
    Ok(())
}

/// Runs one control step of one environment (actions already checked): sets the fixed AVs'
/// desired speeds (action i drives the AV with id i; the arriving AVs keep their commands),
/// runs the PDE substeps (calling `hook` after each; the vehicle labels `veh` sample their
/// positions and count arrivals and exits after each) and returns the step's metrics. Fails,
/// before anything moves, when the warm-up overflowed `max_avs`, and where a substep does.
///
/// The vehicle count N = on-road mass + entrance queue is linear in time within each PDE step
/// (the face fluxes are constant over it), so its mean over the control step (the travel-time
/// rate) is accumulated exactly by the trapezoid rule from the boundary counters, without a pass
/// over the cells per substep.
pub(crate) fn control_step(
    cfg: &Config,
    s: &mut EnvMut<'_>,
    veh: &mut Vehicles,
    actions: &[f32],
    mut hook: impl FnMut(&Config, &EnvMut<'_>),
) -> Result<StepMetrics, Overflow> {
    if s.av.overflow.is_finite() {
        return Err(Overflow {
            time: *s.av.overflow,
        });
    }
    let v_max = cfg.fd.v_max;
    for (i, &a) in actions.iter().enumerate() {
        if let Some(k) = s.av.slot_of(i as u64) {
            // Out-of-range actions are clamped to [0, 1] (documented convention).
            s.av.live().v[k] = (a as f64).clamp(0.0, 1.0) * v_max;
        }
    }
    {
        let av = s.av.live();
        av.y0.copy_from_slice(av.y);
    }
    let t_start = *s.t;
    let (in0, out0) = (*s.mass_in, *s.mass_out);
    let m0 = solver::mass(cfg, s.rho);
    let count = |s: &EnvMut<'_>| m0 + (*s.mass_in - in0) - (*s.mass_out - out0) + *s.queue;
    let mut n_prev = count(s);
    let mut vehicle_time = 0.0;
    veh.begin_step(cfg, &State::of(s));
    for i in 1..=cfg.substeps {
        solver::substep(cfg, s)?;
        let n_now = count(s);
        vehicle_time += 0.5 * cfg.dt * (n_prev + n_now);
        n_prev = n_now;
        veh.after_substep_in(cfg, &State::of(s), i);
        hook(cfg, s);
    }
    let per_vehicle = veh.end_step(cfg, &State::of(s));
    let cdt = cfg.control_dt;
    let ego = av_speeds_over_step(cfg, s, t_start);
    let veh_unit = cfg.fd.rho_max * cfg.length;
    let inputs = StepInputs {
        ego,
        throughput: (*s.mass_out - out0) / cdt / (v_max * cfg.fd.rho_max),
        vehicle_count: vehicle_time / cdt / veh_unit,
        queue: *s.queue / veh_unit,
        vehicles: per_vehicle,
    };
    solver::speed_field(cfg, s.rho, s.cap, s.y, s.vel_new);
    let field = Field {
        rho: s.rho,
        inv_rho_max: 1.0 / cfg.fd.rho_max,
        v: s.vel_new,
        v_prev: s.vel,
    };
    let m = measure::measure(cfg, &field, &inputs);
    s.vel.copy_from_slice(s.vel_new);
    Ok(m)
}

/// Each AV's actual speed over the control step that started at `t_start` (also what the
/// observation reports): (y - y0) / control interval, or over the time since it entered for
/// an AV that entered during the step. Returns the mean over the fixed AVs, / V_max (the ego
/// speed of the reward), None without fixed AVs.
fn av_speeds_over_step(cfg: &Config, s: &mut EnvMut<'_>, t_start: f64) -> Option<f64> {
    let cdt = cfg.control_dt;
    let v_max = cfg.fd.v_max;
    let nf = s.av.n_fixed();
    let t_end = *s.t;
    let av = s.av.live();
    let mut ego = 0.0;
    for i in 0..av.y.len() {
        let v = if av.entry[i] > t_start {
            let span = t_end - av.entry[i];
            if span > 0.0 {
                (av.y[i] - av.y0[i]) / span
            } else {
                av.speed[i]
            }
        } else {
            (av.y[i] - av.y0[i]) / cdt
        };
        av.speed[i] = v;
        if (av.id[i] as usize) < nf {
            ego += v / v_max;
        }
    }
    if nf > 0 { Some(ego / nf as f64) } else { None }
}

/// One environment's raw PDE-ODE state, for tests, benchmarks and tools: step the scheme one
/// PDE time step at a time and read the fields.
#[derive(Clone, Debug)]
pub struct Simulation {
    scenario: Scenario,
    batch: Batch,
}

impl Simulation {
    /// A simulation of `scenario` with the initial data drawn from `seed`.
    pub fn new(scenario: &Scenario, seed: u64) -> Simulation {
        let mut sim = Simulation {
            scenario: scenario.clone(),
            batch: Batch::new(scenario.config(), 1),
        };
        sim.reset(seed);
        sim
    }

    /// Draws new initial data from `seed`.
    pub fn reset(&mut self, seed: u64) {
        let cfg = self.scenario.config();
        solver::reset(cfg, &mut self.batch.env(cfg, 0), seed);
    }

    /// Sets each `[[av]]` AV's desired speed (entry i: the AV with id i), as a fraction of V_max
    /// (clamped to [0, 1]; non-finite values are rejected). AVs that arrive with the traffic keep
    /// `[inflow] av_speed`.
    pub fn set_desired_speeds(&mut self, fractions: &[f64]) -> Result<(), ActionError> {
        let n = self.scenario.n_avs();
        if fractions.len() != n {
            return Err(ActionError::WrongLength {
                expected: n,
                got: fractions.len(),
            });
        }
        for (i, &f) in fractions.iter().enumerate() {
            if !f.is_finite() {
                return Err(ActionError::NotFinite {
                    env: 0,
                    av: i,
                    value: f as f32,
                });
            }
            let cfg = self.scenario.config();
            let mut s = self.batch.env(cfg, 0);
            if let Some(k) = s.av.slot_of(i as u64) {
                s.av.live().v[k] = f.clamp(0.0, 1.0) * self.scenario.v_max();
            }
        }
        Ok(())
    }

    /// Advances one PDE time step `dt` ([`Simulation::try_substep`]).
    ///
    /// # Panics
    /// When more than `[inflow] max_avs` arriving AVs would be on the road at once (with the
    /// message of [`ActionError::MaxAvsExceeded`]); `try_substep` returns that error instead.
    pub fn substep(&mut self) {
        if let Err(e) = self.try_substep() {
            panic!("{e}");
        }
    }

    /// Advances one PDE time step `dt`; on an open road the AVs that passed the exit leave and
    /// the arriving AVs enter (`[inflow] av_share`). Fails, the step done but the AV that found
    /// no slot not inserted, when more than `[inflow] max_avs` arriving AVs would be on the
    /// road at once, or when the warm-up did (before anything moves): reset then.
    pub fn try_substep(&mut self) -> Result<(), ActionError> {
        let cfg = self.scenario.config();
        let mut s = self.batch.env(cfg, 0);
        if s.av.overflow.is_finite() {
            let time = *s.av.overflow;
            return Err(ActionError::overflow(cfg, 0, Overflow { time }));
        }
        solver::substep(cfg, &mut s).map_err(|o| ActionError::overflow(cfg, 0, o))
    }

    /// Cell averages of the density, physical units.
    pub fn density(&self) -> &[f64] {
        &self.batch.rho
    }

    /// y = rho w of each cell (ARZ; empty for LWR), physical units.
    pub fn y(&self) -> &[f64] {
        &self.batch.y
    }

    /// The speed field (cell speeds, physical units) of the model (see [`Env::speeds`]).
    pub fn speeds(&self) -> Vec<f64> {
        let cfg = self.scenario.config();
        let mut v = vec![0.0; cfg.cells];
        solver::speed_field(cfg, &self.batch.rho, &self.batch.cap, &self.batch.y, &mut v);
        v.iter().map(|s| s * cfg.fd.v_max).collect()
    }

    /// Sum of y_j dx (ARZ; 0 for LWR): conserved without relaxation.
    pub fn y_total(&self) -> f64 {
        self.batch.y.iter().sum::<f64>() * self.scenario.config().dx
    }

    /// Positions of the AVs present, in road order (upstream first; on a ring: unwrapped, i.e.
    /// they keep growing past L). Without AV arrivals these are the `[[av]]` AVs in their
    /// order; with arrivals, AVs enter at index 0 and leave, and [`Simulation::av_ids`] says
    /// which AV each entry is.
    pub fn av_positions(&self) -> &[f64] {
        self.batch.av_ys(0)
    }

    /// The id of each AV of [`Simulation::av_positions`], unique within the episode: the
    /// `[[av]]` AVs 0..n, the arriving ones n, n + 1, ... in the order they entered.
    pub fn av_ids(&self) -> &[u64] {
        self.batch.av_ids(0)
    }

    /// The time each AV of [`Simulation::av_positions`] entered the road (0 for the `[[av]]`
    /// AVs; negative for one that entered during the warm-up).
    pub fn av_entry_times(&self) -> &[f64] {
        self.batch.av_entries(0)
    }

    /// AV speeds over the last PDE step, physical units.
    pub fn av_speeds(&self) -> &[f64] {
        self.batch.av_speeds(0)
    }

    /// With AV arrivals (`[inflow] av_share`): (vehicles admitted, AVs among them) since the
    /// reset, the warm-up included: labels that crossed the entrance face, counted in queue
    /// order (`sim::arrivals`). (0, 0) without arrivals.
    pub fn admissions(&self) -> (u64, u64) {
        let cfg = self.scenario.config();
        if cfg.arrivals.is_none() {
            return (0, 0);
        }
        let b = &self.batch;
        (b.arr_next[0], b.av_next_id[0] - cfg.avs.len() as u64)
    }

    /// The mass ahead of each AV inside its cell (between the AV and the nearer of the cell's
    /// downstream face and the next AV in the cell), density x length units: the scheme cuts
    /// the AV's cell at the AV and keeps this split as state, so that N at the AV is N at that
    /// face plus this mass.
    pub fn av_ahead(&self) -> &[f64] {
        self.batch.av_aheads(0)
    }

    /// The observation of the current state (as [`Env`] writes it, `[obs_dim]`, entries in
    /// [0, 1]), with each AV's speed over the last PDE step (an `Env` reports its speed over the
    /// last control step): for driving a controller one PDE step at a time.
    pub fn observation(&self) -> Vec<f32> {
        let cfg = self.scenario.config();
        let mut out = vec![0.0; self.scenario.obs_dim()];
        let b = &self.batch;
        observe(
            cfg,
            &b.rho,
            b.av_ys(0),
            b.av_speeds(0),
            b.av_ids(0),
            &mut out,
        );
        out
    }

    /// Simulated time.
    pub fn time(&self) -> f64 {
        self.batch.t[0]
    }

    /// Total mass sum rho_j dx.
    pub fn mass(&self) -> f64 {
        solver::mass(self.scenario.config(), &self.batch.rho)
    }

    /// Cumulative mass that entered through the upstream face since the reset.
    pub fn mass_in(&self) -> f64 {
        self.batch.mass_in[0]
    }

    /// Cumulative mass that left through the downstream face (ring: crossed x = L) since the reset.
    pub fn mass_out(&self) -> f64 {
        self.batch.mass_out[0]
    }

    /// Vehicles waiting in the entrance queue (density x length units; 0 without `[inflow]`).
    pub fn queue(&self) -> f64 {
        self.batch.queue[0]
    }

    /// Cumulative upstream demand since the reset: what arrived at x = 0, whether it entered the
    /// road or joined the queue (without `[inflow]`: what entered; 0 on a ring).
    pub fn mass_demand(&self) -> f64 {
        self.batch.mass_demand[0]
    }

    /// The scenario.
    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    /// The state the vehicle labels read ([`Vehicles::on_simulation`]).
    #[inline]
    pub(crate) fn label_state(&self) -> State<'_> {
        let b = &self.batch;
        State {
            rho: &b.rho,
            av_y: b.av_ys(0),
            av_ahead: b.av_aheads(0),
            av_id: b.av_ids(0),
            label_base: b.arr_base[0],
            mass_in: b.mass_in[0],
            mass_out: b.mass_out[0],
            queue: b.queue[0],
            t: b.t[0],
        }
    }
}

/// What one [`Env::step`] returns.
#[derive(Clone, Debug, PartialEq)]
pub struct StepOutcome {
    /// The observation after the step, `[obs_dim]`, entries in [0, 1].
    pub obs: Vec<f32>,
    /// r = w1 Phi + w2 V_ego - w3 TV(v).
    pub reward: f64,
    /// Always false: the road has no terminal state.
    pub terminated: bool,
    /// True on the step that reaches the time limit.
    pub truncated: bool,
    /// The step's metrics.
    pub metrics: StepMetrics,
}

/// One environment, Gymnasium-like: `reset(seed)`, then `step(actions)` until `truncated`.
#[derive(Clone, Debug)]
pub struct Env {
    scenario: Scenario,
    batch: Batch,
    vehicles: Vehicles,
    obs: Vec<f32>,
    acc: EpisodeAcc,
    steps: u32,
    /// The agents view and the last `step_agents` rows (`[control] observation = "agent"`).
    agents: AgentBuf,
}

impl Env {
    /// An environment of `scenario`, reset with seed 0.
    pub fn new(scenario: &Scenario) -> Env {
        let mut env = Env {
            scenario: scenario.clone(),
            batch: Batch::new(scenario.config(), 1),
            vehicles: Vehicles::new(scenario.config()),
            obs: vec![0.0; scenario.obs_dim()],
            acc: EpisodeAcc::default(),
            steps: 0,
            agents: AgentBuf::new(scenario.config(), 1),
        };
        env.reset(0);
        env
    }

    /// Starts an episode whose initial data are drawn from `seed`; returns the first observation.
    pub fn reset(&mut self, seed: u64) -> &[f32] {
        let cfg = self.scenario.config();
        let s = &mut self.batch.env(cfg, 0);
        solver::reset(cfg, s, seed);
        self.vehicles.reset(cfg, &State::of(s));
        self.acc = EpisodeAcc::starting(*s.queue / (cfg.fd.rho_max * cfg.length));
        self.steps = 0;
        let b = &self.batch;
        observe(
            cfg,
            &b.rho,
            b.av_ys(0),
            b.av_speeds(0),
            b.av_ids(0),
            &mut self.obs,
        );
        self.agents.collect(cfg, &self.batch);
        &self.obs
    }

    /// Applies one joint action (one desired speed per AV, fraction of V_max) for one control step.
    pub fn step(&mut self, actions: &[f32]) -> Result<StepOutcome, ActionError> {
        self.step_with(actions, |_, _| {})
    }

    /// [`Env::step`] with a hook called after every PDE substep (used by [`crate::run_episode`]).
    pub(crate) fn step_with(
        &mut self,
        actions: &[f32],
        hook: impl FnMut(&Config, &EnvMut<'_>),
    ) -> Result<StepOutcome, ActionError> {
        let cfg = self.scenario.config();
        if self.steps >= cfg.episode_steps {
            return Err(ActionError::EpisodeOver);
        }
        check_actions(actions, 1, cfg.avs.len())?;
        let (m, reward) = self.advance(actions, hook)?;
        self.agents.collect(self.scenario.config(), &self.batch);
        Ok(StepOutcome {
            obs: self.obs.clone(),
            reward,
            terminated: false,
            truncated: self.steps >= self.scenario.config().episode_steps,
            metrics: m,
        })
    }

    /// One control step with the fixed AVs' `actions` (checked): the episode sums, the step
    /// count and the road observation. Returns the step's metrics and reward.
    fn advance(
        &mut self,
        actions: &[f32],
        hook: impl FnMut(&Config, &EnvMut<'_>),
    ) -> Result<(StepMetrics, f64), ActionError> {
        let cfg = self.scenario.config();
        let m = control_step(
            cfg,
            &mut self.batch.env(cfg, 0),
            &mut self.vehicles,
            actions,
            hook,
        )
        .map_err(|o| ActionError::overflow(cfg, 0, o))?;
        let reward = m.reward(&cfg.reward);
        self.acc.add(&m, reward);
        self.steps += 1;
        let b = &self.batch;
        observe(
            cfg,
            &b.rho,
            b.av_ys(0),
            b.av_speeds(0),
            b.av_ids(0),
            &mut self.obs,
        );
        Ok((m, reward))
    }

    /// Length of one agent's observation row (`[control] observation = "agent"`; 0 with the
    /// road observation).
    pub fn agent_obs_dim(&self) -> usize {
        self.agents.obs_dim()
    }

    /// The most agents at once: the scenario's AV capacity (fixed + `max_avs`).
    pub fn agent_capacity(&self) -> usize {
        self.scenario.av_capacity()
    }

    /// The agents present (`[control] observation = "agent"`; empty with the road
    /// observation): one row per AV on the road, in road order, with env 0, its id and its
    /// observation (see [`crate::VecEnv::agents`]).
    pub fn agents(&self) -> Agents<'_> {
        self.agents.agents()
    }

    /// One control step with each agent of the current [`Env::agents`] view driving at its
    /// action (a fraction of V_max, clamped to [0, 1]); returns one row per row of that view
    /// (reward, terminated: the AV left the road, truncated: the time limit, final
    /// observation). No auto-reset: after the time limit [`Env::agents`] lists the agents
    /// still present and a further step is [`ActionError::EpisodeOver`]. Errors as
    /// [`crate::VecEnv::step_agents`].
    pub fn step_agents(&mut self, actions: &[f32]) -> Result<&AgentStep, ActionError> {
        self.step_agents_with(actions, |_, _| {})
    }

    /// [`Env::step_agents`] with a hook called after every PDE substep (used by
    /// [`crate::run_agent_episode`]).
    pub(crate) fn step_agents_with(
        &mut self,
        actions: &[f32],
        hook: impl FnMut(&Config, &EnvMut<'_>),
    ) -> Result<&AgentStep, ActionError> {
        let cfg = self.scenario.config();
        if self.agents.obs_dim() == 0 {
            return Err(ActionError::NotAgentMode);
        }
        if self.steps >= cfg.episode_steps {
            return Err(ActionError::EpisodeOver);
        }
        if self.batch.overflow[0].is_finite() {
            let time = self.batch.overflow[0];
            return Err(ActionError::overflow(cfg, 0, Overflow { time }));
        }
        self.agents.apply(cfg, &mut self.batch, actions)?;
        self.agents.begin_step();
        // The agents' commands are set: no fixed-AV action overrides them.
        let (_, reward) = self.advance(&[], hook)?;
        let cfg = self.scenario.config();
        let truncated = self.steps >= cfg.episode_steps;
        self.agents
            .finish_env(cfg, &self.batch, 0, reward as f32, truncated);
        self.agents.collect(cfg, &self.batch);
        Ok(self.agents.last_step())
    }

    /// The current observation.
    pub fn obs(&self) -> &[f32] {
        &self.obs
    }

    /// The summary of the episode so far.
    pub fn summary(&self) -> EpisodeSummary {
        self.acc
            .summary(&self.scenario.config().units, &self.vehicles.trips())
    }

    /// The vehicle labels (`sim::vehicles`): positions, speeds and accelerations at the end of
    /// the last control step, and the episode's travel times.
    pub fn vehicles(&self) -> &Vehicles {
        &self.vehicles
    }

    /// The state the vehicle labels are read from, for [`crate::run_episode`].
    pub(crate) fn label_state(&mut self) -> EnvMut<'_> {
        let cfg = self.scenario.config();
        self.batch.env(cfg, 0)
    }

    /// Cell averages of the density, physical units.
    pub fn density(&self) -> &[f64] {
        &self.batch.rho
    }

    /// Positions of the AVs present, in road order (unwrapped on a ring; see
    /// [`Simulation::av_positions`]: with AV arrivals they enter at index 0 and leave).
    pub fn av_positions(&self) -> &[f64] {
        self.batch.av_ys(0)
    }

    /// The id of each AV of [`Env::av_positions`] ([`Simulation::av_ids`]).
    pub fn av_ids(&self) -> &[u64] {
        self.batch.av_ids(0)
    }

    /// The time each AV of [`Env::av_positions`] entered the road (0 for the `[[av]]` AVs,
    /// negative during the warm-up).
    pub fn av_entry_times(&self) -> &[f64] {
        self.batch.av_entries(0)
    }

    /// Vehicles waiting in the entrance queue (density x length units; 0 without `[inflow]`).
    pub fn queue(&self) -> f64 {
        self.batch.queue[0]
    }

    /// The speed field (cell speeds, physical units): Greenshields for LWR, y / rho - p(rho) for
    /// ARZ (V_max on an empty cell).
    pub fn speeds(&self) -> Vec<f64> {
        let cfg = self.scenario.config();
        let mut v = vec![0.0; cfg.cells];
        let (rho, cap, y) = self.fields();
        solver::speed_field(cfg, rho, cap, y, &mut v);
        v.iter().map(|s| s * cfg.fd.v_max).collect()
    }

    /// (density, capacity factors (empty without zones), y (empty for LWR)) of the state.
    pub(crate) fn fields(&self) -> (&[f64], &[f64], &[f64]) {
        (&self.batch.rho, &self.batch.cap, &self.batch.y)
    }

    /// AV speeds (over the last control step after a step), physical units.
    pub fn av_speeds(&self) -> &[f64] {
        self.batch.av_speeds(0)
    }

    /// Simulated time.
    pub fn time(&self) -> f64 {
        self.batch.t[0]
    }

    /// Control steps taken in this episode.
    pub fn steps(&self) -> u32 {
        self.steps
    }

    /// The scenario.
    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    /// Observation length.
    pub fn obs_dim(&self) -> usize {
        self.scenario.obs_dim()
    }

    /// Action length (one per AV).
    pub fn act_dim(&self) -> usize {
        self.scenario.act_dim()
    }
}

/// Driving the vehicle labels of a raw [`Simulation`] by hand.
impl Vehicles {
    /// Labels for a raw [`Simulation`] stepped by hand, started on its current state as an
    /// episode's reset would. Drive them like [`crate::Env`] does: per control step,
    /// [`Vehicles::begin_control_step`], then after each of the scenario's
    /// [`crate::Scenario::substeps`] calls of [`Simulation::substep`]
    /// [`Vehicles::after_substep`] with its 1-based index, then [`Vehicles::end_control_step`].
    pub fn on_simulation(sim: &Simulation) -> Vehicles {
        let cfg = sim.scenario().config();
        let mut v = Vehicles::new(cfg);
        v.reset(cfg, &sim.label_state());
        v
    }

    /// Before the first PDE step of a control step of `sim`.
    pub fn begin_control_step(&mut self, sim: &Simulation) {
        self.begin_step(sim.scenario().config(), &sim.label_state());
    }

    /// After PDE step `substep` (1-based) of a control step of `sim`.
    pub fn after_substep(&mut self, sim: &Simulation, substep: usize) {
        self.after_substep_in(sim.scenario().config(), &sim.label_state(), substep);
    }

    /// After the last PDE step of a control step of `sim`: every label's speed and
    /// acceleration; returns the standard deviation of speed across vehicles, / V_max (the
    /// step's `speed_std`).
    pub fn end_control_step(&mut self, sim: &Simulation) -> f64 {
        self.end_step(sim.scenario().config(), &sim.label_state())
            .speed_std
    }
}
