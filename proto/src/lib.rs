//! The wire types of the wavebreak learner/worker protocol (package `wavebreak.v1`).
//!
//! This is the only crate that knows protobuf: it holds the prost messages and tonic stubs
//! generated from `proto/wavebreak/v1/*.proto`, the descriptor set for gRPC reflection, the
//! protocol constants, and the `From`/`TryFrom` conversions between wire messages and the
//! `learner`/`sim` types or the plain control types of [`control`], so `server` and `worker`
//! never touch a protobuf field by hand. The two envelopes of a session become the plain enums
//! [`WorkerMsg`] and [`LearnerMsg`] ([`envelope`]), so neither side matches protobuf's oneof
//! either: a session receives an envelope, converts it with `TryFrom` and matches on the enum,
//! as mini-redis parses a `Command` from a `Frame`. It knows nothing of tokio tasks, sockets,
//! validation policy or PPO.
//!
//! # Layout
//! - [`v1`]: generated messages, `learner_client::LearnerClient`, `learner_server::LearnerServer`.
//! - [`envelope`]: [`WorkerMsg`] (`Join`, `Batch`, `Heartbeat`) <-> [`v1::WorkerMessage`] and
//!   [`LearnerMsg`] (`Assignment`, `Policy`, `Rejected`, `Finished`) <-> [`v1::LearnerMessage`];
//!   from the wire they refuse an envelope whose `kind` is unset, and whatever the message inside
//!   refuses, with the [`convert::ConvertError`] naming the field
//!   ([`convert::ConvertError::is_in`] says which message it belongs to). Every plain message also
//!   goes straight into its envelope (`v1::LearnerMessage::from(Finished { .. })`).
//! - [`convert`]: `Rollout` <-> [`v1::RolloutBatch`], `EpisodeSummary` <-> [`v1::EpisodeMetrics`],
//!   and [`convert::ConvertError`], what every conversion from the wire refuses with.
//! - [`control`]: every other message of a session as a plain type: [`JoinRequest`],
//!   [`Assignment`] (with [`CollectMode`]), [`Heartbeat`], [`PolicyUpdate`], [`BatchRejected`]
//!   and [`Finished`] <-> [`v1::Join`], [`v1::Assignment`], [`v1::Heartbeat`],
//!   [`v1::PolicyUpdate`], [`v1::BatchRejected`], [`v1::Finished`]; from the wire they refuse
//!   what no peer may send (another protocol version, an unset mode, zero envs, a rejection with
//!   code OK, ...).
//! - constants: [`PROTOCOL_VERSION`], [`DEFAULT_MAX_MESSAGE_BYTES`], [`FILE_DESCRIPTOR_SET`].
//!
//! The protocol is described in docs/protocol.md.

pub mod control;
pub mod convert;
pub mod envelope;

pub use control::{
    Assignment, BatchRejected, CollectMode, Finished, Heartbeat, JoinRequest, PolicyUpdate,
};
pub use envelope::{LearnerMsg, WorkerMsg};

/// Generated protobuf messages and gRPC stubs of `wavebreak.v1`.
#[allow(missing_docs, clippy::all, clippy::pedantic)]
pub mod v1 {
    tonic::include_proto!("wavebreak.v1");
}

/// The protocol version this build speaks ([`v1::Join::protocol_version`]).
///
/// 2: `RolloutBatch.obs_stats` (field 18) is gone; the learner derives the statistics from the
/// batch's observations. A worker or learner of version 1 is refused at Join.
///
/// 3: batches over agents (`RolloutBatch.agent_counts`, `agent_envs`, `agent_ids`, fields
/// 19-21) for scenarios observed per AV. A version-2 worker would send a batch over agents
/// without them (or not parse the scenario), so it is refused at Join, as is a version-2
/// learner by a version-3 worker.
pub const PROTOCOL_VERSION: u32 = 3;

/// Default limit on one encoded gRPC message, both directions, both sides: 64 MiB.
///
/// tonic's default decode limit is 4 MiB, which a large batch (many envs, long rollouts) can
/// exceed; 64 MiB holds about 16 million floats and still bounds what a hostile peer can make us
/// allocate per message.
pub const DEFAULT_MAX_MESSAGE_BYTES: usize = 64 * 1024 * 1024;

/// Encoded `FileDescriptorSet` of the protocol, for tonic-reflection.
pub const FILE_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/wavebreak_descriptor.bin"));

/// Metadata key of the shared-secret token (`authorization: Bearer <token>`).
pub const AUTHORIZATION_HEADER: &str = "authorization";
