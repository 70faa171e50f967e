//! The wavebreak learner service: the distributed side of training.
//!
//! Workers (crate `worker`) connect over gRPC, receive an assignment and the newest policy, and
//! stream rollout batches back. This crate owns everything that touches the network on the
//! learner's side and nothing else: the PPO maths and the training loop live in `learner`, the
//! model in `sim`, the wire types and their conversions in `proto`, the command line in
//! `learner-cli` and the run itself in `run`. Read it like mini-redis: [`serve`] is the entry point, one function over a
//! bound listener and a shutdown future.
//!
//! # Layout
//! - [`serve`]: `serve(listener, config, observer, shutdown)`: starts the gRPC server and runs
//!   `learner`'s training loop over the workers' batches, watched by the run's observer
//!   (`run::observer::RunObserver`, the same as in process).
//! - [`gather`]: where an update's batches come from on this path: the sync barrier and the
//!   async lag window over the accepted batches, and the publication of each new version (the
//!   `learner::BatchSource` of the distributed path).
//! - [`service`]: the `wavebreak.v1.Learner` gRPC service, one session task per worker stream.
//!   A session converts every envelope it receives into a plain [`proto::WorkerMsg`] and matches
//!   on that (the Join first, then batches and heartbeats); it never touches protobuf's oneof.
//! - [`state`]: the state the sessions, the gather and the run share, as mini-redis keeps its
//!   `Db`: [`state::Shared`] (settings, the assignment template, counters, the registry, the
//!   published version, the channel of accepted batches, the policy history, the credentials).
//! - [`validate`]: the checks every batch passes before it may touch the model (shapes, bounds,
//!   the episode flags against the scenario's time limit), reject reasons.
//! - [`registry`]: the workers, their liveness and what they were sent.
//! - [`auth`]: who may open a stream and under which name: the bearer-token interceptor (one
//!   shared token, constant-time compare, or a tokens file binding each worker's name to its own
//!   token, reloaded every second) and the client-certificate names of mutual TLS.
//! - [`status`]: the reject counters (the status snapshot itself is `run::status`).
//!
//! The run file, the run directory, the observer and the status are the `run` crate's: this
//! crate takes a prepared run (`run::rundir::prepare`) and keeps only the service.

pub mod auth;
pub mod gather;
pub mod registry;
pub mod serve;
pub mod service;
pub mod state;
pub mod status;
pub mod validate;
