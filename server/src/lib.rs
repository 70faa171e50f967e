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
//! - [`train`]: `learner train`, the training service and its local workers.
//! - [`logging`]: tracing set-up shared by the subcommands.

pub mod logging;
pub mod plot;
pub mod simulate;
pub mod train;

/// Errors that mean "the user gave bad input" (exit code 2) rather than a failure while running.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct UsageError(pub String);

/// Maps an error to the process exit code: 2 for bad input (configuration, scenario, flags), 1 otherwise.
pub fn exit_code(err: &anyhow::Error) -> u8 {
    let bad_input = err.chain().any(|cause| {
        cause.is::<UsageError>() || cause.is::<sim::ConfigError>()
    });
    if bad_input { 2 } else { 1 }
}
