//! The training loop, written once: [`Trainer::run`] turns batches from a [`BatchSource`] into
//! PPO updates, publishes each new version back to the source, checkpoints and scores, and tells
//! an [`Observer`] what happened.
//!
//! Where the batches come from is the only thing that differs between the two ways to train:
//! - [`LocalSource`] collects them in this process: `batches_per_update` collectors of `n_envs`
//!   environments each, on threads of their own, seeded exactly as the learner service seeds the
//!   workers that join it ([`stream_seeds`]), so `learner train --local` trains on the batches
//!   the default distributed run would gather;
//! - the learner service's source (`server::gather`) waits for the workers' batches (the sync
//!   barrier or the async lag window) and pushes each version to them over gRPC.
//!
//! One update uses `batches_per_update` batches of `n_envs x rollout_steps` samples on both
//! paths ([`TrainConfig::batches_per_update`](crate::TrainConfig::batches_per_update)). The
//! loop, the update, the checkpoint score (the mean deterministic return on `eval_episodes` fixed
//! seeds, or the recent training episodes' mean return when `eval_episodes = 0`), the failure
//! policy (a failed update drops its batches, keeps the version and asks the source for new
//! ones; `max_failed_updates` in a row stop the run with a checkpoint of the last good version)
//! and the [`UpdateReport`] are the same.
//!
//! [`train_local_with`] is the loop over a [`LocalSource`] with checkpoints in
//! `<run_dir>/checkpoints` and a callback per update (`learner paper`'s runs and tests use it);
//! `learner train --local` and the benchmarks run the same [`Trainer::run`] over a
//! [`LocalSource`] through `run::local::train`, with the run's observer.
//!
//! Resume: the learner's state (parameters, Adam, normalisers, shuffling RNG, version, env steps)
//! is restored exactly from the newest good checkpoint ([`Trainer::new`]); the environments are
//! not (a `VecEnv` mid-episode has no saved state), so they restart with fresh seeds derived from
//! the master seed and the version the run resumed at.
//!
//! # Layout
//! - [`trainer`]: the loop ([`Trainer`]), its interfaces ([`BatchSource`], [`Observer`]), what
//!   it reports ([`UpdateReport`], [`FailedUpdate`], [`TrainOutcome`]), [`Limits`] and the
//!   failure policy;
//! - [`local`]: the in-process source [`LocalSource`] and [`train_local_with`];
//! - [`seeds`]: [`stream_seeds`], the seeds of each collection stream;
//! - [`eval`]: fixed-seed evaluation ([`evaluate`], [`deterministic_controller`], and over
//!   agents [`evaluate_agents`], [`deterministic_agent_controller`]; [`evaluate_policy`] and
//!   [`evaluate_no_control`] pick the layout; [`mean_return`]);
//! - [`episodes`]: the per-episode metric vocabulary ([`Metric`], [`EPISODE_METRICS`]) and
//!   [`EpisodeMeans`], generated from one list.

pub mod episodes;
pub mod eval;
pub mod local;
pub mod seeds;
pub mod trainer;

pub use episodes::{Better, EPISODE_METRICS, EpisodeMeans, Metric, Unit};
pub use eval::{
    deterministic_agent_controller, deterministic_controller, evaluate, evaluate_agents,
    evaluate_no_control, evaluate_policy, mean_return,
};
pub use local::{LocalSource, train_local_with};
pub use seeds::stream_seeds;
pub use trainer::{
    Batch, BatchRecord, BatchSource, FailedUpdate, Gathered, Limits, Observer, TrainError,
    TrainOutcome, Trainer, UpdateReport,
};
