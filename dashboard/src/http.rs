//! The HTTP server: the page, `/api/status`, `/metrics`, `/healthz` and `/eval.png`.

use std::future::Future;
use std::io;

use axum::Router;
use axum::extract::{RawQuery, State};
use axum::http::{StatusCode, header};
use axum::response::{Html, IntoResponse, Response};
use axum::routing::get;
use tokio::net::TcpListener;

use crate::prometheus::{self, prometheus_text};
use crate::status::{StatusReceiver, UpdateRow, unix_now};

/// The page at `/`: one self-contained HTML file (inline CSS and JavaScript, no CDN).
pub const PAGE: &str = include_str!("page.html");

/// Serves the dashboard on `listener` until `shutdown` completes, then drains open requests.
///
/// Every request reads the newest status from `status`; the server never blocks the training
/// side, which only ever calls `send`/`send_replace` on the other end.
pub async fn serve(
    listener: TcpListener,
    status: StatusReceiver,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> io::Result<()> {
    if let Ok(addr) = listener.local_addr() {
        tracing::info!(%addr, "dashboard listening");
    }
    axum::serve(listener, router(status))
        .with_graceful_shutdown(shutdown)
        .await
}

/// The dashboard's routes, for embedding in another axum application or for tests.
pub fn router(status: StatusReceiver) -> Router {
    Router::new()
        .route("/", get(index))
        .route("/api/status", get(api_status))
        .route("/metrics", get(metrics))
        .route("/healthz", get(healthz))
        .route("/eval.png", get(eval_png))
        .fallback(not_found)
        .with_state(status)
}

const NO_STORE: (header::HeaderName, &str) = (header::CACHE_CONTROL, "no-store");

async fn index() -> impl IntoResponse {
    ([NO_STORE], Html(PAGE))
}

async fn healthz() -> &'static str {
    "ok\n"
}

async fn not_found() -> (StatusCode, &'static str) {
    (StatusCode::NOT_FOUND, "not found\n")
}

async fn metrics(State(rx): State<StatusReceiver>) -> impl IntoResponse {
    // Clone the Arc so the channel's lock is not held while formatting.
    let status = rx.borrow().clone();
    let text = prometheus_text(&status);
    (
        [(header::CONTENT_TYPE, prometheus::CONTENT_TYPE), NO_STORE],
        text,
    )
}

async fn eval_png(State(rx): State<StatusReceiver>) -> Response {
    let png = rx.borrow().latest_eval_png.clone();
    match png {
        Some(png) => (
            [(header::CONTENT_TYPE, "image/png"), NO_STORE],
            png.as_ref().clone(),
        )
            .into_response(),
        None => (StatusCode::NOT_FOUND, "no evaluation yet\n").into_response(),
    }
}

/// The query `/api/status` understands: `max_updates=N` thins `updates` to at most N rows,
/// evenly spaced, first and last kept.
fn parse_max_updates(query: Option<&str>) -> Result<Option<usize>, String> {
    let mut max = None;
    for pair in query.unwrap_or("").split('&').filter(|p| !p.is_empty()) {
        let (k, v) = pair.split_once('=').unwrap_or((pair, ""));
        // Other keys (cache busters and the like) are ignored.
        if k == "max_updates" {
            let n = v.parse::<usize>().map_err(|_| {
                format!("max_updates: expected a non-negative integer, got {v:?}\n")
            })?;
            max = Some(n);
        }
    }
    Ok(max)
}

/// At most `n` rows of `rows`, evenly spaced, the first and the last included.
fn downsample(rows: &[UpdateRow], n: usize) -> Vec<UpdateRow> {
    let len = rows.len();
    if len <= n {
        return rows.to_vec();
    }
    match n {
        0 => Vec::new(),
        1 => rows[len - 1..].to_vec(),
        _ => (0..n)
            .map(|i| rows[(i * (len - 1) + (n - 1) / 2) / (n - 1)])
            .collect(),
    }
}

async fn api_status(State(rx): State<StatusReceiver>, RawQuery(query): RawQuery) -> Response {
    let max_updates = match parse_max_updates(query.as_deref()) {
        Ok(m) => m,
        Err(msg) => return (StatusCode::BAD_REQUEST, msg).into_response(),
    };
    let status = rx.borrow().clone();
    let mut json = match serde_json::to_value(&*status) {
        Ok(j) => j,
        Err(e) => {
            tracing::warn!(error = %e, "cannot serialize the dashboard status");
            return (
                StatusCode::INTERNAL_SERVER_ERROR,
                "cannot serialize status\n",
            )
                .into_response();
        }
    };
    if let (Some(n), Some(obj)) = (max_updates, json.as_object_mut())
        && let Ok(rows) = serde_json::to_value(downsample(&status.updates, n))
    {
        obj.insert("updates".into(), rows);
    }
    if let Some(obj) = json.as_object_mut() {
        obj.insert("served_unix".into(), unix_now().into());
    }
    ([NO_STORE], axum::Json(json)).into_response()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn downsample_keeps_ends_and_bounds() {
        let rows: Vec<UpdateRow> = (0..100)
            .map(|v| UpdateRow {
                version: v,
                ..Default::default()
            })
            .collect();
        for n in [0, 1, 2, 3, 7, 99, 100, 500] {
            let d = downsample(&rows, n);
            assert_eq!(d.len(), n.min(100), "n={n}");
            if n >= 1 {
                assert_eq!(d.last().unwrap().version, 99);
            }
            if n >= 2 {
                assert_eq!(d[0].version, 0);
                assert!(d.windows(2).all(|w| w[0].version < w[1].version));
            }
        }
    }

    #[test]
    fn query_parsing() {
        assert_eq!(parse_max_updates(None), Ok(None));
        assert_eq!(parse_max_updates(Some("max_updates=5&t=1")), Ok(Some(5)));
        assert_eq!(parse_max_updates(Some("&&x")), Ok(None));
        assert!(parse_max_updates(Some("max_updates=-1")).is_err());
        assert!(parse_max_updates(Some("max_updates")).is_err());
    }
}
