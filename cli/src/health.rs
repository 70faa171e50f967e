//! `learner health`: probe a gRPC health service (the learner's, or a worker's health port).
//!
//! Container images of wavebreak have no shell and no curl, so the compose healthcheck and other
//! probes run this subcommand of the binary that is already there. Exit status 0 means SERVING.

use std::time::Duration;

use anyhow::Context as _;
use tonic_health::pb::HealthCheckRequest;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;

/// Flags of `learner health`.
#[derive(clap::Args, Debug, Clone)]
pub struct HealthArgs {
    /// The gRPC endpoint to probe, e.g. http://127.0.0.1:50051.
    #[arg(long)]
    pub connect: String,
    /// The service name to ask about; empty means the server as a whole.
    #[arg(long, default_value = "")]
    pub service: String,
    /// Give up after this many seconds.
    #[arg(long, default_value_t = 2.0)]
    pub timeout: f64,
}

/// Runs `learner health`: Ok when the service reports SERVING within the timeout.
pub fn run(args: &HealthArgs) -> anyhow::Result<()> {
    if !(args.timeout.is_finite() && args.timeout > 0.0) {
        return Err(crate::UsageError(format!(
            "--timeout {}: expected a positive number of seconds",
            args.timeout
        ))
        .into());
    }
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    let timeout = Duration::from_secs_f64(args.timeout);
    let status = runtime.block_on(async {
        tokio::time::timeout(timeout, probe(&args.connect, &args.service))
            .await
            .map_err(|_| anyhow::anyhow!("no answer from {} within {:?}", args.connect, timeout))?
    })?;
    if status == ServingStatus::Serving {
        println!("SERVING");
        Ok(())
    } else {
        anyhow::bail!("{} reports {}", args.connect, status.as_str_name())
    }
}

async fn probe(endpoint: &str, service: &str) -> anyhow::Result<ServingStatus> {
    let channel = tonic::transport::Endpoint::from_shared(endpoint.to_string())
        .map_err(|e| crate::UsageError(format!("--connect {endpoint}: not a valid URL ({e})")))?
        .connect()
        .await
        .with_context(|| format!("connecting to {endpoint}"))?;
    let reply = HealthClient::new(channel)
        .check(HealthCheckRequest {
            service: service.to_string(),
        })
        .await
        .with_context(|| format!("health check of {endpoint}"))?
        .into_inner();
    Ok(ServingStatus::try_from(reply.status).unwrap_or(ServingStatus::Unknown))
}
