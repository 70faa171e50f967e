//! `serve`: the learner as a library function over a bound listener and a shutdown future
//! (mini-redis's shape), so the binary, the in-process local workers and the tests all run the
//! same thing.
//!
//! Two halves run concurrently: the tonic server (one [`crate::service`] session task per
//! worker) and the trainer loop below. The trainer gathers accepted batches (the sync barrier or
//! the async lag window), runs the PPO update on a blocking thread so the streams keep flowing,
//! publishes the new weights through a watch channel, and checkpoints. When training is over it
//! publishes `finished`, gives the sessions a moment to say so, and stops the server; on the
//! shutdown signal it saves a checkpoint and stops the same way (workers then reconnect to the
//! next learner by themselves).

use std::collections::BTreeMap;
use std::future::Future;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use learner::{CheckpointMeta, CheckpointStore, Policy, PolicyWeights, PpoLearner, UpdateStats};
use prost::bytes::Bytes;
use serde::Serialize;
use tokio::net::TcpListener;
use tokio::sync::{mpsc, watch};
use tonic::transport::server::TcpIncoming;
use tonic::transport::{Identity, Server, ServerTlsConfig};

use crate::auth::TokenCheck;
use crate::config::{Mode, RunConfig};
use crate::registry::Registry;
use crate::service::{
    Accepted, AssignmentTemplate, LearnerService, PolicyHistory, Published, Shared,
};
use crate::status::{Counters, EpisodeMeans, StatusHandle, StatusSnapshot};
use crate::validate::RejectReason;

/// A PEM certificate chain and private key for TLS.
#[derive(Clone, Debug)]
pub struct TlsIdentity {
    /// Certificate chain, PEM.
    pub cert_pem: Vec<u8>,
    /// Private key, PEM.
    pub key_pem: Vec<u8>,
}

/// Everything `serve` needs besides the listener.
#[derive(Clone, Debug)]
pub struct ServeConfig {
    /// Training run and distributed settings.
    pub run: RunConfig,
    /// Where checkpoints, config.toml, updates.jsonl and status.json go.
    pub run_dir: PathBuf,
    /// Continue from the newest good checkpoint in `run_dir/checkpoints` if there is one.
    pub resume: bool,
    /// Shared secret workers must present (`None`: no authentication).
    pub token: Option<String>,
    /// Serve TLS with this identity.
    pub tls: Option<TlsIdentity>,
}

/// Errors that stop the service.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// The scenario does not load.
    #[error("scenario: {0}")]
    Scenario(#[from] sim::ConfigError),
    /// The configuration is inconsistent.
    #[error("configuration: {0}")]
    Config(String),
    /// The PPO learner failed.
    #[error("learner: {0}")]
    Learner(#[from] learner::LearnerError),
    /// Saving or loading a checkpoint failed.
    #[error("checkpoint: {0}")]
    Checkpoint(#[from] learner::CheckpointError),
    /// Writing the run directory failed.
    #[error("{path}: {source}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The gRPC server failed (TLS identity, accept loop).
    #[error("gRPC server: {0}")]
    Transport(#[from] tonic::transport::Error),
    /// The update thread died.
    #[error("the PPO update thread panicked")]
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

/// One batch used by an update.
#[derive(Clone, Debug, Serialize)]
pub struct BatchRecord {
    /// Sender.
    pub worker_id: u64,
    /// Sender's sequence number.
    pub sequence: u64,
    /// The version that produced the batch.
    pub policy_version: u64,
    /// Env steps in it.
    pub env_steps: u64,
}

/// What happened in one update (one line of updates.jsonl).
#[derive(Clone, Debug, Serialize)]
pub struct UpdateReport {
    /// Version after the update.
    pub version: u64,
    /// Version the batches were collected with (sync) or the learner's before the update.
    pub from_version: u64,
    /// Env steps used so far (including before a resume).
    pub env_steps: u64,
    /// Updates done by this process.
    pub updates: u64,
    /// Seconds since serve started.
    pub elapsed_secs: f64,
    /// Env steps per second used by this process.
    pub env_steps_per_sec: f64,
    /// Seconds spent waiting for batches.
    pub wait_secs: f64,
    /// Seconds spent in the PPO update.
    pub update_secs: f64,
    /// The sync barrier timed out (some worker did not deliver).
    pub timed_out: bool,
    /// Live workers at the time of the update.
    pub live_workers: usize,
    /// The batches used.
    pub batches: Vec<BatchRecord>,
    /// PPO diagnostics.
    pub stats: UpdateStats,
    /// Episodes finished in these batches.
    pub episodes: EpisodeMeans,
    /// The weights this update published (for evaluations beside training; not in updates.jsonl).
    #[serde(skip)]
    pub weights: Arc<PolicyWeights>,
}

/// A progress callback, called after every update.
pub type OnUpdate = Box<dyn FnMut(&UpdateReport) + Send>;

/// Ways to watch a running service.
#[derive(Default)]
pub struct Hooks {
    /// Kept current (the dashboard reads it).
    pub status: StatusHandle,
    /// Called after every update (the CLI prints a progress line).
    pub on_update: Option<OnUpdate>,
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
    /// The status at the end.
    pub status: StatusSnapshot,
}

/// Runs the learner on `listener` until training completes or `shutdown` resolves.
pub async fn serve(
    listener: TcpListener,
    config: ServeConfig,
    shutdown: impl Future<Output = ()> + Send,
) -> Result<ServeOutcome, ServeError> {
    serve_with(listener, config, shutdown, Hooks::default()).await
}

/// [`serve`] with status and progress hooks.
pub async fn serve_with(
    listener: TcpListener,
    config: ServeConfig,
    shutdown: impl Future<Output = ()> + Send,
    mut hooks: Hooks,
) -> Result<ServeOutcome, ServeError> {
    let started = Instant::now();
    let train = &config.run.train;
    let dist = config.run.distributed.clone();
    let scenario = train.scenario_for_training(crate::ngsim_scenario::load(&train.scenario)?);
    let (obs_dim, act_dim) = (scenario.obs_dim(), scenario.act_dim());
    let needed = 2 * train.ppo.n_minibatches;
    if train.n_envs * train.rollout_steps < needed {
        return Err(ServeError::Config(format!(
            "n_envs * rollout_steps = {} but one worker's batch must hold at least 2 * ppo.n_minibatches = {needed} samples",
            train.n_envs * train.rollout_steps
        )));
    }
    std::fs::create_dir_all(&config.run_dir).map_err(io(&config.run_dir))?;
    if !config.resume {
        set_aside_previous_run(&config.run_dir)?;
    }
    write_file(
        &config.run_dir.join("config.toml"),
        config.run.to_toml_string().as_bytes(),
    )?;
    let store = CheckpointStore::new(config.run_dir.join("checkpoints"), train.keep_checkpoints)?;

    let resumed = if config.resume {
        // Unreadable checkpoints only: an error naming them (`check_resumable` handles --fresh).
        match tokio::task::spawn_blocking({
            let store = store.clone();
            move || PpoLearner::load_resumable(&store)
        })
        .await
        .map_err(|_| ServeError::UpdatePanicked)??
        {
            Some(learner::Resumable {
                learner: l,
                meta,
                path,
                skipped,
            }) => {
                if !skipped.is_empty() {
                    let names: Vec<String> = skipped
                        .iter()
                        .map(|(p, _)| p.display().to_string())
                        .collect();
                    tracing::warn!(checkpoint = %path.display(), unreadable = ?names, "--resume: the newest checkpoint does not load; resuming from the newest one that does");
                }
                if l.obs_dim() != obs_dim || l.act_dim() != act_dim {
                    return Err(ServeError::Config(format!(
                        "checkpoint has obs_dim {} act_dim {}, the scenario {obs_dim} {act_dim}",
                        l.obs_dim(),
                        l.act_dim()
                    )));
                }
                tracing::info!(
                    version = l.version(),
                    env_steps = meta.env_steps,
                    checkpoint = %path.display(),
                    "resumed from checkpoint"
                );
                Some((l, meta.env_steps))
            }
            None => {
                tracing::warn!(dir = %store.dir().display(), "--resume: no checkpoint found, starting fresh");
                None
            }
        }
    } else {
        None
    };
    let (ppo, env_steps) = match resumed {
        Some(r) => r,
        None => (
            PpoLearner::new(train.resolved_ppo(), obs_dim, act_dim, train.seed)?,
            0,
        ),
    };

    let counters = Arc::new(Counters::default());
    let weights = ppo.weights();
    let bytes = Bytes::from(weights.to_bytes());
    let mut policies = PolicyHistory::new(dist.effective_max_lag() as usize + 1);
    policies.insert(ppo.version(), Arc::new(publishable(&bytes)?));
    let (published_tx, _) = watch::channel(Published {
        version: ppo.version(),
        weights: bytes,
        finished: false,
    });
    let (stop_tx, stop_rx) = watch::channel(false);
    let (batch_tx, batch_rx) = mpsc::channel::<Accepted>(64);
    let min_envs = needed.div_ceil(train.rollout_steps);
    let shared = Arc::new(Shared {
        dist: dist.clone(),
        template: AssignmentTemplate {
            scenario_toml: scenario.to_toml_string(),
            n_envs: train.n_envs,
            rollout_steps: train.rollout_steps,
            min_envs,
            obs_dim,
            act_dim,
            seed: train.seed,
            reward_range: scenario.reward_range(),
            episode_steps: scenario.episode_steps(),
        },
        counters: counters.clone(),
        registry: Mutex::new(Registry::new(dist.max_workers)),
        published: published_tx,
        batches: batch_tx,
        shutdown: stop_rx.clone(),
        policies: Mutex::new(policies),
    });

    // The gRPC server.
    let learner_service =
        proto::v1::learner_server::LearnerServer::new(LearnerService::new(shared.clone()))
            .max_decoding_message_size(dist.max_message_bytes)
            .max_encoding_message_size(dist.max_message_bytes);
    let learner_service = tonic::service::interceptor::InterceptedService::new(
        learner_service,
        TokenCheck::new(config.token.as_deref(), counters.clone()),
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
        builder = builder.tls_config(
            ServerTlsConfig::new().identity(Identity::from_pem(&tls.cert_pem, &tls.key_pem)),
        )?;
    }
    let server_stop = {
        let mut rx = stop_rx.clone();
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

    // Keeps the status fresh between updates (worker last-seen, rejects).
    let refresher = {
        let shared = shared.clone();
        let status = hooks.status.clone();
        let mut stop = stop_rx.clone();
        tokio::spawn(async move {
            let mut tick = tokio::time::interval(Duration::from_secs(1));
            loop {
                tokio::select! {
                    _ = tick.tick() => refresh_status(&shared, &status, started),
                    _ = stopped(&mut stop) => break,
                }
            }
        })
    };

    let mut trainer = Trainer {
        shared: shared.clone(),
        rx: batch_rx,
        ppo: Some(ppo),
        store,
        config: config.clone(),
        env_steps,
        updates: 0,
        failed_in_a_row: 0,
        started,
        status: hooks.status.clone(),
    };
    hooks.status.update(|s| {
        s.policy_version = trainer.version();
        s.env_steps = env_steps;
        s.mode = Some(dist.mode);
    });
    tracing::info!(version = trainer.version(), env_steps, mode = ?dist.mode, "learner ready");

    let mut shutdown = std::pin::pin!(shutdown);
    let result = {
        // The trainer is never dropped mid-update (that would lose the learner): on the signal
        // the stop flag is raised and the trainer returns at its next gather.
        let run = trainer.run(&mut hooks);
        let mut run = std::pin::pin!(run);
        tokio::select! {
            r = &mut run => r,
            _ = &mut shutdown => {
                tracing::info!("shutdown signal: stopping");
                let _ = stop_tx.send(true);
                run.await
            }
        }
    };
    let finished = match result {
        Ok(f) => f,
        Err(e) => {
            let _ = stop_tx.send(true);
            let _ = server.await;
            return Err(e);
        }
    };
    if let Some(ppo) = trainer.ppo.take() {
        let ppo = trainer.checkpoint(ppo).await?;
        trainer.ppo = Some(ppo);
    }
    if finished {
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
    refresh_status(&shared, &hooks.status, started);
    hooks.status.update(|s| s.finished = finished);
    let status = hooks.status.snapshot();
    write_json(&config.run_dir.join("status.json"), &status)?;
    let ppo = trainer.ppo.take().ok_or(ServeError::UpdatePanicked)?;
    Ok(ServeOutcome {
        weights: ppo.weights(),
        env_steps: trainer.env_steps,
        updates: trainer.updates,
        finished,
        status,
    })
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

/// A fresh run (no `--resume`) in a directory that holds an earlier one moves the earlier run's
/// files into `<run_dir>/previous/` (replacing an older `previous/`): checkpoints,
/// updates.jsonl, status.json, and the dashboard's metrics.csv and TensorBoard event files, so
/// the new run neither resumes nor appends to them. Only the first three mark an earlier run:
/// `learner train` calls this before it opens its run log, and [`serve`] calls it again, when a
/// metrics.csv of this run may already exist and must stay.
pub fn set_aside_previous_run(run_dir: &Path) -> Result<(), ServeError> {
    let marks = ["checkpoints", "updates.jsonl", "status.json"];
    if !marks.iter().any(|n| run_dir.join(n).exists()) {
        return Ok(());
    }
    let previous = run_dir.join("previous");
    if previous.exists() {
        std::fs::remove_dir_all(&previous).map_err(io(&previous))?;
    }
    std::fs::create_dir_all(&previous).map_err(io(&previous))?;
    let mut names: Vec<String> = marks.iter().map(|n| n.to_string()).collect();
    names.push(dashboard::METRICS_CSV.to_string());
    for entry in std::fs::read_dir(run_dir).map_err(io(run_dir))?.flatten() {
        if let Some(n) = entry.file_name().to_str()
            && n.starts_with("events.out.tfevents.")
        {
            names.push(n.to_string());
        }
    }
    for n in names {
        let from = run_dir.join(&n);
        if from.exists() {
            std::fs::rename(&from, previous.join(&n)).map_err(io(&from))?;
        }
    }
    tracing::warn!(dir = %previous.display(), "the run directory held an earlier run (no --resume): moved it aside");
    Ok(())
}

/// The checks a worker runs on a `PolicyUpdate` ([`Policy::from_bytes`]), on the bytes about to
/// be published; the policy is kept to re-score this version's batches.
fn publishable(bytes: &[u8]) -> Result<Policy, ServeError> {
    Policy::from_bytes(bytes).map_err(|e| {
        ServeError::Config(format!(
            "the weights about to be published would be refused by the workers: {e}"
        ))
    })
}

/// What `learner train --resume` checks before it starts anything: if `<run_dir>/checkpoints`
/// holds checkpoints and none of them loads, an error naming each one and why; with `fresh`,
/// the unreadable run is moved to `<run_dir>/previous/` instead (said at WARN) and the run
/// starts over. A readable checkpoint (or none at all) passes.
pub fn check_resumable(run_dir: &Path, keep: usize, fresh: bool) -> Result<(), ServeError> {
    let dir = run_dir.join("checkpoints");
    if !dir.exists() {
        return Ok(());
    }
    let store = CheckpointStore::new(dir, keep)?;
    match PpoLearner::load_resumable(&store) {
        Ok(_) => Ok(()),
        Err(learner::CheckpointError::NoneReadable { failures, .. }) if fresh => {
            let names: Vec<String> = failures
                .iter()
                .map(|(p, e)| format!("{}: {e}", p.display()))
                .collect();
            tracing::warn!(unreadable = ?names, "--fresh: no checkpoint loads; moving the run aside and starting over");
            set_aside_previous_run(run_dir)
        }
        Err(e) => Err(e.into()),
    }
}

fn refresh_status(shared: &Shared, status: &StatusHandle, started: Instant) {
    let now = Instant::now();
    let workers = shared.registry().statuses(now);
    let quarantined = shared.registry().quarantine_statuses(now);
    let rejects = shared
        .counters
        .rejects()
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect();
    status.update(|s| {
        s.workers = workers;
        s.quarantined = quarantined;
        s.rejects = rejects;
        s.elapsed_secs = started.elapsed().as_secs_f64();
    });
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> ServeError + '_ {
    move |source| ServeError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn write_file(path: &Path, bytes: &[u8]) -> Result<(), ServeError> {
    // Write then rename, so a reader (or a kill) never sees half a file.
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes).map_err(io(&tmp))?;
    std::fs::rename(&tmp, path).map_err(io(path))
}

fn write_json(path: &Path, value: &impl Serialize) -> Result<(), ServeError> {
    let text = serde_json::to_vec_pretty(value).map_err(|e| ServeError::Config(e.to_string()))?;
    write_file(path, &text)
}

/// Resolves when the stop flag is set (or its sender is gone).
async fn stopped(rx: &mut watch::Receiver<bool>) {
    let _ = rx.wait_for(|s| *s).await;
}

/// Batches gathered for one update.
struct Gathered {
    batches: Vec<Accepted>,
    timed_out: bool,
    from_version: u64,
    wait: Duration,
}

/// The update loop; owns the PPO learner.
struct Trainer {
    shared: Arc<Shared>,
    rx: mpsc::Receiver<Accepted>,
    /// `None` only while an update runs on the blocking thread.
    ppo: Option<PpoLearner>,
    store: CheckpointStore,
    config: ServeConfig,
    env_steps: u64,
    updates: u64,
    /// PPO updates that failed since the last one that did not.
    failed_in_a_row: u32,
    started: Instant,
    status: StatusHandle,
}

impl Trainer {
    fn version(&self) -> u64 {
        self.shared.published.borrow().version
    }

    fn done(&self) -> bool {
        let max_updates = self.config.run.distributed.max_updates;
        self.env_steps >= self.config.run.train.total_env_steps
            || (max_updates > 0 && self.updates >= max_updates)
    }

    /// Trains until the budget is spent; returns true then.
    async fn run(&mut self, hooks: &mut Hooks) -> Result<bool, ServeError> {
        let mut stop = self.shared.shutdown.clone();
        while !self.done() {
            let gathered = match self.config.run.distributed.mode {
                Mode::Sync => self.gather_sync(&mut stop).await,
                Mode::Async => self.gather_async(&mut stop).await,
            };
            let Some(gathered) = gathered else {
                return Ok(false);
            };
            let Some(report) = self.update(gathered).await? else {
                continue;
            };
            append_jsonl(&self.config.run_dir.join("updates.jsonl"), &report)?;
            if let Some(f) = hooks.on_update.as_mut() {
                f(&report);
            }
            let every = self.config.run.train.checkpoint_every;
            if every > 0
                && report.version % every == 0
                && let Some(ppo) = self.ppo.take()
            {
                self.ppo = Some(self.checkpoint(ppo).await?);
            }
        }
        Ok(true)
    }

    /// Sync barrier: one batch of the current version from every worker that was sent it, or,
    /// once the first batch is in, whatever arrived within `sync_timeout`.
    async fn gather_sync(&mut self, stop: &mut watch::Receiver<bool>) -> Option<Gathered> {
        let k = self.version();
        let timeout = self.config.run.distributed.sync_timeout();
        let began = Instant::now();
        let mut got: BTreeMap<u64, Accepted> = BTreeMap::new();
        let mut first_at: Option<Instant> = None;
        let mut tick = tokio::time::interval(Duration::from_millis(100));
        loop {
            let expected = self.shared.registry().expected_for(k);
            let min_workers = self.config.run.distributed.min_workers.max(1);
            if got.len() >= min_workers && expected.iter().all(|id| got.contains_key(id)) {
                return Some(Gathered {
                    batches: got.into_values().collect(),
                    timed_out: false,
                    from_version: k,
                    wait: began.elapsed(),
                });
            }
            if let Some(t) = first_at
                && t.elapsed() >= timeout
            {
                let missing: Vec<u64> = expected
                    .iter()
                    .filter(|id| !got.contains_key(id))
                    .copied()
                    .collect();
                tracing::warn!(
                    version = k,
                    ?missing,
                    "sync barrier timed out; updating with the batches that arrived"
                );
                return Some(Gathered {
                    batches: got.into_values().collect(),
                    timed_out: true,
                    from_version: k,
                    wait: began.elapsed(),
                });
            }
            tokio::select! {
                _ = stopped(stop) => return None,
                a = self.rx.recv() => {
                    let a = a?;
                    if a.rollout.policy_version != k {
                        self.shared.counters.count(RejectReason::StaleVersion);
                        tracing::debug!(worker_id = a.worker_id, version = a.rollout.policy_version, current = k, "dropping a late batch");
                    } else if let std::collections::btree_map::Entry::Vacant(slot) = got.entry(a.worker_id) {
                        first_at.get_or_insert_with(Instant::now);
                        slot.insert(a);
                    } else {
                        self.shared.counters.count(RejectReason::Duplicate);
                    }
                }
                _ = tick.tick() => {}
            }
        }
    }

    /// Async window: the first `async_batches` batches no more than `max_policy_lag` behind.
    async fn gather_async(&mut self, stop: &mut watch::Receiver<bool>) -> Option<Gathered> {
        let k = self.version();
        let want = self.config.run.distributed.async_batches;
        let max_lag = self.config.run.distributed.max_policy_lag;
        let began = Instant::now();
        let mut got: Vec<Accepted> = Vec::with_capacity(want);
        while got.len() < want {
            tokio::select! {
                _ = stopped(stop) => return None,
                a = self.rx.recv() => {
                    let a = a?;
                    if k.saturating_sub(a.rollout.policy_version) > max_lag {
                        self.shared.counters.count(RejectReason::StaleVersion);
                    } else {
                        got.push(a);
                    }
                }
            }
        }
        // Deterministic order whatever the arrival order.
        got.sort_by_key(|a| (a.worker_id, a.sequence));
        Some(Gathered {
            batches: got,
            timed_out: false,
            from_version: k,
            wait: began.elapsed(),
        })
    }

    /// One PPO update on the gathered batches and its publication; `None` when the update
    /// failed and was dropped (counted, the version kept and sent again).
    async fn update(&mut self, g: Gathered) -> Result<Option<UpdateReport>, ServeError> {
        let mut ppo = self.ppo.take().ok_or(ServeError::UpdatePanicked)?;
        let records: Vec<BatchRecord> = g
            .batches
            .iter()
            .map(|a| BatchRecord {
                worker_id: a.worker_id,
                sequence: a.sequence,
                policy_version: a.rollout.policy_version,
                env_steps: a.rollout.samples() as u64,
            })
            .collect();
        let episodes = EpisodeMeans::of(g.batches.iter().flat_map(|a| a.rollout.episodes.iter()));
        let rollouts: Vec<learner::Rollout> = g.batches.into_iter().map(|a| a.rollout).collect();
        let t0 = Instant::now();
        let (ppo, result) = tokio::task::spawn_blocking(move || {
            let r = ppo.update(&rollouts);
            (ppo, r)
        })
        .await
        .map_err(|_| ServeError::UpdatePanicked)?;
        let update_time = t0.elapsed();
        let weights = ppo.weights();
        let version = ppo.version();
        self.ppo = Some(ppo);
        let stats = match result {
            Ok(stats) => stats,
            Err(e) => {
                // The update diverged (a non-finite loss or gradient) or its result would not
                // be published. PpoLearner::update is transactional, so the learner is still the
                // last published version: drop the batches and go on.
                self.shared.counters.count(RejectReason::UpdateFailed);
                self.failed_in_a_row += 1;
                let involved: Vec<String> = {
                    let reg = self.shared.registry();
                    records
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
                let max = self.config.run.distributed.max_failed_updates;
                tracing::warn!(version, error = %e, batches = ?involved, failed_in_a_row = self.failed_in_a_row, max_failed_updates = max, "PPO update failed: dropped its batches, keeping the version");
                refresh_status(&self.shared, &self.status, self.started);
                write_json(
                    &self.config.run_dir.join("status.json"),
                    &self.status.snapshot(),
                )?;
                if self.failed_in_a_row >= max {
                    tracing::error!(
                        version,
                        failed = self.failed_in_a_row,
                        "too many PPO updates in a row failed; saving a checkpoint of the last good version and stopping"
                    );
                    if let Some(ppo) = self.ppo.take() {
                        self.ppo = Some(self.checkpoint(ppo).await?);
                    }
                    return Err(ServeError::UpdatesFailed {
                        failed: self.failed_in_a_row,
                        last: e.to_string(),
                    });
                }
                // Sync workers collect once per PolicyUpdate: send the same version again.
                let current = self.shared.published.borrow().clone();
                self.shared.published.send_replace(current);
                return Ok(None);
            }
        };
        self.failed_in_a_row = 0;
        let bytes = Bytes::from(weights.to_bytes());
        let policy = Arc::new(publishable(&bytes)?);
        self.shared.policies().insert(version, policy);
        self.updates += 1;
        self.env_steps += records.iter().map(|r| r.env_steps).sum::<u64>();
        self.shared.published.send_replace(Published {
            version,
            weights: bytes,
            finished: false,
        });
        let elapsed = self.started.elapsed().as_secs_f64();
        let live_workers = self.shared.registry().live().count();
        let report = UpdateReport {
            version,
            from_version: g.from_version,
            env_steps: self.env_steps,
            updates: self.updates,
            elapsed_secs: elapsed,
            env_steps_per_sec: 0.0,
            wait_secs: g.wait.as_secs_f64(),
            update_secs: update_time.as_secs_f64(),
            timed_out: g.timed_out,
            live_workers,
            batches: records,
            stats,
            episodes: episodes.clone(),
            weights: Arc::new(weights),
        };
        let steps_here: u64 = report.batches.iter().map(|b| b.env_steps).sum();
        self.status.update(|s| {
            s.policy_version = version;
            s.env_steps = report.env_steps;
            s.updates = report.updates;
            s.batches_used += report.batches.len() as u64;
            s.steps_this_process += steps_here;
            s.env_steps_per_sec = if elapsed > 0.0 {
                s.steps_this_process as f64 / elapsed
            } else {
                0.0
            };
            s.last_update = Some(stats);
            if episodes.episodes > 0 {
                s.last_episodes = Some(episodes);
            }
        });
        refresh_status(&self.shared, &self.status, self.started);
        let snapshot = self.status.snapshot();
        write_json(&self.config.run_dir.join("status.json"), &snapshot)?;
        Ok(Some(UpdateReport {
            env_steps_per_sec: snapshot.env_steps_per_sec,
            ..report
        }))
    }

    /// Saves a checkpoint of `ppo` (on a blocking thread) and hands it back.
    async fn checkpoint(&self, ppo: PpoLearner) -> Result<PpoLearner, ServeError> {
        let store = self.store.clone();
        let ret = self
            .status
            .snapshot()
            .last_episodes
            .map(|e| e.episode_return);
        let meta = CheckpointMeta::new(
            self.env_steps,
            vec![self.config.run.train.seed],
            self.started.elapsed().as_secs_f64(),
            ret,
            Some(self.config.run.train.to_toml_string()),
        );
        let (ppo, result) = tokio::task::spawn_blocking(move || {
            let r = ppo.save_checkpoint(&store, &meta);
            (ppo, r)
        })
        .await
        .map_err(|_| ServeError::UpdatePanicked)?;
        let path = result?;
        tracing::info!(version = ppo.version(), path = %path.display(), "checkpoint saved");
        Ok(ppo)
    }
}

fn append_jsonl(path: &Path, value: &impl Serialize) -> Result<(), ServeError> {
    let mut line = serde_json::to_vec(value).map_err(|e| ServeError::Config(e.to_string()))?;
    line.push(b'\n');
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .map_err(io(path))?;
    f.write_all(&line).map_err(io(path))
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
