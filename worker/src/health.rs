//! `worker --health-listen ADDR`: a gRPC health service (`grpc.health.v1.Health`, tonic-health)
//! for readiness probes. The overall service (`""`) and `wavebreak.v1.Worker` are SERVING while the
//! worker holds a session with the learner (it has joined and got its assignment) and
//! NOT_SERVING while it connects or reconnects.

use std::future::Future;

use tokio::net::TcpListener;
use tokio::sync::watch;
use tokio_stream::wrappers::TcpListenerStream;
use tonic_health::ServingStatus;

/// The service name the worker reports besides the overall `""`.
pub const SERVICE_NAME: &str = "wavebreak.v1.Worker";

/// Serves gRPC health on `listener`, following `joined` (true: SERVING), until `shutdown`.
pub async fn serve_health(
    listener: TcpListener,
    mut joined: watch::Receiver<bool>,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(), tonic::transport::Error> {
    let (reporter, service) = tonic_health::server::health_reporter();
    let status = |up: bool| {
        if up {
            ServingStatus::Serving
        } else {
            ServingStatus::NotServing
        }
    };
    let initial = status(*joined.borrow_and_update());
    reporter.set_service_status("", initial).await;
    reporter.set_service_status(SERVICE_NAME, initial).await;
    let follow = tokio::spawn(async move {
        while joined.changed().await.is_ok() {
            let s = status(*joined.borrow_and_update());
            reporter.set_service_status("", s).await;
            reporter.set_service_status(SERVICE_NAME, s).await;
        }
    });
    let result = tonic::transport::Server::builder()
        .add_service(service)
        .serve_with_incoming_shutdown(TcpListenerStream::new(listener), shutdown)
        .await;
    follow.abort();
    result
}
