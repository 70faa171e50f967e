//! `worker --health-listen`: gRPC health is NOT_SERVING until the worker has joined, SERVING while
//! it trains, and NOT_SERVING again while it reconnects after the learner is gone. Probed with
//! `learner health`, the same probe the container healthchecks use.

use std::net::TcpListener;
use std::process::Command;
use std::time::Duration;

use tests::*;

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// `learner health --connect http://127.0.0.1:PORT` succeeds (the service is SERVING).
fn serving(port: u16) -> bool {
    Command::new(bin("learner"))
        .args(["health", "--connect", &format!("http://127.0.0.1:{port}")])
        .args(["--timeout", "2"])
        .output()
        .is_ok_and(|o| o.status.success())
}

#[test]
fn worker_health_follows_the_session() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let learner_addr: std::net::SocketAddr = format!("127.0.0.1:{}", free_port()).parse().unwrap();
    let health_port = free_port();
    let health = format!("127.0.0.1:{health_port}");
    let mut w = start_worker(
        dir.path(),
        &format!("http://{learner_addr}"),
        "wh",
        &["--health-listen", &health],
    );
    // No learner yet: the health port answers, NOT_SERVING.
    let answered = wait_until(Duration::from_secs(20), || {
        Command::new(bin("learner"))
            .args(["health", "--connect", &format!("http://{health}")])
            .output()
            .is_ok_and(|o| String::from_utf8_lossy(&o.stderr).contains("NOT_SERVING"))
    });
    assert!(
        answered,
        "health did not report NOT_SERVING\n{}",
        w.log_tail(20)
    );

    let cfg = tiny_config(0, "", "");
    let mut l = start_learner(&run, &cfg, Some(learner_addr), &[]);
    assert!(
        wait_until(Duration::from_secs(30), || serving(health_port)),
        "not SERVING after joining\n{}\n{}",
        w.log_tail(20),
        l.proc.log_tail(20)
    );
    l.proc.kill();
    assert!(
        wait_until(Duration::from_secs(30), || !serving(health_port)),
        "still SERVING with the learner gone\n{}",
        w.log_tail(20)
    );
    assert!(w.running(), "the worker keeps retrying");
    w.terminate();
    let s = w.wait_timeout(Duration::from_secs(10));
    assert!(s.is_some_and(|s| s.success()), "{s:?}\n{}", w.log_tail(20));
}
