//! `sim`: traffic models with autonomous vehicles (AVs) as moving bottlenecks, validated against
//! exact Riemann solutions, and the reinforcement-learning environment built on them
//! (observation, action, reward and metrics of the paper's MDP, section 3; docs/scenarios.md,
//! "The environment").
//!
//! Human traffic is a macroscopic PDE, in one of two models. The default run, and the model of
//! interest, is the second-order Aw-Rascle-Zhang model with relaxation (`arz`; `[model] kind =
//! "arz"`), where uniform flow is unstable and stop-and-go waves sustain themselves. The paper's
//! model is the first-order LWR conservation law rho_t + f(rho)_x = 0 with the Greenshields flux
//! (`lwr`; Godunov, supply/demand), which is also what a scenario file without a `[model]` table
//! gets. Each AV is an ODE dy/dt = min(V, v(rho(y+))) and a moving bottleneck: its cell is cut
//! at the AV, with the constrained flux through the cut (`avcell`), so that an AV is a vehicle
//! of the flow and one that cannot be passed lets no vehicle through. Scenarios are TOML files
//! (`scenarios/*.toml`, embedded).
//!
//! This crate must not know about anything but the model: no IO except reading a scenario file,
//! no async, no neural networks, no network. Randomness comes only from explicit seeds.
//!
//! # Layout
//! From the bottom of the module graph up (no module imports one above it):
//! - `scenario::config`: the runtime configuration the models read (plain data), with the
//!   specifications it holds: `metrics::{reward, observation, units, fuel}`, `vehicles::spec`,
//!   `scenario::profile` (boundary time profiles), and the models' own parameters
//!   ([`flux`], `arz::params`).
//! - `state`: the struct-of-arrays state of a batch of environments and the view of one.
//! - [`lwr`]: the first-order model: [`flux`] (the Greenshields diagram, demand/supply, the AV
//!   constraint), [`riemann`] (exact Riemann solvers, classical and with an AV: the test
//!   reference), its speed field and its PDE step (Godunov + the AV reconstruction).
//!   `sim::flux` and `sim::riemann` are re-exports of `sim::lwr::flux` and `sim::lwr::riemann`.
//! - [`arz`]: the second-order Aw-Rascle-Zhang model with relaxation, its exact Riemann solvers
//!   (classical and with AVs as moving bottlenecks), scheme and persistent noise; `arz::road`
//!   is its step as a scenario's road.
//! - `arrivals`: AVs that enter with the traffic (`[inflow] av_share`) and AVs that leave at
//!   the exit: which admitted vehicle labels are AVs, where they enter, the AV slots' ids.
//! - `solver`: what the models share: reset, the speed field, and the PDE step dispatched to the
//!   scenario's model (a third model is a new module folder), then the arrivals.
//! - `metrics`: [`StepMetrics`] and the reward, the observation row, [`EpisodeSummary`].
//! - [`vehicles`]: vehicle labels from Newell's cumulative counts N(x, t): every vehicle's
//!   trajectory, speed and fuel, and travel times ([`Vehicles`]), for the per-vehicle metrics.
//! - `scenario`: the TOML schema, validation into [`Scenario`], [`ConfigError`], built-ins.
//! - `env`: [`Simulation`] (raw PDE access), [`Env`] (Gymnasium-like), [`ActionError`].
//! - `agents`: the per-AV observation (`[control] observation = "agent"`) and the buffers of
//!   environments with a variable number of agents ([`Agents`], [`AgentStep`]).
//! - `vec_env`: [`VecEnv`], batched environments with auto-reset and no allocation per step.
//! - `record`: [`run_episode`] and [`EpisodeRecord`] for `learner simulate`.
//! - [`simd`]: the PDE steps' hot loops compiled for baseline x86-64, AVX2 and AVX-512 and
//!   dispatched at run time on what the CPU has, with bit-identical results.

mod agents;
mod arrivals;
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
mod state;
mod vec_env;

pub use agents::{AgentStep, Agents};
pub use arrivals::ARRIVAL_STREAM;
pub use env::{ActionError, Env, Simulation, StepOutcome};
pub use metrics::{
    AgentReward, Deviation, EpisodeSummary, FuelModel, OBS_RANGE, ObsFrame, ObsKind, Physical,
    RewardSpec, StepMetrics,
};
pub use record::{AvSample, AvTrack, EpisodeRecord, run_agent_episode, run_episode};
pub use scenario::{
    AGENT_WINDOW, AvMode, BoundaryKind, ConfigError, DEFAULT_REWARD_WEIGHTS, DEFAULT_SENSORS,
    DEFAULT_SUBSTEPS, MAX_PROFILE_BINS, ModelKind, Scenario,
};
pub use vec_env::{SPLITMIX64_GAMMA, VecEnv, episode_seed, splitmix64, splitmix64_mix};
pub use vehicles::{Trips, Vehicles};
