//! The learner's dashboard and run records: a live web page, `/api/status` JSON, Prometheus
//! `/metrics`, and the run directory's `metrics.csv` and TensorBoard event files.
//!
//! This crate renders and records a [`Status`] it is given. It knows nothing of gRPC, PPO, the
//! simulator or the training loop: the run's observer (`run::observer`, on both training paths) fills a `Status`, publishes
//! it on a [`StatusSender`] (a `tokio::sync::watch` sender of `Arc<Status>`) and appends one
//! [`UpdateRow`] per PPO update to a [`RunLog`]. The HTTP side only ever reads the newest snapshot,
//! so a slow browser never holds up training.
//!
//! ```no_run
//! # async fn demo() -> std::io::Result<()> {
//! use std::sync::Arc;
//! use dashboard::{Status, UpdateRow};
//!
//! let (handle, rx) = dashboard::channel(Status { run_name: "demo".into(), ..Default::default() });
//! let listener = tokio::net::TcpListener::bind("127.0.0.1:8080").await?;
//! let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
//! let server = tokio::spawn(dashboard::serve(listener, rx, async { let _ = stop_rx.await; }));
//!
//! let mut log = dashboard::RunLog::create("runs/demo".as_ref(), "demo").expect("run dir");
//! let row = UpdateRow { version: 1, env_steps: 4096, ..Default::default() };
//! log.append(&row).expect("metrics.csv");
//! handle.send_modify(|s| {
//!     let s = Arc::make_mut(s);
//!     s.policy_version = 1;
//!     s.push_update(row);
//! });
//! let _ = stop_tx.send(());
//! server.await.expect("dashboard task")?;
//! # Ok(()) }
//! ```
//!
//! # Layout
//! - [`status`]: [`Status`], [`UpdateRow`], [`WorkerRow`], [`LagStats`], [`EvalRow`]; the
//!   channel types [`StatusSender`] / [`StatusReceiver`] and [`channel`]; [`unix_now`], the
//!   clock of its `*_unix` fields.
//! - [`http`]: [`serve`] and [`router`]: `/` (the page, `src/page.html`: inline CSS and JavaScript
//!   that polls `/api/status` every 1.5 s and draws SVG charts), `/api/status`, `/metrics`,
//!   `/healthz`, `/eval.png`. The JSON shape is documented in `docs/dashboard.md`.
//! - [`prometheus`]: [`prometheus_text`], the `/metrics` body.
//! - [`runlog`]: [`RunLog`], `metrics.csv` plus a TensorBoard event file with the same scalars;
//!   [`read_metrics`] reads the rows back (a resumed run's chart history).
//! - [`tensorboard`]: TFRecord framing with masked CRC32C, a hand-written `Event` protobuf encoder
//!   and decoder, [`tensorboard::EventWriter`] and [`tensorboard::read_events`].
//! - `testing` (cargo feature `testing`, off by default; the tests of this crate and of
//!   `learner-cli` enable it as a dev-dependency): test support, a strict Prometheus text-format
//!   checker (panics on violations), an HTTP GET and the headless-Chromium helpers.

pub mod http;
pub mod prometheus;
pub mod runlog;
pub mod status;
pub mod tensorboard;
#[cfg(feature = "testing")]
pub mod testing;

pub use http::{router, serve};
pub use prometheus::prometheus_text;
pub use runlog::{METRICS_CSV, MetricsHistory, RunLog, RunLogError, read_metrics};
pub use status::{
    EvalRow, LagStats, QuarantineRow, Status, StatusReceiver, StatusSender, UpdateRow, WorkerRow,
    channel, unix_now,
};
