//! `learner`: PPO actor-critic on candle (CPU) for the wavebreak traffic-control problem: the
//! policy, the update, the observation normaliser, versioned weights, checkpoints, and the
//! training loop over a source of batches (in-process collectors, or the learner service's
//! remote workers).
//!
//! It follows CleanRL's `ppo_continuous_action.py`: Gaussian policy with a state-independent
//! log-std, GAE, clipped surrogate, optional value clipping, entropy bonus, per-minibatch advantage
//! normalisation, global gradient-norm clipping, Adam (eps 1e-5) with linear learning-rate
//! annealing, observation and reward normalisation. What candle-nn lacks (orthogonal init,
//! gradient clipping, an Adam whose moments can be saved) is written here, small and tested.
//!
//! This crate knows nothing of the network, gRPC or async: the server implements
//! [`BatchSource`] over its workers (it broadcasts the bytes of [`PolicyWeights::to_bytes`] and
//! hands the loop the [`Rollout`]s they produced with [`Collector`]); everything here is
//! synchronous, seeded and deterministic.
//!
//! # Layout
//! - [`config`]: [`PpoConfig`], [`TrainConfig`] (serde/TOML, validated), [`ConfigError`].
//! - [`init`]: orthogonal initialisation.
//! - [`normalize`]: [`RunningMeanStd`], mergeable across workers (parallel Welford).
//! - [`optim`]: [`Adam`] with saveable moments, global gradient-norm clipping.
//! - [`weights`]: [`PolicyWeights`] (safetensors bytes with format and policy versions), [`PolicyArch`].
//! - [`policy`]: [`Policy`], batched inference without candle; action conventions (joint action,
//!   clipping, initial mean) are documented there.
//! - [`model`]: the trainable actor-critic on candle and the PPO loss as a function of tensors.
//! - `step` (private): the update's minibatch step, the same arithmetic as `model`'s graph and
//!   its backward, bit for bit, without the graph (candle's `matmul` for the products, loops for
//!   the rest); `partner` (private): its actor's and critic's halves on one thread or two.
//! - [`rollout`]: [`Rollout`] (one batch, `[steps, envs, ...]`) and GAE.
//! - [`agent_gae`]: GAE over agents that enter and leave (each AV's lifetime its own
//!   trajectory, an exit terminal, the time limit a truncation): [`compute_agent_gae`], which
//!   the update runs on a [`Rollout`] over agents (one shared policy for every AV; its agent
//!   layout and lifetimes are checked in `lifetime.rs`, [`Rollout::check_lifetimes`]).
//! - [`trust`]: what the learner recomputes and bounds in a rollout from the network.
//! - [`ppo`]: [`PpoLearner`] and the update, [`UpdateStats`], [`LearnerError`].
//! - [`checkpoint`]: atomic checkpoint directories, retention, fallback past corrupt ones.
//! - [`collect`]: [`Collector`], `VecEnv` + `Policy` -> `Rollout` with reused buffers.
//! - [`train`]: the training loop, once ([`Trainer::run`] over a [`BatchSource`]); the
//!   in-process source [`LocalSource`] and [`train_local_with`]; seed derivation
//!   ([`stream_seeds`]); fixed-seed evaluation ([`evaluate`]); the per-episode metric vocabulary
//!   ([`Metric`], [`EPISODE_METRICS`]) and [`EpisodeMeans`].

pub mod agent_gae;
pub mod checkpoint;
pub mod collect;
pub mod config;
pub mod init;
mod lifetime;
pub mod model;
pub mod normalize;
pub mod optim;
mod partner;
pub mod policy;
pub mod ppo;
pub mod rollout;
mod step;
pub mod train;
pub mod trust;
pub mod weights;

pub use agent_gae::{AgentGaeError, AgentSteps, compute_agent_gae};
pub use checkpoint::{
    CHECKPOINT_FORMAT_VERSION, CheckpointError, CheckpointMeta, CheckpointStore, Resumable,
};
pub use collect::{CollectError, Collector};
pub use config::{Activation, ConfigError, PpoConfig, TrainConfig};
pub use normalize::RunningMeanStd;
pub use optim::Adam;
pub use policy::{ActBatch, ActMode, Policy, PolicyError};
pub use ppo::{LearnerError, PpoLearner, UpdateStats};
pub use rollout::{Rollout, RolloutError, compute_gae};
pub use train::{
    Batch, BatchRecord, BatchSource, Better, EPISODE_METRICS, EpisodeMeans, FailedUpdate, Gathered,
    Limits, LocalSource, Metric, Observer, TrainError, TrainOutcome, Trainer, Unit, UpdateReport,
    deterministic_agent_controller, deterministic_controller, evaluate, evaluate_agents,
    evaluate_no_control, evaluate_policy, mean_return, stream_seeds, train_local_with,
};
pub use weights::{PolicyArch, PolicyWeights, WEIGHTS_FORMAT_VERSION, WeightsError};
