//! The event files written by `RunLog` load in the `tensorboard` Python package, both through its
//! raw event-file loader (which checks every masked CRC32C and drops the rest of a file at the
//! first bad one) and through `EventAccumulator` (what `tensorboard --logdir` uses).
//!
//! Needs `python3` with `pip install tensorboard` (.ci/run installs it); fails with a clear message
//! otherwise.

use std::process::Command;

use dashboard::runlog::update_tag;
use dashboard::tensorboard::{FILE_VERSION, read_events};
use dashboard::{EvalRow, RunLog, UpdateRow};
use serde_json::Value;

const SCRIPT: &str = r#"
import json, sys, warnings
warnings.filterwarnings("ignore")
from tensorboard.backend.event_processing import event_accumulator, event_file_loader

path, logdir = sys.argv[1], sys.argv[2]
raw = list(event_file_loader.LegacyEventFileLoader(path).Load())
first = raw[0].file_version if raw else None
acc = event_accumulator.EventAccumulator(logdir, size_guidance={event_accumulator.SCALARS: 0})
acc.Reload()
tags = sorted(acc.Tags()["scalars"])
scalars = {t: [[s.step, s.value] for s in acc.Scalars(t)] for t in tags}
print(json.dumps({"events": len(raw), "file_version": first, "tags": tags, "scalars": scalars}))
"#;

fn python() -> String {
    std::env::var("WAVEBREAK_PYTHON").unwrap_or_else(|_| "python3".to_owned())
}

fn require_tensorboard(py: &str) {
    let probe = Command::new(py)
        .args(["-c", "import tensorboard; print(tensorboard.__version__)"])
        .output();
    match probe {
        Ok(o) if o.status.success() => {}
        Ok(o) => panic!(
            "the Python package `tensorboard` is missing for {py}: run `pip install tensorboard` \
             (.ci/run does).\n{}",
            String::from_utf8_lossy(&o.stderr)
        ),
        Err(e) => panic!("cannot run {py} ({e}); install Python 3 and `pip install tensorboard`"),
    }
}

fn row(v: u64) -> UpdateRow {
    UpdateRow {
        version: v,
        env_steps: v * 4096,
        wall_seconds: v as f64 * 1.5,
        mean_return: -30.0 + 2.5 * v as f64,
        min_flux: 0.125,
        avg_speed: 0.5 + 0.0625 * v as f64,
        speed_tv: 1.0 / v as f64,
        policy_loss: -0.015,
        value_loss: 2.0 / v as f64,
        entropy: 1.25,
        approx_kl: 0.0078125,
        clip_frac: 0.25,
        explained_variance: 0.5,
        grad_norm: 0.75,
        learning_rate: 3e-4,
        env_steps_per_sec: 12_345.0,
        mean_lag: 0.5,
    }
}

#[test]
fn event_file_loads_in_python_tensorboard() {
    let py = python();
    require_tensorboard(&py);

    let dir = tempfile::tempdir().unwrap();
    let run_dir = dir.path().join("runs").join("tb-test");
    let mut log = RunLog::create(&run_dir, "tb-test").unwrap();
    let n = 5u64;
    for v in 1..=n {
        log.append(&row(v)).unwrap();
    }
    log.append_eval(&EvalRow {
        version: n,
        env_steps: n * 4096,
        episodes: 2,
        mean_return: -4.5,
        min_flux: 0.1,
        avg_speed: 0.6,
        speed_tv: 0.2,
    })
    .unwrap();
    let events_path = log.events_path().to_owned();
    let name = events_path.file_name().unwrap().to_str().unwrap();
    assert!(name.starts_with("events.out.tfevents."), "{name}");

    // Our own reader first: every CRC checks and every scalar is there.
    let ours = read_events(&events_path).unwrap();
    assert_eq!(ours.len() as u64, 1 + n + 1);
    assert_eq!(ours[0].file_version.as_deref(), Some(FILE_VERSION));

    let out = Command::new(&py)
        .arg("-c")
        .arg(SCRIPT)
        .arg(&events_path)
        .arg(&run_dir)
        .output()
        .expect("run python3");
    assert!(
        out.status.success(),
        "python tensorboard failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    let j: Value = serde_json::from_str(stdout.lines().last().unwrap_or(""))
        .unwrap_or_else(|e| panic!("python printed no JSON ({e}):\n{stdout}"));

    // All records survived tensorboard's CRC checks.
    assert_eq!(j["events"], 1 + n + 1, "{j}");
    assert_eq!(j["file_version"], FILE_VERSION);

    let tags: Vec<&str> = j["tags"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t.as_str().unwrap())
        .collect();
    for field in &UpdateRow::FIELDS[2..] {
        assert!(
            tags.contains(&update_tag(field).as_str()),
            "{field}: {tags:?}"
        );
    }
    assert!(tags.contains(&"throughput/version"), "{tags:?}");
    assert!(tags.contains(&"eval/mean_return"), "{tags:?}");

    let curve = j["scalars"]["episode/mean_return"].as_array().unwrap();
    assert_eq!(curve.len() as u64, n);
    for (i, point) in curve.iter().enumerate() {
        let r = row(i as u64 + 1);
        assert_eq!(point[0].as_u64(), Some(r.env_steps));
        assert_eq!(point[1].as_f64(), Some(r.mean_return as f32 as f64));
    }
    let kl = &j["scalars"]["ppo/approx_kl"][0][1];
    assert_eq!(kl.as_f64(), Some(0.0078125));
    assert_eq!(j["scalars"]["eval/mean_return"][0][1].as_f64(), Some(-4.5));
}
