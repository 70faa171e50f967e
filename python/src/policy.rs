//! [`PolicyCore`]: a trained policy from a checkpoint or run directory, for `wavebreak.Policy`.
//!
//! Loading goes through `run::eval::load_policy`, the loader of `learner eval --checkpoint`
//! and `learner simulate --policy checkpoint:DIR` (digests verified, damaged checkpoints
//! skipped), and inference through `learner::Policy`, the code the workers and the CLI run, so
//! the actions are the Rust policy's bit for bit.

use std::path::Path;

use learner::{ActBatch, ActMode};
use numpy::{PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::prelude::*;
use rand::SeedableRng;
use rand::rngs::StdRng;
use run::eval::{Select, load_policy};

use crate::CheckpointError;

/// A loaded policy (the compiled half of `wavebreak.Policy`).
#[pyclass(module = "wavebreak._wavebreak")]
pub struct PolicyCore {
    policy: learner::Policy,
    buf: ActBatch,
    rng: StdRng,
    checkpoint: String,
    train_scenario: Option<String>,
}

fn obs_err(e: learner::PolicyError) -> PyErr {
    pyo3::exceptions::PyValueError::new_err(e.to_string())
}

#[pymethods]
impl PolicyCore {
    /// Loads `path` (a checkpoint directory, a store of them, or a run directory holding
    /// `checkpoints/`); `select` is "latest" (the newest that loads) or "best" (best evaluation
    /// return). Sampling noise comes from a `StdRng` seeded with `seed`.
    #[staticmethod]
    #[pyo3(signature = (path, select="latest", seed=0))]
    fn load(py: Python<'_>, path: &str, select: &str, seed: u64) -> PyResult<PolicyCore> {
        let select = match select {
            "latest" => Select::Latest,
            "best" => Select::Best,
            other => {
                return Err(pyo3::exceptions::PyValueError::new_err(format!(
                    "select = {other:?}: expected \"latest\" or \"best\""
                )));
            }
        };
        let loaded = py
            .detach(|| load_policy(Path::new(path), select))
            .map_err(|e| CheckpointError::new_err(e.to_string()))?;
        Ok(PolicyCore {
            train_scenario: loaded.train_scenario(),
            checkpoint: loaded.checkpoint.display().to_string(),
            policy: loaded.policy,
            buf: ActBatch::new(),
            rng: StdRng::seed_from_u64(seed),
        })
    }

    /// Actions for `obs` (`[n, obs_dim]` float32): the Gaussian's mean (`deterministic`) or a
    /// sample; clipped to [0, 1] (what the environment executes) unless `clip` is false.
    #[pyo3(signature = (obs, deterministic=true, clip=true))]
    fn act<'py>(
        &mut self,
        py: Python<'py>,
        obs: PyReadonlyArray2<'py, f32>,
        deterministic: bool,
        clip: bool,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let o = obs.as_slice()?;
        if obs.shape()[1] != self.policy.obs_dim() {
            return Err(pyo3::exceptions::PyValueError::new_err(format!(
                "observations of shape {:?}: expected (n, {}) (the policy's obs_dim)",
                obs.shape(),
                self.policy.obs_dim()
            )));
        }
        let n = obs.shape()[0];
        let PolicyCore {
            policy, buf, rng, ..
        } = self;
        py.detach(|| {
            if deterministic {
                policy.mean_actions(o, buf)
            } else {
                policy.act(o, ActMode::Stochastic, rng, buf)
            }
        })
        .map_err(obs_err)?;
        let out = if clip { &buf.env_actions } else { &buf.actions };
        PyArray1::from_slice(py, out).reshape([n, self.policy.act_dim()])
    }

    /// The critic's values for `obs` (`[n, obs_dim]` float32), `[n]`.
    fn values<'py>(
        &mut self,
        py: Python<'py>,
        obs: PyReadonlyArray2<'py, f32>,
    ) -> PyResult<Bound<'py, PyArray1<f32>>> {
        let o = obs.as_slice()?;
        self.policy.values(o, &mut self.buf).map_err(obs_err)?;
        Ok(PyArray1::from_slice(py, &self.buf.values))
    }

    /// Re-seeds the sampling noise.
    fn seed(&mut self, seed: u64) {
        self.rng = StdRng::seed_from_u64(seed);
    }

    /// Observation length.
    #[getter]
    fn obs_dim(&self) -> usize {
        self.policy.obs_dim()
    }

    /// Action length (one desired speed per AV).
    #[getter]
    fn act_dim(&self) -> usize {
        self.policy.act_dim()
    }

    /// The policy version of the weights.
    #[getter]
    fn version(&self) -> u64 {
        self.policy.version()
    }

    /// The state-independent log standard deviations.
    #[getter]
    fn log_std(&self) -> Vec<f32> {
        self.policy.log_std().to_vec()
    }

    /// The checkpoint directory that was loaded.
    #[getter]
    fn checkpoint(&self) -> String {
        self.checkpoint.clone()
    }

    /// The scenario the policy was trained on, if the checkpoint records it.
    #[getter]
    fn train_scenario(&self) -> Option<String> {
        self.train_scenario.clone()
    }
}
