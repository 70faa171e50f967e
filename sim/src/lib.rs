//! `sim`: the LWR PDE-ODE traffic model with autonomous vehicles (AVs) as moving bottlenecks,
//! validated against exact Riemann solutions, and the reinforcement-learning environment built
//! on it (observation, action, reward and metrics of the paper's MDP, section 3;
//! docs/scenarios.md, "The environment").
//!
//! Human traffic is the LWR conservation law rho_t + f(rho)_x = 0 with the Greenshields flux,
//! solved by the Godunov (supply/demand) scheme; each AV is an ODE dy/dt = min(V, v(rho(y+)))
//! whose flux constraint is captured by the conservative reconstruction of Chalons, Delle
//! Monache & Goatin (2017). Scenarios are TOML files (`scenarios/*.toml`, embedded).
//!
//! This crate must not know about anything but the model: no IO except reading a scenario file,
//! no async, no neural networks, no network. Randomness comes only from explicit seeds.
//!
//! # Layout
//! - [`arz`]: the second-order Aw-Rascle-Zhang model with relaxation, its exact Riemann solvers
//!   (classical and with AVs as moving bottlenecks), scheme and persistent noise (not yet wired
//!   into [`Env`]).
//! - [`flux`]: the Greenshields diagram, demand/supply, capacity scaling, the AV constraint
//!   (F_alpha, rho_check, rho_hat).
//! - [`riemann`]: exact Riemann solvers, classical and constrained by an AV (the test reference).
//! - `scenario`: the TOML schema, validation into [`Scenario`], [`ConfigError`], built-ins.
//! - `solver`: struct-of-arrays state and the PDE step (Godunov + AV reconstruction).
//! - `metrics`: [`StepMetrics`], the reward, the observation, [`EpisodeSummary`].
//! - `env`: [`Simulation`] (raw PDE access), [`Env`] (Gymnasium-like), [`ActionError`].
//! - `vec_env`: [`VecEnv`], batched environments with auto-reset and no allocation per step.
//! - `record`: [`run_episode`] and [`EpisodeRecord`] for `learner simulate`.

pub mod arz;
pub mod flux;
pub mod riemann;

mod env;
mod metrics;
mod record;
mod scenario;
mod solver;
mod vec_env;

pub use env::{ActionError, Env, Simulation, StepOutcome};
pub use metrics::{
    Deviation, EpisodeSummary, FuelModel, OBS_RANGE, ObsFrame, Physical, RewardSpec, StepMetrics,
};
pub use record::{AvSample, EpisodeRecord, run_episode};
pub use scenario::{
    BoundaryKind, ConfigError, DEFAULT_REWARD_WEIGHTS, DEFAULT_SENSORS, DEFAULT_SUBSTEPS,
    MAX_PROFILE_BINS, ModelKind, Scenario, ScenarioResolver, set_scenario_resolver,
};
pub use vec_env::{VecEnv, episode_seed};
