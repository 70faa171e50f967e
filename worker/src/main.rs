//! The `worker` binary: flags, logging, signals, then `worker::run`.
//!
//! Exit codes: 0 when the learner finished training or on SIGINT/SIGTERM, 2 for bad flags or a
//! refusal that retrying cannot fix (wrong or revoked token, a name the credential does not hold,
//! incompatible protocol), 1 otherwise.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use clap::Parser;
use worker::logging::LogFormat;

/// A stateless wavebreak simulation worker: everything it runs comes from the learner.
#[derive(Parser, Debug)]
#[command(name = "worker", version, about, long_about = None)]
struct Args {
    /// The learner's address, e.g. http://127.0.0.1:50051 (https:// needs --tls-ca).
    #[arg(long)]
    connect: String,
    /// Most environments to host (the learner may assign fewer).
    #[arg(long, default_value_t = 16)]
    envs: usize,
    /// The learner's shared secret, or this worker's own token when the learner has a tokens
    /// file (then --name must be the name the token is bound to).
    #[arg(
        long,
        env = "WAVEBREAK_TOKEN",
        hide_env_values = true,
        conflicts_with = "token_file"
    )]
    token: Option<String>,
    /// Read the token from this file (surrounding whitespace ignored), e.g. a Kubernetes Secret
    /// mounted as a volume.
    #[arg(long, env = "WAVEBREAK_TOKEN_FILE")]
    token_file: Option<PathBuf>,
    /// Name shown by the learner (default: the host name).
    #[arg(long, env = "WAVEBREAK_WORKER_NAME")]
    name: Option<String>,
    /// PEM file of the CA that signed the learner's certificate (turns TLS on).
    #[arg(long)]
    tls_ca: Option<PathBuf>,
    /// Name to expect in the learner's certificate (default: the host of --connect).
    #[arg(long)]
    tls_domain: Option<String>,
    /// PEM client certificate for a learner that requires mutual TLS (with --tls-key and
    /// --tls-ca); --name must be one of its DNS names.
    #[arg(long, requires_all = ["tls_key", "tls_ca"])]
    tls_cert: Option<PathBuf>,
    /// PEM private key of --tls-cert.
    #[arg(long, requires = "tls_cert")]
    tls_key: Option<PathBuf>,
    /// Log format on standard error: readable text, or one JSON object per line.
    #[arg(long, value_enum, default_value = "text")]
    log_format: LogFormat,
    /// Seconds between "worker progress" log lines (batches, env steps and their rates).
    #[arg(long, value_name = "SECS", default_value = "10", value_parser = parse_secs)]
    progress_every: Duration,
    /// Largest delay between reconnection attempts, milliseconds.
    #[arg(long, default_value_t = 10_000)]
    max_backoff_ms: u64,
    /// Serve gRPC health here (grpc.health.v1): SERVING once joined to the learner,
    /// NOT_SERVING while connecting or reconnecting. For readiness probes.
    #[arg(long, value_name = "ADDR")]
    health_listen: Option<std::net::SocketAddr>,
}

/// `--progress-every`: a finite number of seconds greater than zero.
fn parse_secs(s: &str) -> Result<Duration, String> {
    let secs: f64 = s
        .trim()
        .parse()
        .map_err(|_| format!("expected a number of seconds, got {s:?}"))?;
    if !secs.is_finite() || secs <= 0.0 {
        return Err(format!(
            "expected a number of seconds greater than 0, got {s}"
        ));
    }
    match Duration::try_from_secs_f64(secs) {
        Ok(d) if !d.is_zero() => Ok(d),
        Ok(_) => Err(format!("{s} seconds is shorter than a nanosecond")),
        Err(e) => Err(format!("{s} seconds: {e}")),
    }
}

async fn shutdown_signal() {
    let ctrl_c = tokio::signal::ctrl_c();
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        match signal(SignalKind::terminate()) {
            Ok(mut term) => {
                tokio::select! {
                    _ = ctrl_c => {}
                    _ = term.recv() => {}
                }
            }
            Err(_) => {
                let _ = ctrl_c.await;
            }
        }
    }
    #[cfg(not(unix))]
    {
        let _ = ctrl_c.await;
    }
}

fn main() -> ExitCode {
    let args = Args::parse();
    worker::logging::init(args.log_format);
    let json = args.log_format == LogFormat::Json;
    match sim::simd::check_env() {
        Ok(isa) => tracing::debug!(simd = %isa, "PDE loops compiled for {isa}"),
        Err(e) => return fatal(json, &e.to_string(), 2),
    }
    let mut config = worker::WorkerConfig::new(args.connect);
    config.envs = args.envs;
    config.progress_every = args.progress_every;
    config.token = args.token.filter(|t| !t.is_empty());
    if let Some(path) = &args.token_file {
        match std::fs::read_to_string(path) {
            Ok(t) if !t.trim().is_empty() => config.token = Some(t.trim().to_string()),
            Ok(_) => {
                return fatal(
                    json,
                    &format!("--token-file {}: the file is empty", path.display()),
                    2,
                );
            }
            Err(e) => return fatal(json, &format!("--token-file {}: {e}", path.display()), 2),
        }
    }
    if let Some(name) = args.name {
        config.name = name;
    }
    config.tls_domain = args.tls_domain;
    config.backoff_max = Duration::from_millis(args.max_backoff_ms.max(1));
    config.backoff_initial = config.backoff_initial.min(config.backoff_max);
    if let Some(path) = &args.tls_ca {
        match worker::read_pem(path) {
            Ok(pem) => config.tls_ca = Some(pem),
            Err(e) => return fatal(json, &e.to_string(), 2),
        }
    }
    if let (Some(cert), Some(key)) = (&args.tls_cert, &args.tls_key) {
        match (worker::read_pem(cert), worker::read_pem(key)) {
            (Ok(cert_pem), Ok(key_pem)) => config.tls_client = Some((cert_pem, key_pem)),
            (Err(e), _) | (_, Err(e)) => return fatal(json, &e.to_string(), 2),
        }
    }
    let runtime = match tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
    {
        Ok(rt) => rt,
        Err(e) => return fatal(json, &format!("cannot start the runtime: {e}"), 1),
    };
    let health_listen = args.health_listen;
    let result = runtime.block_on(async move {
        let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
        let health = match health_listen {
            Some(addr) => {
                let listener = match tokio::net::TcpListener::bind(addr).await {
                    Ok(l) => l,
                    Err(e) => {
                        return Err(worker::WorkerError::Config(format!(
                            "--health-listen {addr}: cannot listen: {e}"
                        )));
                    }
                };
                let bound = listener.local_addr().map_or(addr, |a| a);
                tracing::info!(addr = %bound, "gRPC health listening");
                let (joined_tx, joined_rx) = tokio::sync::watch::channel(false);
                config.joined = Some(joined_tx);
                let mut rx = stop_rx.clone();
                Some(tokio::spawn(worker::health::serve_health(
                    listener,
                    joined_rx,
                    async move {
                        let _ = rx.wait_for(|s| *s).await;
                    },
                )))
            }
            None => None,
        };
        let result = worker::run(config, shutdown_signal()).await;
        let _ = stop_tx.send(true);
        if let Some(h) = health {
            let _ = tokio::time::timeout(Duration::from_secs(2), h).await;
        }
        result
    });
    // A batch being collected on a blocking thread is abandoned rather than awaited.
    runtime.shutdown_timeout(Duration::from_millis(500));
    match result {
        Ok(outcome) => {
            tracing::info!(?outcome, "worker stopped");
            ExitCode::SUCCESS
        }
        Err(e) => {
            let code = match e {
                worker::WorkerError::Unauthenticated(_)
                | worker::WorkerError::PermissionDenied(_)
                | worker::WorkerError::Incompatible(_)
                | worker::WorkerError::Refused { .. }
                | worker::WorkerError::Config(_) => 2,
                _ => 1,
            };
            fatal(json, &e.to_string(), code)
        }
    }
}

/// Reports a fatal error, as a JSON line with `--log-format json` (every stderr line is JSON
/// then), as `error: ...` otherwise, and returns the exit code.
fn fatal(json: bool, message: &str, code: u8) -> ExitCode {
    if json {
        tracing::error!(error = %message, exit_code = code, "fatal error");
    } else {
        eprintln!("error: {message}");
    }
    ExitCode::from(code)
}
