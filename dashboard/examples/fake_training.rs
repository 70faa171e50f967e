//! Serves the dashboard fed by the tests' fake training, to look at the page by hand:
//! `cargo run -p dashboard --example fake_training -- 127.0.0.1:8080`, then open the address.

#[path = "../tests/common/mod.rs"]
mod common;

use std::time::Duration;

#[tokio::main]
async fn main() -> std::io::Result<()> {
    let addr = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "127.0.0.1:8080".to_owned());
    let mut status = dashboard::Status {
        run_name: "fake-run".into(),
        mode: "async".into(),
        started_unix: common::now(),
        target_env_steps: 10_000_000,
        ..Default::default()
    };
    common::advance(&mut status, 1);
    let (handle, rx) = dashboard::channel(status);
    tokio::spawn(async move {
        let mut v = 1;
        loop {
            tokio::time::sleep(Duration::from_millis(500)).await;
            v += 1;
            handle.send_modify(|s| common::advance(std::sync::Arc::make_mut(s), v));
        }
    });
    let listener = tokio::net::TcpListener::bind(&addr).await?;
    println!(
        "dashboard on http://{}/ (Ctrl-C stops)",
        listener.local_addr()?
    );
    dashboard::serve(listener, rx, async {
        let _ = tokio::signal::ctrl_c().await;
    })
    .await
}
