//! `sim`: traffic models with autonomous vehicles (AVs) as moving bottlenecks (the LWR PDE-ODE
//! model of the paper and the second-order Aw-Rascle-Zhang model), validated against exact
//! Riemann solutions, and the reinforcement-learning environment built on them (observation,
//! action, reward and metrics of the paper's MDP, section 3; docs/scenarios.md, "The
//! environment").
//!
//! Human traffic is a macroscopic PDE: the first-order LWR conservation law rho_t + f(rho)_x = 0
//! with the Greenshields flux (Godunov, supply/demand), or the second-order Aw-Rascle-Zhang
//! model with relaxation, where stop-and-go waves sustain themselves (`arz`; the default run's
//! model). Each AV is an ODE dy/dt = min(V, v(rho(y+))) and a moving bottleneck: its cell is cut
//! at the AV, with the constrained flux through the cut (`avcell`), so that an AV is a vehicle
//! of the flow and one that cannot be passed lets no vehicle through. Scenarios are TOML files (`scenarios/*.toml`, embedded).
//!
//! This crate must not know about anything but the model: no IO except reading a scenario file,
//! no async, no neural networks, no network. Randomness comes only from explicit seeds.
//!
//! # Layout
//! - [`lwr`]: the first-order model: [`flux`] (the Greenshields diagram, demand/supply, the AV
//!   constraint), [`riemann`] (exact Riemann solvers, classical and with an AV: the test
//!   reference) and its PDE step (Godunov + the AV reconstruction). `sim::flux` and
//!   `sim::riemann` are re-exports of `sim::lwr::flux` and `sim::lwr::riemann`.
//! - [`arz`]: the second-order Aw-Rascle-Zhang model with relaxation, its exact Riemann solvers
//!   (classical and with AVs as moving bottlenecks), scheme and persistent noise; `arz::road`
//!   is its step as a scenario's road.
//! - `scenario`: the TOML schema, validation into [`Scenario`], [`ConfigError`], built-ins.
//! - `solver`: what the models share: the struct-of-arrays state, reset, capacity zones, and the
//!   PDE step dispatched to the scenario's model (a third model is a new module folder).
//! - `metrics`: [`StepMetrics`], the reward, the observation, [`EpisodeSummary`].
//! - [`vehicles`]: vehicle labels from Newell's cumulative counts N(x, t): every vehicle's
//!   trajectory, speed and fuel, and travel times ([`Vehicles`]), for the per-vehicle metrics.
//! - `env`: [`Simulation`] (raw PDE access), [`Env`] (Gymnasium-like), [`ActionError`].
//! - `vec_env`: [`VecEnv`], batched environments with auto-reset and no allocation per step.
//! - `record`: [`run_episode`] and [`EpisodeRecord`] for `learner simulate`.
//! - [`simd`]: the PDE steps' hot loops compiled for baseline x86-64, AVX2 and AVX-512 and
//!   dispatched at run time on what the CPU has, with bit-identical results.

pub mod arz;
mod avcell;
pub mod lwr;
pub mod simd;
pub mod vehicles;
pub use lwr::{flux, riemann};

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
    MAX_PROFILE_BINS, ModelKind, Scenario,
};
pub use vec_env::{SPLITMIX64_GAMMA, VecEnv, episode_seed, splitmix64, splitmix64_mix};
pub use vehicles::{Trips, Vehicles};
