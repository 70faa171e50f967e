//! The baselines on every AV, each in the AV's own frame: on a scenario observed per AV
//! (`[control] observation = "agent"`, `sim::agents`), or on any scenario with AVs arriving
//! with the traffic (`[inflow] av_share`), every AV present is driven by its own copy of the
//! controller, which reads only that AV's row, as a decentralised controller in every car
//! would (CIRCLES, Lee et al. 2024; Lichtlé et al. 2024).
//!
//! The row ([`AgentLayout`], sim::agents docs): `bins` density bins (rho / rho_max) then `bins`
//! speed bins (v / V_max) over the `ahead` window downstream of the AV, the same over the
//! `behind` window upstream when it is > 0, then the AV's own speed / V_max, the gap to the
//! next AV ahead / ahead and its position / L. The local density `rho_loc` is the mean of the
//! density bins ahead and behind: the macroscopic counterpart of what a car's sensors see of
//! the traffic around it.
//!
//! - **No control**: every AV commands V_max and only follows traffic.
//! - **Constant speed**: every AV commands the same fraction of V_max (CIRCLES' simplest
//!   baseline; docs/arz.md measured 0.9 V_max and 0.76 V_max on `highway-waves`).
//! - **FollowerStopper idea** (Stern et al. 2018): the AV commands the equilibrium speed of its
//!   local density, U = V_eq(rho_loc): the speed of the uniform flow it tries to impose on the
//!   platoon behind it, read from its own window instead of the ring's fixed mean density.
//! - **PI with saturation** (Stern et al. 2018): per AV (by id), the running mean U of its own
//!   speed over `window` time units, plus a saturated catch-up when the road just ahead (the
//!   first `ceil(lookahead x bins)` bins ahead, at least one) is lighter than `rho_loc`,
//!   v_target = U + catch_up clamp((rho_loc - rho_ahead) / rho_loc, 0, 1), low-pass filtered,
//!   v_cmd <- v_cmd + gain (v_target - v_cmd), saturated to [0, 1]. An AV's memory starts when
//!   it first appears (its first command continues its current speed) and is dropped when it
//!   leaves.
//! - **Density rule**: the AV commands `slow` while the largest density in the first
//!   `ceil(lookahead x bins)` bins ahead exceeds `threshold`, else V_max.
//!
//! In the AV frame `lookahead` (the PI's and the rule's) is a fraction of the observation's
//! `ahead` window, not of the road.

use std::collections::HashMap;

use sim::{Agents, Scenario};

use super::baselines::{Baseline, PiMemory, PiParams, openness, pi_window};

/// A controller of every agent present, as `sim::run_agent_episode` calls it:
/// `(agents, actions)`, one action per row of `agents`.
pub type AgentController<'a> = Box<dyn FnMut(&Agents<'_>, &mut [f32]) + Send + 'a>;

/// The window the per-AV baselines read on a scenario that observes the road (a scenario with
/// arriving AVs and the road observation, e.g. `highway-waves-5`): `sim::AGENT_WINDOW`, the
/// window a trained policy reads there too (`sim::Scenario::for_control`).
pub const BASELINE_WINDOW: (f64, f64, usize) = sim::AGENT_WINDOW;

/// Whether the baselines drive `scenario` per AV: it observes agents, or AVs arrive with the
/// traffic (no fixed-AV action reaches those).
pub fn per_av(scenario: &Scenario) -> bool {
    scenario.agent_obs_dim() > 0 || scenario.av_share() > 0.0
}

/// The scenario the per-AV baselines run on: `scenario` itself when it observes agents, else
/// the same scenario with the agent observation of [`BASELINE_WINDOW`] (road, demand, arrivals
/// and reward unchanged: the metrics are the scenario's).
pub fn agent_scenario(scenario: &Scenario) -> Scenario {
    let (ahead, behind, bins) = BASELINE_WINDOW;
    scenario.with_agent_observation(ahead, behind, bins)
}

/// Where the entries of an agent's row are (sim::agents docs).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AgentLayout {
    /// Bins per window.
    pub bins: usize,
    /// The row has the window behind the AV.
    pub behind: bool,
}

impl AgentLayout {
    /// The layout of `scenario`'s agent rows (None with the road observation).
    pub fn of(scenario: &Scenario) -> Option<AgentLayout> {
        scenario
            .agent_window()
            .map(|(_, behind, bins)| AgentLayout {
                bins,
                behind: behind > 0.0,
            })
    }

    /// Entries per row.
    pub fn obs_dim(&self) -> usize {
        self.tail() + 3
    }

    fn tail(&self) -> usize {
        2 * self.bins * if self.behind { 2 } else { 1 }
    }

    /// The density bins ahead, nearest first.
    pub fn rho_ahead<'r>(&self, row: &'r [f32]) -> &'r [f32] {
        &row[..self.bins]
    }

    /// The density bins behind, nearest first (empty without the window behind).
    pub fn rho_behind<'r>(&self, row: &'r [f32]) -> &'r [f32] {
        if self.behind {
            &row[2 * self.bins..3 * self.bins]
        } else {
            &[]
        }
    }

    /// The AV's own speed / V_max.
    pub fn own_speed(&self, row: &[f32]) -> f64 {
        row[self.tail()] as f64
    }

    /// The mean of the density bins ahead and behind (module docs: rho_loc).
    pub fn local_density(&self, row: &[f32]) -> f64 {
        let (a, b) = (self.rho_ahead(row), self.rho_behind(row));
        let n = a.len() + b.len();
        a.iter().chain(b).map(|&x| x as f64).sum::<f64>() / n as f64
    }

    /// The first `ceil(lookahead x bins)` density bins ahead (at least one).
    pub fn near_ahead<'r>(&self, row: &'r [f32], lookahead: f64) -> &'r [f32] {
        let n = ((lookahead * self.bins as f64).ceil() as usize).clamp(1, self.bins);
        &self.rho_ahead(row)[..n]
    }
}

impl Baseline {
    /// A one-line description for reports of the baseline on every AV, each in its own frame.
    pub fn describe_per_av(&self) -> String {
        match self {
            Baseline::NoControl => "every AV commands V_max (follows traffic)".to_string(),
            Baseline::Constant(v) => format!("every AV commands a constant {v} V_max"),
            Baseline::Rule(p) => format!(
                "each AV commands {} V_max while the largest density in the first {} of its window ahead exceeds {} rho_max, else V_max",
                p.slow, p.lookahead, p.threshold
            ),
            Baseline::FollowerStopper => "each AV commands V_eq(mean density of its window ahead and behind) (FollowerStopper idea, Stern et al. 2018)".to_string(),
            Baseline::Pi(p) => format!(
                "each AV commands a filtered running mean of its own speed over {} time units plus up to {} V_max catch-up where the road just ahead is emptier than its window (PI with saturation, Stern et al. 2018)",
                p.window, p.catch_up
            ),
        }
    }

    /// The controller of every AV present for a scenario observed per AV (module docs); None
    /// when `scenario` observes the road (use [`agent_scenario`] first). A stateful controller
    /// (PI) keeps per-AV memory for one episode: build one per episode.
    pub fn agent_controller(&self, scenario: &Scenario) -> Option<AgentController<'static>> {
        let layout = AgentLayout::of(scenario)?;
        Some(match *self {
            Baseline::NoControl => Box::new(|_: &Agents<'_>, a: &mut [f32]| a.fill(1.0)),
            Baseline::Constant(v) => {
                let v = v as f32;
                Box::new(move |_: &Agents<'_>, a: &mut [f32]| a.fill(v))
            }
            Baseline::Rule(p) => Box::new(move |agents: &Agents<'_>, actions: &mut [f32]| {
                for (r, a) in actions.iter_mut().enumerate() {
                    let near = layout.near_ahead(agents.row(r), p.lookahead);
                    let max = near.iter().fold(0.0f64, |m, &x| m.max(x as f64));
                    *a = if max > p.threshold {
                        p.slow as f32
                    } else {
                        1.0
                    };
                }
            }),
            Baseline::FollowerStopper => {
                let sc = scenario.clone();
                Box::new(move |agents: &Agents<'_>, actions: &mut [f32]| {
                    for (r, a) in actions.iter_mut().enumerate() {
                        let u = sc.equilibrium_speed(layout.local_density(agents.row(r)));
                        *a = u.clamp(0.0, 1.0) as f32;
                    }
                })
            }
            Baseline::Pi(p) => {
                let mut pi = AgentPi::new(scenario, layout, p);
                Box::new(move |agents: &Agents<'_>, actions: &mut [f32]| pi.act(agents, actions))
            }
        })
    }
}

/// The PI controller with saturation on every AV, each with its own memory (module docs),
/// the law of the road controller ([`PiMemory`]).
struct AgentPi {
    p: PiParams,
    layout: AgentLayout,
    /// Control steps in the window (at least 1).
    window: usize,
    /// Per AV id: its memory and the call at which it was last present.
    memory: HashMap<u64, (PiMemory, u64)>,
    calls: u64,
}

impl AgentPi {
    fn new(scenario: &Scenario, layout: AgentLayout, p: PiParams) -> AgentPi {
        AgentPi {
            p,
            layout,
            window: pi_window(scenario, &p),
            memory: HashMap::new(),
            calls: 0,
        }
    }

    fn act(&mut self, agents: &Agents<'_>, actions: &mut [f32]) {
        self.calls += 1;
        let (calls, window, layout, p) = (self.calls, self.window, self.layout, self.p);
        for (r, a) in actions.iter_mut().enumerate() {
            let row = agents.row(r);
            let near = layout.near_ahead(row, p.lookahead);
            let ahead = near.iter().map(|&x| x as f64).sum::<f64>() / near.len() as f64;
            let open = openness(layout.local_density(row), ahead);
            let (m, last) = self
                .memory
                .entry(agents.ids()[r])
                .or_insert_with(|| (PiMemory::new(window), calls));
            *last = calls;
            *a = m.command(&p, layout.own_speed(row), open) as f32;
        }
        // The AVs that left: their memory goes.
        self.memory.retain(|_, (_, last)| *last == calls);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn agents_of<'a>(
        layout: AgentLayout,
        ids: &'a [u64],
        envs: &'a [u32],
        rows: &'a [f32],
    ) -> Agents<'a> {
        Agents::new(layout.obs_dim(), envs, ids, rows)
    }

    /// A row with density `ahead` in every bin ahead (the first bin `first`), `behind` behind,
    /// own speed `own`.
    fn row(l: AgentLayout, first: f32, ahead: f32, behind: f32, own: f32) -> Vec<f32> {
        let mut r = vec![ahead; l.bins];
        r[0] = first;
        r.extend(vec![0.5; l.bins]);
        if l.behind {
            r.extend(vec![behind; l.bins]);
            r.extend(vec![0.5; l.bins]);
        }
        r.extend([own, 1.0, 0.3]);
        r
    }

    #[test]
    fn the_layout_reads_the_rows_of_highway_waves_agents() {
        let sc = Scenario::load("highway-waves-agents").unwrap();
        let l = AgentLayout::of(&sc).unwrap();
        assert_eq!(l.obs_dim(), sc.agent_obs_dim());
        let r = row(l, 0.2, 0.4, 0.6, 0.7);
        assert_eq!(l.own_speed(&r), 0.7f32 as f64);
        let want = (0.2f32 as f64 + 9.0 * 0.4f32 as f64 + 10.0 * 0.6f32 as f64) / 20.0;
        assert!((l.local_density(&r) - want).abs() < 1e-12);
        assert_eq!(l.near_ahead(&r, 0.1), &[0.2]);
        assert_eq!(l.near_ahead(&r, 0.25).len(), 3);
        assert!(AgentLayout::of(&Scenario::load("highway-waves").unwrap()).is_none());
    }

    #[test]
    fn a_road_observed_scenario_with_arrivals_gets_the_agent_window_and_keeps_its_reward() {
        let sc = Scenario::load("highway-waves-2").unwrap();
        assert!(per_av(&sc));
        assert!(!per_av(&Scenario::load("ring-stopgo").unwrap()));
        let a = agent_scenario(&sc);
        assert_eq!(a.agent_window(), Some(BASELINE_WINDOW));
        assert_eq!(a.reward(), sc.reward());
        assert_eq!(a.av_share(), sc.av_share());
        assert_eq!(a.episode_steps(), sc.episode_steps());
        // Already per AV: kept as it is.
        let hw = Scenario::load("highway-waves-agents").unwrap();
        assert_eq!(agent_scenario(&hw).agent_window(), hw.agent_window());
    }

    #[test]
    fn follower_stopper_commands_each_av_the_equilibrium_speed_of_its_own_window() {
        let sc = Scenario::load("highway-waves-agents").unwrap();
        let l = AgentLayout::of(&sc).unwrap();
        let mut c = Baseline::FollowerStopper.agent_controller(&sc).unwrap();
        let mut rows = row(l, 0.3, 0.3, 0.3, 0.5);
        rows.extend(row(l, 0.5, 0.5, 0.5, 0.5));
        let mut a = [0.0f32; 2];
        c(&agents_of(l, &[4, 9], &[0, 0], &rows), &mut a);
        for (k, rho) in [0.3f32, 0.5].into_iter().enumerate() {
            let want = sc.equilibrium_speed(rho as f64);
            assert!((a[k] as f64 - want).abs() < 1e-6, "{} vs {want}", a[k]);
        }
        assert!(
            a[0] > a[1],
            "the AV in lighter traffic drives faster: {a:?}"
        );
    }

    #[test]
    fn pi_keeps_one_memory_per_av_and_forgets_an_av_that_left() {
        let sc = Scenario::load("highway-waves-agents").unwrap();
        let l = AgentLayout::of(&sc).unwrap();
        let p = PiParams {
            window: sc.control_interval() * 2.0,
            gain: 1.0,
            catch_up: 0.0,
            lookahead: 0.1,
        };
        let mut c = Baseline::Pi(p).agent_controller(&sc).unwrap();
        let mut step = |ids: &[u64], speeds: &[f32]| {
            let rows: Vec<f32> = speeds
                .iter()
                .flat_map(|&s| row(l, 0.4, 0.4, 0.4, s))
                .collect();
            let envs = vec![0u32; ids.len()];
            let mut a = vec![0.0f32; ids.len()];
            c(&agents_of(l, ids, &envs, &rows), &mut a);
            a
        };
        let near = |got: Vec<f32>, want: &[f32]| {
            assert_eq!(got.len(), want.len());
            for (g, w) in got.iter().zip(want) {
                assert!((g - w).abs() < 1e-6, "{got:?} vs {want:?}");
            }
        };
        // gain 1, no catch-up: the command is the mean of the last two own speeds.
        near(step(&[1], &[0.2]), &[0.2]);
        near(step(&[1, 2], &[0.4, 0.8]), &[0.3, 0.8]);
        near(step(&[1, 2], &[0.6, 0.6]), &[0.5, 0.7]);
        // AV 1 leaves; AV 2 goes on with its own memory.
        near(step(&[2], &[0.2]), &[0.4]);
        // An AV with id 1 again (a new episode's numbering) starts afresh.
        near(step(&[2, 1], &[0.2, 0.9]), &[0.2, 0.9]);
    }

    #[test]
    fn the_rule_slows_only_the_av_with_a_jam_just_ahead() {
        let sc = Scenario::load("highway-waves-agents").unwrap();
        let l = AgentLayout::of(&sc).unwrap();
        let p = super::super::baselines::RuleParams {
            lookahead: 0.1,
            threshold: 0.6,
            slow: 0.3,
        };
        let mut c = Baseline::Rule(p).agent_controller(&sc).unwrap();
        let mut rows = row(l, 0.8, 0.1, 0.1, 0.5);
        rows.extend(row(l, 0.1, 0.9, 0.9, 0.5));
        let mut a = [0.0f32; 2];
        c(&agents_of(l, &[0, 1], &[0, 0], &rows), &mut a);
        assert_eq!(a, [0.3, 1.0]);
    }
}
