//! One stream to the learner: Join, Assignment, weights, then batches until the stream ends.
//!
//! The simulator and the policy run on a blocking thread (`spawn_blocking`), one batch at a time,
//! so the async side keeps reading policy updates and sending heartbeats while a batch is being
//! collected. Outgoing messages go through a bounded mpsc behind a `ReceiverStream`: a failed send
//! means the learner is gone and the session ends (to be retried).
//!
//! Every envelope the learner sends is turned into a plain [`LearnerMsg`] (`proto`'s `TryFrom`)
//! and matched there, never as protobuf's oneof: the first must be an Assignment (`join`), later
//! ones are policy updates, rejections and the end of training (`receive`). What does not
//! convert is handled by the kind of message its `ConvertError` names: a bad Assignment is
//! fatal, a bad BatchRejected only logged.
//!
//! Every [`WorkerConfig::progress_every`] (10 s by default, `--progress-every`) a session logs
//! "worker progress" with `batches` and `env_steps` (totals over the worker's life) and
//! `batches_per_sec`, `env_steps_per_sec` over the last `interval_secs`.

use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;
use std::time::{Duration, Instant};

use learner::{Collector, Policy, Rollout};
use proto::convert::TaggedRollout;
use proto::v1::{self, learner_client::LearnerClient};
use proto::{Assignment, CollectMode, Heartbeat, JoinRequest, LearnerMsg};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::metadata::AsciiMetadataValue;
use tonic::transport::Endpoint;
use tonic::{Code, Request, Status, Streaming};

use crate::{Outcome, WorkerConfig, WorkerError};

/// The bearer-token interceptor of the client.
#[derive(Clone)]
pub struct Auth {
    header: Option<AsciiMetadataValue>,
}

impl Auth {
    /// Checks the token's characters once, up front.
    pub fn new(token: Option<&str>) -> Result<Auth, WorkerError> {
        let header = match token {
            None => None,
            Some(t) => Some(
                AsciiMetadataValue::try_from(format!("Bearer {t}"))
                    .map_err(|_| WorkerError::Config("the token must be printable ASCII".into()))?,
            ),
        };
        Ok(Auth { header })
    }
}

impl tonic::service::Interceptor for Auth {
    fn call(&mut self, mut req: Request<()>) -> Result<Request<()>, Status> {
        if let Some(h) = &self.header {
            req.metadata_mut()
                .insert(proto::AUTHORIZATION_HEADER, h.clone());
        }
        Ok(req)
    }
}

/// How a session ended without an error.
pub enum End {
    /// Stop the worker.
    Outcome(Outcome),
}

/// How a session failed.
pub enum SessionError {
    /// Stop the worker with this error.
    Fatal(WorkerError),
    /// Reconnect after a backoff; `joined` says the session got an assignment (resets backoff).
    Retry {
        /// For the log.
        reason: String,
        /// Got as far as an assignment.
        joined: bool,
    },
}

/// Counters over the worker's life (across reconnects).
#[derive(Debug, Default)]
pub struct Totals {
    /// Batches sent.
    pub batches: u64,
    /// Env steps sent.
    pub env_steps: u64,
}

/// What the blocking collection thread owns between batches.
struct SimState {
    collector: Collector,
    rng: ChaCha8Rng,
    out: Rollout,
}

/// A collection job's result: the state back, the outcome, the time it took.
type JobResult = (SimState, Result<(), learner::CollectError>, Duration);

/// An error and its sources, `a: b: c` (tonic's transport errors say little at the top level).
fn error_chain(e: &dyn std::error::Error) -> String {
    let mut text = e.to_string();
    let mut source = e.source();
    while let Some(s) = source {
        text.push_str(": ");
        text.push_str(&s.to_string());
        source = s.source();
    }
    text
}

fn retry(reason: impl Into<String>, joined: bool) -> SessionError {
    SessionError::Retry {
        reason: reason.into(),
        joined,
    }
}

/// Classifies a status received while joining: refusals that retrying cannot fix are fatal.
fn join_error(status: Status) -> SessionError {
    match status.code() {
        Code::Unauthenticated => {
            SessionError::Fatal(WorkerError::Unauthenticated(status.message().to_string()))
        }
        Code::PermissionDenied => {
            SessionError::Fatal(WorkerError::PermissionDenied(status.message().to_string()))
        }
        Code::FailedPrecondition if status.message().contains("protocol version") => {
            SessionError::Fatal(WorkerError::Incompatible(status.message().to_string()))
        }
        Code::FailedPrecondition | Code::InvalidArgument => {
            SessionError::Fatal(WorkerError::Refused {
                code: status.code(),
                message: status.message().to_string(),
            })
        }
        _ => retry(format!("{:?}: {}", status.code(), status.message()), false),
    }
}

/// A stream the learner has answered with an assignment.
struct Joined {
    /// Our half of the stream: dropping it closes the stream cleanly.
    tx: mpsc::Sender<v1::WorkerMessage>,
    /// The learner's half.
    inbound: Streaming<v1::LearnerMessage>,
    /// What to simulate.
    assignment: Assignment,
}

/// Connects, sends the Join and reads the Assignment; `Ok(None)` when `shutdown` fired first.
async fn join(
    config: &WorkerConfig,
    endpoint: &Endpoint,
    auth: &Auth,
    shutdown: &mut Pin<&mut (impl Future<Output = ()> + Send)>,
) -> Result<Option<Joined>, SessionError> {
    let channel = tokio::select! {
        c = endpoint.connect() => c.map_err(|e| retry(format!("connect {}: {}", config.connect, error_chain(&e)), false))?,
        _ = shutdown.as_mut() => return Ok(None),
    };
    let mut client = LearnerClient::with_interceptor(channel, auth.clone())
        .max_decoding_message_size(config.max_message_bytes)
        .max_encoding_message_size(config.max_message_bytes);
    let (tx, rx) = mpsc::channel::<v1::WorkerMessage>(4);
    let join = v1::WorkerMessage::from(JoinRequest {
        name: config.name.clone(),
        max_envs: config.envs,
    });
    // Room for it: the channel is new.
    let _ = tx.try_send(join);
    let response = tokio::select! {
        r = client.session(ReceiverStream::new(rx)) => r.map_err(join_error)?,
        _ = shutdown.as_mut() => return Ok(None),
    };
    let mut inbound = response.into_inner();

    // The assignment comes first.
    let first = tokio::select! {
        m = inbound.message() => m.map_err(join_error)?,
        _ = shutdown.as_mut() => return Ok(None),
    };
    const CLOSED: &str = "the learner closed the stream before assigning work";
    let assignment = match first.map(LearnerMsg::try_from) {
        Some(Ok(LearnerMsg::Assignment(a))) => a,
        Some(Err(e)) if e.is_in("Assignment") => {
            return Err(SessionError::Fatal(WorkerError::Assignment(e.to_string())));
        }
        None => return Err(retry(CLOSED, false)),
        // An empty envelope says no more than a closed stream.
        Some(Err(e)) if e.is_in("LearnerMessage") => return Err(retry(CLOSED, false)),
        Some(Err(e)) => {
            return Err(retry(
                format!("expected an Assignment first, got a message that does not convert: {e}"),
                false,
            ));
        }
        Some(Ok(other)) => {
            return Err(retry(
                format!("expected an Assignment first, got {other:?}"),
                false,
            ));
        }
    };
    Ok(Some(Joined {
        tx,
        inbound,
        assignment,
    }))
}

/// The weights a session collects with.
#[derive(Default)]
struct Weights {
    /// The newest PolicyUpdate's, once one came.
    latest: Option<Arc<Policy>>,
    /// Sync mode: one batch per PolicyUpdate received (the learner sends the same version again
    /// after an update it dropped); true until a batch starts with `latest`.
    fresh: bool,
}

/// Acts on one message of the learner after the assignment: `Ok(Some(end))` ends the session.
fn receive(
    worker_id: u64,
    msg: v1::LearnerMessage,
    weights: &mut Weights,
    totals: &Totals,
) -> Result<Option<End>, SessionError> {
    match LearnerMsg::try_from(msg) {
        Ok(LearnerMsg::Policy(update)) => {
            // The learner runs this same check before it publishes.
            let policy = Policy::from_bytes(&update.weights).map_err(|e| {
                SessionError::Fatal(WorkerError::Assignment(format!(
                    "policy version {}: {e}",
                    update.version
                )))
            })?;
            tracing::debug!(worker_id, version = update.version, "new policy");
            weights.latest = Some(Arc::new(policy));
            weights.fresh = true;
            Ok(None)
        }
        Ok(LearnerMsg::Finished(f)) => {
            tracing::info!(
                worker_id,
                version = f.version,
                batches = totals.batches,
                "the learner finished training"
            );
            Ok(Some(End::Outcome(Outcome::Finished(f.version))))
        }
        Ok(LearnerMsg::Rejected(r)) => {
            tracing::info!(worker_id, sequence = r.sequence, reason = %r.reason, message = %r.message, "batch not used by the learner");
            Ok(None)
        }
        // Still a batch the learner did not use: nothing to do but say so.
        Err(e) if e.is_in("BatchRejected") => {
            tracing::warn!(worker_id, error = %e, "batch not used by the learner (malformed BatchRejected)");
            Ok(None)
        }
        // A second Assignment (valid or not), an empty envelope.
        Ok(LearnerMsg::Assignment(_)) | Err(_) => {
            Err(retry("unexpected message from the learner", true))
        }
    }
}

/// The "worker progress" line: rates over the time since the previous line (the session start
/// at first).
struct Progress {
    since: Instant,
    batches: u64,
    env_steps: u64,
}

impl Progress {
    fn new(totals: &Totals) -> Progress {
        Progress {
            since: Instant::now(),
            batches: totals.batches,
            env_steps: totals.env_steps,
        }
    }

    fn report(&mut self, worker_id: u64, totals: &Totals) {
        let secs = self.since.elapsed().as_secs_f64().max(1e-9);
        self.since = Instant::now();
        let batches = totals.batches - self.batches;
        let steps = totals.env_steps - self.env_steps;
        (self.batches, self.env_steps) = (totals.batches, totals.env_steps);
        tracing::info!(
            worker_id,
            batches = totals.batches,
            env_steps = totals.env_steps,
            batches_per_sec = (batches as f64 / secs * 1000.0).round() / 1000.0,
            env_steps_per_sec = (steps as f64 / secs).round(),
            interval_secs = (secs * 1000.0).round() / 1000.0,
            "worker progress"
        );
    }
}

/// Runs one session; `Ok` ends the worker, `Err(Retry)` reconnects.
pub async fn run_session(
    config: &WorkerConfig,
    endpoint: &Endpoint,
    auth: &Auth,
    totals: &mut Totals,
    shutdown: &mut Pin<&mut (impl Future<Output = ()> + Send)>,
) -> Result<End, SessionError> {
    let Some(Joined {
        tx,
        mut inbound,
        assignment,
    }) = join(config, endpoint, auth, shutdown).await?
    else {
        return Ok(End::Outcome(Outcome::Stopped));
    };
    let worker_id = assignment.worker_id;
    let scenario = sim::Scenario::from_toml_str(&assignment.scenario_toml, "assignment")
        .map_err(|e| SessionError::Fatal(WorkerError::Assignment(e.to_string())))?;
    let n_envs = assignment.n_envs;
    let n_steps = assignment.rollout_steps;
    let sync = assignment.mode == CollectMode::Sync;
    tracing::info!(
        worker_id,
        scenario = scenario.name(),
        n_envs,
        n_steps,
        sync,
        simd = %sim::simd::current(),
        "joined the learner"
    );
    if let Some(joined) = &config.joined {
        joined.send_replace(true);
    }
    let heartbeat = Duration::from_secs(u64::from(assignment.heartbeat_secs.max(1)));
    let mut sim = Some(SimState {
        collector: Collector::new(&scenario, n_envs, assignment.env_seed),
        rng: ChaCha8Rng::seed_from_u64(assignment.action_seed),
        out: Rollout::default(),
    });

    let mut weights = Weights::default();
    let mut job: Option<tokio::task::JoinHandle<JobResult>> = None;
    let mut sequence: u64 = 0;
    let mut beat = tokio::time::interval(heartbeat);
    beat.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    // `run` refuses a zero interval; tokio's interval would panic on one.
    let every = config.progress_every.max(Duration::from_millis(1));
    let mut report = tokio::time::interval_at(tokio::time::Instant::now() + every, every);
    report.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut progress = Progress::new(totals);

    loop {
        // Start a batch when idle and there is a policy to collect with (in sync mode: a
        // PolicyUpdate this worker has not collected with yet).
        if job.is_none()
            && let Some(policy) = &weights.latest
            && (!sync || weights.fresh)
            && let Some(mut state) = sim.take()
        {
            let policy = policy.clone();
            weights.fresh = false;
            job = Some(tokio::task::spawn_blocking(move || {
                let t0 = Instant::now();
                let r = state
                    .collector
                    .collect(&policy, n_steps, &mut state.rng, &mut state.out);
                (state, r, t0.elapsed())
            }));
        }
        tokio::select! {
            _ = shutdown.as_mut() => {
                tracing::info!(worker_id, "shutting down: leaving the learner");
                // Dropping the sender ends our half of the stream: the learner sees a clean close.
                return Ok(End::Outcome(Outcome::Stopped));
            }
            msg = inbound.message() => match msg {
                Err(status) => {
                    return Err(match status.code() {
                        Code::Unauthenticated | Code::PermissionDenied => join_error(status),
                        code => retry(format!("stream failed ({code:?}): {}", status.message()), true),
                    });
                }
                Ok(None) => return Err(retry("the learner closed the stream", true)),
                Ok(Some(m)) => if let Some(end) = receive(worker_id, m, &mut weights, totals)? {
                    return Ok(end);
                },
            },
            done = async { job.as_mut().expect("guarded by the branch condition").await }, if job.is_some() => {
                job = None;
                let (mut state, result, took) = done.map_err(|e| SessionError::Fatal(WorkerError::Config(format!("collection thread: {e}"))))?;
                result.map_err(|e| SessionError::Fatal(WorkerError::Collect(e)))?;
                let rollout = std::mem::take(&mut state.out);
                let steps = rollout.samples() as u64;
                let version = rollout.policy_version;
                sim = Some(state);
                let msg = v1::WorkerMessage::from(TaggedRollout { worker_id, sequence, rollout });
                tokio::select! {
                    sent = tx.send(msg) => if sent.is_err() {
                        return Err(retry("the learner is gone (send failed)", true));
                    },
                    _ = shutdown.as_mut() => return Ok(End::Outcome(Outcome::Stopped)),
                }
                tracing::debug!(worker_id, sequence, version, steps, collect_ms = took.as_millis() as u64, "sent batch");
                sequence += 1;
                totals.batches += 1;
                totals.env_steps += steps;
                if config.max_batches > 0 && totals.batches >= config.max_batches {
                    return Ok(End::Outcome(Outcome::BatchLimit));
                }
            }
            _ = beat.tick() => {
                let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_millis() as u64).unwrap_or(0);
                let hb = v1::WorkerMessage::from(Heartbeat { unix_millis: now });
                // A full queue already tells the learner we are alive (a batch is on its way).
                if let Err(mpsc::error::TrySendError::Closed(_)) = tx.try_send(hb) {
                    return Err(retry("the learner is gone (heartbeat failed)", true));
                }
            }
            _ = report.tick() => progress.report(worker_id, totals),
        }
    }
}
