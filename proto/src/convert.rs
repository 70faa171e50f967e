//! Conversions between the wire messages and the `learner`/`sim` types.
//!
//! They only move data (the big vectors are moved, not copied); they never judge it. Whether a
//! batch is usable (shapes against the assignment, finite numbers, versions) is the learner
//! service's decision, made on the converted [`learner::Rollout`]. The control messages (Join,
//! Assignment, Heartbeat, PolicyUpdate, BatchRejected, Finished) have plain types of their own in
//! [`crate::control`], and the envelopes that carry them all plain enums in [`crate::envelope`];
//! [`ConvertError`] serves every one of them.

use crate::v1;
use learner::Rollout;
use learner::normalize::RunningMeanStd;
use sim::EpisodeSummary;

/// A rollout with the envelope fields of a [`v1::RolloutBatch`].
#[derive(Clone, Debug, PartialEq)]
pub struct TaggedRollout {
    /// The sender's worker id (from its assignment).
    pub worker_id: u64,
    /// Per-stream sequence number of the batch.
    pub sequence: u64,
    /// The experience.
    pub rollout: Rollout,
}

/// A wire message that cannot be turned into its plain type: a batch that cannot even be a
/// [`Rollout`], or a control message no peer of this protocol version may send
/// ([`crate::control`]).
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum ConvertError {
    /// A field holds a value the protocol does not allow.
    #[error("field `{field}` is {value}, expected {expected}")]
    Invalid {
        /// `Message.field`, as in the .proto file.
        field: &'static str,
        /// What the peer sent.
        value: String,
        /// What the field may hold.
        expected: String,
    },
    /// A Join of another protocol version (`Join.protocol_version` != [`crate::PROTOCOL_VERSION`]).
    #[error(
        "incompatible protocol version: field `Join.protocol_version` is {theirs}, expected {ours}, the version this learner speaks"
    )]
    ProtocolVersion {
        /// [`crate::PROTOCOL_VERSION`].
        ours: u32,
        /// The peer's.
        theirs: u32,
    },
}

impl ConvertError {
    /// The refused field, `Message.field` as in the .proto file (`Join.protocol_version` for
    /// [`ConvertError::ProtocolVersion`]).
    pub fn field(&self) -> &'static str {
        match self {
            ConvertError::Invalid { field, .. } => field,
            ConvertError::ProtocolVersion { .. } => "Join.protocol_version",
        }
    }

    /// Whether the refused field belongs to the message `message` (`"Join"`, `"Assignment"`,
    /// `"WorkerMessage"` for an empty envelope, ...): which kind of message a receiver of a
    /// [`crate::WorkerMsg`] or [`crate::LearnerMsg`] could not read.
    pub fn is_in(&self, message: &str) -> bool {
        self.field()
            .split_once('.')
            .is_some_and(|(m, _)| m == message)
    }
}

impl From<EpisodeSummary> for v1::EpisodeMetrics {
    fn from(s: EpisodeSummary) -> Self {
        v1::EpisodeMetrics {
            episode_return: s.episode_return,
            length: s.length,
            avg_flux: s.avg_flux,
            min_flux: s.min_flux,
            ego_speed: s.ego_speed,
            avg_speed: s.avg_speed,
            speed_tv: s.speed_tv,
            speed_std: s.speed_std,
            throughput: s.throughput,
            cell_speed_std: s.cell_speed_std,
            travel_time: s.travel_time,
            delay: s.delay,
            vehicles_served: s.vehicles_served,
            queue: s.queue,
            queue_end: s.queue_end,
            queue_growth: s.queue_growth,
            fuel: s.fuel,
            fuel_per_100km: s.fuel_per_100km,
            spatial_speed_std: s.spatial_speed_std,
            cell_fuel: s.cell_fuel,
            cell_fuel_per_100km: s.cell_fuel_per_100km,
            mean_travel_time: s.mean_travel_time,
            mean_delay: s.mean_delay,
            timed_vehicles: s.timed_vehicles,
        }
    }
}

impl From<v1::EpisodeMetrics> for EpisodeSummary {
    fn from(m: v1::EpisodeMetrics) -> Self {
        EpisodeSummary {
            episode_return: m.episode_return,
            length: m.length,
            avg_flux: m.avg_flux,
            min_flux: m.min_flux,
            ego_speed: m.ego_speed,
            avg_speed: m.avg_speed,
            speed_tv: m.speed_tv,
            speed_std: m.speed_std,
            throughput: m.throughput,
            cell_speed_std: m.cell_speed_std,
            travel_time: m.travel_time,
            delay: m.delay,
            vehicles_served: m.vehicles_served,
            queue: m.queue,
            queue_end: m.queue_end,
            queue_growth: m.queue_growth,
            fuel: m.fuel,
            fuel_per_100km: m.fuel_per_100km,
            spatial_speed_std: m.spatial_speed_std,
            cell_fuel: m.cell_fuel,
            cell_fuel_per_100km: m.cell_fuel_per_100km,
            mean_travel_time: m.mean_travel_time,
            mean_delay: m.mean_delay,
            timed_vehicles: m.timed_vehicles,
        }
    }
}

impl From<TaggedRollout> for v1::RolloutBatch {
    fn from(t: TaggedRollout) -> Self {
        let r = t.rollout;
        v1::RolloutBatch {
            worker_id: t.worker_id,
            sequence: t.sequence,
            policy_version: r.policy_version,
            n_steps: saturate_u32(r.n_steps),
            n_envs: saturate_u32(r.n_envs),
            obs_dim: saturate_u32(r.obs_dim),
            act_dim: saturate_u32(r.act_dim),
            // `r.obs_stats` stays behind: the learner derives its own from `obs`.
            obs: r.obs,
            actions: r.actions,
            logprobs: r.logprobs,
            values: r.values,
            rewards: r.rewards,
            terminated: r.terminated,
            truncated: r.truncated,
            truncation_values: r.truncation_values,
            last_values: r.last_values,
            agent_counts: r.agent_counts,
            agent_envs: r.agent_envs,
            agent_ids: r.agent_ids,
            episodes: r
                .episodes
                .into_iter()
                .map(v1::EpisodeMetrics::from)
                .collect(),
        }
    }
}

impl TryFrom<v1::RolloutBatch> for TaggedRollout {
    type Error = ConvertError;

    fn try_from(b: v1::RolloutBatch) -> Result<Self, Self::Error> {
        let rollout = Rollout {
            policy_version: b.policy_version,
            n_steps: b.n_steps as usize,
            n_envs: b.n_envs as usize,
            obs_dim: b.obs_dim as usize,
            act_dim: b.act_dim as usize,
            obs: b.obs,
            actions: b.actions,
            logprobs: b.logprobs,
            values: b.values,
            rewards: b.rewards,
            terminated: b.terminated,
            truncated: b.truncated,
            truncation_values: b.truncation_values,
            last_values: b.last_values,
            agent_counts: b.agent_counts,
            agent_envs: b.agent_envs,
            agent_ids: b.agent_ids,
            episodes: b.episodes.into_iter().map(EpisodeSummary::from).collect(),
            // Not on the wire: derived from `obs` by the learner (`learner::trust::recompute`).
            obs_stats: RunningMeanStd::default(),
        };
        Ok(TaggedRollout {
            worker_id: b.worker_id,
            sequence: b.sequence,
            rollout,
        })
    }
}

/// A count on the wire: `n`, or `u32::MAX` when it does not fit.
pub(crate) fn saturate_u32(n: usize) -> u32 {
    u32::try_from(n).unwrap_or(u32::MAX)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rollout() -> Rollout {
        Rollout {
            policy_version: 4,
            n_steps: 2,
            n_envs: 1,
            obs_dim: 1,
            act_dim: 1,
            obs: vec![0.25, 0.5],
            actions: vec![0.1, -0.2],
            logprobs: vec![-1.0, -1.5],
            values: vec![0.3, 0.4],
            rewards: vec![1.0, 0.0],
            terminated: vec![false, false],
            truncated: vec![false, true],
            truncation_values: vec![0.0, 0.7],
            last_values: vec![0.8],
            agent_counts: vec![],
            agent_envs: vec![],
            agent_ids: vec![],
            episodes: vec![EpisodeSummary {
                episode_return: 1.0,
                length: 2,
                ..EpisodeSummary::default()
            }],
            obs_stats: RunningMeanStd {
                mean: vec![0.375],
                var: vec![0.015625],
                count: 2.0,
            },
        }
    }

    #[test]
    fn a_batch_round_trips_inside_a_worker_message() {
        let t = TaggedRollout {
            worker_id: 9,
            sequence: 3,
            rollout: rollout(),
        };
        let m = v1::WorkerMessage::from(t);
        let Some(v1::worker_message::Kind::Batch(b)) = m.kind else {
            panic!("not a batch: {m:?}");
        };
        let back = TaggedRollout::try_from(b).unwrap();
        assert_eq!((back.worker_id, back.sequence), (9, 3));
        // Everything but the statistics, which a worker does not send: the learner derives
        // them from the observations, so they arrive empty.
        assert_eq!(
            back.rollout,
            Rollout {
                obs_stats: RunningMeanStd::default(),
                ..rollout()
            }
        );
    }

    #[test]
    fn protocol_1_statistics_are_not_decoded() {
        use prost::Message as _;
        // A version-1 peer's field 18 (ObsStatistics {count 2, mean [0.39]}) appended to a
        // batch: decoding skips it, nothing of it reaches the rollout.
        let mut bytes = v1::RolloutBatch::from(TaggedRollout {
            worker_id: 1,
            sequence: 0,
            rollout: rollout(),
        })
        .encode_to_vec();
        let stats = [0x09, 0, 0, 0, 0, 0, 0, 0, 0x40, 0x12, 0x08];
        let mean = 0.39f64.to_le_bytes();
        bytes.extend([0x92, 0x01, (stats.len() + mean.len()) as u8]);
        bytes.extend(stats);
        bytes.extend(mean);
        let b = v1::RolloutBatch::decode(bytes.as_slice()).unwrap();
        let back = TaggedRollout::try_from(b).unwrap();
        assert_eq!(back.rollout.obs_stats, RunningMeanStd::default());
        assert_eq!(back.rollout.obs, rollout().obs);
    }
}
