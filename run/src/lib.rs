//! A wavebreak training run, the same for every front end: the `learner` CLI, the service
//! (`server::serve`) and the Python package build on this crate, so a run is kept one way.
//!
//! # Layout
//! - [`config`]: the run file ([`config::RunConfig`]: `learner::TrainConfig` plus
//!   `[distributed]`; `server/default-run.toml` and the other shipped run files).
//! - [`rundir`]: the run directory ([`rundir::prepare`]: resume or set the earlier run aside,
//!   config.toml, the checkpoint store; atomic writes, updates.jsonl).
//! - [`observer`]: [`observer::RunObserver`], the one observer of the training loop on both
//!   paths (status.json, updates.jsonl, the dashboard feed, the progress hook);
//!   [`status`] is the status it keeps, [`live`] the dashboard feed and server.
//! - [`local`]: the in-process path (`learner::Trainer::run` over `learner::LocalSource`).
//! - [`scenario`]: scenario loading, once, data scenarios (`[data]`, a measured NGSIM site)
//!   included ([`scenario::load`], [`scenario::load_for_run`]).
//! - [`eval`]: evaluation on held-out seeds, checkpoint loading, the baselines
//!   ([`eval::baselines`]), the metric table ([`eval::metrics`]) and the reports
//!   ([`eval::report`]); [`summary`] is the end-of-run comparison (summary.json).
//! - [`render`]: what `learner simulate` writes for one episode and the RGB time-space picture;
//!   [`plot`] draws the figures (plotters), [`progress`] shows long jobs' progress.
//!
//! It knows nothing of gRPC: the service depends on it, not the other way round.

pub mod config;
pub mod eval;
pub mod live;
pub mod local;
pub mod observer;
pub mod plot;
pub mod progress;
pub mod render;
pub mod rundir;
pub mod scenario;
pub mod status;
pub mod summary;

/// Errors that mean "the user gave bad input" (exit code 2) rather than a failure while running.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct UsageError(pub String);
