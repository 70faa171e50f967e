//! `learner train` as a process: flag errors exit 2, and a tiny default-shaped run (in-process
//! workers over loopback gRPC) writes summary.json with the documented keys.

use std::process::Command;

fn learner() -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_learner"));
    cmd.env_remove("WAVEBREAK_TOKEN");
    cmd
}

#[test]
fn bad_listen_address_is_a_usage_error() {
    let dir = tempfile::tempdir().unwrap();
    let out = learner()
        .args(["train", "--listen", "not-an-address", "--run-dir"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert_eq!(
        out.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stderr).contains("--listen"));
}

#[test]
fn with_json_logs_the_fatal_error_is_a_json_line_too() {
    let out = learner()
        .args([
            "train",
            "--log-format",
            "json",
            "--config",
            "/nonexistent/run.toml",
        ])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    let lines: Vec<serde_json::Value> = stderr
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("not JSON ({e}): {l}")))
        .collect();
    let last = lines.last().expect("an error line");
    assert_eq!(last["level"], "ERROR", "{last}");
    assert_eq!(last["fields"]["exit_code"], 2, "{last}");
    assert!(
        last["fields"]["error"]
            .as_str()
            .unwrap()
            .contains("/nonexistent/run.toml"),
        "{last}"
    );
}

#[test]
fn missing_config_file_is_a_usage_error() {
    let out = learner()
        .args(["train", "--config", "/nonexistent/run.toml"])
        .output()
        .unwrap();
    assert_eq!(
        out.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/run.toml"));
}

#[test]
fn tiny_run_with_local_workers_writes_the_summary() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("tiny.toml");
    std::fs::write(
        &config,
        "n_envs = 2\nrollout_steps = 16\neval_episodes = 1\n[ppo]\nn_minibatches = 2\nupdate_epochs = 1\n[distributed]\nmax_updates = 2\n",
    )
    .unwrap();
    let run = dir.path().join("run");
    let out = learner()
        .args([
            "train",
            "--listen",
            "127.0.0.1:0",
            "--local-workers",
            "2",
            "--dashboard",
            "127.0.0.1:0",
            "--config",
        ])
        .arg(&config)
        .arg("--run-dir")
        .arg(&run)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let listening = stdout
        .lines()
        .find(|l| l.starts_with("listening on "))
        .expect("a 'listening on' line");
    assert!(
        listening
            .trim_start_matches("listening on ")
            .parse::<std::net::SocketAddr>()
            .is_ok(),
        "{listening}"
    );
    // The progress line per update is a log event (text on stderr by default).
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(
        stderr
            .lines()
            .filter(|l| l.contains(" INFO update "))
            .count(),
        2,
        "{stderr}"
    );
    assert!(
        !stdout.lines().any(|l| l.starts_with("update ")),
        "not on stdout as well: {stdout}"
    );
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(run.join("summary.json")).unwrap()).unwrap();
    for side in ["no_control", "trained"] {
        for key in ["avg_flux", "min_flux", "ego_speed", "avg_speed", "speed_tv"] {
            assert!(
                summary[side][key].as_f64().is_some_and(f64::is_finite),
                "{side}.{key}: {summary}"
            );
        }
    }
}
