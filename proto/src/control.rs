//! The control messages of a session as plain Rust types: the worker's [`JoinRequest`] and
//! [`Heartbeat`], the learner's [`Assignment`] (with its [`CollectMode`]), [`PolicyUpdate`],
//! [`BatchRejected`] and [`Finished`]. Every message of a session other than a rollout batch
//! ([`crate::convert`]) converts here.
//!
//! Going to the wire never fails (counts above `u32::MAX` saturate, as in [`crate::convert`]).
//! Coming from the wire, unlike the rollout conversions, these refuse what no peer of this
//! protocol version may send: a Join of another protocol version or offering no environments, an
//! Assignment with an unset or unknown collection mode, no environments, no steps, or a number
//! this machine cannot hold, a BatchRejected whose code is OK or no gRPC code at all. The
//! [`ConvertError`] names the field, the value and what was expected. A PolicyUpdate, a Finished
//! and a Heartbeat hold nothing a peer could get wrong at this level, so they convert with
//! `From`: whether the weights load is the worker's question (`learner::Policy::from_bytes`).
//! What a run asks of a worker on top of that (enough environments for its minibatches, a name
//! that is not quarantined) is the learner service's decision, made on the converted type.

use std::fmt::Display;

use prost::bytes::Bytes;

use crate::convert::{ConvertError, saturate_u32};
use crate::{PROTOCOL_VERSION, v1};

/// How a worker collects after a policy update ([`v1::CollectMode`] without its unset value).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CollectMode {
    /// One batch per PolicyUpdate received, then wait for the next one (on-policy).
    Sync,
    /// Batches back to back, switching to the newest weights between batches.
    Async,
}

/// A worker's introduction ([`v1::Join`]); the wire message carries [`PROTOCOL_VERSION`].
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct JoinRequest {
    /// Name for logs and the dashboard (the host name by default); not an identity.
    pub name: String,
    /// Most environments the worker can host (at least 1; the learner may assign fewer).
    pub max_envs: usize,
}

/// What the learner asks a worker to simulate ([`v1::Assignment`]); valid until the stream ends.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Assignment {
    /// This stream's worker id; every batch repeats it.
    pub worker_id: u64,
    /// The scenario as TOML text (`sim::Scenario::to_toml_string`).
    pub scenario_toml: String,
    /// Environments to run (at least 1, at most the Join's `max_envs`).
    pub n_envs: usize,
    /// Control steps per environment in each batch (at least 1).
    pub rollout_steps: usize,
    /// Seed of the worker's vector of environments.
    pub env_seed: u64,
    /// Seed of the worker's action sampling.
    pub action_seed: u64,
    /// Synchronous or asynchronous collection.
    pub mode: CollectMode,
    /// Seconds between the heartbeats the learner expects.
    pub heartbeat_secs: u32,
    /// Largest encoded message, in bytes, the learner accepts on this stream.
    pub max_message_bytes: usize,
}

/// A worker's liveness signal ([`v1::Heartbeat`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Heartbeat {
    /// The worker's clock, milliseconds since the Unix epoch (for logs only).
    pub unix_millis: u64,
}

/// Policy weights to act with from now on ([`v1::PolicyUpdate`]).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct PolicyUpdate {
    /// 0 for the initial weights, +1 at every PPO update.
    pub version: u64,
    /// `learner::PolicyWeights::to_bytes`; moved to and from the wire, never copied (the
    /// learner shares one buffer among all its streams).
    pub weights: Bytes,
}

/// A batch the learner did not use while the stream goes on ([`v1::BatchRejected`]).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct BatchRejected {
    /// `RolloutBatch.sequence` of the rejected batch.
    pub sequence: u64,
    /// The gRPC status code that fits (never [`tonic::Code::Ok`]).
    pub code: tonic::Code,
    /// Short machine-readable reason, e.g. `stale_version`.
    pub reason: String,
    /// Human-readable explanation.
    pub message: String,
}

/// Training is over ([`v1::Finished`]): the worker closes its stream and exits successfully.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Finished {
    /// The final policy version.
    pub version: u64,
}

impl From<CollectMode> for v1::CollectMode {
    fn from(m: CollectMode) -> Self {
        match m {
            CollectMode::Sync => v1::CollectMode::Sync,
            CollectMode::Async => v1::CollectMode::Async,
        }
    }
}

impl From<JoinRequest> for v1::Join {
    fn from(j: JoinRequest) -> Self {
        v1::Join {
            name: j.name,
            max_envs: saturate_u32(j.max_envs),
            protocol_version: PROTOCOL_VERSION,
        }
    }
}

impl TryFrom<v1::Join> for JoinRequest {
    type Error = ConvertError;

    /// Refuses another protocol version first: the rest of such a Join means nothing here.
    fn try_from(j: v1::Join) -> Result<Self, Self::Error> {
        if j.protocol_version != PROTOCOL_VERSION {
            return Err(ConvertError::ProtocolVersion {
                ours: PROTOCOL_VERSION,
                theirs: j.protocol_version,
            });
        }
        Ok(JoinRequest {
            name: j.name,
            max_envs: count("Join.max_envs", j.max_envs)?,
        })
    }
}

impl From<Assignment> for v1::Assignment {
    fn from(a: Assignment) -> Self {
        v1::Assignment {
            worker_id: a.worker_id,
            scenario_toml: a.scenario_toml,
            n_envs: saturate_u32(a.n_envs),
            rollout_steps: saturate_u32(a.rollout_steps),
            env_seed: a.env_seed,
            action_seed: a.action_seed,
            mode: v1::CollectMode::from(a.mode) as i32,
            heartbeat_secs: a.heartbeat_secs,
            max_message_bytes: u64::try_from(a.max_message_bytes).unwrap_or(u64::MAX),
        }
    }
}

impl TryFrom<v1::Assignment> for Assignment {
    type Error = ConvertError;

    fn try_from(a: v1::Assignment) -> Result<Self, Self::Error> {
        Ok(Assignment {
            mode: collect_mode("Assignment.mode", a.mode)?,
            n_envs: count("Assignment.n_envs", a.n_envs)?,
            rollout_steps: count("Assignment.rollout_steps", a.rollout_steps)?,
            max_message_bytes: fit(
                "Assignment.max_message_bytes",
                a.max_message_bytes,
                usize::MAX,
            )?,
            worker_id: a.worker_id,
            scenario_toml: a.scenario_toml,
            env_seed: a.env_seed,
            action_seed: a.action_seed,
            heartbeat_secs: a.heartbeat_secs,
        })
    }
}

impl From<Heartbeat> for v1::Heartbeat {
    fn from(h: Heartbeat) -> Self {
        v1::Heartbeat {
            unix_millis: h.unix_millis,
        }
    }
}

impl From<v1::Heartbeat> for Heartbeat {
    fn from(h: v1::Heartbeat) -> Self {
        Heartbeat {
            unix_millis: h.unix_millis,
        }
    }
}

impl From<PolicyUpdate> for v1::PolicyUpdate {
    fn from(p: PolicyUpdate) -> Self {
        v1::PolicyUpdate {
            version: p.version,
            weights: p.weights,
        }
    }
}

impl From<v1::PolicyUpdate> for PolicyUpdate {
    fn from(p: v1::PolicyUpdate) -> Self {
        PolicyUpdate {
            version: p.version,
            weights: p.weights,
        }
    }
}

impl From<BatchRejected> for v1::BatchRejected {
    fn from(r: BatchRejected) -> Self {
        v1::BatchRejected {
            sequence: r.sequence,
            code: r.code as i32,
            reason: r.reason,
            message: r.message,
        }
    }
}

impl TryFrom<v1::BatchRejected> for BatchRejected {
    type Error = ConvertError;

    fn try_from(r: v1::BatchRejected) -> Result<Self, Self::Error> {
        Ok(BatchRejected {
            code: reject_code("BatchRejected.code", r.code)?,
            sequence: r.sequence,
            reason: r.reason,
            message: r.message,
        })
    }
}

impl From<Finished> for v1::Finished {
    fn from(f: Finished) -> Self {
        v1::Finished { version: f.version }
    }
}

impl From<v1::Finished> for Finished {
    fn from(f: v1::Finished) -> Self {
        Finished { version: f.version }
    }
}

/// The wire number of a [`v1::CollectMode`], refusing the unset value and unknown numbers.
fn collect_mode(field: &'static str, raw: i32) -> Result<CollectMode, ConvertError> {
    let value = match v1::CollectMode::try_from(raw) {
        Ok(v1::CollectMode::Sync) => return Ok(CollectMode::Sync),
        Ok(v1::CollectMode::Async) => return Ok(CollectMode::Async),
        Ok(unset @ v1::CollectMode::Unspecified) => format!("{raw} ({})", unset.as_str_name()),
        Err(_) => format!("{raw} (no such CollectMode)"),
    };
    Err(ConvertError::Invalid {
        field,
        value,
        expected: format!(
            "{} ({}) or {} ({})",
            v1::CollectMode::Sync as i32,
            v1::CollectMode::Sync.as_str_name(),
            v1::CollectMode::Async as i32,
            v1::CollectMode::Async.as_str_name()
        ),
    })
}

/// The code of a refusal: a google.rpc.Code number other than 0 (OK, which refuses nothing).
fn reject_code(field: &'static str, raw: i32) -> Result<tonic::Code, ConvertError> {
    // tonic maps every unknown number to UNKNOWN; a number that does not come back is unknown.
    let code = tonic::Code::from_i32(raw);
    if code != tonic::Code::Ok && code as i32 == raw {
        return Ok(code);
    }
    let value = if code == tonic::Code::Ok {
        format!("{raw} (OK)")
    } else {
        format!("{raw} (no such gRPC code)")
    };
    Err(ConvertError::Invalid {
        field,
        value,
        expected: format!(
            "a gRPC code other than OK, {} ({:?}) to {} ({:?})",
            tonic::Code::Cancelled as i32,
            tonic::Code::Cancelled,
            tonic::Code::Unauthenticated as i32,
            tonic::Code::Unauthenticated
        ),
    })
}

/// A count of environments or steps: at least 1, and a `usize`.
fn count(field: &'static str, n: u32) -> Result<usize, ConvertError> {
    if n == 0 {
        return Err(ConvertError::Invalid {
            field,
            value: n.to_string(),
            expected: "at least 1".into(),
        });
    }
    fit(field, n, usize::MAX)
}

/// `value` as a `T` whose largest value is `max`, or the error naming the field (a u64 that does
/// not fit a usize on a 32-bit machine).
fn fit<S, T>(field: &'static str, value: S, max: T) -> Result<T, ConvertError>
where
    S: Copy + Display,
    T: TryFrom<S> + Display,
{
    T::try_from(value).map_err(|_| ConvertError::Invalid {
        field,
        value: value.to_string(),
        expected: format!("at most {max}"),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn assignment(mode: CollectMode) -> Assignment {
        Assignment {
            worker_id: 7,
            scenario_toml: "name = \"ring\"\n".into(),
            n_envs: 16,
            rollout_steps: 128,
            env_seed: u64::MAX,
            action_seed: 3,
            mode,
            heartbeat_secs: 5,
            max_message_bytes: crate::DEFAULT_MAX_MESSAGE_BYTES,
        }
    }

    fn wire_assignment() -> v1::Assignment {
        assignment(CollectMode::Sync).into()
    }

    fn invalid(field: &'static str, value: &str, expected: &str) -> ConvertError {
        ConvertError::Invalid {
            field,
            value: value.into(),
            expected: expected.into(),
        }
    }

    #[test]
    fn assignment_round_trips_in_both_modes() {
        for (mode, wire) in [
            (CollectMode::Sync, v1::CollectMode::Sync),
            (CollectMode::Async, v1::CollectMode::Async),
        ] {
            let a = assignment(mode);
            let w = v1::Assignment::from(a.clone());
            assert_eq!(w.mode, wire as i32);
            assert_eq!((w.worker_id, w.n_envs, w.rollout_steps), (7, 16, 128));
            assert_eq!(
                (w.env_seed, w.action_seed, w.heartbeat_secs),
                (u64::MAX, 3, 5)
            );
            assert_eq!(w.max_message_bytes, crate::DEFAULT_MAX_MESSAGE_BYTES as u64);
            assert_eq!(w.scenario_toml, a.scenario_toml);
            assert_eq!(Assignment::try_from(w), Ok(a));
        }
    }

    #[test]
    fn assignment_goes_out_as_a_learner_message() {
        let m = v1::LearnerMessage::from(assignment(CollectMode::Async));
        let Some(v1::learner_message::Kind::Assignment(w)) = m.kind else {
            panic!("not an assignment: {m:?}");
        };
        assert_eq!(Assignment::try_from(w), Ok(assignment(CollectMode::Async)));
    }

    #[test]
    fn counts_above_u32_saturate_on_the_wire() {
        let a = Assignment {
            n_envs: usize::MAX,
            rollout_steps: usize::MAX,
            ..assignment(CollectMode::Sync)
        };
        let w = v1::Assignment::from(a);
        assert_eq!((w.n_envs, w.rollout_steps), (u32::MAX, u32::MAX));
    }

    #[test]
    fn assignment_refuses_an_unset_mode() {
        let w = v1::Assignment {
            mode: v1::CollectMode::Unspecified as i32,
            ..wire_assignment()
        };
        let e = Assignment::try_from(w).unwrap_err();
        assert_eq!(
            e,
            invalid(
                "Assignment.mode",
                "0 (COLLECT_MODE_UNSPECIFIED)",
                "1 (COLLECT_MODE_SYNC) or 2 (COLLECT_MODE_ASYNC)"
            )
        );
        assert_eq!(
            e.to_string(),
            "field `Assignment.mode` is 0 (COLLECT_MODE_UNSPECIFIED), expected 1 \
             (COLLECT_MODE_SYNC) or 2 (COLLECT_MODE_ASYNC)"
        );
    }

    #[test]
    fn assignment_refuses_an_unknown_mode() {
        for raw in [3, -1, i32::MAX] {
            let w = v1::Assignment {
                mode: raw,
                ..wire_assignment()
            };
            assert_eq!(
                Assignment::try_from(w),
                Err(invalid(
                    "Assignment.mode",
                    &format!("{raw} (no such CollectMode)"),
                    "1 (COLLECT_MODE_SYNC) or 2 (COLLECT_MODE_ASYNC)"
                ))
            );
        }
    }

    #[test]
    fn assignment_refuses_zero_envs() {
        let w = v1::Assignment {
            n_envs: 0,
            ..wire_assignment()
        };
        let e = Assignment::try_from(w).unwrap_err();
        assert_eq!(e, invalid("Assignment.n_envs", "0", "at least 1"));
        assert_eq!(
            e.to_string(),
            "field `Assignment.n_envs` is 0, expected at least 1"
        );
    }

    #[test]
    fn assignment_refuses_zero_rollout_steps() {
        let w = v1::Assignment {
            rollout_steps: 0,
            ..wire_assignment()
        };
        assert_eq!(
            Assignment::try_from(w),
            Err(invalid("Assignment.rollout_steps", "0", "at least 1"))
        );
    }

    #[test]
    fn a_number_that_does_not_fit_is_refused_with_its_field() {
        // The check of a u64 that does not fit a usize, on a target type this machine can miss.
        let e = fit::<u64, u16>("Assignment.max_message_bytes", 70_000, u16::MAX).unwrap_err();
        assert_eq!(
            e.to_string(),
            "field `Assignment.max_message_bytes` is 70000, expected at most 65535"
        );
        assert_eq!(fit::<u64, u16>("x", 65_535, u16::MAX), Ok(65_535));
    }

    #[cfg(target_pointer_width = "32")]
    #[test]
    fn assignment_refuses_a_message_limit_above_usize() {
        let w = v1::Assignment {
            max_message_bytes: u64::MAX,
            ..wire_assignment()
        };
        assert_eq!(
            Assignment::try_from(w),
            Err(invalid(
                "Assignment.max_message_bytes",
                &u64::MAX.to_string(),
                &format!("at most {}", usize::MAX)
            ))
        );
    }

    #[cfg(target_pointer_width = "64")]
    #[test]
    fn a_message_limit_of_u64_max_fits_here() {
        let w = v1::Assignment {
            max_message_bytes: u64::MAX,
            ..wire_assignment()
        };
        assert_eq!(
            Assignment::try_from(w).map(|a| a.max_message_bytes),
            Ok(usize::MAX)
        );
    }

    #[test]
    fn join_round_trips_with_this_protocol_version() {
        let j = JoinRequest {
            name: "node-3".into(),
            max_envs: 8,
        };
        let w = v1::Join::from(j.clone());
        assert_eq!(w.protocol_version, PROTOCOL_VERSION);
        assert_eq!((w.name.as_str(), w.max_envs), ("node-3", 8));
        assert_eq!(JoinRequest::try_from(w), Ok(j));
    }

    #[test]
    fn join_max_envs_saturates_on_the_wire() {
        let w = v1::Join::from(JoinRequest {
            name: String::new(),
            max_envs: usize::MAX,
        });
        assert_eq!(w.max_envs, u32::MAX);
    }

    #[test]
    fn join_goes_out_as_a_worker_message() {
        let j = JoinRequest {
            name: "w".into(),
            max_envs: 2,
        };
        let m = v1::WorkerMessage::from(j.clone());
        let Some(v1::worker_message::Kind::Join(w)) = m.kind else {
            panic!("not a join: {m:?}");
        };
        assert_eq!(JoinRequest::try_from(w), Ok(j));
    }

    #[test]
    fn join_refuses_another_protocol_version() {
        let w = v1::Join {
            name: "old".into(),
            max_envs: 4,
            protocol_version: PROTOCOL_VERSION + 1,
        };
        let e = JoinRequest::try_from(w).unwrap_err();
        assert_eq!(
            e,
            ConvertError::ProtocolVersion {
                ours: PROTOCOL_VERSION,
                theirs: PROTOCOL_VERSION + 1
            }
        );
        // The worker recognises this refusal by these words.
        assert!(e.to_string().contains("protocol version"), "{e}");
        assert_eq!(
            e.to_string(),
            format!(
                "incompatible protocol version: field `Join.protocol_version` is {}, expected \
                 {PROTOCOL_VERSION}, the version this learner speaks",
                PROTOCOL_VERSION + 1
            )
        );
    }

    #[test]
    fn join_refuses_zero_envs() {
        let w = v1::Join {
            name: "empty".into(),
            max_envs: 0,
            protocol_version: PROTOCOL_VERSION,
        };
        let e = JoinRequest::try_from(w).unwrap_err();
        assert_eq!(e, invalid("Join.max_envs", "0", "at least 1"));
        assert_eq!(
            e.to_string(),
            "field `Join.max_envs` is 0, expected at least 1"
        );
    }

    #[test]
    fn join_checks_the_protocol_version_before_anything_else() {
        let w = v1::Join {
            name: String::new(),
            max_envs: 0,
            protocol_version: 0,
        };
        assert!(matches!(
            JoinRequest::try_from(w),
            Err(ConvertError::ProtocolVersion { theirs: 0, .. })
        ));
    }

    #[test]
    fn heartbeat_round_trips_and_goes_out_as_a_worker_message() {
        let h = Heartbeat {
            unix_millis: 1_700_000_000_123,
        };
        assert_eq!(Heartbeat::from(v1::Heartbeat::from(h)), h);
        let m = v1::WorkerMessage::from(h);
        let Some(v1::worker_message::Kind::Heartbeat(w)) = m.kind else {
            panic!("not a heartbeat: {m:?}");
        };
        assert_eq!(w.unix_millis, 1_700_000_000_123);
    }

    fn rejected() -> BatchRejected {
        BatchRejected {
            sequence: 41,
            code: tonic::Code::FailedPrecondition,
            reason: "stale_version".into(),
            message: "policy version 2 is no longer accepted".into(),
        }
    }

    #[test]
    fn policy_update_round_trips_without_copying_the_weights() {
        let weights = Bytes::from(vec![1u8, 2, 3, 250]);
        let p = PolicyUpdate {
            version: 12,
            weights: weights.clone(),
        };
        let w = v1::PolicyUpdate::from(p.clone());
        assert_eq!(w.version, 12);
        // The same buffer, not a copy of it, in both directions.
        assert_eq!(w.weights.as_ptr(), weights.as_ptr());
        let back = PolicyUpdate::from(w);
        assert_eq!(back.weights.as_ptr(), weights.as_ptr());
        assert_eq!(back, p);
    }

    #[test]
    fn policy_update_goes_out_as_a_learner_message() {
        let p = PolicyUpdate {
            version: 0,
            weights: Bytes::from_static(b"safetensors"),
        };
        let m = v1::LearnerMessage::from(p.clone());
        let Some(v1::learner_message::Kind::Policy(w)) = m.kind else {
            panic!("not a policy update: {m:?}");
        };
        assert_eq!(PolicyUpdate::from(w), p);
    }

    #[test]
    fn policy_update_with_empty_weights_converts() {
        // Whether the bytes are weights is the worker's question (it names the version).
        let w = v1::PolicyUpdate {
            version: 3,
            weights: Bytes::new(),
        };
        assert_eq!(
            PolicyUpdate::from(w),
            PolicyUpdate {
                version: 3,
                weights: Bytes::new()
            }
        );
    }

    #[test]
    fn finished_round_trips_and_goes_out_as_a_learner_message() {
        let f = Finished { version: u64::MAX };
        assert_eq!(Finished::from(v1::Finished::from(f)), f);
        let m = v1::LearnerMessage::from(Finished { version: 9 });
        let Some(v1::learner_message::Kind::Finished(w)) = m.kind else {
            panic!("not a finished: {m:?}");
        };
        assert_eq!(w.version, 9);
        assert_eq!(Finished::from(w), Finished { version: 9 });
    }

    #[test]
    fn batch_rejected_round_trips() {
        let r = rejected();
        let w = v1::BatchRejected::from(r.clone());
        // google.rpc.Code numbering on the wire.
        assert_eq!(w.code, 9);
        assert_eq!((w.sequence, w.reason.as_str()), (41, "stale_version"));
        assert_eq!(w.message, r.message);
        assert_eq!(BatchRejected::try_from(w), Ok(r));
    }

    #[test]
    fn batch_rejected_round_trips_every_code_but_ok() {
        for raw in 1..=16 {
            let r = BatchRejected {
                code: tonic::Code::from_i32(raw),
                ..rejected()
            };
            let w = v1::BatchRejected::from(r.clone());
            assert_eq!(w.code, raw);
            assert_eq!(BatchRejected::try_from(w), Ok(r));
        }
    }

    #[test]
    fn batch_rejected_goes_out_as_a_learner_message() {
        let m = v1::LearnerMessage::from(rejected());
        let Some(v1::learner_message::Kind::Rejected(w)) = m.kind else {
            panic!("not a rejection: {m:?}");
        };
        assert_eq!(BatchRejected::try_from(w), Ok(rejected()));
    }

    #[test]
    fn batch_rejected_refuses_code_ok() {
        let w = v1::BatchRejected {
            code: 0,
            ..rejected().into()
        };
        let e = BatchRejected::try_from(w).unwrap_err();
        assert_eq!(
            e,
            invalid(
                "BatchRejected.code",
                "0 (OK)",
                "a gRPC code other than OK, 1 (Cancelled) to 16 (Unauthenticated)"
            )
        );
        assert_eq!(
            e.to_string(),
            "field `BatchRejected.code` is 0 (OK), expected a gRPC code other than OK, 1 \
             (Cancelled) to 16 (Unauthenticated)"
        );
    }

    #[test]
    fn batch_rejected_refuses_an_unknown_code() {
        for raw in [17, -1, i32::MIN, i32::MAX] {
            let w = v1::BatchRejected {
                code: raw,
                ..rejected().into()
            };
            assert_eq!(
                BatchRejected::try_from(w),
                Err(invalid(
                    "BatchRejected.code",
                    &format!("{raw} (no such gRPC code)"),
                    "a gRPC code other than OK, 1 (Cancelled) to 16 (Unauthenticated)"
                ))
            );
        }
    }
}
