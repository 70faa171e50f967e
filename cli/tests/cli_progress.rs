//! Progress of `learner simulate`, `learner eval` and `learner paper` with standard error piped
//! (not a terminal): plain, rate-limited `label: i/n unit (...)` lines on stderr that count up to
//! n/n, no escape codes, no carriage returns, and standard output exactly what it was without
//! progress (the summary, the Markdown table).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use learner::PpoConfig;

mod common;
use common::TINY_TRAIN;

/// 20 cells, 50 control steps of one PDE step each: enough steps to see the rate limit.
fn scenario() -> sim::Scenario {
    common::tiny_scenario("tiny-progress", 50)
}

fn write_scenario(dir: &Path) -> PathBuf {
    common::write_tiny_scenario(dir, "tiny-progress", 50)
}

/// `learner ...`, to be run with stdout and stderr piped (what `output()` does). `NO_COLOR` is
/// removed: piped stderr must be free of escape codes without it (the log lines too).
fn learner(args: &[&str]) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_learner"));
    cmd.args(args)
        .env_remove("WAVEBREAK_TOKEN")
        .env_remove("NO_COLOR")
        .env("RUST_LOG", "info");
    cmd
}

fn run_ok(cmd: &mut Command) -> Output {
    let out = cmd.output().unwrap();
    assert!(
        out.status.success(),
        "{:?}\nstdout:\n{}\nstderr:\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// The `label: i/n` progress lines of `stderr` as (i, n), in order; checks each is plain.
fn progress_lines(stderr: &str, label: &str) -> Vec<(u64, u64)> {
    let prefix = format!("{label}: ");
    stderr
        .lines()
        .filter_map(|l| l.strip_prefix(&prefix).map(|rest| (l, rest)))
        .filter_map(|(line, rest)| {
            let (i, n) = rest.split(' ').next()?.split_once('/')?;
            let counts = (i.parse().ok()?, n.parse().ok()?);
            assert!(
                !line.contains('\x1b') && !line.contains('\r'),
                "a progress line with control characters: {line:?}"
            );
            Some(counts)
        })
        .collect()
}

/// Checks the plain progress of `label`: counts never fall, the total never changes, the last
/// line is n/n, and there are at most `max_lines` lines.
fn assert_plain_progress(stderr: &str, label: &str, n: u64, max_lines: usize) {
    let lines = progress_lines(stderr, label);
    assert!(
        !lines.is_empty(),
        "no `{label}: i/n` lines on stderr:\n{stderr}"
    );
    assert!(
        lines.iter().all(|&(_, total)| total == n),
        "{label}: the total should be {n}: {lines:?}"
    );
    assert!(
        lines.windows(2).all(|w| w[0].0 < w[1].0),
        "{label}: counts should rise: {lines:?}"
    );
    assert_eq!(lines.last(), Some(&(n, n)), "{label} should end at n/n");
    assert!(
        lines.len() <= max_lines,
        "{label}: {} lines for {n} units is not rate-limited: {lines:?}",
        lines.len()
    );
    assert!(
        !stderr.contains('\r'),
        "carriage return on stderr:\n{stderr:?}"
    );
    assert!(
        !stderr.contains('\x1b'),
        "escape code on stderr:\n{stderr:?}"
    );
}

fn stdout_has_no_progress(stdout: &str) {
    for label in [
        "simulate: ",
        "eval: ",
        "paper training: ",
        "paper evaluation: ",
    ] {
        assert!(
            !stdout.lines().any(|l| l.starts_with(label)),
            "progress on stdout:\n{stdout}"
        );
    }
}

#[test]
fn simulate_prints_plain_progress_per_control_step_on_stderr() {
    let dir = tempfile::tempdir().unwrap();
    let sc = write_scenario(dir.path());
    let out = dir.path().join("sim");
    let o = run_ok(
        learner(&["simulate", "--scenario"])
            .arg(&sc)
            .arg("--out")
            .arg(&out),
    );
    let stderr = String::from_utf8(o.stderr).unwrap();
    let stdout = String::from_utf8(o.stdout).unwrap();
    let steps = u64::from(scenario().episode_steps());
    assert_eq!(steps, 50);
    // A line at the start and one per tenth: 11, not 51.
    assert_plain_progress(&stderr, "simulate", steps, 11);
    assert!(stderr.contains("simulate: 0/50 control steps"), "{stderr}");

    // Standard output is exactly the summary and the directory, as without progress.
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap();
    let s = &m["summary"];
    let f = |k: &str| s[k].as_f64().unwrap_or_else(|| panic!("summary.{k}: {s}"));
    let w = |i: usize| m["reward"]["weights"][i].as_f64().expect("reward.weights");
    let want = format!(
        "tiny-progress: avg flux {:.4}, min flux {:.4}, ego speed {:.4}, avg speed {:.4}, speed std {:.4} (cells {:.4}), speed TV {:.4}, throughput {:.4}\n  \
         travel time {:.4}, delay {:.4}, vehicles served {:.4}, queue at the end {:.4}, fuel {:.3} L ({:.2} L/100 km); return {:.4} under {}\nwrote {}\n",
        f("avg_flux"),
        f("min_flux"),
        f("ego_speed"),
        f("avg_speed"),
        f("speed_std"),
        f("cell_speed_std"),
        f("speed_tv"),
        f("throughput"),
        f("travel_time"),
        f("delay"),
        f("vehicles_served"),
        f("queue_end"),
        f("fuel"),
        f("fuel_per_100km"),
        f("episode_return"),
        m["reward"]["deviation"]
            .as_str()
            .map(|d| format!("[{}, {}, {}] deviation={d}", w(0), w(1), w(2)))
            .expect("metrics.json records the reward"),
        out.display()
    );
    assert_eq!(stdout, want);
    stdout_has_no_progress(&stdout);
    // The files are what they always were.
    let density = std::fs::read_to_string(out.join("density.csv")).unwrap();
    assert!(density.starts_with("t,c0,c1,"), "{density}");
    assert_eq!(
        density.lines().count(),
        1 + 1 + 50,
        "header, t = 0, one row per save"
    );
    assert!(out.join("time_space.png").is_file());
}

/// A checkpoint of an untrained 8-wide policy for the scenario.
fn checkpoint(dir: &Path) -> PathBuf {
    common::untrained_checkpoint(dir, &scenario(), PpoConfig::default().init_action_mean);
    dir.to_path_buf()
}

#[test]
fn eval_prints_plain_progress_per_episode_on_stderr() {
    let dir = tempfile::tempdir().unwrap();
    let sc = write_scenario(dir.path());
    let run_dir = checkpoint(&dir.path().join("run"));
    let out = dir.path().join("eval");
    let o = run_ok(
        learner(&["eval", "--episodes", "3", "--checkpoint"])
            .arg(&run_dir)
            .arg("--scenario")
            .arg(&sc)
            .arg("--out")
            .arg(&out),
    );
    let stderr = String::from_utf8(o.stderr).unwrap();
    let stdout = String::from_utf8(o.stdout).unwrap();
    // Five baselines (no control, constant, rule, FollowerStopper, PI) and the policy, three
    // episodes each.
    assert_plain_progress(&stderr, "eval", 18, 12);
    let last = stderr
        .lines()
        .rfind(|l| l.starts_with("eval: 18/18 episodes"))
        .unwrap();
    assert!(
        last.ends_with(" ppo-deterministic"),
        "names the controller: {last}"
    );
    assert!(
        stderr
            .lines()
            .any(|l| l.starts_with("eval: ") && l.ends_with(" no-control")),
        "{stderr}"
    );

    // Standard output is exactly metrics.md and the directory.
    let md = std::fs::read_to_string(out.join("metrics.md")).unwrap();
    assert_eq!(stdout, format!("{md}wrote {}\n", out.display()));
    stdout_has_no_progress(&stdout);
    let csv = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 6, "{csv}");
}

#[test]
fn paper_prints_plain_progress_for_training_and_evaluation() {
    let dir = tempfile::tempdir().unwrap();
    let sc = write_scenario(dir.path());
    let train = dir.path().join("train.toml");
    std::fs::write(&train, TINY_TRAIN).unwrap();
    let out = dir.path().join("report");
    let o = run_ok(
        learner(&["paper", "--scenarios", "none", "--seeds", "1"])
            .args(["--episodes", "1", "--jobs", "2", "--benchmark"])
            .arg(&sc)
            .arg("--train-config")
            .arg(&train)
            .arg("--out")
            .arg(&out),
    );
    let stderr = String::from_utf8(o.stderr).unwrap();
    let stdout = String::from_utf8(o.stdout).unwrap();
    // Four Table 1 runs of 40 env steps.
    assert_plain_progress(&stderr, "paper training", 4 * 40, 12);
    // One episode each: five baselines, and per Table 1 row no control and one policy.
    assert_plain_progress(&stderr, "paper evaluation", 5 + 4 * 2, 12);
    let table = std::fs::read_to_string(out.join("table.md")).unwrap();
    assert!(
        stdout.starts_with(&table),
        "stdout starts with table.md:\n{stdout}"
    );
    stdout_has_no_progress(&stdout);
}
