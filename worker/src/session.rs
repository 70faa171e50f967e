//! One stream to the learner: Join, Assignment, weights, then batches until the stream ends.
//!
//! The simulator and the policy run on a blocking thread (`spawn_blocking`), one batch at a time,
//! so the async side keeps reading policy updates and sending heartbeats while a batch is being
//! collected. Outgoing messages go through a bounded mpsc behind a `ReceiverStream`: a failed send
//! means the learner is gone and the session ends (to be retried).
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
use proto::v1::{self, learner_client::LearnerClient, learner_message};
use proto::{
    Assignment, BatchRejected, CollectMode, Finished, Heartbeat, JoinRequest, PolicyUpdate,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::metadata::AsciiMetadataValue;
use tonic::transport::Endpoint;
use tonic::{Code, Request, Status};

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

/// Runs one session; `Ok` ends the worker, `Err(Retry)` reconnects.
pub async fn run_session(
    config: &WorkerConfig,
    endpoint: &Endpoint,
    auth: &Auth,
    totals: &mut Totals,
    shutdown: &mut Pin<&mut (impl Future<Output = ()> + Send)>,
) -> Result<End, SessionError> {
    let channel = tokio::select! {
        c = endpoint.connect() => c.map_err(|e| retry(format!("connect {}: {}", config.connect, error_chain(&e)), false))?,
        _ = shutdown.as_mut() => return Ok(End::Outcome(Outcome::Stopped)),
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
        _ = shutdown.as_mut() => return Ok(End::Outcome(Outcome::Stopped)),
    };
    let mut inbound = response.into_inner();

    // The assignment comes first.
    let first = tokio::select! {
        m = inbound.message() => m.map_err(join_error)?,
        _ = shutdown.as_mut() => return Ok(End::Outcome(Outcome::Stopped)),
    };
    let assignment = match first.and_then(|m| m.kind) {
        Some(learner_message::Kind::Assignment(a)) => Assignment::try_from(a)
            .map_err(|e| SessionError::Fatal(WorkerError::Assignment(e.to_string())))?,
        Some(other) => {
            return Err(retry(
                format!("expected an Assignment first, got {other:?}"),
                false,
            ));
        }
        None => {
            return Err(retry(
                "the learner closed the stream before assigning work",
                false,
            ));
        }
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

    let mut latest: Option<Arc<Policy>> = None;
    // Sync mode: one batch per PolicyUpdate received (the learner sends the same version again
    // after an update it dropped).
    let mut fresh = false;
    let mut job: Option<tokio::task::JoinHandle<JobResult>> = None;
    let mut sequence: u64 = 0;
    let mut beat = tokio::time::interval(heartbeat);
    beat.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    // `run` refuses a zero interval; tokio's interval would panic on one.
    let every = config.progress_every.max(Duration::from_millis(1));
    let mut report = tokio::time::interval_at(tokio::time::Instant::now() + every, every);
    report.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    // Rates are over the time since the previous progress line (the session start at first).
    let mut since = Instant::now();
    let mut last_batches = totals.batches;
    let mut last_steps = totals.env_steps;

    loop {
        // Start a batch when idle and there is a policy to collect with (in sync mode: a
        // PolicyUpdate this worker has not collected with yet).
        if job.is_none()
            && let Some(policy) = &latest
            && (!sync || fresh)
            && let Some(mut state) = sim.take()
        {
            let policy = policy.clone();
            fresh = false;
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
                Ok(Some(m)) => match m.kind {
                    Some(learner_message::Kind::Policy(update)) => {
                        let update = PolicyUpdate::from(update);
                        // The learner runs this same check before it publishes.
                        let policy = Policy::from_bytes(&update.weights)
                            .map_err(|e| SessionError::Fatal(WorkerError::Assignment(format!("policy version {}: {e}", update.version))))?;
                        tracing::debug!(worker_id, version = update.version, "new policy");
                        latest = Some(Arc::new(policy));
                        fresh = true;
                    }
                    Some(learner_message::Kind::Finished(f)) => {
                        let f = Finished::from(f);
                        tracing::info!(worker_id, version = f.version, batches = totals.batches, "the learner finished training");
                        return Ok(End::Outcome(Outcome::Finished(f.version)));
                    }
                    Some(learner_message::Kind::Rejected(r)) => match BatchRejected::try_from(r) {
                        Ok(r) => {
                            tracing::info!(worker_id, sequence = r.sequence, reason = %r.reason, message = %r.message, "batch not used by the learner");
                        }
                        // Still a batch the learner did not use: nothing to do but say so.
                        Err(e) => {
                            tracing::warn!(worker_id, error = %e, "batch not used by the learner (malformed BatchRejected)");
                        }
                    },
                    Some(learner_message::Kind::Assignment(_)) | None => {
                        return Err(retry("unexpected message from the learner", true));
                    }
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
            _ = report.tick() => {
                let secs = since.elapsed().as_secs_f64().max(1e-9);
                since = Instant::now();
                let batches = totals.batches - last_batches;
                let steps = totals.env_steps - last_steps;
                (last_batches, last_steps) = (totals.batches, totals.env_steps);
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
    }
}
