//! [`Scenario`]: a validated scenario, the raw file it was read from (for round trips) and its
//! runtime configuration, with the variants a caller derives from it and what it tells about
//! itself.

use std::sync::Arc;

use crate::arz::params::ArzParams;
use crate::metrics::observation::ObsFrame;
use crate::metrics::reward::RewardSpec;
use crate::metrics::units::Physical;
use crate::scenario::config::{Config, Model};
use crate::scenario::error::ConfigError;
use crate::scenario::schema::{ModelKind, RawControl, RawScenario};
use crate::scenario::validate::validate;

/// The window `(ahead, behind, bins)` an AV reads on a road-observed scenario where AVs arrive
/// with the traffic ([`Scenario::for_control`]): 1 length unit ahead, 0.5 behind, 10 bins per
/// window, the window of `highway-waves-agents` (a car's sensors and a connected vehicle's
/// short-range view of the platoons around it).
pub const AGENT_WINDOW: (f64, f64, usize) = (1.0, 0.5, 10);

/// A validated scenario (cheap to clone: the configuration is shared).
#[derive(Clone, Debug, PartialEq)]
pub struct Scenario {
    raw: RawScenario,
    origin: String,
    cfg: Arc<Config>,
}

impl Scenario {
    pub(super) fn from_raw(raw: RawScenario, origin: &str) -> Result<Scenario, ConfigError> {
        let cfg = validate(&raw, origin)?;
        Ok(Scenario {
            raw,
            origin: origin.to_string(),
            cfg: Arc::new(cfg),
        })
    }

    /// Serializes the scenario; [`Scenario::from_toml_str`] reads it back to an equal scenario.
    pub fn to_toml_string(&self) -> String {
        toml::to_string(&self.raw).unwrap_or_else(|e| format!("# cannot serialize scenario: {e}\n"))
    }

    /// The scenario's name.
    pub fn name(&self) -> &str {
        &self.cfg.name
    }

    /// Where it was read from (a path or `scenarios/<name>.toml (built-in)`).
    pub fn origin(&self) -> &str {
        &self.origin
    }

    /// Number of fixed AVs (`[[av]]`, the ones the action drives; AVs that arrive with the
    /// traffic are not counted: [`Scenario::av_share`]).
    pub fn n_avs(&self) -> usize {
        self.cfg.avs.len()
    }

    /// The same road, initial data and time settings, without any AV (the `--no-av` case):
    /// no `[[av]]` and no AV arrivals (`[inflow] av_share` removed).
    pub fn without_avs(&self) -> Scenario {
        let mut raw = self.raw.clone();
        raw.av.clear();
        if let Some(p) = raw.inflow.as_mut() {
            p.av_share = None;
        }
        self.rebuilt(raw)
    }

    /// The same scenario with AV arrivals at share `p` (`[inflow] av_share`; 0: none), the
    /// other arrival keys kept; an invalid share (or no `[inflow]`) keeps the scenario.
    pub fn with_av_share(&self, p: f64) -> Scenario {
        let mut raw = self.raw.clone();
        match raw.inflow.as_mut() {
            Some(inflow) => inflow.av_share = Some(p),
            None => return self.clone(),
        }
        self.rebuilt(raw)
    }

    /// `[inflow] av_share`: the share p of the admitted vehicles that are AVs (0: no arrivals).
    pub fn av_share(&self) -> f64 {
        self.cfg.arrivals.map_or(0.0, |a| a.share)
    }

    /// `[inflow] av_mode` (the default, random, without arrivals).
    pub fn av_mode(&self) -> crate::AvMode {
        self.cfg.arrivals.map_or_else(Default::default, |a| a.mode)
    }

    /// `[inflow] av_alpha`: the arriving AVs' lane fraction (None without arrivals).
    pub fn arrival_alpha(&self) -> Option<f64> {
        self.cfg.arrivals.map(|a| a.alpha)
    }

    /// `[inflow] av_speed` as a fraction of V_max: the arriving AVs' constant command (None
    /// without arrivals).
    pub fn arrival_speed(&self) -> Option<f64> {
        self.cfg.arrivals.map(|a| a.speed / self.cfg.fd.v_max)
    }

    /// `[inflow] max_avs`, validated (its default filled in): the most arriving AVs on the road
    /// at once (0 without arrivals).
    pub fn max_avs(&self) -> usize {
        self.cfg.arrivals.map_or(0, |a| a.max_avs)
    }

    /// AV slots per environment: the `[[av]]` AVs plus `max_avs` (the most AVs present at once).
    pub fn av_capacity(&self) -> usize {
        self.cfg.av_capacity
    }

    /// The same scenario observed per AV (`[control] observation = "agent"`), as the per-AV
    /// baselines drive every AV present: a scenario that already observes agents is kept; the
    /// road observation becomes the agent one with `ahead`, `behind` and `bins` (the road's
    /// length bounds the windows) and the global reward. Everything else (road, demand,
    /// arrivals, reward terms) is kept, so the per-episode metrics are those of the scenario.
    pub fn with_agent_observation(&self, ahead: f64, behind: f64, bins: usize) -> Scenario {
        if self.cfg.agents.is_some() {
            return self.clone();
        }
        let mut raw = self.raw.clone();
        let ctl = raw.control.get_or_insert_with(RawControl::default);
        let length = self.cfg.length;
        ctl.observation = Some(crate::ObsKind::Agent);
        ctl.ahead = Some(ahead.clamp(f64::MIN_POSITIVE, length));
        ctl.behind = Some(behind.clamp(0.0, length));
        ctl.bins = Some(bins.clamp(1, 10_000) as i64);
        self.rebuilt(raw)
    }

    /// The scenario a policy or a per-AV controller acts on: this one, unless AVs arrive with
    /// the traffic (`[inflow] av_share` > 0) on a road-observed scenario, where no fixed-AV
    /// action reaches them: then the same scenario observed per AV in [`AGENT_WINDOW`]
    /// ([`Scenario::with_agent_observation`]). Training, evaluation and the per-AV baselines
    /// all go through it, so every controller of such a road reads the same window.
    pub fn for_control(&self) -> Scenario {
        if self.cfg.agents.is_none() && self.av_share() > 0.0 {
            let (ahead, behind, bins) = AGENT_WINDOW;
            self.with_agent_observation(ahead, behind, bins)
        } else {
            self.clone()
        }
    }

    /// Whether one policy row is one AV (`[control] observation = "agent"`: a variable number
    /// of agents per env) rather than one env (the road observation, a fixed joint action).
    pub fn is_agent_mode(&self) -> bool {
        self.cfg.agents.is_some()
    }

    /// Input length of a policy for this scenario: [`Scenario::agent_obs_dim`] with the agent
    /// observation (one row per AV), else [`Scenario::obs_dim`] (one row per env).
    pub fn policy_obs_dim(&self) -> usize {
        if self.is_agent_mode() {
            self.agent_obs_dim()
        } else {
            self.obs_dim()
        }
    }

    /// Output length of a policy for this scenario: 1 (the AV's own desired speed) with the
    /// agent observation, else [`Scenario::act_dim`] (one desired speed per fixed AV).
    pub fn policy_act_dim(&self) -> usize {
        if self.is_agent_mode() {
            1
        } else {
            self.act_dim()
        }
    }

    /// The same scenario with each agent's reward `kind` (`[control] reward`; a scenario with the
    /// road observation is returned unchanged, and so is one the change would make invalid:
    /// `"local"` with a fuel weight).
    pub fn with_agent_reward(&self, kind: crate::AgentReward) -> Scenario {
        if self.cfg.agents.is_none() {
            return self.clone();
        }
        let mut raw = self.raw.clone();
        raw.control.get_or_insert_with(RawControl::default).reward = Some(kind);
        self.rebuilt(raw)
    }

    /// The same scenario with reward weights [w1, w2, w3].
    pub fn with_reward_weights(&self, w: [f64; 3]) -> Scenario {
        let mut raw = self.raw.clone();
        raw.control
            .get_or_insert_with(RawControl::default)
            .reward_weights = Some(w);
        self.rebuilt(raw)
    }

    /// The same scenario with the whole reward `spec` (weights, deviation form, delay and fuel
    /// weights).
    pub fn with_reward(&self, spec: &RewardSpec) -> Scenario {
        let mut raw = self.raw.clone();
        let ctl = raw.control.get_or_insert_with(RawControl::default);
        ctl.reward_weights = Some(spec.weights);
        ctl.deviation = Some(spec.deviation);
        ctl.delay_weight = (spec.delay != 0.0).then_some(spec.delay);
        ctl.fuel_weight = (spec.fuel != 0.0).then_some(spec.fuel);
        self.rebuilt(raw)
    }

    fn rebuilt(&self, raw: RawScenario) -> Scenario {
        match validate(&raw, &self.origin) {
            Ok(cfg) => Scenario {
                raw,
                origin: self.origin.clone(),
                cfg: Arc::new(cfg),
            },
            // Removing AVs or changing finite weights cannot invalidate a valid scenario; a
            // non-finite weight keeps the previous configuration.
            Err(_) => self.clone(),
        }
    }

    /// Observation length of one env: sensor bins + 2 per AV.
    pub fn obs_dim(&self) -> usize {
        self.cfg.sensors + 2 * self.cfg.avs.len()
    }

    /// Action length of one env: one desired speed per AV.
    pub fn act_dim(&self) -> usize {
        self.cfg.avs.len()
    }

    /// `[control] observation`: the road's row per env, or one row per AV ("agent").
    pub fn observation_kind(&self) -> crate::ObsKind {
        if self.cfg.agents.is_some() {
            crate::ObsKind::Agent
        } else {
            crate::ObsKind::Road
        }
    }

    /// Length of one agent's observation row with `[control] observation = "agent"`: 2 bins
    /// per window (density, speed) x windows (ahead, and behind when `behind` > 0) + 3 (own
    /// speed, gap to the next AV ahead, position); 0 with the road observation.
    pub fn agent_obs_dim(&self) -> usize {
        self.cfg.agents.map_or(0, |a| a.obs_dim())
    }

    /// `[control] ahead`, `behind`, `bins` of the agent observation (None: road observation).
    pub fn agent_window(&self) -> Option<(f64, f64, usize)> {
        self.cfg.agents.map(|a| (a.ahead, a.behind, a.bins))
    }

    /// `[control] reward`: each agent's reward (global: the road's step reward).
    pub fn agent_reward(&self) -> crate::AgentReward {
        self.cfg.agents.map_or_else(Default::default, |a| a.reward)
    }

    /// Free-flow speed V_max in the scenario's units.
    pub fn v_max(&self) -> f64 {
        self.cfg.fd.v_max
    }

    /// Jam density rho_max in the scenario's units.
    pub fn rho_max(&self) -> f64 {
        self.cfg.fd.rho_max
    }

    /// Road length.
    pub fn length(&self) -> f64 {
        self.cfg.length
    }

    /// Number of cells.
    pub fn cells(&self) -> usize {
        self.cfg.cells
    }

    /// True on a ring road.
    pub fn is_ring(&self) -> bool {
        self.cfg.ring
    }

    /// Each AV's configured desired speed as a fraction of V_max (the "no policy" action).
    pub fn av_speeds(&self) -> Vec<f64> {
        self.cfg
            .avs
            .iter()
            .map(|a| a.speed / self.cfg.fd.v_max)
            .collect()
    }

    /// Reward weights [w1, w2, w3].
    pub fn reward_weights(&self) -> [f64; 3] {
        self.cfg.weights
    }

    /// The whole reward: weights, deviation form, delay and fuel weights.
    pub fn reward(&self) -> RewardSpec {
        self.cfg.reward
    }

    /// SI scales of the scenario's units (used by the fuel model).
    pub fn physical(&self) -> Physical {
        self.cfg.physical
    }

    /// True on an open road whose upstream boundary is a demand (`[inflow]`), i.e. with an
    /// entrance queue.
    pub fn has_entrance_queue(&self) -> bool {
        !self.cfg.ring && self.cfg.inflow.is_some()
    }

    /// `[vehicles] count`, validated: M, the number of vehicle labels (ring: over the road's
    /// mass; open road: over the nominal initial road's, see `sim::vehicles`).
    pub fn vehicle_count(&self) -> usize {
        self.cfg.vehicles.count
    }

    /// `[vehicles] speed_interval`, validated: h, the interval a vehicle's speed is measured
    /// over, a whole number of PDE steps (scenario time units).
    pub fn speed_interval(&self) -> f64 {
        self.cfg.vehicles.speed_steps as f64 * self.cfg.dt
    }

    /// Control steps per episode (the time limit).
    pub fn episode_steps(&self) -> u32 {
        self.cfg.episode_steps
    }

    /// Simulated time per control step.
    pub fn control_interval(&self) -> f64 {
        self.cfg.control_dt
    }

    /// PDE substeps per control step.
    pub fn substeps(&self) -> usize {
        self.cfg.substeps
    }

    /// PDE time step.
    pub fn dt(&self) -> f64 {
        self.cfg.dt
    }

    /// Simulated episode length (`episode_steps * control_interval`).
    pub fn horizon(&self) -> f64 {
        self.cfg.horizon
    }

    /// Number of observation sensor bins.
    pub fn sensors(&self) -> usize {
        self.cfg.sensors
    }

    /// PDE steps simulated at every reset before the episode starts (`[time] warmup` / dt).
    pub fn warmup_steps(&self) -> usize {
        self.cfg.warmup_steps
    }

    /// The frame the observation's density bins are measured in (`[control] frame`).
    pub fn obs_frame(&self) -> ObsFrame {
        self.cfg.frame
    }

    /// The equilibrium speed of a uniform road at density `rho` (both normalized: rho / rho_max
    /// in [0, 1], speed / V_max): the Greenshields speed 1 - rho for LWR. This is the speed
    /// the FollowerStopper baseline commands.
    pub fn equilibrium_speed(&self, rho: f64) -> f64 {
        let r = rho.clamp(0.0, 1.0);
        match &self.cfg.model {
            Model::Lwr => 1.0 - r,
            Model::Arz(m) => m.params.v_eq(r * m.params.rho_max) / m.params.v_max,
        }
        .clamp(0.0, 1.0)
    }

    /// The traffic model: `[model] kind`.
    pub fn model_kind(&self) -> ModelKind {
        match self.cfg.model {
            Model::Lwr => ModelKind::Lwr,
            Model::Arz(_) => ModelKind::Arz,
        }
    }

    /// The validated ARZ parameters, for an ARZ scenario.
    pub fn arz_params(&self) -> Option<&ArzParams> {
        match &self.cfg.model {
            Model::Lwr => None,
            Model::Arz(m) => Some(&m.params),
        }
    }

    pub(crate) fn config(&self) -> &Config {
        &self.cfg
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtins_load_and_round_trip() {
        for name in Scenario::builtin_names() {
            let s = Scenario::load(name).unwrap_or_else(|e| panic!("{name}: {e}"));
            assert_eq!(s.name(), *name);
            let back = Scenario::from_toml_str(&s.to_toml_string(), "round-trip").unwrap();
            assert_eq!(back.cfg, s.cfg, "{name}");
        }
        assert_eq!(Scenario::builtin_names()[0], "shockwave");
    }

    /// `[vehicles]` defaults: about the vehicles on the road at reset, h the whole PDE steps
    /// nearest 0.3 s, and on open roads buffers for every label that can be live at once.
    #[test]
    fn vehicle_label_defaults_of_the_builtins() {
        for name in Scenario::builtin_names() {
            let s = Scenario::load(name).unwrap();
            let v = s.cfg.vehicles;
            assert!((crate::vehicles::MIN_LABELS..=crate::vehicles::MAX_LABELS).contains(&v.count));
            assert!(
                v.speed_steps >= 1 && 2 * v.speed_steps <= s.cfg.substeps,
                "{name}"
            );
            assert!(v.trip_capacity < 100_000, "{name}: {v:?}");
        }
        let r = Scenario::load("ring-stopgo").unwrap();
        // 0.45 of a 1 km ring of 7.5 m vehicles: 60; dt = 0.1 s, so h = 3 steps.
        assert_eq!((r.vehicle_count(), r.cfg.vehicles.speed_steps), (60, 3));
        assert_eq!(r.cfg.vehicles.road_capacity, 60);
    }

    #[test]
    fn shockwave_defaults() {
        let s = Scenario::load("shockwave").unwrap();
        assert_eq!(s.cells(), 200);
        assert_eq!(s.n_avs(), 1);
        assert_eq!(s.obs_dim(), 52);
        assert_eq!(s.act_dim(), 1);
        assert_eq!(s.substeps(), 10);
        assert_eq!(s.reward_weights(), [0.2, 0.3, 0.5]);
        assert!(s.v_max() * s.dt() / (s.length() / s.cells() as f64) <= s.cfg.cfl + 1e-12);
    }

    #[test]
    fn without_avs_and_weights() {
        let s = Scenario::load("shockwave").unwrap();
        let n = s.without_avs();
        assert_eq!(n.n_avs(), 0);
        assert_eq!(n.obs_dim(), 50);
        assert_eq!(n.act_dim(), 0);
        let w = s.with_reward_weights([0.9, 0.0, 0.1]);
        assert_eq!(w.reward_weights(), [0.9, 0.0, 0.1]);
        let back = Scenario::from_toml_str(&w.to_toml_string(), "x").unwrap();
        assert_eq!(back.reward_weights(), [0.9, 0.0, 0.1]);
    }
}
