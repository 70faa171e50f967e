//! The central wavebreak training service and the library behind the `learner` command.
//!
//! This crate owns everything that touches the network on the learner side (the gRPC service,
//! the worker registry, batch validation, authentication) and the command-line tools that write
//! files (simulate, train). The numerics live in `sim`, the PPO maths in `learner`; this crate
//! converts between them and the wire types of `proto` at the boundary.
//!
//! # Layout
//! - [`simulate`]: `learner simulate`, one episode to CSV, JSON and a time-space PNG.
//! - [`plot`]: PNG figures drawn with plotters (time-space diagrams).
//! - [`eval`]: `learner eval`, a checkpoint against the baselines on held-out seeds.
//! - [`baselines`]: no control, constant speed and the density rule.
//! - [`report`]: the tables (CSV, Markdown), the paper's Table 1 and relative changes.
//! - [`paper`]: `learner paper`, the whole reproduction: training, evaluation, report folder.
//! - [`ngsim_scenario`]: data-driven scenarios (`[data]`: a measured NGSIM site) resolved into
//!   sim scenarios; the one place the tools load scenarios through ([`ngsim_scenario::load`]).
//! - [`fit_fd`]: `learner fit-fd`, the fitted Greenshields diagram of a site and its PNG.
//! - [`replay`]: `learner replay`, the model without control against a measured field.
//! - [`train`]: `learner train`, flags and the default run (local workers, evaluation, summary).
//! - [`serve`]: `serve(listener, config, shutdown)`, the learner service as a library function;
//!   the trainer loop (sync barrier, async lag window, updates off the runtime, checkpoints).
//! - [`service`]: the `wavebreak.v1.Learner` gRPC service, one session task per worker stream.
//! - [`validate`]: the checks every batch passes before it may touch the model, reject reasons.
//! - [`registry`]: the workers, their liveness and what they were sent.
//! - [`auth`]: the bearer-token interceptor (constant-time compare).
//! - [`status`]: the status snapshot the dashboard reads, reject counters.
//! - [`live`]: feeds the `dashboard` crate (status, metrics.csv, TensorBoard, evaluation PNG).
//! - [`config`]: the run file: `TrainConfig` plus a `[distributed]` table.
//! - [`health`]: `learner health`, the gRPC health probe used by container healthchecks.
//! - [`logging`]: tracing set-up shared by the subcommands.

pub mod auth;
pub mod baselines;
pub mod config;
pub mod eval;
pub mod fit_fd;
pub mod health;
pub mod live;
pub mod logging;
pub mod ngsim_scenario;
pub mod paper;
pub mod plot;
pub mod progress;
pub mod registry;
pub mod replay;
pub mod report;
pub mod serve;
pub mod service;
pub mod simulate;
pub mod status;
pub mod train;
pub mod validate;

/// Errors that mean "the user gave bad input" (exit code 2) rather than a failure while running.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct UsageError(pub String);

/// Maps an error to the process exit code: 2 for bad input (configuration, scenario, flags), 1 otherwise.
pub fn exit_code(err: &anyhow::Error) -> u8 {
    let bad_input = err.chain().any(|cause| {
        cause.is::<UsageError>() || cause.is::<sim::ConfigError>() || cause.is::<ngsim::DataError>()
    });
    if bad_input { 2 } else { 1 }
}
