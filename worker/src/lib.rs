//! A stateless wavebreak simulation worker: connects to the learner, hosts the PDE-ODE
//! environments it is assigned, acts with the newest policy weights it was sent (batched
//! inference through `learner::Collector`), and streams rollout batches back.
//!
//! Everything the worker simulates (scenario, number of envs, rollout length, seeds, weights)
//! comes from the learner over one bidirectional gRPC stream (docs/protocol.md), so a worker can
//! be killed or added at any time. It knows nothing of PPO updates, checkpoints or the run
//! directory; protobuf stays behind the conversions of the `proto` crate.
//!
//! # Layout
//! - [`run`]: the reconnect loop: connect, one session, backoff with jitter, repeat; fatal
//!   refusals (wrong token, incompatible protocol) end it with an error instead.
//! - [`session`]: one stream: Join, Assignment, weights, collect on a blocking thread, send,
//!   heartbeats. What the learner sends is matched as a plain [`proto::LearnerMsg`], converted
//!   from its envelope, never as protobuf's oneof.
//! - [`backoff`]: exponential backoff with full jitter.
//! - [`health`]: the gRPC health service of `--health-listen` (SERVING once joined).
//! - [`logging`]: the tracing subscriber of `--log-format` (text, or one JSON object per line),
//!   also the `learner` binary's ([`logging::LogFormat`], [`logging::install`]).
//! - [`WorkerConfig`], [`WorkerError`], [`Outcome`].

use std::future::Future;
use std::path::PathBuf;
use std::time::Duration;

use tonic::transport::{Certificate, ClientTlsConfig, Endpoint, Identity};

pub mod backoff;
pub mod health;
pub mod logging;
pub mod session;

pub use backoff::Backoff;

/// Default interval of the "worker progress" log line.
pub const DEFAULT_PROGRESS_EVERY: Duration = Duration::from_secs(10);

/// How to reach the learner and what to offer it.
#[derive(Clone, Debug)]
pub struct WorkerConfig {
    /// `http://HOST:PORT` (or `https://` with a CA).
    pub connect: String,
    /// Most environments this worker hosts (the learner may assign fewer).
    pub envs: usize,
    /// Sent as `authorization: Bearer <token>`: the learner's shared secret, or this worker's
    /// own token when the learner has a tokens file (then `name` must be the token's name).
    pub token: Option<String>,
    /// Name shown in the learner's logs and dashboard.
    pub name: String,
    /// PEM CA certificate that signed the learner's certificate (turns TLS on).
    pub tls_ca: Option<Vec<u8>>,
    /// Name expected in the learner's certificate (default: the host of `connect`).
    pub tls_domain: Option<String>,
    /// PEM client certificate and key, for a learner that requires mutual TLS (the learner
    /// binds the worker's name to the certificate's DNS names).
    pub tls_client: Option<(Vec<u8>, Vec<u8>)>,
    /// First reconnection delay.
    pub backoff_initial: Duration,
    /// Largest reconnection delay.
    pub backoff_max: Duration,
    /// Largest gRPC message sent or accepted.
    pub max_message_bytes: usize,
    /// Stop after this many batches (0: no limit); for benchmarks and tests.
    pub max_batches: u64,
    /// Set to true while a session with the learner is up (joined, assigned), false while
    /// connecting or reconnecting; `--health-listen` reports it.
    pub joined: Option<tokio::sync::watch::Sender<bool>>,
    /// How often a session logs "worker progress" (batches and env steps, totals and rates over
    /// the interval); `--progress-every`. Must be more than zero.
    pub progress_every: Duration,
}

impl WorkerConfig {
    /// Defaults for everything but the address.
    pub fn new(connect: impl Into<String>) -> WorkerConfig {
        WorkerConfig {
            connect: connect.into(),
            envs: 16,
            token: None,
            name: default_name(),
            tls_ca: None,
            tls_domain: None,
            tls_client: None,
            backoff_initial: Duration::from_millis(200),
            backoff_max: Duration::from_secs(10),
            max_message_bytes: proto::DEFAULT_MAX_MESSAGE_BYTES,
            max_batches: 0,
            joined: None,
            progress_every: DEFAULT_PROGRESS_EVERY,
        }
    }
}

/// The host name, or "worker".
pub fn default_name() -> String {
    std::env::var("HOSTNAME")
        .ok()
        .filter(|h| !h.is_empty())
        .or_else(|| {
            std::fs::read_to_string("/etc/hostname")
                .ok()
                .map(|s| s.trim().to_string())
        })
        .filter(|h| !h.is_empty())
        .unwrap_or_else(|| "worker".to_string())
}

/// Why the worker stopped for good.
#[derive(Debug, thiserror::Error)]
pub enum WorkerError {
    /// The learner refused our token (or we sent none, or it was revoked), or our missing client
    /// certificate.
    #[error(
        "the learner refused our credential (UNAUTHENTICATED): {0}; pass the learner's token (--token, --token-file or WAVEBREAK_TOKEN), and a client certificate (--tls-cert, --tls-key) when it requires one"
    )]
    Unauthenticated(String),
    /// The learner refused our name: our credential is bound to another one.
    #[error(
        "the learner refused this worker's name (PERMISSION_DENIED): {0}; --name (or WAVEBREAK_WORKER_NAME) must be the name this worker's token or client certificate is bound to"
    )]
    PermissionDenied(String),
    /// We speak another protocol version.
    #[error("incompatible protocol: {0}")]
    Incompatible(String),
    /// The learner refused the join for a reason retrying cannot fix.
    #[error("the learner refused this worker ({code:?}): {message}")]
    Refused {
        /// The status code.
        code: tonic::Code,
        /// The learner's explanation.
        message: String,
    },
    /// The configuration cannot work (bad address, token with invalid characters, bad CA).
    #[error("configuration: {0}")]
    Config(String),
    /// The assignment could not be used (bad scenario, weights for another scenario).
    #[error("unusable assignment from the learner: {0}")]
    Assignment(String),
    /// The simulator or the policy failed while collecting.
    #[error("collecting a rollout failed: {0}")]
    Collect(#[from] learner::CollectError),
}

/// How the worker ended when it did not fail.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Outcome {
    /// The learner finished training (final version).
    Finished(u64),
    /// The shutdown signal.
    Stopped,
    /// `max_batches` sent.
    BatchLimit,
}

/// Builds the endpoint (address, keepalive, TLS).
pub fn endpoint(config: &WorkerConfig) -> Result<Endpoint, WorkerError> {
    let mut ep = Endpoint::from_shared(config.connect.clone())
        .map_err(|e| WorkerError::Config(format!("--connect {}: {e}", config.connect)))?
        .connect_timeout(Duration::from_secs(5))
        .tcp_nodelay(true)
        // A batch is ~0.5 MB: large windows avoid flow-control round trips per batch.
        .initial_stream_window_size(8 * 1024 * 1024)
        .initial_connection_window_size(16 * 1024 * 1024)
        .http2_keep_alive_interval(Duration::from_secs(10))
        .keep_alive_timeout(Duration::from_secs(20))
        .keep_alive_while_idle(true);
    let https = config.connect.starts_with("https://");
    match (&config.tls_ca, https) {
        (Some(ca), _) => {
            let mut tls = ClientTlsConfig::new().ca_certificate(Certificate::from_pem(ca));
            if let Some(domain) = &config.tls_domain {
                tls = tls.domain_name(domain.clone());
            }
            if let Some((cert, key)) = &config.tls_client {
                tls = tls.identity(Identity::from_pem(cert, key));
            }
            ep = ep
                .tls_config(tls)
                .map_err(|e| WorkerError::Config(format!("TLS: {e}")))?;
        }
        (None, true) => {
            return Err(WorkerError::Config(
                "an https:// address needs --tls-ca (the CA that signed the learner's certificate)"
                    .into(),
            ));
        }
        (None, false) if config.tls_client.is_some() => {
            return Err(WorkerError::Config(
                "a client certificate (--tls-cert) needs TLS: an https:// address and --tls-ca"
                    .into(),
            ));
        }
        (None, false) => {}
    }
    Ok(ep)
}

/// Runs the worker until the learner finishes training, `shutdown` resolves, or a fatal refusal.
///
/// Connection failures and lost streams are retried with [`Backoff`]; a session that got as far
/// as an assignment resets the backoff.
pub async fn run(
    config: WorkerConfig,
    shutdown: impl Future<Output = ()> + Send,
) -> Result<Outcome, WorkerError> {
    if config.envs == 0 {
        return Err(WorkerError::Config("--envs must be at least 1".into()));
    }
    if config.progress_every.is_zero() {
        return Err(WorkerError::Config(
            "--progress-every must be more than 0 seconds".into(),
        ));
    }
    let auth = session::Auth::new(config.token.as_deref())?;
    let endpoint = endpoint(&config)?;
    let mut backoff = Backoff::new(config.backoff_initial, config.backoff_max);
    let mut shutdown = std::pin::pin!(shutdown);
    let mut stats = session::Totals::default();
    loop {
        let attempt =
            session::run_session(&config, &endpoint, &auth, &mut stats, &mut shutdown).await;
        if let Some(joined) = &config.joined {
            joined.send_replace(false);
        }
        let delay = match attempt {
            Ok(session::End::Outcome(o)) => return Ok(o),
            Err(session::SessionError::Fatal(e)) => return Err(e),
            Err(session::SessionError::Retry { reason, joined }) => {
                if joined {
                    backoff.reset();
                }
                let delay = backoff.next_delay();
                tracing::warn!(%reason, attempt = backoff.attempts(), delay_ms = delay.as_millis() as u64, "lost the learner; reconnecting");
                delay
            }
        };
        tokio::select! {
            _ = tokio::time::sleep(delay) => {}
            _ = &mut shutdown => return Ok(Outcome::Stopped),
        }
    }
}

/// Reads a PEM file for `--tls-ca`.
pub fn read_pem(path: &PathBuf) -> Result<Vec<u8>, WorkerError> {
    std::fs::read(path).map_err(|e| WorkerError::Config(format!("{}: {e}", path.display())))
}
