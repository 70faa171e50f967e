//! `serve`: the learner as a library function over a bound listener and a shutdown future
//! (mini-redis's shape), so the binary, the in-process local workers and the tests all run the
//! same thing.
//!
//! Two halves run concurrently: the tonic server (one [`crate::service`] session task per
//! worker) and the training loop (`learner::Trainer::run`, on a blocking thread so the streams
//! keep flowing) over a [`RemoteSource`] ([`crate::gather`]): the sync barrier or the async lag
//! window over the accepted batches, each new version published through a watch channel. The
//! loop's observer is the caller's `run::observer::RunObserver`, the same as in process
//! (status.json, updates.jsonl, the dashboard feed, the progress hook); `serve` attaches the
//! service's view to it ([`ServiceStatus`]: workers, rejects, quarantine, the failed updates'
//! batches). The caller prepares the run directory (`run::rundir::prepare`) and hands over its
//! checkpoint store. When training is over `serve` publishes
//! `finished`, gives the sessions a moment to say so, and stops the server; on the shutdown
//! signal the loop returns at its next gather with a checkpoint and the server stops the same
//! way (workers then reconnect to the next learner by themselves).

use std::future::Future;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use learner::{CheckpointStore, FailedUpdate, Limits, PolicyWeights, TrainError, Trainer};
use prost::bytes::Bytes;
use run::config::RunConfig;
use run::observer::{RunObserver, ServiceView};
use tokio::net::TcpListener;
use tokio::sync::{mpsc, watch};
use tonic::transport::server::TcpIncoming;
use tonic::transport::{Certificate, Identity, Server, ServerTlsConfig};

pub use learner::{BatchRecord, UpdateReport};

use crate::auth::{Credentials, TOKENS_RELOAD_INTERVAL, TokenCheck, TokensFile, watch_tokens_file};
use crate::gather::{RemoteSource, publishable};
use crate::registry::Registry;
use crate::service::LearnerService;
use crate::state::{Accepted, AssignmentTemplate, PolicyHistory, Published, Shared};
use crate::status::{Counters, StatusHandle, StatusSnapshot};
use crate::validate::RejectReason;

/// A PEM certificate chain and private key for TLS, and optionally the CA of the client
/// certificates (mutual TLS).
#[derive(Clone, Debug)]
pub struct TlsIdentity {
    /// Certificate chain, PEM.
    pub cert_pem: Vec<u8>,
    /// Private key, PEM.
    pub key_pem: Vec<u8>,
    /// PEM CA certificate(s) that sign the workers' client certificates: with it, every stream
    /// must present one (the TLS handshake fails otherwise), and a Join's name must be one of
    /// its DNS names (PERMISSION_DENIED otherwise).
    pub client_ca_pem: Option<Vec<u8>>,
}

/// Everything `serve` needs besides the listener and the observer.
#[derive(Clone, Debug)]
pub struct ServeConfig {
    /// Training run and distributed settings.
    pub run: RunConfig,
    /// The run's scenario, already loaded with the run's reward (`run::scenario::load_for_run`).
    pub scenario: sim::Scenario,
    /// The run's checkpoint store (`run::rundir::prepare` opened it).
    pub checkpoints: CheckpointStore,
    /// Continue from the newest good checkpoint in `checkpoints` if there is one.
    pub resume: bool,
    /// Shared secret workers must present (`None`: no authentication, unless `tokens_file`).
    pub token: Option<String>,
    /// A tokens file (`NAME SHA256-HEX` per line, [`crate::auth::TokenTable::parse`]): every
    /// worker presents its own token and joins under the name bound to it; the file is read again
    /// every second, so a line removed revokes that worker. Exclusive with `token`.
    pub tokens_file: Option<std::path::PathBuf>,
    /// Serve TLS with this identity.
    pub tls: Option<TlsIdentity>,
}

/// Errors that stop the service.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// The configuration is inconsistent.
    #[error("configuration: {0}")]
    Config(String),
    /// The training loop stopped with an error (the learner, a checkpoint, the source).
    #[error("learner: {0}")]
    Train(#[from] TrainError),
    /// Saving or loading a checkpoint failed.
    #[error("checkpoint: {0}")]
    Checkpoint(#[from] learner::CheckpointError),
    /// Writing the run directory failed.
    #[error(transparent)]
    RunDir(#[from] run::rundir::RunDirError),
    /// The gRPC server failed (TLS identity, accept loop).
    #[error("gRPC server: {0}")]
    Transport(#[from] tonic::transport::Error),
    /// The training thread died.
    #[error("the training thread panicked")]
    UpdatePanicked,
    /// Too many PPO updates in a row failed.
    #[error(
        "{failed} PPO updates in a row failed (distributed.max_failed_updates = {failed}); the last: {last}. \
         Their batches passed every check, so the configuration (learning rate, clipping) is the likely cause; \
         a checkpoint of the last good version was saved"
    )]
    UpdatesFailed {
        /// Failed updates in a row.
        failed: u32,
        /// The last failure.
        last: String,
    },
}

/// How a service ended.
#[derive(Clone, Debug)]
pub struct ServeOutcome {
    /// Final weights.
    pub weights: PolicyWeights,
    /// Env steps used in total.
    pub env_steps: u64,
    /// Updates done by this process.
    pub updates: u64,
    /// Training reached its budget (false: stopped by the shutdown signal).
    pub finished: bool,
    /// The status at the end (also written to status.json).
    pub status: StatusSnapshot,
}

/// Runs the learner on `listener` until training completes or `shutdown` resolves, reporting
/// to `observer` (its status is kept current for the dashboard; the final status.json is
/// written before this returns).
pub async fn serve(
    listener: TcpListener,
    config: ServeConfig,
    mut observer: RunObserver,
    shutdown: impl Future<Output = ()> + Send,
) -> Result<ServeOutcome, ServeError> {
    let started = Instant::now();
    let train = config.run.train.clone();
    let dist = config.run.distributed.clone();
    let credentials = credentials(&config)?;
    let client_certs = config
        .tls
        .as_ref()
        .is_some_and(|t| t.client_ca_pem.is_some());
    let needed = 2 * train.ppo.n_minibatches;
    if train.n_envs * train.rollout_steps < needed {
        return Err(ServeError::Config(format!(
            "n_envs * rollout_steps = {} but one worker's batch must hold at least 2 * ppo.n_minibatches = {needed} samples",
            train.n_envs * train.rollout_steps
        )));
    }
    // Unreadable checkpoints only: an error naming them (`check_resumable` handles --fresh).
    let trainer = tokio::task::spawn_blocking({
        let (train, scenario, resume) = (train.clone(), config.scenario.clone(), config.resume);
        let store = config.checkpoints.clone();
        move || Trainer::new(&train, scenario, Some(store), resume)
    })
    .await
    .map_err(|_| ServeError::UpdatePanicked)??;
    let (stop_tx, stop_rx) = watch::channel(false);
    let (batch_tx, batch_rx) = mpsc::channel::<Accepted>(64);
    let shared = shared_state(
        &trainer,
        &config,
        credentials.clone(),
        client_certs,
        batch_tx,
        stop_rx.clone(),
    )?;
    if let Credentials::File(file) = &credentials {
        tokio::spawn(watch_tokens_file(
            file.clone(),
            TOKENS_RELOAD_INTERVAL,
            stop_rx.clone(),
        ));
    }
    let (health_reporter, server) = start_grpc(
        listener,
        &config,
        &shared,
        credentials,
        client_certs,
        stop_rx.clone(),
    )
    .await?;

    // Keeps the status fresh between updates (worker last-seen, rejects).
    let status = observer.status();
    let refresher = spawn_refresher(shared.clone(), status.clone(), stop_rx.clone(), started);
    let (start_version, env_steps) = (trainer.learner().version(), trainer.learner().env_steps());
    status.update(|s| {
        s.policy_version = start_version;
        s.env_steps = env_steps;
        s.mode = Some(dist.mode);
    });
    tracing::info!(version = start_version, env_steps, mode = ?dist.mode, batches_per_update = train.batches_per_update, "learner ready");
    observer.attach_service(Box::new(ServiceStatus {
        shared: shared.clone(),
        started,
    }));

    // The loop runs on a blocking thread; its source blocks on this runtime for batches. It is
    // never dropped mid-update (that would lose the learner): on the signal the stop flag is
    // raised and the loop returns at its next gather, after a checkpoint.
    let mut source = RemoteSource::new(
        shared.clone(),
        batch_rx,
        stop_rx.clone(),
        tokio::runtime::Handle::current(),
        train.batches_per_update,
    );
    let limits = Limits {
        max_updates: dist.max_updates,
        max_failed_updates: dist.max_failed_updates,
    };
    let run = tokio::task::spawn_blocking(move || {
        let outcome = trainer.run(&mut source, limits, &mut observer);
        (outcome, observer)
    });
    let mut shutdown = std::pin::pin!(shutdown);
    let mut run = std::pin::pin!(run);
    let result = tokio::select! {
        r = &mut run => r,
        _ = &mut shutdown => {
            tracing::info!("shutdown signal: stopping");
            let _ = stop_tx.send(true);
            run.await
        }
    };
    let (result, observer) = result.map_err(|_| ServeError::UpdatePanicked)?;
    let outcome = match result {
        Ok(outcome) => outcome,
        Err(e) => {
            let _ = stop_tx.send(true);
            let _ = server.await;
            return Err(match e {
                TrainError::UpdatesFailed { failed, last } => {
                    ServeError::UpdatesFailed { failed, last }
                }
                other => other.into(),
            });
        }
    };
    if outcome.finished {
        // Sessions forward `finished` as a Finished message and close their streams.
        let current = shared.published.borrow().clone();
        shared.published.send_replace(Published {
            finished: true,
            ..current
        });
        tokio::time::sleep(Duration::from_millis(300)).await;
    }
    health_reporter
        .set_not_serving::<proto::v1::learner_server::LearnerServer<LearnerService>>()
        .await;
    let _ = stop_tx.send(true);
    // Graceful shutdown waits for open streams; sessions end on the stop signal, so this is
    // quick, but a peer that never reads must not hold us forever.
    match tokio::time::timeout(Duration::from_secs(5), server).await {
        Ok(Ok(Ok(()))) => {}
        Ok(Ok(Err(e))) => return Err(e.into()),
        Ok(Err(_)) => tracing::warn!("the gRPC server task panicked"),
        Err(_) => tracing::warn!("gRPC server did not drain within 5 s"),
    }
    let _ = refresher.await;
    let snapshot = observer.finish(outcome.finished)?;
    Ok(ServeOutcome {
        weights: outcome.weights,
        env_steps: outcome.env_steps,
        updates: outcome.updates_here,
        finished: outcome.finished,
        status: snapshot,
    })
}

/// Refreshes the status every second (worker last-seen, rejects) until the stop signal.
fn spawn_refresher(
    shared: Arc<Shared>,
    status: StatusHandle,
    mut stop: watch::Receiver<bool>,
    started: Instant,
) -> tokio::task::JoinHandle<()> {
    tokio::spawn(async move {
        let mut tick = tokio::time::interval(Duration::from_secs(1));
        loop {
            tokio::select! {
                _ = tick.tick() => refresh_status(&shared, &status, started),
                _ = stop.wait_for(|s| *s) => break,
            }
        }
    })
}

/// Who may open a stream: a shared token, a tokens file, or anyone.
fn credentials(config: &ServeConfig) -> Result<Credentials, ServeError> {
    Ok(match (&config.token, &config.tokens_file) {
        (Some(_), Some(_)) => {
            return Err(ServeError::Config(
                "a shared token and a tokens file exclude each other: with a tokens file every worker presents its own token".into(),
            ));
        }
        (Some(t), None) => Credentials::Shared(Arc::from(t.as_bytes())),
        (None, Some(path)) => {
            let file = TokensFile::load(path).map_err(|e| ServeError::Config(e.to_string()))?;
            tracing::info!(file = %path.display(), credentials = file.current().len(), "worker tokens loaded; each worker joins under the name its token is bound to");
            Credentials::File(Arc::new(file))
        }
        (None, None) => Credentials::Open,
    })
}

/// The sessions' shared state at the start: the assignment every worker gets, the first
/// published policy, the registry.
fn shared_state(
    trainer: &Trainer,
    config: &ServeConfig,
    credentials: Credentials,
    client_certs: bool,
    batches: mpsc::Sender<Accepted>,
    shutdown: watch::Receiver<bool>,
) -> Result<Arc<Shared>, ServeError> {
    let (train, dist) = (&config.run.train, &config.run.distributed);
    let scenario = trainer.scenario();
    let start_version = trainer.learner().version();
    let bytes = Bytes::from(trainer.learner().weights().to_bytes());
    let mut policies = PolicyHistory::new(dist.effective_max_lag() as usize + 1);
    policies.insert(start_version, Arc::new(publishable(&bytes)?));
    let (published, _) = watch::channel(Published {
        version: start_version,
        weights: bytes,
        finished: false,
    });
    let needed = 2 * train.ppo.n_minibatches;
    Ok(Arc::new(Shared {
        dist: dist.clone(),
        template: AssignmentTemplate {
            scenario_toml: scenario.to_toml_string(),
            n_envs: train.n_envs,
            rollout_steps: train.rollout_steps,
            min_envs: needed.div_ceil(train.rollout_steps),
            obs_dim: scenario.policy_obs_dim(),
            act_dim: scenario.policy_act_dim(),
            agents: scenario.is_agent_mode(),
            seed: train.seed,
            start_version,
            reward_range: scenario.reward_range(),
            episode_steps: scenario.episode_steps(),
        },
        counters: Arc::new(Counters::default()),
        registry: Mutex::new(Registry::new(dist.max_workers)),
        published,
        batches,
        shutdown,
        policies: Mutex::new(policies),
        credentials,
        client_certs,
    }))
}

/// The gRPC server half: the learner service behind the token interceptor, health and
/// reflection, TLS when configured; it stops when `stop` is raised.
async fn start_grpc(
    listener: TcpListener,
    config: &ServeConfig,
    shared: &Arc<Shared>,
    credentials: Credentials,
    client_certs: bool,
    stop: watch::Receiver<bool>,
) -> Result<
    (
        tonic_health::server::HealthReporter,
        tokio::task::JoinHandle<Result<(), tonic::transport::Error>>,
    ),
    ServeError,
> {
    let dist = &config.run.distributed;
    let learner_service =
        proto::v1::learner_server::LearnerServer::new(LearnerService::new(shared.clone()))
            .max_decoding_message_size(dist.max_message_bytes)
            .max_encoding_message_size(dist.max_message_bytes);
    let learner_service = tonic::service::interceptor::InterceptedService::new(
        learner_service,
        TokenCheck::with(credentials, shared.counters.clone())
            .requiring_client_certificates(client_certs),
    );
    let (health_reporter, health_service) = tonic_health::server::health_reporter();
    health_reporter
        .set_serving::<proto::v1::learner_server::LearnerServer<LearnerService>>()
        .await;
    let reflection = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(proto::FILE_DESCRIPTOR_SET)
        .build_v1()
        .map_err(|e| ServeError::Config(format!("reflection: {e}")))?;
    let mut builder = server_builder();
    if let Some(tls) = &config.tls {
        let mut tls_config =
            ServerTlsConfig::new().identity(Identity::from_pem(&tls.cert_pem, &tls.key_pem));
        if let Some(ca) = &tls.client_ca_pem {
            // A certificate that is not from this CA fails the handshake, before any gRPC. One
            // is optional at the TLS layer, so that health probes (which have none) still work;
            // the learner service's interceptor refuses a stream without one (UNAUTHENTICATED).
            tls_config = tls_config
                .client_ca_root(Certificate::from_pem(ca))
                .client_auth_optional(true);
        }
        builder = builder.tls_config(tls_config)?;
    }
    let server_stop = {
        let mut rx = stop;
        async move {
            let _ = rx.wait_for(|stop| *stop).await;
        }
    };
    let server = tokio::spawn(
        builder
            .add_service(health_service)
            .add_service(reflection)
            .add_service(learner_service)
            .serve_with_incoming_shutdown(accepted_without_nagle(listener), server_stop),
    );
    Ok((health_reporter, server))
}

/// What the service adds to the run's status and does on a failed update (the observer's
/// [`ServiceView`]).
struct ServiceStatus {
    shared: Arc<Shared>,
    started: Instant,
}

impl ServiceView for ServiceStatus {
    fn refresh(&self, status: &mut StatusSnapshot) {
        fill_status(&self.shared, status, self.started);
    }

    fn on_failed_update(&self, failure: &FailedUpdate) {
        self.shared.counters.count(RejectReason::UpdateFailed);
        let involved: Vec<String> = {
            let reg = self.shared.registry();
            failure
                .batches
                .iter()
                .map(|r| {
                    let name = reg.get(r.worker_id).map_or("?", |w| w.name.as_str());
                    format!(
                        "worker {} `{name}` sequence {} version {}",
                        r.worker_id, r.sequence, r.policy_version
                    )
                })
                .collect()
        };
        tracing::warn!(version = failure.version, batches = ?involved, "the failed update's batches");
    }
}

/// HTTP/2 flow-control windows. A batch is ~0.5 MB; with h2's 64 KiB default stream window
/// every batch would wait for several WINDOW_UPDATE round trips.
pub const STREAM_WINDOW_BYTES: u32 = 8 * 1024 * 1024;
/// Connection-level window (all streams of one worker connection).
pub const CONNECTION_WINDOW_BYTES: u32 = 16 * 1024 * 1024;

/// The learner's accepted connections, with TCP_NODELAY set on each.
///
/// `Server::tcp_nodelay` only reaches sockets tonic accepts itself (`serve(addr)`); with our own
/// listener every accepted stream kept Nagle's algorithm, and each policy push (a small write
/// after a pause) waited for the worker's delayed ACK: about 40 ms per update, measured as
/// `new policy` arriving 40 ms after `update` in the logs (server/benches/distributed.rs).
pub fn accepted_without_nagle(listener: tokio::net::TcpListener) -> TcpIncoming {
    TcpIncoming::from(listener).with_nodelay(Some(true))
}

/// The tonic server settings of the learner: keepalive, no Nagle, large flow-control windows.
pub fn server_builder() -> Server {
    Server::builder()
        .tcp_nodelay(true)
        .initial_stream_window_size(STREAM_WINDOW_BYTES)
        .initial_connection_window_size(CONNECTION_WINDOW_BYTES)
        .http2_keepalive_interval(Some(Duration::from_secs(10)))
        .http2_keepalive_timeout(Some(Duration::from_secs(20)))
}

fn refresh_status(shared: &Shared, status: &StatusHandle, started: Instant) {
    status.update(|s| fill_status(shared, s, started));
}

/// The service's workers, quarantine and rejects, and the time since it started.
fn fill_status(shared: &Shared, s: &mut StatusSnapshot, started: Instant) {
    let now = Instant::now();
    s.workers = shared.registry().statuses(now);
    s.quarantined = shared.registry().quarantine_statuses(now);
    s.rejects = shared
        .counters
        .rejects()
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect();
    s.elapsed_secs = started.elapsed().as_secs_f64();
}

#[cfg(test)]
mod config_tests {
    #[test]
    fn the_run_files_message_limit_is_the_protocols() {
        assert_eq!(
            run::config::DEFAULT_MAX_MESSAGE_BYTES,
            proto::DEFAULT_MAX_MESSAGE_BYTES
        );
    }
}

#[cfg(test)]
mod nagle_tests {
    use tokio_stream::StreamExt as _;

    #[tokio::test]
    async fn accepted_connections_have_tcp_nodelay() {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        // The platform default is Nagle on: the wrapper must be what turns it off.
        let plain = tokio::net::TcpStream::connect(addr).await.unwrap();
        assert!(!plain.nodelay().unwrap(), "a fresh socket has Nagle on");
        let mut incoming = super::accepted_without_nagle(listener);
        let accepted = incoming.next().await.unwrap().unwrap();
        assert!(
            accepted.nodelay().unwrap(),
            "TCP_NODELAY on the accepted socket"
        );
    }
}
