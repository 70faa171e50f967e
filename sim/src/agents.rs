//! Environments with a variable number of agents (`[control] observation = "agent"`): every AV
//! present, fixed (`[[av]]`) or arriving (`[inflow] av_share`), is an agent that observes the
//! road in its own frame ([`observe_agent`]) and picks its own desired speed. [`Agents`] is the
//! view of the agents present (one row per agent: env, id, observation), [`AgentStep`] what
//! one `step_agents` returns per row of the view it acted on. [`AgentBuf`] holds both, sized
//! once by n_envs x the scenario's AV capacity, so stepping allocates nothing.
//!
//! # The agent's row (entries in [0, 1])
//! With w = `ahead` / `bins`, bin k ahead covers [y + k w, y + (k + 1) w) and bin k behind
//! [y - (k + 1) w', y - k w') (w' = `behind` / `bins`; bin 0 is next to the AV in both): its
//! value is the mean over the cells the bin overlaps (cells floor(a / dx) ..= ceil(b / dx) - 1,
//! at least one) of rho / rho_max, then of v / V_max (the model's speed field at the end of the
//! last control step). On a ring the window wraps; beyond an open road's ends it reads the
//! road's edge cell (cell 0 upstream, the last cell downstream). The row is
//! [rho ahead (bins), v ahead (bins), (rho behind (bins), v behind (bins) if behind > 0),
//! own speed / V_max, gap to the next AV ahead / ahead (clamped to [0, 1]; 1 when there is
//! none), position / L (wrapped on a ring)].
//!
//! # Rewards
//! `[control] reward = "global"`: every row of an env gets the env's step reward;
//! `"local"`: [`local_reward`], the same terms over the AV's window (docs/scenarios.md).
//!
//! # Which AVs are agents
//! The AVs present on the road, in road order: a fixed AV that passed the exit of an open road
//! stays in its slot (`crate::arrivals`, "Leaving") but is no longer an agent.

use crate::env::ActionError;
use crate::metrics::observation::AgentSpec;
use crate::metrics::reward::{AgentReward, Deviation};
use crate::scenario::config::Config;
use crate::state::Batch;

/// The mean of `field` over the cells that [a, b) overlaps (positions; wrapped on a ring, the
/// edge cell beyond an open road's ends).
#[inline]
fn bin_mean(cfg: &Config, field: &[f64], a: f64, b: f64) -> f64 {
    let n = cfg.cells as i64;
    let j0 = (a / cfg.dx).floor() as i64;
    let j1 = ((b / cfg.dx).ceil() as i64 - 1).max(j0);
    let mut sum = 0.0;
    for j in j0..=j1 {
        let k = if cfg.ring {
            j.rem_euclid(n)
        } else {
            j.clamp(0, n - 1)
        };
        sum += field[k as usize];
    }
    sum / (j1 - j0 + 1) as f64
}

/// Writes `bins` bins of rho / rho_max then `bins` of v over the window from `y` of length
/// `len` (downstream if `dir` = 1, upstream if -1; bin 0 next to the AV) into `out[..2 bins]`.
#[allow(clippy::too_many_arguments)]
fn window(
    cfg: &Config,
    rho: &[f64],
    vel: &[f64],
    y: f64,
    len: f64,
    dir: f64,
    bins: usize,
    out: &mut [f32],
) {
    let w = len / bins as f64;
    let inv_rm = 1.0 / cfg.fd.rho_max;
    for k in 0..bins {
        // The bin's ends: [y + k w, y + (k + 1) w) ahead, [y - (k + 1) w, y - k w) behind.
        let (p, q) = (y + dir * k as f64 * w, y + dir * (k + 1) as f64 * w);
        let (a, b) = if dir > 0.0 { (p, q) } else { (q, p) };
        out[k] = (bin_mean(cfg, rho, a, b) * inv_rm).clamp(0.0, 1.0) as f32;
        // `vel` is already the speed / V_max.
        out[bins + k] = bin_mean(cfg, vel, a, b).clamp(0.0, 1.0) as f32;
    }
}

/// One agent's row (module docs) for the AV at position `y` (unwrapped on a ring) with speed
/// `speed` (physical units), the next AV ahead at `next` (None: no AV ahead), on density
/// `rho` and speed field / V_max `vel`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn observe_agent(
    cfg: &Config,
    spec: &AgentSpec,
    rho: &[f64],
    vel: &[f64],
    y: f64,
    speed: f64,
    next: Option<f64>,
    out: &mut [f32],
) {
    let nb = spec.bins;
    window(cfg, rho, vel, y, spec.ahead, 1.0, nb, &mut out[..2 * nb]);
    let mut k = 2 * nb;
    if spec.behind > 0.0 {
        window(
            cfg,
            rho,
            vel,
            y,
            spec.behind,
            -1.0,
            nb,
            &mut out[k..k + 2 * nb],
        );
        k += 2 * nb;
    }
    // Own speed / V_max.
    out[k] = (speed / cfg.fd.v_max).clamp(0.0, 1.0) as f32;
    // Gap to the next AV ahead / ahead, 1 when there is none (or it is beyond the window).
    out[k + 1] = next.map_or(1.0, |yn| ((yn - y) / spec.ahead).clamp(0.0, 1.0)) as f32;
    // Position / L: wrapped on a ring, at most 1 on an open road.
    let l = cfg.length;
    let p = if cfg.ring { y.rem_euclid(l) / l } else { y / l };
    out[k + 2] = p.clamp(0.0, 1.0) as f32;
}

/// The local reward of the AV at `y` with actual speed `ego` (/ V_max) over the last step, on
/// density `rho` and speed field / V_max `vel` at the end of the step:
/// r = w1 Phi_W + w2 ego - w3 Dev_W - w_delay Delay_W over the cells J the window
/// [y - behind, y + ahead] overlaps (on an open road only the road's cells; on a ring wrapped,
/// at most once round). Phi_W = min_J (rho_j / rho_max) v_j; Dev_W = sum |v_{j+1} - v_j| over
/// consecutive cells of J (`deviation = "tv"`) or the density-weighted std of v over J
/// (`"std"`: sqrt(sum rho v^2 / sum rho - vbar^2), 0 without vehicles); Delay_W =
/// sum_J (rho_j / rho_max)(1 - v_j) / |J| (no queue). No fuel term (refused by validation).
pub(crate) fn local_reward(
    cfg: &Config,
    spec: &AgentSpec,
    rho: &[f64],
    vel: &[f64],
    y: f64,
    ego: f64,
) -> f64 {
    let n = cfg.cells as i64;
    let mut j0 = ((y - spec.behind) / cfg.dx).floor() as i64;
    let mut j1 = (((y + spec.ahead) / cfg.dx).ceil() as i64 - 1).max(j0);
    if cfg.ring {
        j1 = j1.min(j0 + n - 1);
    } else {
        j0 = j0.clamp(0, n - 1);
        j1 = j1.clamp(j0, n - 1);
    }
    let inv_rm = 1.0 / cfg.fd.rho_max;
    let (mut phi, mut tv, mut slow) = (f64::INFINITY, 0.0, 0.0);
    let (mut sum_r, mut sum_rv, mut sum_rv2) = (0.0, 0.0, 0.0);
    let mut prev = 0.0;
    for j in j0..=j1 {
        let k = j.rem_euclid(n) as usize;
        let (rn, v) = (rho[k] * inv_rm, vel[k]);
        // Flux f_j / (V_max rho_max), its minimum, and the sums of the weighted std.
        phi = phi.min(rn * v);
        sum_r += rn;
        sum_rv += rn * v;
        sum_rv2 += rn * v * v;
        slow += rn * (1.0 - v).max(0.0);
        if j > j0 {
            tv += (v - prev).abs();
        }
        prev = v;
    }
    let dev = match cfg.reward.deviation {
        Deviation::Tv => tv,
        Deviation::Std if sum_r > 1e-12 => {
            let m = sum_rv / sum_r;
            (sum_rv2 / sum_r - m * m).max(0.0).sqrt()
        }
        Deviation::Std => 0.0,
    };
    let delay = slow / (j1 - j0 + 1) as f64;
    let w = &cfg.reward.weights;
    w[0] * phi + w[1] * ego.clamp(0.0, 1.0) - w[2] * dev - cfg.reward.delay * delay
}

/// The agents present in one env of `batch`: the slots (in road order) of the AVs on the road
/// (exit time NaN), as an iterator of slot indices within the env.
fn agent_slots(batch: &Batch, e: usize) -> impl Iterator<Item = usize> + '_ {
    let r = batch.av_range(e);
    let base = r.start;
    r.filter(move |&i| batch.av_exit[i].is_nan())
        .map(move |i| i - base)
}

/// Writes the observation of the AV in slot `i` of env `e` (an agent) into `out`.
fn observe_slot(
    cfg: &Config,
    spec: &AgentSpec,
    batch: &Batch,
    e: usize,
    i: usize,
    out: &mut [f32],
) {
    let nc = cfg.cells;
    let rho = &batch.rho[e * nc..(e + 1) * nc];
    let vel = &batch.vel[e * nc..(e + 1) * nc];
    let ys = batch.av_ys(e);
    let r = batch.av_range(e);
    let y = ys[i];
    // The next AV ahead: slot i + 1 if it is on the road; on a ring the last AV's next is the
    // first, one lap on (positions are unwrapped and keep the AV order).
    let next = if i + 1 < ys.len() {
        batch.av_exit[r.start + i + 1].is_nan().then_some(ys[i + 1])
    } else if cfg.ring {
        Some(ys[0] + cfg.length)
    } else {
        None
    };
    observe_agent(cfg, spec, rho, vel, y, batch.av_speeds(e)[i], next, out);
}

/// Rows of the view: agent r is (env, id, slot within its env) with observation
/// `obs[r * obs_dim..]`; `start[e]..start[e + 1]` are env e's rows.
#[derive(Clone, Debug)]
struct Rows {
    n: usize,
    env: Vec<u32>,
    id: Vec<u64>,
    slot: Vec<u32>,
    obs: Vec<f32>,
    start: Vec<usize>,
}

impl Rows {
    fn new(cap: usize, n_envs: usize, obs_dim: usize) -> Rows {
        Rows {
            n: 0,
            env: vec![0; cap],
            id: vec![0; cap],
            slot: vec![0; cap],
            obs: vec![0.0; cap * obs_dim],
            start: vec![0; n_envs + 1],
        }
    }
}

/// The agents present, one row per agent in env order, then road order: env index, AV id
/// (unique within the env's episode) and observation (`obs_dim` entries in [0, 1]).
#[derive(Clone, Copy, Debug)]
pub struct Agents<'a> {
    obs_dim: usize,
    env: &'a [u32],
    id: &'a [u64],
    obs: &'a [f32],
}

impl<'a> Agents<'a> {
    /// A view over rows built elsewhere (a controller's test, a recorded episode): `envs` and
    /// `ids` of one length n, `obs` of n x `obs_dim`. Panics when the lengths disagree.
    pub fn new(obs_dim: usize, envs: &'a [u32], ids: &'a [u64], obs: &'a [f32]) -> Agents<'a> {
        assert!(
            envs.len() == ids.len() && obs.len() == ids.len() * obs_dim,
            "Agents::new: {} envs, {} ids and {} observation entries for obs_dim {obs_dim}",
            envs.len(),
            ids.len(),
            obs.len()
        );
        Agents {
            obs_dim,
            env: envs,
            id: ids,
            obs,
        }
    }

    /// Number of agents (rows).
    pub fn len(&self) -> usize {
        self.env.len()
    }
    /// No agent present.
    pub fn is_empty(&self) -> bool {
        self.env.is_empty()
    }
    /// Entries per row.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    /// `[len]` each row's env index.
    pub fn envs(&self) -> &'a [u32] {
        self.env
    }
    /// `[len]` each row's AV id.
    pub fn ids(&self) -> &'a [u64] {
        self.id
    }
    /// `[len * obs_dim]` the observations, row after row.
    pub fn obs(&self) -> &'a [f32] {
        self.obs
    }
    /// Row `r`'s observation.
    pub fn row(&self, r: usize) -> &'a [f32] {
        &self.obs[r * self.obs_dim..(r + 1) * self.obs_dim]
    }
}

/// What one `step_agents` returns, one row per row of the [`Agents`] view it acted on (the
/// same order, env and id).
#[derive(Clone, Debug)]
pub struct AgentStep {
    obs_dim: usize,
    rows: Rows,
    reward: Vec<f32>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
}

impl AgentStep {
    /// Number of rows (the agents the step acted on).
    pub fn len(&self) -> usize {
        self.rows.n
    }
    /// No row.
    pub fn is_empty(&self) -> bool {
        self.rows.n == 0
    }
    /// `[len]` each row's env index.
    pub fn envs(&self) -> &[u32] {
        &self.rows.env[..self.rows.n]
    }
    /// `[len]` each row's AV id.
    pub fn ids(&self) -> &[u64] {
        &self.rows.id[..self.rows.n]
    }
    /// `[len]` each row's reward (`[control] reward`: "global", the road's step reward;
    /// "local", the same terms over the AV's window).
    pub fn rewards(&self) -> &[f32] {
        &self.reward[..self.rows.n]
    }
    /// `[len]` true where the AV left the road during the step (it is no longer an agent; do
    /// not bootstrap its value).
    pub fn terminated(&self) -> &[bool] {
        &self.terminated[..self.rows.n]
    }
    /// `[len]` true where the row's episode reached its time limit in this step (bootstrap the
    /// value from `final_obs` unless `terminated` too).
    pub fn truncated(&self) -> &[bool] {
        &self.truncated[..self.rows.n]
    }
    /// `[len * obs_dim]` each row's observation after the step (before any auto-reset); for an
    /// AV that left the road, the observation it acted on.
    pub fn final_obs(&self) -> &[f32] {
        &self.rows.obs[..self.rows.n * self.obs_dim()]
    }
    /// Row `r`'s final observation.
    pub fn final_row(&self, r: usize) -> &[f32] {
        let d = self.obs_dim();
        &self.rows.obs[r * d..(r + 1) * d]
    }
    /// Entries per final observation row.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }
}

/// The agent buffers of an environment batch: the current view and the last step's rows,
/// allocated once (n_envs x AV capacity rows).
#[derive(Clone, Debug)]
pub(crate) struct AgentBuf {
    spec: Option<AgentSpec>,
    obs_dim: usize,
    view: Rows,
    step: AgentStep,
}

impl AgentBuf {
    /// Buffers for `n_envs` envs of `cfg` (empty without the agent observation).
    pub fn new(cfg: &Config, n_envs: usize) -> AgentBuf {
        let (cap, obs_dim) = match &cfg.agents {
            Some(spec) => (n_envs * cfg.av_capacity, spec.obs_dim()),
            None => (0, 0),
        };
        AgentBuf {
            spec: cfg.agents,
            obs_dim,
            view: Rows::new(cap, n_envs, obs_dim),
            step: AgentStep {
                obs_dim,
                rows: Rows::new(cap, 0, obs_dim),
                reward: vec![0.0; cap],
                terminated: vec![false; cap],
                truncated: vec![false; cap],
            },
        }
    }

    /// Entries per agent row (0 without the agent observation).
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// Heap bytes of the buffers.
    pub fn heap_bytes(&self) -> usize {
        let r = |r: &Rows| {
            r.env.capacity() * 4
                + r.id.capacity() * 8
                + r.slot.capacity() * 4
                + r.obs.capacity() * 4
                + r.start.capacity() * std::mem::size_of::<usize>()
        };
        r(&self.view)
            + r(&self.step.rows)
            + self.step.reward.capacity() * 4
            + 2 * self.step.terminated.capacity()
    }

    /// The current view.
    pub fn agents(&self) -> Agents<'_> {
        let v = &self.view;
        Agents {
            obs_dim: self.obs_dim,
            env: &v.env[..v.n],
            id: &v.id[..v.n],
            obs: &v.obs[..v.n * self.obs_dim],
        }
    }

    /// The last step's rows.
    pub fn last_step(&self) -> &AgentStep {
        &self.step
    }

    /// Rebuilds the view from the AVs present in every env of `batch`.
    pub fn collect(&mut self, cfg: &Config, batch: &Batch) {
        let Some(spec) = self.spec else { return };
        let d = self.obs_dim;
        let v = &mut self.view;
        v.n = 0;
        for e in 0..batch.n {
            v.start[e] = v.n;
            let ids = batch.av_ids(e);
            for i in agent_slots(batch, e) {
                let r = v.n;
                v.env[r] = e as u32;
                v.id[r] = ids[i];
                v.slot[r] = i as u32;
                observe_slot(cfg, &spec, batch, e, i, &mut v.obs[r * d..(r + 1) * d]);
                v.n += 1;
            }
        }
        v.start[batch.n] = v.n;
    }

    /// Checks `actions` (one per row of the view: the count, then finiteness) and sets each
    /// row's AV's desired speed to its action (a fraction of V_max clamped to [0, 1]) in
    /// `batch`. Changes nothing on an error.
    pub fn apply(
        &self,
        cfg: &Config,
        batch: &mut Batch,
        actions: &[f32],
    ) -> Result<(), ActionError> {
        if self.spec.is_none() {
            return Err(ActionError::NotAgentMode);
        }
        let v = &self.view;
        if actions.len() != v.n {
            return Err(ActionError::WrongAgentCount {
                expected: v.n,
                got: actions.len(),
            });
        }
        if let Some(r) = actions.iter().position(|a| !a.is_finite()) {
            return Err(ActionError::NotFinite {
                env: v.env[r] as usize,
                av: v.id[r] as usize,
                value: actions[r],
            });
        }
        for (r, &a) in actions.iter().enumerate() {
            let k = batch.av_range(v.env[r] as usize).start + v.slot[r] as usize;
            // Out-of-range actions are clamped to [0, 1] (documented convention).
            batch.av_v[k] = (a as f64).clamp(0.0, 1.0) * cfg.fd.v_max;
        }
        Ok(())
    }

    /// Starts the step's rows: a copy of the view (env, id, slot, observation).
    pub fn begin_step(&mut self) {
        let (v, s) = (&self.view, &mut self.step.rows);
        let n = v.n;
        s.n = n;
        s.env[..n].copy_from_slice(&v.env[..n]);
        s.id[..n].copy_from_slice(&v.id[..n]);
        s.slot[..n].copy_from_slice(&v.slot[..n]);
        s.obs[..n * self.obs_dim].copy_from_slice(&v.obs[..n * self.obs_dim]);
    }

    /// After env `e` stepped (before any reset): its rows' reward, `terminated` (the AV is no
    /// longer an agent), `truncated` and final observation (the observation now; for an AV
    /// that left, the one it acted on, already in place).
    pub fn finish_env(
        &mut self,
        cfg: &Config,
        batch: &Batch,
        e: usize,
        reward: f32,
        truncated: bool,
    ) {
        let Some(spec) = self.spec else { return };
        let d = self.obs_dim;
        let rows = self.view.start[e]..self.view.start[e + 1];
        let ids = batch.av_ids(e);
        let exit = &batch.av_exit[batch.av_range(e)];
        let nc = cfg.cells;
        let (rho, vel) = (
            &batch.rho[e * nc..(e + 1) * nc],
            &batch.vel[e * nc..(e + 1) * nc],
        );
        let local = spec.reward == AgentReward::Local;
        // The AVs keep their relative order; new ones enter behind (at slot 0): walk both
        // lists in road order.
        let mut k = 0;
        for r in rows {
            self.step.truncated[r] = truncated;
            let id = self.step.rows.id[r];
            let found = (k..ids.len()).find(|&j| ids[j] == id);
            let present = match found {
                Some(j) => {
                    k = j + 1;
                    exit[j].is_nan().then_some(j)
                }
                None => None,
            };
            self.step.terminated[r] = present.is_none();
            let out = &mut self.step.rows.obs[r * d..(r + 1) * d];
            self.step.reward[r] = match (local, present) {
                (false, _) => reward,
                // Its window around its position, its speed over the step.
                (true, Some(j)) => {
                    let ego = batch.av_speeds(e)[j] / cfg.fd.v_max;
                    local_reward(cfg, &spec, rho, vel, batch.av_ys(e)[j], ego) as f32
                }
                // An AV that left: the window at the exit, at the speed it last observed.
                (true, None) => {
                    let ego = out[d - 3] as f64;
                    local_reward(cfg, &spec, rho, vel, cfg.length, ego) as f32
                }
            };
            if let Some(j) = present {
                observe_slot(cfg, &spec, batch, e, j, out);
            }
        }
    }
}
