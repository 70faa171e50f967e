//! `learner eval`, `learner paper` and `learner simulate --policy` on a tiny scenario: files
//! written, numbers finite, no control reproducible, the comparison sane, errors clear.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use learner::{PpoConfig, PpoLearner};
use run::eval::baselines::Baseline;
use run::eval::{self, Metric};

mod common;
use common::TINY_TRAIN;

fn learner_bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_learner"))
}

/// 20 cells, 10 control steps of one PDE step each: a shockwave in miniature.
fn write_tiny(dir: &Path) -> PathBuf {
    common::write_tiny_scenario(dir, "tiny", 10)
}

fn tiny() -> sim::Scenario {
    common::tiny_scenario("tiny", 10)
}

/// A checkpoint whose policy drives at (about) V_max: the mean head's bias is 1.0 and its
/// weights are orthogonal with gain 0.01.
fn vmax_checkpoint(dir: &Path) -> PathBuf {
    common::untrained_checkpoint(dir, &tiny(), 1.0)
}

fn run(cmd: &mut Command) -> Output {
    let out = cmd.output().unwrap();
    if !out.status.success() {
        eprintln!(
            "stdout:\n{}\nstderr:\n{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
    }
    out
}

/// metrics.csv as (header, rows of (controller, numbers)).
fn read_metrics(path: &Path) -> (Vec<String>, Vec<(String, Vec<f64>)>) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header: Vec<String> = lines.next().unwrap().split(',').map(String::from).collect();
    let rows = lines
        .map(|l| {
            let mut f = l.split(',');
            let name = f.next().unwrap().to_string();
            (name, f.map(|x| x.parse::<f64>().unwrap()).collect())
        })
        .collect();
    (header, rows)
}

#[test]
fn eval_writes_finite_metrics_and_a_vmax_policy_matches_no_control() {
    let dir = tempfile::tempdir().unwrap();
    let scenario = write_tiny(dir.path());
    let run_dir = dir.path().join("run");
    vmax_checkpoint(&run_dir);
    let out = dir.path().join("eval");
    let o = run(learner_bin()
        .args(["eval", "--checkpoint"])
        .arg(&run_dir)
        .arg("--scenario")
        .arg(&scenario)
        .args(["--episodes", "3", "--out"])
        .arg(&out));
    assert!(o.status.success());
    for f in ["metrics.csv", "metrics.md", "eval.json"] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let (header, rows) = read_metrics(&out.join("metrics.csv"));
    assert_eq!(
        header[..4],
        ["controller", "episodes", "avg_flux_mean", "avg_flux_std"]
    );
    for key in [
        "min_flux_mean",
        "ego_speed_mean",
        "avg_speed_mean",
        "speed_tv_mean",
        "speed_std_mean",
        "throughput_mean",
    ] {
        assert!(
            header.iter().any(|h| h == key),
            "{key} missing from {header:?}"
        );
    }
    let names: Vec<&str> = rows.iter().map(|r| r.0.as_str()).collect();
    assert_eq!(
        names,
        [
            "no-control",
            "constant-0.4",
            "rule",
            "follower-stopper",
            "pi",
            "ppo-deterministic"
        ]
    );
    for (name, values) in &rows {
        assert_eq!(values.len(), header.len() - 1);
        assert!(values.iter().all(|v| v.is_finite()), "{name}: {values:?}");
        assert_eq!(values[0], 3.0, "{name}: episodes");
    }
    // The V_max policy only follows traffic, like no control: same numbers to round-off.
    let (nc, ppo) = (&rows[0].1, &rows[rows.len() - 1].1);
    for (i, (a, b)) in nc.iter().zip(ppo).enumerate() {
        assert!(
            (a - b).abs() <= 1e-9 * a.abs().max(1.0),
            "column {}: {a} vs {b}",
            header[i + 1]
        );
    }
    let md = std::fs::read_to_string(out.join("metrics.md")).unwrap();
    assert!(
        md.contains("Avg. flux") && md.contains("Avg. deviation") && md.contains("no-control"),
        "{md}"
    );
    for key in [
        "cell_speed_std_mean",
        "spatial_speed_std_mean",
        "travel_time_mean",
        "delay_mean",
        "vehicles_served_mean",
        "fuel_mean",
    ] {
        assert!(
            header.iter().any(|h| h == key),
            "{key} missing from {header:?}"
        );
    }
    // eval.json says which reward every return used; --reward-weights overrides it.
    let manifest = |dir: &Path| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(dir.join("eval.json")).unwrap()).unwrap()
    };
    let m = manifest(&out);
    assert!(m["reward"]["weights"].is_array(), "{m}");
    assert!(m["reward_source"].is_string(), "{m}");
    assert!(md.contains("returns under"), "{md}");
    let other = dir.path().join("eval-w");
    let o = run(learner_bin()
        .args(["eval", "--checkpoint"])
        .arg(&run_dir)
        .arg("--scenario")
        .arg(&scenario)
        .args([
            "--episodes",
            "1",
            "--reward-weights",
            "1,0,0",
            "--deviation",
            "tv",
            "--out",
        ])
        .arg(&other));
    assert!(o.status.success());
    let m = manifest(&other);
    assert_eq!(
        m["reward"]["weights"],
        serde_json::json!([1.0, 0.0, 0.0]),
        "{m}"
    );
    assert_eq!(m["reward"]["deviation"], "tv", "{m}");
    assert_eq!(m["reward_source"], "--reward-weights --deviation", "{m}");
    // Under [1, 0, 0] the return is the sum of the min flux over the episode's steps.
    let (h, rows) = read_metrics(&other.join("metrics.csv"));
    let col = |k: &str| h.iter().position(|c| c == k).unwrap() - 1;
    let nc = &rows[0].1;
    assert!(nc[col("return_mean")] > 0.0, "{nc:?}");
}

#[test]
fn a_policy_commanding_vmax_gives_the_no_control_metrics() {
    // In the library, with the mean head zeroed so that the action is exactly 1.0.
    let sc = tiny();
    let cfg = PpoConfig {
        actor_hidden: vec![8],
        critic_hidden: vec![8],
        init_action_mean: 1.0,
        ..PpoConfig::default()
    };
    let mut weights = PpoLearner::new(cfg, sc.obs_dim(), sc.act_dim(), 3)
        .unwrap()
        .weights();
    let head = 2 * weights.arch.actor_hidden.len();
    weights.params[head].iter_mut().for_each(|w| *w = 0.0);
    let policy = learner::Policy::from_weights(&weights).unwrap();
    let seeds = eval::held_out_seeds(eval::HELD_OUT_SEED_BASE, 4);
    let nc = &eval::evaluate_baselines(&sc, &[Baseline::NoControl], &seeds).unwrap()[0];
    let mut ctl = eval::policy_controller(&policy, learner::ActMode::Deterministic, 0);
    let ppo = eval::evaluate_controller(&sc, "ppo", "", None, &mut ctl, &seeds).unwrap();
    for m in eval::METRICS {
        let (a, b) = (nc.mean(m), ppo.mean(m));
        assert!(
            (a - b).abs() <= 1e-12 * a.abs().max(1.0),
            "{}: {a} vs {b}",
            m.key()
        );
    }
    // And a slow constant speed does change the traffic (the comparison can see a difference).
    let slow = &eval::evaluate_baselines(&sc, &[Baseline::Constant(0.05)], &seeds).unwrap()[0];
    assert!((slow.mean(Metric::EgoSpeed) - nc.mean(Metric::EgoSpeed)).abs() > 1e-3);
}

#[test]
fn no_control_metrics_are_reproducible_from_the_seed() {
    let sc = tiny();
    let seeds = eval::held_out_seeds(eval::HELD_OUT_SEED_BASE, 5);
    let a = eval::evaluate_baselines(&sc, &[Baseline::NoControl], &seeds).unwrap();
    let b = eval::evaluate_baselines(&sc, &[Baseline::NoControl], &seeds).unwrap();
    assert_eq!(a, b);
    // Different seeds give different initial data (the seed matters).
    let c =
        eval::evaluate_baselines(&sc, &[Baseline::NoControl], &eval::held_out_seeds(1, 5)).unwrap();
    assert_ne!(a[0].episodes, c[0].episodes);

    // Through the CLI: two runs write identical no-control rows.
    let dir = tempfile::tempdir().unwrap();
    let scenario = write_tiny(dir.path());
    let ckpt = vmax_checkpoint(&dir.path().join("run"));
    let mut lines = Vec::new();
    for k in 0..2 {
        let out = dir.path().join(format!("e{k}"));
        let o = run(learner_bin()
            .args(["eval", "--stochastic", "--checkpoint"])
            .arg(&ckpt)
            .arg("--scenario")
            .arg(&scenario)
            .args(["--episodes", "2", "--out"])
            .arg(&out));
        assert!(o.status.success());
        let text = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
        lines.push(text);
    }
    assert_eq!(
        lines[0], lines[1],
        "stochastic evaluation with the same seed must repeat too"
    );
}

#[test]
fn paper_writes_a_report_whose_table_parses() {
    let dir = tempfile::tempdir().unwrap();
    let scenario = write_tiny(dir.path());
    let train = dir.path().join("train.toml");
    std::fs::write(&train, TINY_TRAIN).unwrap();
    let out = dir.path().join("report");
    let o = run(learner_bin()
        .args(["paper", "--benchmark"])
        .arg(&scenario)
        .arg("--scenarios")
        .arg(&scenario)
        .arg("--train-config")
        .arg(&train)
        .args(["--seeds", "2", "--episodes", "2", "--jobs", "2", "--out"])
        .arg(&out));
    assert!(o.status.success());
    let text = std::fs::read_to_string(out.join("table.csv")).unwrap();
    let mut lines = text.lines();
    // The paper table carries the reward form and the operator metrics.
    assert_eq!(
        lines.next(),
        Some(
            "controller,w1,w2,w3,deviation,avg_flux,min_flux,ego_speed,avg_speed,speed_std,speed_tv,throughput,travel_time,delay,vehicles_served,fuel"
        )
    );
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert!(rows.iter().all(|r| r.len() == 16), "{rows:?}");
    let nc = rows
        .iter()
        .find(|r| r[0] == "no-control")
        .expect("no-control row");
    assert_eq!(nc[1..5], ["", "", "", ""], "baselines have empty weights");
    // Travel time, delay, served and fuel of a real episode are positive.
    for k in 12..16 {
        assert!(nc[k].parse::<f64>().unwrap() > 0.0, "column {k}: {nc:?}");
    }
    let ppo: Vec<&Vec<&str>> = rows.iter().filter(|r| r[0].starts_with("ppo-")).collect();
    assert_eq!(ppo.len(), 4, "{rows:?}");
    let weights: Vec<[f64; 3]> = ppo
        .iter()
        .map(|r| {
            [
                r[1].parse().unwrap(),
                r[2].parse().unwrap(),
                r[3].parse().unwrap(),
            ]
        })
        .collect();
    assert_eq!(weights, learner_cli::paper::TABLE1_WEIGHTS);
    for r in &ppo {
        assert_eq!(
            r[4], "std",
            "the trained rows say their deviation term: {r:?}"
        );
    }
    for r in &rows {
        for v in &r[5..] {
            assert!(v.parse::<f64>().unwrap().is_finite(), "{r:?}");
        }
    }
    for f in [
        "table.md",
        "README.md",
        "evaluations.csv",
        "other_scenarios.md",
        "other_scenarios.csv",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    for f in [
        "time_space_no-control.png",
        "time_space_ppo-0.2-0.3-0.5.png",
        "learning_curves.png",
        "benchmark_stochastic_vs_deterministic_speed.png",
        "time_space_benchmark-stochastic.png",
        "time_space_benchmark-deterministic.png",
    ] {
        let bytes =
            std::fs::read(out.join("figures").join(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
        assert_eq!(&bytes[1..4], b"PNG", "{f}");
    }
    let table_md = std::fs::read_to_string(out.join("table.md")).unwrap();
    assert!(
        table_md.contains("0.2055") && table_md.contains("Relative change"),
        "{table_md}"
    );
    for col in [
        "Avg. deviation, std",
        "Throughput",
        "Travel time",
        "Delay",
        "Fuel [L]",
    ] {
        assert!(table_md.contains(col), "{col}: {table_md}");
    }
    assert!(
        table_md.contains("deviation=std"),
        "returns say their reward: {table_md}"
    );
    let readme = std::fs::read_to_string(out.join("README.md")).unwrap();
    assert!(
        readme.contains("learner") && readme.contains("Wall time"),
        "{readme}"
    );

    // The trained checkpoints evaluate with `learner eval`, and drive `learner simulate`.
    let run_dir = out.join("runs").join("w0.2-0.3-0.5-seed1");
    let e = dir.path().join("eval");
    let o = run(learner_bin()
        .args(["eval", "--episodes", "2", "--checkpoint"])
        .arg(&run_dir)
        .arg("--out")
        .arg(&e));
    assert!(
        o.status.success(),
        "eval finds the training scenario from the checkpoint"
    );
    let s = dir.path().join("sim");
    let o = run(learner_bin()
        .args(["simulate", "--scenario"])
        .arg(&scenario)
        .arg("--policy")
        .arg(format!("checkpoint:{}", run_dir.display()))
        .arg("--out")
        .arg(&s));
    assert!(o.status.success());
    assert!(s.join("time_space.png").is_file() && s.join("av.csv").is_file());
}

fn assert_fails_with(o: &Output, needles: &[&str]) {
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "expected failure, stderr: {err}");
    for n in needles {
        assert!(err.contains(n), "stderr lacks `{n}`: {err}");
    }
}

#[test]
fn clis_fail_clearly_on_bad_checkpoints_and_scenarios() {
    let dir = tempfile::tempdir().unwrap();
    let scenario = write_tiny(dir.path());
    let out = dir.path().join("out");
    let missing = dir.path().join("no-such-run");
    let o = learner_bin()
        .args(["eval", "--checkpoint"])
        .arg(&missing)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert_fails_with(&o, &["no-such-run", "no such file"]);
    assert!(
        !missing.exists(),
        "a missing checkpoint path must not be created"
    );

    let empty = dir.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    let o = learner_bin()
        .args(["eval", "--checkpoint"])
        .arg(&empty)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert_fails_with(&o, &["not a checkpoint"]);

    let ckpt = vmax_checkpoint(&dir.path().join("run"));
    let weights = ckpt.join("weights.safetensors");
    let mut bytes = std::fs::read(&weights).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0xff;
    std::fs::write(&weights, bytes).unwrap();
    let o = learner_bin()
        .args(["eval", "--checkpoint"])
        .arg(&ckpt)
        .arg("--scenario")
        .arg(&scenario)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert_fails_with(&o, &["weights.safetensors", "corrupt"]);

    let o = learner_bin()
        .args(["eval", "--checkpoint"])
        .arg(&ckpt)
        .args(["--scenario", "atlantis", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert_fails_with(&o, &["unknown scenario `atlantis`"]);

    // A policy trained for another observation size.
    let good = vmax_checkpoint(&dir.path().join("run2"));
    let o = learner_bin()
        .args(["eval", "--checkpoint"])
        .arg(&good)
        .args(["--scenario", "shockwave", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert_fails_with(&o, &["obs_dim"]);

    let o = learner_bin()
        .args(["paper", "--benchmark", "atlantis", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert_fails_with(&o, &["unknown scenario `atlantis`"]);
    let o = learner_bin()
        .args(["paper", "--scenarios", "bottleneck,atlantis", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert_fails_with(&o, &["unknown scenario `atlantis`"]);
    assert!(
        !out.join("runs").exists(),
        "nothing is trained before the inputs are checked"
    );

    let o = learner_bin()
        .args(["simulate", "--scenario"])
        .arg(&scenario)
        .arg("--policy")
        .arg(format!("checkpoint:{}", missing.display()))
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert_fails_with(&o, &["no such file"]);
    let o = learner_bin()
        .args(["simulate", "--policy", "fast", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert_fails_with(&o, &["--policy fast"]);
}
