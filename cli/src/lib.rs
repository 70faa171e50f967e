//! The library behind the `learner` command: one module per subcommand, and what they share.
//!
//! The service itself (gRPC, validation, the worker registry) is the `server` crate, the
//! training loop is `learner::train`, and the run (run file and directory, the one observer,
//! scenario loading, evaluation, the baselines, rendering) is the `run` crate; this crate
//! parses flags, wires them to those, and prints results.
//!
//! # Layout
//! - [`train`]: `learner train`: flags, the default run (the service with in-process workers,
//!   or `--local` in this process), the progress line.
//! - [`simulate`]: `learner simulate`, one episode to CSV, JSON and a time-space PNG.
//! - [`eval`]: `learner eval`, a checkpoint against the baselines on held-out seeds
//!   (`run::eval`, `run::eval::baselines`, `run::eval::report`).
//! - [`paper`]: `learner paper`, the whole reproduction: training, evaluation, report folder.
//! - [`fit_fd`]: `learner fit-fd`, the fitted Greenshields diagram of a site and its PNG.
//! - [`replay`]: `learner replay`, the model without control against a measured field.
//! - [`health`]: `learner health`, the gRPC health probe used by container healthchecks.
//! - [`logging`]: tracing set-up shared by the subcommands.

pub mod eval;
pub mod fit_fd;
pub mod health;
pub mod logging;
pub mod paper;
pub mod replay;
pub mod simulate;
pub mod train;

pub use run::UsageError;

/// Maps an error to the process exit code: 2 for bad input (configuration, scenario, flags), 1 otherwise.
pub fn exit_code(err: &anyhow::Error) -> u8 {
    let bad_input = err.chain().any(|cause| {
        cause.is::<UsageError>()
            || cause.is::<sim::ConfigError>()
            || cause.is::<ngsim::DataError>()
            || cause.is::<sim::simd::SimdError>()
    });
    if bad_input { 2 } else { 1 }
}
