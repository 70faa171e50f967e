//! [`EnvCore`]: one `sim::Env` for `wavebreak.WavebreakEnv`, with the episode history that
//! `render()` draws (the picture of `learner simulate`'s `time_space.png`).

use numpy::{PyArray1, PyArray3, PyArrayMethods, PyReadonlyArray1};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use sim::{AvSample, AvTrack, EpisodeRecord, EpisodeSummary, Scenario};

use crate::scenario;

/// One environment (the compiled half of `wavebreak.WavebreakEnv`).
#[pyclass(module = "wavebreak._wavebreak")]
pub struct EnvCore {
    env: sim::Env,
    scenario: Scenario,
    seed: u64,
    /// Whether to keep the density history for `render_rgb`.
    record: bool,
    history: EpisodeRecord,
}

impl EnvCore {
    /// Samples the current state into the history, as `sim::run_episode` saves it (positions
    /// wrapped into [0, L) on a ring, at most L on an open road).
    fn save(&mut self) {
        if !self.record {
            return;
        }
        let t = self.env.time();
        let h = &mut self.history;
        h.times.push(t);
        h.density.push(self.env.density().to_vec());
        h.speed.push(self.env.speeds());
        h.queue.push(self.env.queue());
        let l = self.scenario.length();
        let ring = self.scenario.is_ring();
        let ids = self.env.av_ids();
        for (i, ((&y, &v), &id)) in self
            .env
            .av_positions()
            .iter()
            .zip(self.env.av_speeds())
            .zip(ids)
            .enumerate()
        {
            h.avs.push(AvSample {
                t,
                av: i,
                id,
                position: if ring { y.rem_euclid(l) } else { y.min(l) },
                speed: v,
            });
        }
        // Each AV's track: its exact entry time; its exit to the sample (a control step): the
        // first sample it is missing from (`sim::run_episode` records the exact exit).
        for (&id, &entry) in ids.iter().zip(self.env.av_entry_times()) {
            if !h.av_tracks.iter().any(|tr| tr.id == id) {
                h.av_tracks.push(AvTrack {
                    id,
                    entry,
                    exit: None,
                });
            }
        }
        for tr in h.av_tracks.iter_mut() {
            if tr.exit.is_none() && !ids.contains(&tr.id) {
                tr.exit = Some(t);
            }
        }
        // The vehicles (labels) as `sim::run_episode` records them: on the road, then queued.
        let veh = self.env.vehicles();
        let mut x = veh.positions().to_vec();
        let on_road = x.len();
        x.resize(on_road + veh.queued(), 0.0);
        h.vehicle_first.push(veh.first());
        h.vehicle_positions.push(x);
        h.vehicle_on_road.push(on_road);
        h.vehicle_spacing = veh.spacing();
    }

    fn empty_history(s: &Scenario) -> EpisodeRecord {
        let dx = s.length() / s.cells() as f64;
        EpisodeRecord {
            times: Vec::new(),
            cell_centers: (0..s.cells()).map(|j| (j as f64 + 0.5) * dx).collect(),
            density: Vec::new(),
            speed: Vec::new(),
            queue: Vec::new(),
            avs: Vec::new(),
            av_tracks: Vec::new(),
            vehicle_first: Vec::new(),
            vehicle_positions: Vec::new(),
            vehicle_on_road: Vec::new(),
            vehicle_spacing: 0.0,
            summary: EpisodeSummary::default(),
            length: s.length(),
            rho_max: s.rho_max(),
            v_max: s.v_max(),
            entrance_queue: s.has_entrance_queue(),
        }
    }
}

#[pymethods]
impl EnvCore {
    /// Loads the scenario (name, path or TOML text, with JSON overrides) and resets with seed 0.
    #[new]
    #[pyo3(signature = (scenario, overrides_json=None, record=false))]
    fn new(scenario: &str, overrides_json: Option<&str>, record: bool) -> PyResult<EnvCore> {
        let sc = scenario::load(scenario, overrides_json)?;
        let mut core = EnvCore {
            env: sim::Env::new(&sc),
            history: EnvCore::empty_history(&sc),
            scenario: sc,
            seed: 0,
            record,
        };
        core.save();
        Ok(core)
    }

    /// Starts an episode from `seed`; returns the first observation (a new float32 array).
    fn reset<'py>(&mut self, py: Python<'py>, seed: u64) -> Bound<'py, PyArray1<f32>> {
        self.seed = seed;
        let obs = PyArray1::from_slice(py, self.env.reset(seed));
        self.history = EnvCore::empty_history(&self.scenario);
        self.save();
        obs
    }

    /// One control step: `(obs, reward, terminated, truncated, metrics, summary)`, where
    /// `metrics` is the step's `sim::StepMetrics` as a dict and `summary` the episode's
    /// `sim::EpisodeSummary` on the step that ends it (else None).
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        action: PyReadonlyArray1<'py, f32>,
    ) -> PyResult<(
        Bound<'py, PyArray1<f32>>,
        f64,
        bool,
        bool,
        Bound<'py, PyDict>,
        Option<Bound<'py, PyDict>>,
    )> {
        let a = action.as_slice()?.to_vec();
        let env = &mut self.env;
        let out = py.detach(|| env.step(&a)).map_err(crate::action_err)?;
        self.save();
        let metrics = scenario::to_dict(py, &out.metrics)?;
        let summary = if out.truncated || out.terminated {
            let s = self.env.summary();
            self.history.summary = s;
            Some(scenario::to_dict(py, &s)?)
        } else {
            None
        };
        Ok((
            PyArray1::from_vec(py, out.obs),
            out.reward,
            out.terminated,
            out.truncated,
            metrics,
            summary,
        ))
    }

    /// The time-space diagram of the episode so far (density heatmap with the AV trajectories,
    /// `learner simulate`'s `time_space.png`) as a `height x width x 3` uint8 array. Before the
    /// first step it shows the initial density over the first control interval.
    fn render_rgb<'py>(
        &self,
        py: Python<'py>,
        width: u32,
        height: u32,
    ) -> PyResult<Bound<'py, PyArray3<u8>>> {
        if !self.record {
            return Err(pyo3::exceptions::PyRuntimeError::new_err(
                "this environment records no history: create it with render_mode=\"rgb_array\"",
            ));
        }
        if !(120..=8000).contains(&width) || !(100..=8000).contains(&height) {
            return Err(pyo3::exceptions::PyValueError::new_err(format!(
                "render size {width}x{height}: expected a width in [120, 8000] and a height in [100, 8000] pixels"
            )));
        }
        let mut title = format!("{} (seed {})", self.scenario.name(), self.seed);
        let owned;
        let record = if self.history.times.len() < 2 {
            let mut h = self.history.clone();
            let t = self.scenario.control_interval();
            h.times.push(t);
            h.density.push(h.density[0].clone());
            title.push_str(", initial state");
            owned = h;
            &owned
        } else {
            &self.history
        };
        let rgb = py
            .detach(|| run::render::time_space_rgb(record, &title, (width, height)))
            .map_err(|e| pyo3::exceptions::PyRuntimeError::new_err(e.to_string()))?;
        let flat = PyArray1::from_vec(py, rgb);
        flat.reshape([height as usize, width as usize, 3])
    }

    /// The episode summary so far.
    fn summary<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        scenario::to_dict(py, &self.env.summary())
    }

    /// Scenario facts (dimensions, units, episode length, TOML text).
    fn describe<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        scenario::describe(py, &self.scenario)
    }

    /// Cell densities, physical units (a copy).
    fn density<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_slice(py, self.env.density())
    }

    /// AV positions (unwrapped on a ring).
    fn av_positions(&self) -> Vec<f64> {
        self.env.av_positions().to_vec()
    }

    /// Simulated time.
    fn time(&self) -> f64 {
        self.env.time()
    }

    /// Control steps taken in this episode.
    fn steps(&self) -> u32 {
        self.env.steps()
    }
}
