//! The `worker` binary's exit codes (bad flags exit 2, SIGTERM while reconnecting exits 0), the
//! `--progress-every` and `WAVEBREAK_SIMD` checks, and `--log-format json`: every stderr line one JSON object.

mod common;

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use common::Json;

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
fn a_bad_wavebreak_simd_exits_2_naming_it() {
    let out = worker()
        .env("WAVEBREAK_SIMD", "avx1024")
        .args(["--connect", "http://127.0.0.1:9"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("WAVEBREAK_SIMD=\"avx1024\""), "{stderr}");
    assert!(stderr.contains("auto, avx512, avx2, baseline"), "{stderr}");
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

#[test]
fn progress_every_must_be_a_positive_number_of_seconds() {
    for bad in ["0", "-1", "0.0", "nan", "inf", "ten", "1e-12"] {
        let out = worker()
            .args(["--connect", "http://127.0.0.1:9"])
            .arg(format!("--progress-every={bad}"))
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(
            out.status.code(),
            Some(2),
            "--progress-every {bad}: {stderr}"
        );
        assert!(
            stderr.contains("--progress-every") && stderr.contains("seconds"),
            "--progress-every {bad}: the error names the flag and the unit: {stderr}"
        );
    }
    let help = worker().arg("--help").output().unwrap();
    let help = String::from_utf8_lossy(&help.stdout);
    assert!(
        help.contains("--progress-every <SECS>") && help.contains("[default: 10]"),
        "{help}"
    );
}

/// Sends SIGTERM and waits (bounded) for the exit.
fn terminate(child: &mut Child) -> std::process::ExitStatus {
    Command::new("kill")
        .arg("-TERM")
        .arg(child.id().to_string())
        .status()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        if let Some(s) = child.try_wait().unwrap() {
            return s;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("worker ignored SIGTERM");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Every line of `stderr` parsed as one JSON object with a level and a message.
fn json_lines(stderr: &str) -> Vec<Json> {
    assert!(!stderr.trim().is_empty(), "no log lines at all");
    stderr
        .lines()
        .map(|l| {
            let v = Json::parse(l).unwrap_or_else(|e| panic!("not one JSON value ({e}): {l:?}"));
            assert!(matches!(v, Json::Obj(_)), "not an object: {l}");
            assert!(
                v.at("level").and_then(Json::as_str).is_some(),
                "no level: {l}"
            );
            assert!(
                v.at("fields.message").and_then(Json::as_str).is_some(),
                "no fields.message: {l}"
            );
            assert!(!l.contains('\x1b'), "escape code in a JSON line: {l:?}");
            v
        })
        .collect()
}

#[test]
fn json_logs_are_one_object_per_line_while_reconnecting() {
    let mut child = worker()
        .args(["--connect", "http://127.0.0.1:9", "--max-backoff-ms", "100"])
        .args(["--log-format", "json", "--progress-every", "0.05"])
        .env("RUST_LOG", "info")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(600));
    assert!(child.try_wait().unwrap().is_none(), "still retrying");
    let status = terminate(&mut child);
    assert!(status.success(), "{status:?}");
    let mut stderr = String::new();
    std::io::Read::read_to_string(child.stderr.as_mut().unwrap(), &mut stderr).unwrap();
    let mut stdout = String::new();
    std::io::Read::read_to_string(child.stdout.as_mut().unwrap(), &mut stdout).unwrap();
    assert_eq!(stdout, "", "logs go to stderr only");
    let lines = json_lines(&stderr);
    let messages: Vec<&str> = lines
        .iter()
        .filter_map(|v| v.at("fields.message").and_then(Json::as_str))
        .collect();
    let retry = lines
        .iter()
        .find(|v| {
            v.at("fields.message").and_then(Json::as_str) == Some("lost the learner; reconnecting")
        })
        .unwrap_or_else(|| panic!("no reconnect event: {messages:?}"));
    assert_eq!(retry.at("level").and_then(Json::as_str), Some("WARN"));
    assert!(
        retry.at("fields.delay_ms").and_then(Json::as_f64).is_some(),
        "{retry:?}"
    );
    assert!(
        retry
            .at("fields.reason")
            .and_then(Json::as_str)
            .is_some_and(|r| r.contains("127.0.0.1:9")),
        "{retry:?}"
    );
    assert_eq!(messages.last(), Some(&"worker stopped"), "{messages:?}");
}

#[test]
fn with_json_logs_a_fatal_error_is_a_json_line_too() {
    let out = worker()
        .args(["--connect", "not a url", "--log-format", "json"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    let lines = json_lines(&stderr);
    let last = lines.last().unwrap();
    assert_eq!(
        last.at("level").and_then(Json::as_str),
        Some("ERROR"),
        "{stderr}"
    );
    assert_eq!(
        last.at("fields.exit_code").and_then(Json::as_f64),
        Some(2.0)
    );
    assert!(
        last.at("fields.error")
            .and_then(Json::as_str)
            .is_some_and(|e| e.contains("--connect not a url")),
        "{stderr}"
    );
    // Text logs keep the plain `error: ...` line.
    let out = worker().args(["--connect", "not a url"]).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr
            .lines()
            .any(|l| l.starts_with("error: configuration: --connect not a url")),
        "{stderr}"
    );
}
