//! `wavebreak._wavebreak`: the compiled core of the `wavebreak` Python package (PyO3).
//!
//! The Python layer (`python/wavebreak/*.py`) wraps these classes into Gymnasium environments;
//! everything numerical happens here, in the same `sim` and `learner` code the CLI runs:
//! - [`env::EnvCore`]: one `sim::Env` with the episode history `render()` draws;
//! - [`agents::ParallelEnvCore`]: one `sim::Env` whose AVs are agents (appearing and leaving),
//!   for the PettingZoo `ParallelEnv`;
//! - [`vec_env::VecEnvCore`]: one `sim::VecEnv`, stepped by one call for all environments with
//!   the GIL released; its observations, rewards and flags are NumPy views of the VecEnv's own
//!   buffers (no copy per step);
//! - [`policy::PolicyCore`]: a policy loaded from a checkpoint by `run::eval::load_policy`
//!   (the loader of `learner eval` / `learner simulate --policy checkpoint:DIR`), run by
//!   `learner::Policy`.
//!
//! Errors: scenario errors raise `ScenarioError` (a `ValueError`) with `sim::ConfigError`'s
//! message, the one the CLI prints after `error: `; invalid actions raise `ValueError` with
//! `sim::ActionError`'s message; stepping an ended episode raises `ResetNeeded`; checkpoint
//! problems raise `CheckpointError`. A Rust panic becomes PyO3's `PanicException` (PyO3 catches
//! unwinding panics at every entry point), never an abort.

mod agents;
mod env;
mod flat;
mod policy;
mod scenario;
mod vec_env;

use pyo3::prelude::*;

pyo3::create_exception!(
    _wavebreak,
    ScenarioError,
    pyo3::exceptions::PyValueError,
    "A scenario that cannot be loaded: unknown name, missing file, bad TOML or an invalid value \
     (the message names the file, the field, the value and what was expected)."
);
pyo3::create_exception!(
    _wavebreak,
    CheckpointError,
    pyo3::exceptions::PyValueError,
    "A checkpoint or run directory that cannot be loaded, or a policy that does not fit the scenario."
);
pyo3::create_exception!(
    _wavebreak,
    ResetNeeded,
    pyo3::exceptions::PyRuntimeError,
    "step() after the episode's time limit: call reset() first."
);

/// Maps a simulator action error to the documented Python exception.
pub(crate) fn action_err(e: sim::ActionError) -> PyErr {
    match e {
        sim::ActionError::EpisodeOver => ResetNeeded::new_err(e.to_string()),
        other => pyo3::exceptions::PyValueError::new_err(other.to_string()),
    }
}

/// The reset seed of episode `k` of env `env` in a vector environment seeded with `seed`
/// (`sim::episode_seed`).
#[pyfunction]
fn episode_seed(seed: u64, env: usize, k: u64) -> u64 {
    sim::episode_seed(seed, env, k)
}

/// The instruction set the simulator's PDE loops run with in this process, and every set this
/// CPU has, narrowest first (`sim::simd`; results are the same bit for bit under each).
#[pyfunction]
fn instruction_sets() -> (String, Vec<String>) {
    (
        sim::simd::current().name().to_string(),
        sim::simd::Isa::available()
            .iter()
            .map(|i| i.name().to_string())
            .collect(),
    )
}

/// The compiled core of `wavebreak`.
#[pymodule]
fn _wavebreak(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("ScenarioError", py.get_type::<ScenarioError>())?;
    m.add("CheckpointError", py.get_type::<CheckpointError>())?;
    m.add("ResetNeeded", py.get_type::<ResetNeeded>())?;
    m.add_class::<agents::ParallelEnvCore>()?;
    m.add_class::<env::EnvCore>()?;
    m.add_class::<vec_env::VecEnvCore>()?;
    m.add_class::<policy::PolicyCore>()?;
    m.add_function(wrap_pyfunction!(scenario::builtin_scenarios, m)?)?;
    m.add_function(wrap_pyfunction!(scenario::scenario_toml, m)?)?;
    m.add_function(wrap_pyfunction!(scenario::metric_names, m)?)?;
    m.add_function(wrap_pyfunction!(scenario::summary_names, m)?)?;
    m.add_function(wrap_pyfunction!(episode_seed, m)?)?;
    m.add_function(wrap_pyfunction!(instruction_sets, m)?)?;
    m.add_function(wrap_pyfunction!(vec_env::bench_rust_vec_env, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
