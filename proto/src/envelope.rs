//! The two envelopes of a session as plain enums: [`WorkerMsg`] (what a worker sends, inside a
//! [`v1::WorkerMessage`]) and [`LearnerMsg`] (what the learner sends, inside a
//! [`v1::LearnerMessage`]).
//!
//! As mini-redis parses a `Command` from a `Frame`, a session turns each envelope it receives
//! into one of these with `TryFrom` and matches on that; it never sees protobuf's oneof. Coming
//! from the wire, an envelope whose `kind` is unset is refused with a [`ConvertError`] naming
//! `WorkerMessage.kind` / `LearnerMessage.kind`, and the message inside converts as its own
//! `TryFrom`/`From` does ([`crate::control`], [`crate::convert`]): the error of a bad field names
//! that field (`Join.max_envs`, `Assignment.mode`, ...), so [`ConvertError::is_in`] tells a
//! receiver which kind of message it could not read. Going to the wire never fails.
//!
//! The variants are named as the oneof's fields are (`join`, `batch`, `heartbeat`;
//! `assignment`, `policy`, `rejected`, `finished`).

use crate::convert::{ConvertError, TaggedRollout};
use crate::v1::{self, learner_message, worker_message};
use crate::{Assignment, BatchRejected, Finished, Heartbeat, JoinRequest, PolicyUpdate};

/// Everything a worker sends on its stream ([`v1::WorkerMessage`]).
#[derive(Clone, Debug, PartialEq)]
pub enum WorkerMsg {
    /// The first message of every stream: who the worker is and what it can host.
    Join(JoinRequest),
    /// One batch of experience collected with one policy version.
    Batch(TaggedRollout),
    /// The worker is alive.
    Heartbeat(Heartbeat),
}

/// Everything the learner sends on a worker's stream ([`v1::LearnerMessage`]).
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum LearnerMsg {
    /// The answer to a Join: what to simulate. Sent once, first.
    Assignment(Assignment),
    /// Policy weights to act with from now on.
    Policy(PolicyUpdate),
    /// A batch was not used; the stream goes on.
    Rejected(BatchRejected),
    /// Training is over: close the stream and exit successfully.
    Finished(Finished),
}

/// The refusal of an envelope whose oneof `kind` holds nothing.
fn unset(field: &'static str, expected: &str) -> ConvertError {
    ConvertError::Invalid {
        field,
        value: "unset".into(),
        expected: expected.into(),
    }
}

impl TryFrom<v1::WorkerMessage> for WorkerMsg {
    type Error = ConvertError;

    fn try_from(m: v1::WorkerMessage) -> Result<Self, Self::Error> {
        use worker_message::Kind;
        match m.kind {
            Some(Kind::Join(j)) => JoinRequest::try_from(j).map(WorkerMsg::Join),
            Some(Kind::Batch(b)) => TaggedRollout::try_from(b).map(WorkerMsg::Batch),
            Some(Kind::Heartbeat(h)) => Ok(WorkerMsg::Heartbeat(h.into())),
            None => Err(unset(
                "WorkerMessage.kind",
                "one of `join`, `batch` or `heartbeat`",
            )),
        }
    }
}

impl From<WorkerMsg> for v1::WorkerMessage {
    fn from(m: WorkerMsg) -> Self {
        use worker_message::Kind;
        let kind = match m {
            WorkerMsg::Join(j) => Kind::Join(j.into()),
            WorkerMsg::Batch(b) => Kind::Batch(b.into()),
            WorkerMsg::Heartbeat(h) => Kind::Heartbeat(h.into()),
        };
        v1::WorkerMessage { kind: Some(kind) }
    }
}

impl TryFrom<v1::LearnerMessage> for LearnerMsg {
    type Error = ConvertError;

    fn try_from(m: v1::LearnerMessage) -> Result<Self, Self::Error> {
        use learner_message::Kind;
        match m.kind {
            Some(Kind::Assignment(a)) => Assignment::try_from(a).map(LearnerMsg::Assignment),
            Some(Kind::Policy(p)) => Ok(LearnerMsg::Policy(p.into())),
            Some(Kind::Rejected(r)) => BatchRejected::try_from(r).map(LearnerMsg::Rejected),
            Some(Kind::Finished(f)) => Ok(LearnerMsg::Finished(f.into())),
            None => Err(unset(
                "LearnerMessage.kind",
                "one of `assignment`, `policy`, `rejected` or `finished`",
            )),
        }
    }
}

impl From<LearnerMsg> for v1::LearnerMessage {
    fn from(m: LearnerMsg) -> Self {
        use learner_message::Kind;
        let kind = match m {
            LearnerMsg::Assignment(a) => Kind::Assignment(a.into()),
            LearnerMsg::Policy(p) => Kind::Policy(p.into()),
            LearnerMsg::Rejected(r) => Kind::Rejected(r.into()),
            LearnerMsg::Finished(f) => Kind::Finished(f.into()),
        };
        v1::LearnerMessage { kind: Some(kind) }
    }
}

/// Each plain message goes out in its envelope (through the enum: the oneof is built in one
/// place).
macro_rules! into_envelope {
    ($($plain:ty => $enum:ident::$variant:ident => $wire:ty),* $(,)?) => {$(
        impl From<$plain> for $enum {
            fn from(m: $plain) -> Self {
                $enum::$variant(m)
            }
        }

        impl From<$plain> for $wire {
            fn from(m: $plain) -> Self {
                $enum::$variant(m).into()
            }
        }
    )*};
}

into_envelope! {
    JoinRequest => WorkerMsg::Join => v1::WorkerMessage,
    TaggedRollout => WorkerMsg::Batch => v1::WorkerMessage,
    Heartbeat => WorkerMsg::Heartbeat => v1::WorkerMessage,
    Assignment => LearnerMsg::Assignment => v1::LearnerMessage,
    PolicyUpdate => LearnerMsg::Policy => v1::LearnerMessage,
    BatchRejected => LearnerMsg::Rejected => v1::LearnerMessage,
    Finished => LearnerMsg::Finished => v1::LearnerMessage,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{CollectMode, PROTOCOL_VERSION};
    use learner::Rollout;
    use prost::Message as _;
    use prost::bytes::Bytes;

    fn invalid(field: &'static str, value: &str, expected: &str) -> ConvertError {
        ConvertError::Invalid {
            field,
            value: value.into(),
            expected: expected.into(),
        }
    }

    fn batch() -> TaggedRollout {
        TaggedRollout {
            worker_id: 9,
            sequence: 3,
            rollout: Rollout {
                policy_version: 4,
                n_steps: 1,
                n_envs: 1,
                obs_dim: 2,
                act_dim: 1,
                obs: vec![0.25, 0.5],
                actions: vec![0.1],
                logprobs: vec![-1.0],
                values: vec![0.3],
                rewards: vec![1.0],
                terminated: vec![false],
                truncated: vec![true],
                truncation_values: vec![0.7],
                last_values: vec![0.8],
                agent_counts: vec![],
                agent_envs: vec![],
                agent_ids: vec![],
                // The statistics are not on the wire (protocol 2): they arrive empty anyway.
                ..Rollout::default()
            },
        }
    }

    fn worker_msgs() -> Vec<WorkerMsg> {
        vec![
            WorkerMsg::Join(JoinRequest {
                name: "node-3".into(),
                max_envs: 8,
            }),
            WorkerMsg::Batch(batch()),
            WorkerMsg::Heartbeat(Heartbeat {
                unix_millis: 1_700_000_000_123,
            }),
        ]
    }

    fn learner_msgs() -> Vec<LearnerMsg> {
        vec![
            LearnerMsg::Assignment(Assignment {
                worker_id: 7,
                scenario_toml: "name = \"ring\"\n".into(),
                n_envs: 16,
                rollout_steps: 128,
                env_seed: u64::MAX,
                action_seed: 3,
                mode: CollectMode::Async,
                heartbeat_secs: 5,
                max_message_bytes: crate::DEFAULT_MAX_MESSAGE_BYTES,
            }),
            LearnerMsg::Policy(PolicyUpdate {
                version: 12,
                weights: Bytes::from_static(b"safetensors"),
            }),
            LearnerMsg::Rejected(BatchRejected {
                sequence: 41,
                code: tonic::Code::FailedPrecondition,
                reason: "stale_version".into(),
                message: "policy version 2 is no longer accepted".into(),
            }),
            LearnerMsg::Finished(Finished { version: 9 }),
        ]
    }

    #[test]
    fn every_worker_msg_round_trips_through_the_wire() {
        for m in worker_msgs() {
            let bytes = v1::WorkerMessage::from(m.clone()).encode_to_vec();
            let wire = v1::WorkerMessage::decode(bytes.as_slice()).unwrap();
            assert_eq!(WorkerMsg::try_from(wire), Ok(m));
        }
    }

    #[test]
    fn every_learner_msg_round_trips_through_the_wire() {
        for m in learner_msgs() {
            let bytes = v1::LearnerMessage::from(m.clone()).encode_to_vec();
            let wire = v1::LearnerMessage::decode(bytes.as_slice()).unwrap();
            assert_eq!(LearnerMsg::try_from(wire), Ok(m));
        }
    }

    #[test]
    fn each_variant_lands_in_its_oneof_field() {
        // The wire format is the one the .proto file says: field numbers of the oneof.
        use learner_message::Kind as L;
        use worker_message::Kind as W;
        let w: Vec<_> = worker_msgs()
            .into_iter()
            .map(|m| v1::WorkerMessage::from(m).kind.unwrap())
            .collect();
        assert!(matches!(
            w.as_slice(),
            [W::Join(j), W::Batch(_), W::Heartbeat(_)] if j.protocol_version == PROTOCOL_VERSION
        ));
        let l: Vec<_> = learner_msgs()
            .into_iter()
            .map(|m| v1::LearnerMessage::from(m).kind.unwrap())
            .collect();
        assert!(matches!(
            l.as_slice(),
            [
                L::Assignment(_),
                L::Policy(_),
                L::Rejected(_),
                L::Finished(_)
            ]
        ));
    }

    #[test]
    fn a_plain_message_goes_out_as_its_variant() {
        let h = Heartbeat { unix_millis: 5 };
        assert_eq!(
            v1::WorkerMessage::from(h),
            v1::WorkerMessage::from(WorkerMsg::Heartbeat(h))
        );
        assert_eq!(WorkerMsg::from(h), WorkerMsg::Heartbeat(h));
        let f = Finished { version: 1 };
        assert_eq!(
            v1::LearnerMessage::from(f),
            v1::LearnerMessage::from(LearnerMsg::Finished(f))
        );
        assert_eq!(LearnerMsg::from(f), LearnerMsg::Finished(f));
    }

    #[test]
    fn an_empty_worker_message_is_refused_naming_the_field() {
        let e = WorkerMsg::try_from(v1::WorkerMessage { kind: None }).unwrap_err();
        assert_eq!(
            e,
            invalid(
                "WorkerMessage.kind",
                "unset",
                "one of `join`, `batch` or `heartbeat`"
            )
        );
        assert_eq!(
            e.to_string(),
            "field `WorkerMessage.kind` is unset, expected one of `join`, `batch` or `heartbeat`"
        );
        assert!(e.is_in("WorkerMessage") && !e.is_in("Join"));
    }

    #[test]
    fn an_empty_learner_message_is_refused_naming_the_field() {
        // What an empty envelope decodes to: zero bytes.
        let wire = v1::LearnerMessage::decode(&[][..]).unwrap();
        let e = LearnerMsg::try_from(wire).unwrap_err();
        assert_eq!(
            e,
            invalid(
                "LearnerMessage.kind",
                "unset",
                "one of `assignment`, `policy`, `rejected` or `finished`"
            )
        );
        assert_eq!(e.field(), "LearnerMessage.kind");
        assert!(e.is_in("LearnerMessage"));
    }

    #[test]
    fn a_bad_join_is_refused_with_its_own_error() {
        let zero = v1::WorkerMessage::from(JoinRequest {
            name: "w".into(),
            max_envs: 0,
        });
        let e = WorkerMsg::try_from(zero).unwrap_err();
        assert_eq!(e, invalid("Join.max_envs", "0", "at least 1"));
        assert!(e.is_in("Join"));

        let mut old = v1::WorkerMessage::from(JoinRequest {
            name: "w".into(),
            max_envs: 1,
        });
        if let Some(worker_message::Kind::Join(j)) = &mut old.kind {
            j.protocol_version = 1;
        }
        let e = WorkerMsg::try_from(old).unwrap_err();
        assert_eq!(
            e,
            ConvertError::ProtocolVersion {
                ours: PROTOCOL_VERSION,
                theirs: 1
            }
        );
        assert_eq!(e.field(), "Join.protocol_version");
        assert!(e.is_in("Join"));
    }

    #[test]
    fn a_bad_assignment_or_rejection_is_refused_naming_its_field() {
        let mut a = v1::LearnerMessage::from(learner_msgs().remove(0));
        if let Some(learner_message::Kind::Assignment(w)) = &mut a.kind {
            w.mode = v1::CollectMode::Unspecified as i32;
        }
        let e = LearnerMsg::try_from(a).unwrap_err();
        assert_eq!(e.field(), "Assignment.mode");
        assert!(e.is_in("Assignment") && !e.is_in("BatchRejected"));

        let mut r = v1::LearnerMessage::from(learner_msgs().remove(2));
        if let Some(learner_message::Kind::Rejected(w)) = &mut r.kind {
            w.code = 0;
        }
        let e = LearnerMsg::try_from(r).unwrap_err();
        assert_eq!(e.field(), "BatchRejected.code");
        assert!(e.is_in("BatchRejected"));
    }
}
