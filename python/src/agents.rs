//! [`ParallelEnvCore`]: one `sim::Env` with the per-AV agent observation (`[control]
//! observation = "agent"`), for `wavebreak.WavebreakParallelEnv` (a PettingZoo `ParallelEnv`).
//! Every AV on the road is an agent with its own observation row and its own action (its
//! desired speed); AVs that arrive with the traffic appear, and AVs that pass the exit leave
//! (`sim::Env::agents`, `sim::Env::step_agents`).

use numpy::{PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray1};
use pyo3::prelude::*;
use sim::Scenario;

use crate::scenario;

/// The rows of an agent view: the AV ids and their observations (`[n, obs_dim]`).
type Rows<'py> = (Vec<u64>, Bound<'py, PyArray2<f32>>);

/// What one step returns: the rows it acted on (ids, rewards, terminated, truncated, final
/// observations), the agents present after it, and whether the episode reached its time limit.
type StepRows<'py> = (
    Vec<u64>,
    Vec<f32>,
    Vec<bool>,
    Vec<bool>,
    Bound<'py, PyArray2<f32>>,
    Rows<'py>,
    bool,
);

/// One road whose AVs are agents.
#[pyclass(module = "wavebreak._wavebreak")]
pub struct ParallelEnvCore {
    env: sim::Env,
    scenario: Scenario,
    /// Control steps since the reset.
    steps: u32,
}

impl ParallelEnvCore {
    fn rows<'py>(&self, py: Python<'py>) -> PyResult<Rows<'py>> {
        let a = self.env.agents();
        let d = a.obs_dim();
        let obs = PyArray1::from_slice(py, a.obs()).reshape([a.len(), d])?;
        Ok((a.ids().to_vec(), obs))
    }
}

#[pymethods]
impl ParallelEnvCore {
    /// Loads the scenario (name, path or TOML text, with JSON overrides); it must have the
    /// agent observation.
    #[new]
    #[pyo3(signature = (scenario, overrides_json=None))]
    fn new(scenario: &str, overrides_json: Option<&str>) -> PyResult<ParallelEnvCore> {
        let sc = scenario::load(scenario, overrides_json)?;
        if sc.agent_obs_dim() == 0 {
            return Err(crate::ScenarioError::new_err(format!(
                "{}: control.observation = \"road\": a parallel (multi-agent) environment needs \
                 the per-AV observation, control.observation = \"agent\" (docs/scenarios.md, \
                 [control]; e.g. the built-in highway-waves-agents)",
                sc.name()
            )));
        }
        Ok(ParallelEnvCore {
            env: sim::Env::new(&sc),
            scenario: sc,
            steps: 0,
        })
    }

    /// Entries of one agent's observation row.
    #[getter]
    fn obs_dim(&self) -> usize {
        self.scenario.agent_obs_dim()
    }

    /// An upper bound on the AV ids of one episode: the `[[av]]` AVs, plus every vehicle the
    /// entrance can admit in the warm-up and the episode (at most rho_max V_max per unit time,
    /// one vehicle per label spacing) as if each were an AV. `possible_agents` is `av_0` up
    /// to it.
    #[getter]
    fn id_bound(&self) -> u64 {
        let s = &self.scenario;
        let steps = s.warmup_steps() as f64 + s.episode_steps() as f64 * s.substeps() as f64;
        let spacing = self.env.vehicles().spacing();
        let admitted = if s.av_share() > 0.0 && spacing > 0.0 {
            (steps * s.dt() * s.rho_max() * s.v_max() / spacing).ceil() as u64 + 2
        } else {
            0
        };
        s.n_avs() as u64 + admitted
    }

    /// Starts an episode from `seed`; returns the agents present (ids, observations).
    fn reset<'py>(&mut self, py: Python<'py>, seed: u64) -> PyResult<Rows<'py>> {
        self.env.reset(seed);
        self.steps = 0;
        self.rows(py)
    }

    /// One control step, `actions[r]` driving the agent of row r of the last view (a fraction
    /// of V_max). Returns, for those rows: ids, rewards, terminated (the AV left the road),
    /// truncated (the time limit), final observations; then the agents present after the step
    /// and whether the episode reached its time limit (a further step raises `ResetNeeded`).
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: PyReadonlyArray1<'py, f32>,
    ) -> PyResult<StepRows<'py>> {
        let a = actions.as_slice()?.to_vec();
        let env = &mut self.env;
        let out = py
            .detach(|| env.step_agents(&a).map(|s| s.clone()))
            .map_err(crate::action_err)?;
        self.steps += 1;
        let over = self.steps >= self.scenario.episode_steps();
        let d = out.obs_dim();
        let final_obs = PyArray1::from_slice(py, out.final_obs()).reshape([out.len(), d])?;
        Ok((
            out.ids().to_vec(),
            out.rewards().to_vec(),
            out.terminated().to_vec(),
            out.truncated().to_vec(),
            final_obs,
            self.rows(py)?,
            over,
        ))
    }

    /// Simulated time of the current state.
    fn time(&self) -> f64 {
        self.env.time()
    }
}
