//! The `worker` binary's exit codes: bad flags exit 2, SIGTERM while reconnecting exits 0.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn worker() -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_worker"));
    cmd.env_remove("WAVEBREAK_TOKEN");
    cmd
}

#[test]
fn missing_connect_flag_exits_2() {
    let out = worker().output().unwrap();
    assert_eq!(out.status.code(), Some(2));
}

#[test]
fn bad_address_and_zero_envs_exit_2() {
    let out = worker().args(["--connect", "not a url"]).output().unwrap();
    assert_eq!(
        out.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let out = worker()
        .args(["--connect", "http://127.0.0.1:9", "--envs", "0"])
        .output()
        .unwrap();
    assert_eq!(
        out.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let out = worker()
        .args(["--connect", "https://127.0.0.1:9"])
        .output()
        .unwrap();
    assert_eq!(
        out.status.code(),
        Some(2),
        "https without --tls-ca: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn sigterm_while_reconnecting_exits_cleanly() {
    // Nothing listens on port 9 (discard): the worker keeps retrying with backoff.
    let mut child = worker()
        .args(["--connect", "http://127.0.0.1:9", "--max-backoff-ms", "200"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(800));
    assert!(child.try_wait().unwrap().is_none(), "still retrying");
    Command::new("kill")
        .arg("-TERM")
        .arg(child.id().to_string())
        .status()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(10);
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("worker ignored SIGTERM");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(status.success(), "{status:?}");
    let mut stderr = String::new();
    std::io::Read::read_to_string(child.stderr.as_mut().unwrap(), &mut stderr).unwrap();
    assert!(stderr.contains("reconnecting"), "{stderr}");
}
