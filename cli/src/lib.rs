//! The library behind the `learner` command: one module per subcommand, and what they share.
//!
//! The service itself (gRPC, validation, the worker registry) is the `server` crate and the
//! training loop is `learner::train`; this crate parses flags, loads scenarios (the one place a
//! data scenario is resolved, [`ngsim_scenario::load`]), wires the dashboard, prints and writes
//! results.
//!
//! # Layout
//! - [`train`]: `learner train`: flags, the default run (the service with in-process workers,
//!   or `--local` in this process), the progress line, the final comparison (summary.json);
//!   [`train::live`] feeds the dashboard.
//! - [`simulate`]: `learner simulate`, one episode to CSV, JSON and a time-space PNG.
//! - [`eval`]: `learner eval`, a checkpoint against the baselines on held-out seeds;
//!   [`eval::baselines`] (no control, constant speed, the density rule, FollowerStopper, PI) and
//!   [`eval::report`] (tables in CSV and Markdown, the paper's Table 1, paired differences).
//! - [`paper`]: `learner paper`, the whole reproduction: training, evaluation, report folder.
//! - [`ngsim_scenario`]: data-driven scenarios (`[data]`: a measured NGSIM site) resolved into
//!   sim scenarios; every tool loads its scenario through [`ngsim_scenario::load`].
//! - [`fit_fd`]: `learner fit-fd`, the fitted Greenshields diagram of a site and its PNG.
//! - [`replay`]: `learner replay`, the model without control against a measured field.
//! - [`health`]: `learner health`, the gRPC health probe used by container healthchecks.
//! - [`plot`]: PNG figures drawn with plotters (time-space diagrams, fits).
//! - [`progress`]: progress bars (plain lines off a terminal) of the long-running tools.
//! - [`logging`]: tracing set-up shared by the subcommands.

pub mod eval;
pub mod fit_fd;
pub mod health;
pub mod logging;
pub mod ngsim_scenario;
pub mod paper;
pub mod plot;
pub mod progress;
pub mod replay;
pub mod simulate;
pub mod train;

/// Errors that mean "the user gave bad input" (exit code 2) rather than a failure while running.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct UsageError(pub String);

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
