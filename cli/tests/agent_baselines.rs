//! The baselines on a road where AVs arrive with the traffic (`[inflow] av_share`), the real
//! binary: `learner simulate --policy <baseline>` drives every AV present in its own frame, and
//! `learner eval --scenario` without a checkpoint compares the baselines alone; a shared policy
//! trained over agents is evaluated and simulated on every AV.
//!
//! The road is a small open ARZ highway (4 length units, 200 cells, demand 0.27 inside the
//! unstable band) with 20% AVs that can be passed, a short warm-up that spreads the first AVs
//! along the road, and 12 decisions.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn learner() -> Command {
    Command::new(env!("CARGO_BIN_EXE_learner"))
}

fn road(av_speed: f64) -> String {
    format!(
        r#"name = "arrivals-small"
description = "a small open ARZ road with 20% arriving AVs"

[road]
length = 4.0
cells = 200
v_max = 1.0
rho_max = 1.0
boundary = "open"

[model]
kind = "arz"
order = 1
exit = "free"

[model.noise]
amplitude = 0.01
modes = 16
correlation_time = 5.0

[initial]
segments = [{{ from = 0.0, to = 4.0, rho = 0.33 }}]
noise = 0.01

[inflow]
points = [{{ t = 0.0, flux = 0.27 }}]
av_share = 0.2
av_mode = "regular"
av_alpha = 0.6
av_speed = {av_speed}

[time]
warmup = 5.0
horizon = 6.0
cfl = 0.9
save_every = 0.5

[control]
interval = 0.5
sensors = 20
reward_weights = [0.2, 0.3, 0.5]
"#
    )
}

fn write_road(dir: &Path, av_speed: f64) -> PathBuf {
    let path = dir.join(format!("arrivals-{av_speed}.toml"));
    std::fs::write(&path, road(av_speed)).unwrap();
    path
}

fn ok(o: Output) -> Output {
    assert!(
        o.status.success(),
        "learner failed:\nstdout:\n{}\nstderr:\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

fn simulate(scenario: &Path, args: &[&str], out: &Path) -> serde_json::Value {
    ok(learner()
        .arg("simulate")
        .arg("--scenario")
        .arg(scenario)
        .args(args)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap());
    serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap()
}

/// av.csv's rows as (t, id, speed).
fn av_rows(out: &Path) -> Vec<(f64, u64, f64)> {
    let text = std::fs::read_to_string(out.join("av.csv")).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("t,av,position,speed,id"));
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (
                f[0].parse().unwrap(),
                f[4].parse().unwrap(),
                f[3].parse().unwrap(),
            )
        })
        .collect()
}

/// The summary's numbers (every key but the return, whose reward is the same anyway).
fn numbers(m: &serde_json::Value) -> Vec<(String, f64)> {
    m["summary"]
        .as_object()
        .unwrap()
        .iter()
        .filter_map(|(k, v)| Some((k.clone(), v.as_f64()?)))
        .collect()
}

/// `--policy constant:V` on every arriving AV is the scenario's own constant command V (0.5,
/// exact in f32 as in f64: the dynamics are unstable and amplify a rounding of V): the
/// same episode to round-off; `--policy pi` and `follower-stopper` drive the AVs differently
/// (each from its own window) and every AV present gets a command.
#[test]
fn simulate_drives_every_arriving_av_with_a_baseline() {
    let dir = tempfile::tempdir().unwrap();
    let sc = write_road(dir.path(), 0.5);
    let own = simulate(&sc, &["--seed", "3"], &dir.path().join("own"));
    let constant = simulate(
        &sc,
        &["--seed", "3", "--policy", "constant:0.5"],
        &dir.path().join("constant"),
    );
    assert!(
        constant["controller"]
            .as_str()
            .unwrap()
            .contains("every AV, in its own frame"),
        "{constant}"
    );
    let (a, b) = (numbers(&own), numbers(&constant));
    assert_eq!(a.len(), b.len());
    assert!(a.iter().any(|(k, _)| k == "queue_growth"), "{a:?}");
    for ((k, x), (_, y)) in a.iter().zip(&b) {
        assert!(
            (x - y).abs() <= 1e-9 * x.abs().max(1.0),
            "{k}: the scenario's command {x} vs the per-AV constant {y}"
        );
    }
    let rows = av_rows(&dir.path().join("constant"));
    let ids: std::collections::BTreeSet<u64> = rows.iter().map(|r| r.1).collect();
    assert!(ids.len() >= 3, "several AVs arrived: {ids:?}");

    for (policy, name) in [("pi", "pi"), ("follower-stopper", "fs")] {
        let out = dir.path().join(name);
        let m = simulate(&sc, &["--seed", "3", "--policy", policy], &out);
        let speeds = av_rows(&out);
        assert!(
            speeds
                .iter()
                .all(|r| r.2.is_finite() && (0.0..=1.0).contains(&r.2)),
            "{policy}: {speeds:?}"
        );
        let differ = numbers(&m)
            .iter()
            .zip(&b)
            .any(|((_, x), (_, y))| (x - y).abs() > 1e-6);
        assert!(differ, "{policy} drove like the constant 0.5: {m}");
    }
}

/// `learner eval --scenario` without a checkpoint: the five baselines on every arriving AV,
/// metrics.csv/md and eval.json written (no checkpoint in it), finite numbers, and the slow
/// constant command slower than no control.
#[test]
fn eval_without_a_checkpoint_compares_the_baselines_per_av() {
    let dir = tempfile::tempdir().unwrap();
    let sc = write_road(dir.path(), 0.9);
    let out = dir.path().join("eval");
    let o = ok(learner()
        .args(["eval", "--scenario"])
        .arg(&sc)
        .args(["--episodes", "2", "--out"])
        .arg(&out)
        .output()
        .unwrap());
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("baselines only"), "{stdout}");
    let text = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let rows: Vec<(String, Vec<f64>)> = lines
        .map(|l| {
            let mut f = l.split(',');
            let name = f.next().unwrap().to_string();
            (name, f.map(|x| x.parse().unwrap()).collect())
        })
        .collect();
    let names: Vec<&str> = rows.iter().map(|r| r.0.as_str()).collect();
    assert_eq!(
        names,
        [
            "no-control",
            "constant-0.4",
            "rule",
            "follower-stopper",
            "pi"
        ]
    );
    for (name, v) in &rows {
        assert!(v.iter().all(|x| x.is_finite()), "{name}: {v:?}");
        assert_eq!(v[0], 2.0, "{name}: episodes");
    }
    let col = |key: &str| header.iter().position(|h| *h == key).unwrap() - 1;
    let speed = col("avg_speed_mean");
    assert!(
        rows[1].1[speed] < rows[0].1[speed],
        "AVs at 0.4 V_max slow traffic down: {} vs no control {}",
        rows[1].1[speed],
        rows[0].1[speed]
    );
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("eval.json")).unwrap()).unwrap();
    assert!(manifest["checkpoint"].is_null(), "{manifest}");
    assert!(out.join("metrics.md").is_file());

    // Neither a checkpoint nor a scenario: clap names what is missing.
    let o = learner()
        .args(["eval", "--out"])
        .arg(dir.path().join("none"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("--checkpoint"), "{err}");
}

/// One policy shared by every AV (issue 25), the real binary end to end on the small road:
/// `learner train --local` trains it over agents (each arriving AV an agent, observed in
/// `sim::AGENT_WINDOW`), `learner eval --checkpoint` compares it with no control and the
/// per-AV baselines, and `learner simulate --policy checkpoint:DIR` drives every AV with it.
#[test]
fn a_shared_policy_trains_evaluates_and_drives_every_arriving_av() {
    let dir = tempfile::tempdir().unwrap();
    let sc = write_road(dir.path(), 0.9);
    let config = dir.path().join("run.toml");
    std::fs::write(
        &config,
        format!(
            "scenario = {sc:?}\nn_envs = 1\nrollout_steps = 6\ntotal_env_steps = 60\n\
             checkpoint_every = 0\neval_episodes = 0\nfuel_weight = 0.5\n[ppo]\n\
             actor_hidden = [8]\ncritic_hidden = [8]\nn_minibatches = 2\nupdate_epochs = 1\n"
        ),
    )
    .unwrap();
    let run = dir.path().join("run");
    ok(learner()
        .args([
            "train",
            "--local",
            "--no-eval",
            "--no-dashboard",
            "--config",
        ])
        .arg(&config)
        .arg("--run-dir")
        .arg(&run)
        .output()
        .unwrap());
    // At least one update over agents (the eval below refuses a policy of other dimensions).
    let updates = std::fs::read_to_string(run.join("updates.jsonl")).unwrap();
    assert!(!updates.is_empty());
    let out = dir.path().join("eval");
    let o = ok(learner()
        .args(["eval", "--checkpoint"])
        .arg(&run)
        .args(["--episodes", "2", "--out"])
        .arg(&out)
        .output()
        .unwrap());
    let md = std::fs::read_to_string(out.join("metrics.md")).unwrap();
    assert!(md.contains("shared by every AV"), "{md}");
    assert!(
        md.contains("fuel=0.5"),
        "returns under the run's reward: {md}"
    );
    let csv = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
    let names: Vec<&str> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap())
        .collect();
    assert_eq!(
        names,
        [
            "no-control",
            "constant-0.4",
            "rule",
            "follower-stopper",
            "pi",
            "ppo-deterministic"
        ],
        "{}",
        String::from_utf8_lossy(&o.stdout)
    );
    let sim_out = dir.path().join("sim");
    let m = simulate(
        &sc,
        &[
            "--seed",
            "3",
            "--policy",
            &format!("checkpoint:{}", run.display()),
        ],
        &sim_out,
    );
    assert!(
        m["controller"].as_str().unwrap().ends_with("on every AV"),
        "{m}"
    );
    let rows = av_rows(&sim_out);
    assert!(rows.iter().all(|r| (0.0..=1.0).contains(&r.2)), "{rows:?}");
    let ids: std::collections::BTreeSet<u64> = rows.iter().map(|r| r.1).collect();
    assert!(ids.len() >= 3, "several AVs arrived: {ids:?}");
}
