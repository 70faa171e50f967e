//! Every batch is judged here before it can reach the model.
//!
//! [`check_batch`] compares a converted [`Rollout`] with what the sender was assigned and what the
//! learner has published. A failure is a [`Reject`]: a [`RejectReason`] (counted by the service,
//! mapped to a gRPC code) and a human-readable detail. Nothing here panics on hostile input:
//! lengths are checked before anything is indexed, and arithmetic on peer-supplied sizes is checked.

use learner::Rollout;

/// Why a batch (or a whole request) was refused. The string form is the counter's key.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum RejectReason {
    /// No or wrong bearer token (counted by the interceptor).
    Unauthenticated,
    /// A Join under a name the stream's credential is not bound to (tokens file, client
    /// certificate).
    PermissionDenied,
    /// A batch before Join, a second Join, or an empty message.
    Protocol,
    /// The Join's protocol version differs from ours.
    ProtocolVersion,
    /// The batch names a worker id other than the stream's.
    UnknownWorker,
    /// Sequence numbers must strictly increase per stream.
    Sequence,
    /// n_steps/n_envs/obs_dim/act_dim differ from the assignment, or an array has the wrong length.
    Shape,
    /// NaN or infinity anywhere.
    NonFinite,
    /// A finite number outside the plausible range (actions, log-probabilities, observations).
    OutOfRange,
    /// `terminated`, `truncated` or an episode's length contradicts the scenario's time limit.
    Episode,
    /// A policy version the learner has not published (or not sent to this worker).
    FutureVersion,
    /// A version older than the policy lag allows; the stream goes on.
    StaleVersion,
    /// A sync-mode batch for a version this worker already delivered; the stream goes on.
    Duplicate,
    /// A message above the size limit.
    Oversized,
    /// A message that could not be decoded or converted.
    Malformed,
    /// The learner is full.
    TooManyWorkers,
    /// Reported log-probabilities or values differ from those the learner recomputes with the
    /// weights of the batch's version.
    Inconsistent,
    /// A Join under the name of a worker that is serving a quarantine.
    Quarantined,
    /// Not a batch: a PPO update that failed (diverged, or its weights would be refused); its
    /// batches were dropped and the version kept.
    UpdateFailed,
}

impl RejectReason {
    /// Every reason, for reports that list zeros too.
    pub const ALL: [RejectReason; 19] = [
        RejectReason::Unauthenticated,
        RejectReason::PermissionDenied,
        RejectReason::Protocol,
        RejectReason::ProtocolVersion,
        RejectReason::UnknownWorker,
        RejectReason::Sequence,
        RejectReason::Shape,
        RejectReason::NonFinite,
        RejectReason::OutOfRange,
        RejectReason::Episode,
        RejectReason::FutureVersion,
        RejectReason::StaleVersion,
        RejectReason::Duplicate,
        RejectReason::Oversized,
        RejectReason::Malformed,
        RejectReason::TooManyWorkers,
        RejectReason::Inconsistent,
        RejectReason::Quarantined,
        RejectReason::UpdateFailed,
    ];

    /// Counter key, also sent as `BatchRejected.reason`.
    pub fn as_str(self) -> &'static str {
        match self {
            RejectReason::Unauthenticated => "unauthenticated",
            RejectReason::PermissionDenied => "permission_denied",
            RejectReason::Protocol => "protocol",
            RejectReason::ProtocolVersion => "protocol_version",
            RejectReason::UnknownWorker => "unknown_worker",
            RejectReason::Sequence => "sequence",
            RejectReason::Shape => "shape",
            RejectReason::NonFinite => "non_finite",
            RejectReason::OutOfRange => "out_of_range",
            RejectReason::Episode => "episode",
            RejectReason::FutureVersion => "future_version",
            RejectReason::StaleVersion => "stale_version",
            RejectReason::Duplicate => "duplicate",
            RejectReason::Oversized => "oversized",
            RejectReason::Malformed => "malformed",
            RejectReason::TooManyWorkers => "too_many_workers",
            RejectReason::Inconsistent => "inconsistent",
            RejectReason::Quarantined => "quarantined",
            RejectReason::UpdateFailed => "update_failed",
        }
    }

    /// The gRPC status code that fits.
    pub fn code(self) -> tonic::Code {
        use tonic::Code;
        match self {
            RejectReason::Unauthenticated => Code::Unauthenticated,
            RejectReason::PermissionDenied => Code::PermissionDenied,
            RejectReason::Protocol
            | RejectReason::ProtocolVersion
            | RejectReason::UnknownWorker
            | RejectReason::Sequence
            | RejectReason::StaleVersion
            | RejectReason::Duplicate => Code::FailedPrecondition,
            RejectReason::Shape
            | RejectReason::NonFinite
            | RejectReason::OutOfRange
            | RejectReason::Episode
            | RejectReason::FutureVersion
            | RejectReason::Malformed
            | RejectReason::Inconsistent => Code::InvalidArgument,
            RejectReason::Oversized | RejectReason::TooManyWorkers => Code::ResourceExhausted,
            // Retried by the worker with its backoff, so it comes back once the quarantine ends.
            RejectReason::Quarantined => Code::Unavailable,
            RejectReason::UpdateFailed => Code::Internal,
        }
    }

    /// Whether the stream is ended. An honest worker can send a stale batch (the barrier moved on
    /// while it was collecting), so that only earns a `BatchRejected` message; everything else
    /// means a broken or hostile peer.
    pub fn is_fatal(self) -> bool {
        !matches!(self, RejectReason::StaleVersion | RejectReason::Duplicate)
    }
}

impl std::fmt::Display for RejectReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A refused batch.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{reason}: {detail}")]
pub struct Reject {
    /// Counter key and status code.
    pub reason: RejectReason,
    /// What exactly was wrong, for the peer and the logs.
    pub detail: String,
}

impl Reject {
    /// A reject with a detail message.
    pub fn new(reason: RejectReason, detail: impl Into<String>) -> Reject {
        Reject {
            reason,
            detail: detail.into(),
        }
    }

    /// The gRPC status sent to the peer.
    pub fn to_status(&self) -> tonic::Status {
        tonic::Status::new(
            self.reason.code(),
            format!("batch rejected ({}): {}", self.reason, self.detail),
        )
    }
}

/// What a batch from one stream must match.
#[derive(Clone, Debug)]
pub struct Expectation {
    /// The stream's worker id.
    pub worker_id: u64,
    /// Sequence number of the last accepted-or-judged batch on this stream, if any.
    pub last_sequence: Option<u64>,
    /// Assigned shape.
    pub n_steps: usize,
    /// Assigned number of environments.
    pub n_envs: usize,
    /// The scenario's observation length.
    pub obs_dim: usize,
    /// The scenario's action length.
    pub act_dim: usize,
    /// Batches are over agents (the scenario is observed per AV): `Rollout`'s agent layout.
    pub agents: bool,
    /// The newest version published.
    pub current_version: u64,
    /// The newest version sent to this worker (a batch cannot be newer).
    pub sent_version: Option<u64>,
    /// The largest `current_version - policy_version` accepted.
    pub max_lag: u64,
    /// Bounds of one step's reward (`sim::Scenario::reward_range`).
    pub reward_range: (f64, f64),
    /// Episode length in control steps (bounds an episode's return and length).
    pub episode_steps: u32,
    /// Control steps per environment of the batches judged on this stream before this one: a
    /// stream's environments start an episode with the stream, so this is where the batch's
    /// first step lies in its episodes.
    pub steps_before: u64,
}

/// Largest |value| of a normalised observation. A rollout stores them before the policy's clip,
/// and an entry of `sim::OBS_RANGE` normalised with a variance of at least 0 (a scale of at most
/// `1 / sqrt(1e-8)`) lies within ±1e4; anything beyond is not what our policy computed. (The
/// recomputation then bounds each entry by what the version's normaliser makes of
/// `sim::OBS_RANGE`.)
pub const OBS_LIMIT: f32 = 1.1e4;
/// Largest |raw action|. Env actions are fractions of v_max in [0, 1]; a Gaussian sample a
/// thousand units away is not one our policy drew.
pub const ACTION_LIMIT: f32 = 1.0e3;
/// Log-density bounds per action dimension: a Gaussian with log-std >= -20 has log-density
/// at most 20 - 0.92 per dimension; below -1e6 the sample is absurd.
pub const LOGPROB_MAX_PER_DIM: f32 = 20.0;
/// See [`LOGPROB_MAX_PER_DIM`].
pub const LOGPROB_MIN: f32 = -1.0e6;
/// Largest |reward|, |value|.
pub const VALUE_LIMIT: f32 = 1.0e7;

/// Judges one batch; `Ok` means it may be used for an update.
pub fn check_batch(
    worker_id: u64,
    sequence: u64,
    r: &Rollout,
    e: &Expectation,
) -> Result<(), Reject> {
    use RejectReason as R;
    if worker_id != e.worker_id {
        return Err(Reject::new(
            R::UnknownWorker,
            format!(
                "worker id {worker_id} is not this stream's ({})",
                e.worker_id
            ),
        ));
    }
    if let Some(last) = e.last_sequence
        && sequence <= last
    {
        return Err(Reject::new(
            R::Sequence,
            format!("sequence {sequence} after {last}"),
        ));
    }
    // Versions before shapes: a future version is a protocol lie whatever the payload.
    let newest_allowed = e.sent_version.unwrap_or(0).min(e.current_version);
    if r.policy_version > newest_allowed {
        return Err(Reject::new(
            R::FutureVersion,
            format!(
                "policy version {} but only {} was published to this worker",
                r.policy_version, newest_allowed
            ),
        ));
    }
    check_shape(r, e)?;
    check_numbers(r)?;
    check_bounds(r, e)?;
    check_episodes(r, e)?;
    // Last, because the only non-fatal reason should only be given to an otherwise good batch.
    let lag = e.current_version - r.policy_version;
    if lag > e.max_lag {
        return Err(Reject::new(
            R::StaleVersion,
            format!(
                "policy version {} is {lag} behind {} (max lag {})",
                r.policy_version, e.current_version, e.max_lag
            ),
        ));
    }
    Ok(())
}

fn check_shape(r: &Rollout, e: &Expectation) -> Result<(), Reject> {
    let shape = |detail: String| Reject::new(RejectReason::Shape, detail);
    for (name, got, want) in [
        ("n_steps", r.n_steps, e.n_steps),
        ("n_envs", r.n_envs, e.n_envs),
        ("obs_dim", r.obs_dim, e.obs_dim),
        ("act_dim", r.act_dim, e.act_dim),
    ] {
        if got != want {
            return Err(shape(format!("{name} = {got}, assigned {want}")));
        }
    }
    if r.is_agents() != e.agents {
        return Err(shape(if e.agents {
            format!(
                "agent_counts has {} elements: this run's batches are over agents (a scenario observed per AV), one count per decision ({})",
                r.agent_counts.len(),
                e.n_steps
            )
        } else {
            format!(
                "agent_counts has {} elements: this run's batches are over envs, without an agent layout",
                r.agent_counts.len()
            )
        }));
    }
    // The expected sizes come from our own assignment, so they cannot overflow once equal.
    let se = e.n_steps * e.n_envs;
    // Samples: (step, env) pairs, or the agent-steps the counts add up to.
    let (n, n_last) = if e.agents {
        let n = r
            .check_agent_lengths()
            .map_err(|err| shape(err.to_string()))?;
        (n, 0)
    } else {
        for (name, got) in [
            ("agent_envs", r.agent_envs.len()),
            ("agent_ids", r.agent_ids.len()),
        ] {
            if got != 0 {
                return Err(shape(format!(
                    "{name} has {got} elements: this run's batches are over envs, without an agent layout"
                )));
            }
        }
        (se, e.n_envs)
    };
    let od = e.obs_dim;
    let ad = e.act_dim;
    let lens: [(&str, usize, usize); 9] = [
        ("obs", r.obs.len(), n.saturating_mul(od)),
        ("actions", r.actions.len(), n.saturating_mul(ad)),
        ("logprobs", r.logprobs.len(), n),
        ("values", r.values.len(), n),
        ("rewards", r.rewards.len(), n),
        ("terminated", r.terminated.len(), n),
        ("truncated", r.truncated.len(), n),
        ("truncation_values", r.truncation_values.len(), n),
        ("last_values", r.last_values.len(), n_last),
    ];
    for (name, got, want) in lens {
        if got != want {
            return Err(shape(format!("{name} has {got} elements, expected {want}")));
        }
    }
    // Every env can finish at most one episode per step.
    if r.episodes.len() > se {
        return Err(shape(format!(
            "{} episodes in {se} env steps",
            r.episodes.len()
        )));
    }
    Ok(())
}

fn check_numbers(r: &Rollout) -> Result<(), Reject> {
    fn all_within(name: &str, xs: &[f32], lo: f32, hi: f32) -> Result<(), Reject> {
        if let Some((i, x)) = xs.iter().enumerate().find(|(_, x)| !x.is_finite()) {
            return Err(Reject::new(
                RejectReason::NonFinite,
                format!("{name}[{i}] = {x}"),
            ));
        }
        if let Some((i, x)) = xs.iter().enumerate().find(|(_, x)| !(lo..=hi).contains(*x)) {
            return Err(Reject::new(
                RejectReason::OutOfRange,
                format!("{name}[{i}] = {x}, expected within [{lo}, {hi}]"),
            ));
        }
        Ok(())
    }
    all_within("obs", &r.obs, -OBS_LIMIT, OBS_LIMIT)?;
    all_within("actions", &r.actions, -ACTION_LIMIT, ACTION_LIMIT)?;
    let lp_max = LOGPROB_MAX_PER_DIM * r.act_dim.max(1) as f32;
    all_within("logprobs", &r.logprobs, LOGPROB_MIN, lp_max)?;
    all_within("values", &r.values, -VALUE_LIMIT, VALUE_LIMIT)?;
    all_within("rewards", &r.rewards, -VALUE_LIMIT, VALUE_LIMIT)?;
    all_within(
        "truncation_values",
        &r.truncation_values,
        -VALUE_LIMIT,
        VALUE_LIMIT,
    )?;
    all_within("last_values", &r.last_values, -VALUE_LIMIT, VALUE_LIMIT)?;
    for (i, ep) in r.episodes.iter().enumerate() {
        let fields = [
            ep.episode_return,
            ep.avg_flux,
            ep.min_flux,
            ep.ego_speed,
            ep.avg_speed,
            ep.speed_tv,
            ep.speed_std,
            ep.throughput,
            ep.cell_speed_std,
            ep.travel_time,
            ep.delay,
            ep.vehicles_served,
            ep.queue,
            ep.queue_end,
            ep.queue_growth,
            ep.fuel,
            ep.fuel_per_100km,
            ep.spatial_speed_std,
            ep.cell_fuel,
            ep.cell_fuel_per_100km,
            ep.mean_travel_time,
            ep.mean_delay,
        ];
        if fields.iter().any(|x| !x.is_finite()) {
            return Err(Reject::new(
                RejectReason::NonFinite,
                format!("episodes[{i}] has a non-finite metric"),
            ));
        }
    }
    Ok(())
}

/// Rewards, episode returns and lengths within what the scenario can produce.
fn check_bounds(r: &Rollout, e: &Expectation) -> Result<(), Reject> {
    let (lo, hi) = e.reward_range;
    // Rewards are computed in f64 and sent as f32.
    let slack = 1e-4 * (1.0 + lo.abs().max(hi.abs()));
    if let Some((i, x)) = r
        .rewards
        .iter()
        .enumerate()
        .find(|(_, x)| !(lo - slack..=hi + slack).contains(&(**x as f64)))
    {
        return Err(Reject::new(
            RejectReason::OutOfRange,
            format!(
                "rewards[{i}] = {x}, but the scenario's rewards lie in [{lo}, {hi}] (its weights and metric ranges)"
            ),
        ));
    }
    for (i, ep) in r.episodes.iter().enumerate() {
        let n = ep.length as f64;
        if ep.length == 0 || ep.length > e.episode_steps {
            return Err(Reject::new(
                RejectReason::OutOfRange,
                format!(
                    "episodes[{i}].length = {}, expected 1..={}",
                    ep.length, e.episode_steps
                ),
            ));
        }
        let s = slack * n;
        if !(lo * n - s..=hi * n + s).contains(&ep.episode_return) {
            return Err(Reject::new(
                RejectReason::OutOfRange,
                format!(
                    "episodes[{i}].episode_return = {}, but {} steps return within [{}, {}]",
                    ep.episode_return,
                    ep.length,
                    lo * n,
                    hi * n
                ),
            ));
        }
    }
    Ok(())
}

/// The episode flags and lengths against the scenario's time limit. A sim environment has no
/// terminal state: every episode runs exactly `episode_steps` control steps (one decision each)
/// and ends truncated, never terminated (`sim::Env`). A stream's environments all start an
/// episode with the stream (its worker's fresh `learner::Collector`) and its batches follow each
/// other step for step, so the learner knows, from the steps it has judged on the stream, at
/// which step of the batch every environment's episode ends: `truncated` must say exactly that,
/// and `episodes` hold one full-length episode per truncation.
///
/// Over agents the same holds per env, and an AV may also leave the road (`terminated`, its
/// exit): the agent layout's lifetimes are checked against these episode ends
/// (`learner::Rollout::check_lifetimes`).
fn check_episodes(r: &Rollout, e: &Expectation) -> Result<(), Reject> {
    let reject = |detail: String| Reject::new(RejectReason::Episode, detail);
    let limit = u64::from(e.episode_steps.max(1));
    let ne = r.n_envs;
    // The batch's step t is control step (steps_before + t) % limit + 1 of its episode.
    let start = e.steps_before % limit;
    if e.agents {
        let ends: Vec<bool> = (0..r.n_steps as u64)
            .map(|t| (start + t) % limit + 1 == limit)
            .collect();
        r.check_lifetimes(Some(&ends)).map_err(|err| {
            let reason = match &err {
                learner::RolloutError::Lifetime {
                    field: "agent_envs",
                    ..
                } => RejectReason::Shape,
                _ => RejectReason::Episode,
            };
            Reject::new(reason, err.to_string())
        })?;
        let finished = ends.iter().filter(|&&d| d).count() * ne;
        return check_finished(r, e, finished);
    }
    if let Some(k) = r.terminated.iter().position(|&t| t) {
        return Err(reject(format!(
            "terminated[{k}] = true (step {} of env {}): the scenario has no terminal state, its episodes end only at their time limit of {limit} control steps (truncated)",
            k / ne,
            k % ne
        )));
    }
    let mut finished = 0usize;
    for t in 0..r.n_steps {
        let of_episode = (start + t as u64) % limit + 1;
        let due = of_episode == limit;
        if let Some(env) = (0..ne).find(|&env| r.truncated[t * ne + env] != due) {
            let k = t * ne + env;
            return Err(reject(if due {
                format!(
                    "truncated[{k}] = false (step {t} of env {env}): that step is the episode's {limit}th control step, its time limit"
                )
            } else {
                format!(
                    "truncated[{k}] = true (step {t} of env {env}): the episode is at its control step {of_episode} of {limit} there ({} steps of this stream before the batch); episodes end only at the time limit",
                    e.steps_before
                )
            }));
        }
        if due {
            finished += ne;
        }
    }
    check_finished(r, e, finished)
}

/// `episodes` holds `finished` full-length episodes.
fn check_finished(r: &Rollout, e: &Expectation, finished: usize) -> Result<(), Reject> {
    let reject = |detail: String| Reject::new(RejectReason::Episode, detail);
    if let Some((i, ep)) = r
        .episodes
        .iter()
        .enumerate()
        .find(|(_, ep)| ep.length != e.episode_steps)
    {
        return Err(reject(format!(
            "episodes[{i}].length = {}, but every episode of the scenario runs its time limit of {} control steps",
            ep.length, e.episode_steps
        )));
    }
    if r.episodes.len() != finished {
        return Err(reject(format!(
            "episodes has {} entries, but the batch's truncations finish {finished} episodes",
            r.episodes.len()
        )));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn expectation() -> Expectation {
        Expectation {
            worker_id: 7,
            last_sequence: Some(3),
            n_steps: 2,
            n_envs: 3,
            obs_dim: 4,
            act_dim: 1,
            agents: false,
            current_version: 5,
            sent_version: Some(5),
            max_lag: 0,
            reward_range: (-1.0, 1.0),
            episode_steps: 10,
            steps_before: 0,
        }
    }

    fn good() -> Rollout {
        let (t, e, o, a) = (2, 3, 4, 1);
        Rollout {
            policy_version: 5,
            n_steps: t,
            n_envs: e,
            obs_dim: o,
            act_dim: a,
            obs: vec![0.1; t * e * o],
            actions: vec![0.7; t * e * a],
            logprobs: vec![-1.0; t * e],
            values: vec![0.0; t * e],
            rewards: vec![0.5; t * e],
            terminated: vec![false; t * e],
            truncated: vec![false; t * e],
            truncation_values: vec![0.0; t * e],
            last_values: vec![0.0; e],
            agent_counts: vec![],
            agent_envs: vec![],
            agent_ids: vec![],
            episodes: vec![],
            obs_stats: Default::default(),
        }
    }

    fn reason(r: &Rollout) -> Option<RejectReason> {
        check_batch(7, 4, r, &expectation()).err().map(|e| e.reason)
    }

    #[test]
    fn accepts_a_good_batch() {
        assert_eq!(reason(&good()), None);
    }

    #[test]
    fn rejects_each_kind_of_bad_batch() {
        use RejectReason as R;
        let mut r = good();
        r.obs.pop();
        assert_eq!(reason(&r), Some(R::Shape));
        let mut r = good();
        r.n_envs = 4;
        assert_eq!(reason(&r), Some(R::Shape));
        let mut r = good();
        r.values[2] = f32::NAN;
        assert_eq!(reason(&r), Some(R::NonFinite));
        let mut r = good();
        r.actions[0] = f32::INFINITY;
        assert_eq!(reason(&r), Some(R::NonFinite));
        let mut r = good();
        r.actions[0] = 1e9;
        assert_eq!(reason(&r), Some(R::OutOfRange));
        let mut r = good();
        r.logprobs[0] = 1e4;
        assert_eq!(reason(&r), Some(R::OutOfRange));
        let mut r = good();
        r.policy_version = 6;
        assert_eq!(reason(&r), Some(R::FutureVersion));
        let mut r = good();
        r.policy_version = 4;
        assert_eq!(reason(&r), Some(R::StaleVersion));
        let mut r = good();
        r.rewards[3] = -10.0;
        assert_eq!(reason(&r), Some(R::OutOfRange));
        let mut r = good();
        r.episodes.push(sim::EpisodeSummary {
            episode_return: 1e6,
            length: 5,
            ..Default::default()
        });
        assert_eq!(reason(&r), Some(R::OutOfRange));
        r.episodes[0].episode_return = 4.0;
        assert_eq!(reason(&r), Some(R::Episode));
        r.episodes[0].length = 11;
        assert_eq!(reason(&r), Some(R::OutOfRange));
        let r = good();
        assert_eq!(
            check_batch(8, 4, &r, &expectation()).unwrap_err().reason,
            R::UnknownWorker
        );
        assert_eq!(
            check_batch(7, 3, &r, &expectation()).unwrap_err().reason,
            R::Sequence
        );
    }

    #[test]
    fn only_staleness_is_survivable() {
        for r in RejectReason::ALL {
            assert_eq!(
                r.is_fatal(),
                !matches!(r, RejectReason::StaleVersion | RejectReason::Duplicate)
            );
        }
        let keys: std::collections::BTreeSet<&str> =
            RejectReason::ALL.iter().map(|r| r.as_str()).collect();
        assert_eq!(keys.len(), RejectReason::ALL.len());
        assert_eq!(
            RejectReason::Oversized.code(),
            tonic::Code::ResourceExhausted
        );
    }
    #[test]
    fn episode_flags_and_lengths_follow_the_time_limit() {
        use RejectReason as R;
        // Episodes of 10 steps, batches of 2 steps x 3 envs: the stream's fifth batch (8 steps
        // before it) ends every episode at its second step.
        let e = Expectation {
            steps_before: 8,
            ..expectation()
        };
        let judge = |r: &Rollout, e: &Expectation| check_batch(7, 4, r, e).map_err(|j| j.reason);
        let episode = sim::EpisodeSummary {
            episode_return: 1.0,
            length: 10,
            ..Default::default()
        };
        let mut end = good();
        end.truncated[3..6].fill(true);
        end.episodes = vec![episode; 3];
        assert_eq!(judge(&end, &e), Ok(()));
        // The same batch one step earlier or later in the stream.
        for before in [7, 9, 0] {
            let e = Expectation {
                steps_before: before,
                ..expectation()
            };
            let err = check_batch(7, 4, &end, &e).unwrap_err();
            assert_eq!(err.reason, R::Episode, "{before}: {err}");
            assert!(err.detail.starts_with("truncated["), "{err}");
        }
        // A truncation missing at the time limit, an episode missing or extra.
        let mut r = end.clone();
        r.truncated[4] = false;
        let err = check_batch(7, 4, &r, &e).unwrap_err();
        assert!(err.detail.starts_with("truncated[4] = false"), "{err}");
        let mut r = end.clone();
        r.episodes.pop();
        let err = check_batch(7, 4, &r, &e).unwrap_err();
        assert!(err.detail.contains("finish 3 episodes"), "{err}");
        // A terminated flag anywhere, mid-episode or at the time limit.
        for k in [0, 4] {
            let mut r = end.clone();
            r.terminated[k] = true;
            let err = check_batch(7, 4, &r, &e).unwrap_err();
            assert_eq!(err.reason, R::Episode);
            assert!(
                err.detail.starts_with(&format!("terminated[{k}] = true")),
                "{err}"
            );
        }
        // A length shorter than the time limit.
        let mut r = end;
        r.episodes[1].length = 9;
        let err = check_batch(7, 4, &r, &e).unwrap_err();
        assert!(err.detail.starts_with("episodes[1].length = 9"), "{err}");
        // Mid-episode batches have no truncation and no episode.
        let mut r = good();
        r.truncated[2] = true;
        assert_eq!(judge(&r, &expectation()), Err(R::Episode));
        assert_eq!(judge(&good(), &expectation()), Ok(()));
    }

    /// A batch over agents: 2 decisions x 3 envs; env 0 has AVs 1 and 2 (AV 1 leaves during
    /// decision 0, AV 3 enters for decision 1), env 1 none, env 2 AV 0 throughout.
    fn good_agents() -> Rollout {
        let envs = vec![0, 0, 2, 0, 0, 2];
        let ids = vec![1, 2, 0, 2, 3, 0];
        let n = ids.len();
        let mut terminated = vec![false; n];
        terminated[0] = true;
        Rollout {
            policy_version: 5,
            n_steps: 2,
            n_envs: 3,
            obs_dim: 4,
            act_dim: 1,
            obs: vec![0.1; n * 4],
            actions: vec![0.7; n],
            logprobs: vec![-1.0; n],
            values: vec![0.0; n],
            rewards: vec![0.5; n],
            terminated,
            truncated: vec![false; n],
            truncation_values: vec![0.0; n],
            last_values: vec![],
            agent_counts: vec![3, 3],
            agent_envs: envs,
            agent_ids: ids,
            episodes: vec![],
            obs_stats: Default::default(),
        }
    }

    #[test]
    fn agent_layouts_are_judged_against_the_assignment_and_the_time_limit() {
        use RejectReason as R;
        let e = Expectation {
            agents: true,
            ..expectation()
        };
        let judge = |r: &Rollout, e: &Expectation| {
            check_batch(7, 4, r, e).map_err(|j| (j.reason, j.detail))
        };
        assert_eq!(judge(&good_agents(), &e), Ok(()));
        // A batch over agents where envs are expected, and the reverse.
        let (why, detail) = judge(&good_agents(), &expectation()).unwrap_err();
        assert_eq!(why, R::Shape);
        assert!(
            detail.starts_with("agent_counts has 2 elements"),
            "{detail}"
        );
        let (why, detail) = judge(&good(), &e).unwrap_err();
        assert_eq!(why, R::Shape);
        assert!(detail.contains("over agents"), "{detail}");
        // Lengths: counts that do not add up to the per-sample buffers, one count missing.
        let mut r = good_agents();
        r.agent_counts[1] = 4;
        let (why, detail) = judge(&r, &e).unwrap_err();
        assert_eq!(why, R::Shape);
        assert!(detail.contains("agent_envs"), "{detail}");
        let mut r = good_agents();
        r.agent_counts.pop();
        assert_eq!(judge(&r, &e).unwrap_err().0, R::Shape);
        let mut r = good_agents();
        r.rewards.push(0.0);
        assert_eq!(judge(&r, &e).unwrap_err().0, R::Shape);
        // An env the batch does not have.
        let mut r = good_agents();
        r.agent_envs[2] = 3;
        let (why, detail) = judge(&r, &e).unwrap_err();
        assert_eq!(why, R::Shape);
        assert!(detail.contains("agent_envs[2] = 3"), "{detail}");
        // Lifetimes: an AV that vanishes, one twice in a decision, one back after its exit.
        for (what, mutate) in [
            (
                "vanishes",
                Box::new(|r: &mut Rollout| r.agent_ids[3] = 4) as Box<dyn Fn(&mut Rollout)>,
            ),
            ("twice", Box::new(|r: &mut Rollout| r.agent_ids[4] = 2)),
            (
                "back after its exit",
                Box::new(|r: &mut Rollout| r.agent_ids[4] = 1),
            ),
        ] {
            let mut r = good_agents();
            mutate(&mut r);
            let (why, detail) = judge(&r, &e).unwrap_err();
            assert_eq!(why, R::Episode, "{what}: {detail}");
        }
        // The time limit: the stream's batch that ends every episode at its second decision.
        let end = Expectation {
            steps_before: 8,
            ..e.clone()
        };
        let episode = sim::EpisodeSummary {
            episode_return: 1.0,
            length: 10,
            ..Default::default()
        };
        let mut r = good_agents();
        r.truncated[3..6].fill(true);
        r.episodes = vec![episode; 3];
        assert_eq!(judge(&r, &end), Ok(()));
        // Every env finishes an episode, agents or not: three summaries, not one per agent.
        let mut short = r.clone();
        short.episodes.pop();
        assert_eq!(judge(&short, &end).unwrap_err().0, R::Episode);
        // The same flags one step early, or a row that misses the limit.
        assert_eq!(judge(&r, &e).unwrap_err().0, R::Episode);
        let mut r2 = r.clone();
        r2.truncated[4] = false;
        let (why, detail) = judge(&r2, &end).unwrap_err();
        assert_eq!(why, R::Episode);
        assert!(detail.contains("truncated[4]"), "{detail}");
        // An exit is not refused (an AV leaves through the exit), a value beyond the critic's
        // range is the recomputation's business (learner::trust).
        let mut r3 = good_agents();
        r3.terminated[5] = true;
        assert_eq!(judge(&r3, &e), Ok(()));
    }
}
