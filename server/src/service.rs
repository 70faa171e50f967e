//! The `wavebreak.v1.Learner` gRPC service: one task per worker stream.
//!
//! A session reads the worker's Join, registers it, sends the Assignment and the current
//! weights, then loops: forward every newly published [`Published`] version, judge every incoming
//! batch ([`crate::validate`]) and hand the accepted ones to the trainer, note heartbeats, and
//! drop the worker when it goes silent. A batch that passes [`crate::validate`] is re-scored with
//! the weights of the version that produced it ([`learner::trust::recompute`], on a blocking
//! thread): its log-probabilities and values are replaced by the learner's own, and one whose
//! numbers disagree is `inconsistent`. A worker whose batches keep being refused is quarantined:
//! its stream is ended and a Join under its name is refused until the back-off has passed.
//! With a tokens file or mutual TLS the Join's name must be the one the stream's credential is
//! bound to (PERMISSION_DENIED otherwise), and a stream whose token is revoked is ended.
//! Outgoing messages go through a bounded mpsc feeding a
//! `ReceiverStream` (the tonic streaming example's shape): a failed send means the peer is gone,
//! so the session logs and stops. This is the only module that builds `tonic::Status` values for
//! peers; nothing a peer sends can make it panic.
//!
//! Every envelope a worker sends is turned into a [`WorkerMsg`] (`proto`'s `TryFrom`) and
//! matched there: the first must be a Join, later ones are batches and heartbeats; what does not
//! convert is refused by the kind of message its [`ConvertError`] names. The state a session
//! reads and writes ([`Shared`]) lives in [`crate::state`].

use std::net::SocketAddr;
use std::pin::Pin;
use std::sync::Arc;
use std::time::{Duration, Instant};

use learner::ActBatch;
use learner::trust::{self, Distrust};
use proto::convert::{ConvertError, TaggedRollout};
use proto::v1;
use proto::{Assignment, BatchRejected, CollectMode, Finished, PolicyUpdate, WorkerMsg};
use tokio::sync::{mpsc, watch};
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response, Status, Streaming};

use crate::auth::{BoundName, Credentials};
use crate::state::{Accepted, Published, Shared};
use crate::validate::{Expectation, Reject, RejectReason, check_batch};
use run::config::Mode;

/// The tonic service.
#[derive(Clone)]
pub struct LearnerService {
    shared: Arc<Shared>,
}

impl LearnerService {
    /// A service over shared state.
    pub fn new(shared: Arc<Shared>) -> LearnerService {
        LearnerService { shared }
    }
}

/// How long a new stream may take to send its Join.
pub const JOIN_TIMEOUT: Duration = Duration::from_secs(10);
/// Outgoing messages buffered per worker. Policy updates are coalesced by the watch channel, so
/// a few slots are plenty.
const OUTBOUND_CAPACITY: usize = 4;

/// The run's collection mode as the assignment announces it.
fn collect_mode(m: Mode) -> CollectMode {
    match m {
        Mode::Sync => CollectMode::Sync,
        Mode::Async => CollectMode::Async,
    }
}

type Outbound = mpsc::Sender<Result<v1::LearnerMessage, Status>>;

#[tonic::async_trait]
impl v1::learner_server::Learner for LearnerService {
    type SessionStream =
        Pin<Box<dyn tokio_stream::Stream<Item = Result<v1::LearnerMessage, Status>> + Send>>;

    async fn session(
        &self,
        request: Request<Streaming<v1::WorkerMessage>>,
    ) -> Result<Response<Self::SessionStream>, Status> {
        let addr = request.remote_addr();
        // What the credential binds the worker's name to: a tokens-file line (put there by the
        // interceptor), the client certificate's DNS names (mutual TLS).
        let bound = request.extensions().get::<BoundName>().cloned();
        let client_cert = request
            .peer_certs()
            .and_then(|chain| chain.first().map(|c| c.as_ref().to_vec()));
        let mut inbound = request.into_inner();
        let shared = &self.shared;
        let first = match tokio::time::timeout(JOIN_TIMEOUT, inbound.message()).await {
            Err(_) => {
                return Err(reject(
                    shared,
                    RejectReason::Protocol,
                    "no Join within 10 s",
                ));
            }
            Ok(Err(status)) => {
                let status = inbound_error(shared, status);
                tracing::warn!(addr = ?addr, code = ?status.code(), msg = status.message(), "refused a stream: its first message did not decode");
                return Err(status);
            }
            Ok(Ok(None)) => {
                return Err(reject(
                    shared,
                    RejectReason::Protocol,
                    "stream closed before Join",
                ));
            }
            Ok(Ok(Some(m))) => m,
        };
        let join = match WorkerMsg::try_from(first) {
            Ok(WorkerMsg::Join(join)) => join,
            Err(e) if e.is_in("Join") => return Err(refuse_join(shared, &e)),
            // A batch, a heartbeat, an empty envelope (or a batch that does not convert).
            Ok(WorkerMsg::Batch(_) | WorkerMsg::Heartbeat(_)) | Err(_) => {
                return Err(reject(
                    shared,
                    RejectReason::Protocol,
                    "the first message must be a Join",
                ));
            }
        };
        let t = &shared.template;
        if join.max_envs < t.min_envs {
            return Err(reject(
                shared,
                RejectReason::Protocol,
                &format!(
                    "this run needs workers with at least {} environments, the worker offers {}",
                    t.min_envs, join.max_envs
                ),
            ));
        }
        let n_envs = t.n_envs.min(join.max_envs);
        if let Err(detail) = check_identity(shared, &join.name, bound.as_ref(), client_cert) {
            tracing::warn!(addr = ?addr, name = %join.name.escape_debug(), "refused a Join under a name its credential does not hold");
            return Err(reject(shared, RejectReason::PermissionDenied, &detail));
        }
        let name: String = join
            .name
            .chars()
            .take(crate::auth::MAX_NAME_CHARS)
            .collect();
        let quarantined = shared.registry().quarantined(&name, Instant::now());
        if let Some(left) = quarantined {
            return Err(reject(
                shared,
                RejectReason::Quarantined,
                &format!(
                    "worker `{name}` is quarantined for another {:.0} s: its batches were rejected {} times in a row",
                    left.as_secs_f64().ceil(),
                    shared.dist.quarantine_after
                ),
            ));
        }
        let (worker_id, join_index) = {
            let mut reg = shared.registry();
            match reg.join(name.clone(), addr, n_envs, Instant::now()) {
                Ok((id, entry)) => (id, entry.join_index),
                Err(reason) => {
                    return Err(reject(
                        shared,
                        reason,
                        "the learner has its maximum number of workers",
                    ));
                }
            }
        };
        let (env_seed, action_seed) = learner::stream_seeds(t.seed, t.start_version, join_index);
        let assignment = Assignment {
            worker_id,
            scenario_toml: t.scenario_toml.clone(),
            n_envs,
            rollout_steps: t.rollout_steps,
            env_seed,
            action_seed,
            mode: collect_mode(shared.dist.mode),
            heartbeat_secs: shared.dist.heartbeat_secs,
            max_message_bytes: shared.dist.max_message_bytes,
        };
        tracing::info!(worker_id, name = %name, addr = ?addr, n_envs, "worker joined");
        let (tx, rx) = mpsc::channel(OUTBOUND_CAPACITY);
        // The channel is empty and has room for both, so these cannot fail.
        let _ = tx.try_send(Ok(v1::LearnerMessage::from(assignment)));
        let session = Session {
            shared: self.shared.clone(),
            worker_id,
            name,
            addr,
            tx,
            scratch: ActBatch::new(),
            bound,
        };
        tokio::spawn(session.run(inbound));
        Ok(Response::new(Box::pin(ReceiverStream::new(rx))))
    }
}

/// Whether a Join's `name` is the one the stream's credential holds: the tokens-file line's
/// name (`bound`), and with mutual TLS one of the client certificate's DNS names. With one shared
/// token (or none) any name passes: the name is then only what the worker says.
fn check_identity(
    shared: &Shared,
    name: &str,
    bound: Option<&BoundName>,
    client_cert: Option<Vec<u8>>,
) -> Result<(), String> {
    if let Some(b) = bound
        && b.name != name
    {
        return Err(format!(
            "this worker's token is bound to the name `{}` (the learner's tokens file); it cannot join as `{}`",
            b.name,
            name.escape_debug()
        ));
    }
    if shared.client_certs {
        let Some(der) = client_cert else {
            return Err(
                "no client certificate (the learner requires one from its client CA)".into(),
            );
        };
        crate::auth::certificate_names(&der, name)
            .map_err(|why| format!("cannot join as `{}`: {why}", name.escape_debug()))?;
    }
    let verified = bound.is_some() || shared.client_certs;
    if verified && name.chars().count() > crate::auth::MAX_NAME_CHARS {
        return Err(format!(
            "a worker name bound to a credential has at most {} characters",
            crate::auth::MAX_NAME_CHARS
        ));
    }
    Ok(())
}

/// Refuses a stream whose Join does not convert: another protocol version, or a field no worker
/// may send.
fn refuse_join(shared: &Shared, e: &ConvertError) -> Status {
    let reason = match e {
        ConvertError::ProtocolVersion { .. } => RejectReason::ProtocolVersion,
        ConvertError::Invalid { .. } => RejectReason::Protocol,
    };
    reject(shared, reason, &e.to_string())
}

fn reject(shared: &Shared, reason: RejectReason, detail: &str) -> Status {
    shared.counters.count(reason);
    tracing::warn!(%reason, detail, "refused a stream");
    Status::new(reason.code(), detail.to_string())
}

/// Maps a recomputation verdict to a reject.
fn distrust_reject(d: Distrust) -> Reject {
    match d {
        Distrust::OutOfRange(m) => Reject::new(RejectReason::OutOfRange, m),
        Distrust::Inconsistent(m) => Reject::new(RejectReason::Inconsistent, m),
        Distrust::Shape(e) => Reject::new(RejectReason::Shape, e.to_string()),
    }
}

/// Maps an error of the incoming stream to the status sent back; counts oversized messages.
fn inbound_error(shared: &Shared, status: Status) -> Status {
    // tonic's decoder reports a message above the limit as OUT_OF_RANGE "... too large ...".
    if status.code() == tonic::Code::OutOfRange && status.message().contains("too large") {
        shared.counters.count(RejectReason::Oversized);
        return Status::resource_exhausted(format!(
            "message above the limit of {} bytes: {}",
            shared.dist.max_message_bytes,
            status.message()
        ));
    }
    if status.code() == tonic::Code::Internal && status.message().contains("decode") {
        shared.counters.count(RejectReason::Malformed);
        return Status::invalid_argument(status.message().to_string());
    }
    status
}

/// One worker's stream.
struct Session {
    shared: Arc<Shared>,
    worker_id: u64,
    /// The Join's name: the key of the quarantine (the credential's name in a tokens-file or
    /// mutual-TLS mode, where no other credential may take it).
    name: String,
    addr: Option<SocketAddr>,
    tx: Outbound,
    /// Buffers of the recomputation, reused between batches.
    scratch: ActBatch,
    /// The tokens-file credential the stream joined with: the stream ends when it is revoked.
    bound: Option<BoundName>,
}

/// Why a session ended.
enum End {
    /// Tell the peer this and close.
    Status(Status),
    /// The peer is gone or closed; nothing to say.
    Quiet,
}

impl Session {
    async fn run(mut self, mut inbound: Streaming<v1::WorkerMessage>) {
        let mut published = self.shared.published.subscribe();
        let mut shutdown = self.shared.shutdown.clone();
        let heartbeat = Duration::from_secs(u64::from(self.shared.dist.heartbeat_secs.max(1)));
        let mut liveness = tokio::time::interval(heartbeat);
        liveness.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        // Tokens-file mode: every reload of the file is a chance that this credential is gone.
        let mut reloads = match (&self.bound, &self.shared.credentials) {
            (Some(_), Credentials::File(f)) => {
                let mut r = f.subscribe();
                // A reload between the interceptor's check and now is looked at at once.
                r.mark_changed();
                Some(r)
            }
            _ => None,
        };
        // The current weights go out right after the assignment.
        let first = published.borrow_and_update().clone();
        let end = match self.send_published(&first).await {
            Err(end) => end,
            Ok(()) => loop {
                tokio::select! {
                    _ = stopped(&mut shutdown) => {
                        break End::Status(Status::unavailable("the learner is shutting down; reconnect"));
                    }
                    changed = published.changed() => {
                        if changed.is_err() {
                            break End::Status(Status::unavailable("the learner is shutting down; reconnect"));
                        }
                        let p = published.borrow_and_update().clone();
                        if let Err(end) = self.send_published(&p).await {
                            break end;
                        }
                    }
                    msg = inbound.message() => match msg {
                        Ok(Some(msg)) => {
                            if let Err(end) = self.handle(msg).await {
                                break end;
                            }
                        }
                        Ok(None) => {
                            tracing::info!(worker_id = self.worker_id, "worker closed its stream");
                            break End::Quiet;
                        }
                        Err(status) => {
                            let status = inbound_error(&self.shared, status);
                            if matches!(status.code(), tonic::Code::ResourceExhausted | tonic::Code::InvalidArgument) {
                                // Oversized or undecodable: counted, and a strike like any reject.
                                tracing::warn!(worker_id = self.worker_id, name = %self.name, code = ?status.code(), msg = status.message(), "rejected a message, closing the stream");
                                self.strike(status.message());
                            } else {
                                tracing::info!(worker_id = self.worker_id, code = ?status.code(), msg = status.message(), "worker stream failed");
                            }
                            break End::Status(status);
                        }
                    },
                    changed = async { reloads.as_mut().expect("guarded").changed().await }, if reloads.is_some() => {
                        if changed.is_err() {
                            reloads = None;
                        } else if let Some(status) = self.revoked() {
                            break End::Status(status);
                        }
                    }
                    _ = liveness.tick() => {
                        let silent = self.shared.registry().get(self.worker_id).map(|w| w.last_seen.elapsed());
                        if silent.is_some_and(|s| s > self.shared.dist.worker_timeout()) {
                            tracing::warn!(worker_id = self.worker_id, "worker silent too long, dropping it");
                            break End::Status(Status::deadline_exceeded("no message within the worker timeout"));
                        }
                    }
                }
            },
        };
        if let End::Status(status) = end {
            // Best effort: the peer may already be gone.
            let _ = self.tx.send(Err(status)).await;
        }
        self.shared.registry().leave(self.worker_id, Instant::now());
        tracing::info!(worker_id = self.worker_id, addr = ?self.addr, "worker left");
    }

    /// The status that ends the stream when its tokens-file credential is no longer in force.
    fn revoked(&self) -> Option<Status> {
        let (Some(b), Credentials::File(file)) = (&self.bound, &self.shared.credentials) else {
            return None;
        };
        if file.still_bound(&b.hash, &b.name) {
            return None;
        }
        tracing::warn!(worker_id = self.worker_id, name = %self.name, addr = ?self.addr, "the worker's token was revoked (removed from the tokens file): ending its stream");
        Some(Status::unauthenticated(format!(
            "the token of `{}` was revoked: the learner's tokens file no longer holds it",
            b.name
        )))
    }

    async fn send(&self, msg: impl Into<v1::LearnerMessage>) -> Result<(), End> {
        if self.tx.send(Ok(msg.into())).await.is_err() {
            tracing::info!(worker_id = self.worker_id, "worker gone (send failed)");
            return Err(End::Quiet);
        }
        Ok(())
    }

    async fn send_published(&self, p: &Published) -> Result<(), End> {
        if p.finished {
            self.send(Finished { version: p.version }).await?;
            return Err(End::Quiet);
        }
        self.send(PolicyUpdate {
            version: p.version,
            weights: p.weights.clone(),
        })
        .await?;
        self.shared.registry().sent(self.worker_id, p.version);
        Ok(())
    }

    async fn handle(&mut self, msg: v1::WorkerMessage) -> Result<(), End> {
        self.shared.registry().seen(self.worker_id, Instant::now());
        match WorkerMsg::try_from(msg) {
            Ok(WorkerMsg::Heartbeat(_)) => Ok(()),
            Ok(WorkerMsg::Batch(batch)) => self.handle_batch(batch).await,
            // Whether or not it converts: a stream joins once.
            Ok(WorkerMsg::Join(_)) => Err(self.second_join()),
            Err(e) if e.is_in("Join") => Err(self.second_join()),
            Err(e) if e.is_in("WorkerMessage") => Err(self.fatal(Reject::new(
                RejectReason::Protocol,
                "an empty WorkerMessage",
            ))),
            // A batch that is not even a rollout.
            Err(e) => Err(self.fatal(Reject::new(RejectReason::Malformed, e.to_string()))),
        }
    }

    fn second_join(&self) -> End {
        self.fatal(Reject::new(RejectReason::Protocol, "a second Join"))
    }

    fn fatal(&self, reject: Reject) -> End {
        self.shared.counters.count(reject.reason);
        tracing::warn!(worker_id = self.worker_id, name = %self.name, addr = ?self.addr, reason = %reject.reason, detail = %reject.detail, "rejected a message, closing the stream");
        self.strike(&reject.to_string());
        End::Status(reject.to_status())
    }

    /// One more refused message from this worker; quarantines it after `quarantine_after` in a
    /// row.
    fn strike(&self, why: &str) {
        let d = &self.shared.dist;
        let quarantined = self.shared.registry().strike(
            &self.name,
            self.addr,
            why,
            Instant::now(),
            d.quarantine_after,
            d.quarantine(),
        );
        if quarantined {
            tracing::warn!(worker_id = self.worker_id, name = %self.name, addr = ?self.addr, secs = d.quarantine_secs, last_reject = why, "quarantined a worker: its batches were rejected {} times in a row; joins under its name are refused until the back-off has passed", d.quarantine_after);
        }
    }

    async fn handle_batch(&mut self, tagged: TaggedRollout) -> Result<(), End> {
        let sequence = tagged.sequence;
        let expectation = {
            let reg = self.shared.registry();
            let Some(w) = reg.get(self.worker_id) else {
                return Err(self.fatal(Reject::new(
                    RejectReason::UnknownWorker,
                    "worker not registered",
                )));
            };
            Expectation {
                worker_id: self.worker_id,
                last_sequence: w.last_sequence,
                n_steps: self.shared.template.rollout_steps,
                n_envs: w.envs,
                obs_dim: self.shared.template.obs_dim,
                act_dim: self.shared.template.act_dim,
                agents: self.shared.template.agents,
                current_version: self.shared.published.borrow().version,
                sent_version: w.sent_version,
                max_lag: self.shared.dist.effective_max_lag(),
                reward_range: self.shared.template.reward_range,
                episode_steps: self.shared.template.episode_steps,
                steps_before: w.steps_judged,
            }
        };
        let verdict = check_batch(
            tagged.worker_id,
            tagged.sequence,
            &tagged.rollout,
            &expectation,
        )
        .and_then(|()| {
            // Belt and braces: the learner crate's own structural check.
            tagged
                .rollout
                .validate()
                .map_err(|e| Reject::new(RejectReason::Shape, e.to_string()))
        });
        if !matches!(&verdict, Err(r) if r.reason == RejectReason::UnknownWorker || r.reason == RejectReason::Sequence)
        {
            self.shared.registry().judged(
                self.worker_id,
                sequence,
                self.shared.template.rollout_steps,
            );
        }
        match verdict {
            Ok(()) => {}
            Err(reject) if reject.reason.is_fatal() => return Err(self.fatal(reject)),
            Err(reject) => {
                self.shared.counters.count(reject.reason);
                tracing::warn!(worker_id = self.worker_id, name = %self.name, %reject, "batch not used");
                return self
                    .send(BatchRejected {
                        sequence,
                        code: reject.reason.code(),
                        reason: reject.reason.as_str().to_string(),
                        message: reject.detail,
                    })
                    .await;
            }
        }
        // Re-score it with the weights of its version: the update uses the learner's numbers.
        let version = tagged.rollout.policy_version;
        let policy = self.shared.policies().get(version);
        let Some(policy) = policy else {
            // Published, but no longer kept: the lag window moved on while it was in flight.
            self.shared.counters.count(RejectReason::StaleVersion);
            tracing::warn!(worker_id = self.worker_id, name = %self.name, version, "batch not used: its version is no longer accepted");
            return self
                .send(BatchRejected {
                    sequence,
                    code: RejectReason::StaleVersion.code(),
                    reason: RejectReason::StaleVersion.as_str().to_string(),
                    message: format!("policy version {version} is no longer accepted"),
                })
                .await;
        };
        let mut rollout = tagged.rollout;
        let mut scratch = std::mem::take(&mut self.scratch);
        let Ok((rollout, scratch, verdict)) = tokio::task::spawn_blocking(move || {
            let v = trust::recompute(&mut rollout, &policy, &mut scratch);
            (rollout, scratch, v)
        })
        .await
        else {
            return Err(End::Status(Status::internal(
                "the recomputation thread panicked",
            )));
        };
        self.scratch = scratch;
        if let Err(d) = verdict {
            return Err(self.fatal(distrust_reject(d)));
        }
        self.shared.registry().accepted(
            self.worker_id,
            rollout.policy_version,
            rollout.samples() as u64,
        );
        let accepted = Accepted {
            worker_id: self.worker_id,
            sequence,
            rollout,
        };
        let mut shutdown = self.shared.shutdown.clone();
        tokio::select! {
            sent = self.shared.batches.send(accepted) => {
                if sent.is_err() {
                    return Err(End::Status(Status::unavailable("the learner is shutting down; reconnect")));
                }
            }
            _ = stopped(&mut shutdown) => {
                return Err(End::Status(Status::unavailable("the learner is shutting down; reconnect")));
            }
        }
        Ok(())
    }
}

/// Resolves when the stop flag is set (or its sender is gone); the guard is dropped inside.
async fn stopped(rx: &mut watch::Receiver<bool>) {
    let _ = rx.wait_for(|s| *s).await;
}
