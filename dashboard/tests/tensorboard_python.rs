//! The event files written by `RunLog` load in the `tensorboard` Python package, both through its
//! raw event-file loader (which checks every masked CRC32C and drops the rest of a file at the
//! first bad one) and through `EventAccumulator`; and a parent `runs/` directory of runs loads
//! through `EventMultiplexer.AddRunsFromDirectory`, as `tensorboard --logdir runs` does, with a
//! resumed run's two event files merged and non-finite values left out.
//!
//! Needs `python3` with `pip install tensorboard` (`cargo xtask test` installs it); fails with a clear message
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

/// `tensorboard --logdir runs`: every directory below `runs` holding event files is a run,
/// named by its path relative to `runs`. Prints {run: {tag: [[step, value], ...]}}.
const MULTIPLEXER: &str = r#"
import json, sys, warnings
warnings.filterwarnings("ignore")
from tensorboard.backend.event_processing import event_accumulator, event_multiplexer

mux = event_multiplexer.EventMultiplexer(size_guidance={event_accumulator.SCALARS: 0})
mux.AddRunsFromDirectory(sys.argv[1])
mux.Reload()
out = {}
for run, tags in sorted(mux.Runs().items()):
    out[run] = {t: [[e.step, e.value] for e in mux.Scalars(run, t)] for t in sorted(tags["scalars"])}
# allow_nan=False: a NaN that reached TensorBoard fails here, loudly.
print(json.dumps(out, allow_nan=False))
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
             (`cargo xtask test` does).\n{}",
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
        speed_std: 0.125,
        travel_time: 1.25 + v as f64,
        delay: 0.75,
        fuel: 5.5,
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
        speed_std: 0.125,
        throughput: 0.25,
        travel_time: 1.5,
        delay: 0.75,
        fuel: 6.5,
    })
    .unwrap();
    let events_path = log.events_path().to_owned();
    let name = events_path.file_name().unwrap().to_str().unwrap();
    assert!(name.starts_with("events.out.tfevents."), "{name}");

    // Our own reader first: every CRC checks and every scalar is there.
    let ours = read_events(&events_path).unwrap();
    assert_eq!(ours.len() as u64, 1 + n + 1);
    assert_eq!(ours[0].file_version.as_deref(), Some(FILE_VERSION));

    let j = run_python(&py, SCRIPT, &[events_path.as_os_str(), run_dir.as_os_str()]);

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
    // The operator metrics: per update under episode/, per evaluation under eval/.
    for (field, _) in row(1).operator_scalars() {
        assert!(
            tags.contains(&update_tag(field).as_str()),
            "{field}: {tags:?}"
        );
    }
    for tag in [
        "eval/travel_time",
        "eval/delay",
        "eval/fuel",
        "eval/speed_std",
    ] {
        assert!(tags.contains(&tag), "{tag}: {tags:?}");
    }
    assert_eq!(
        j["scalars"]["episode/travel_time"][0][1].as_f64(),
        Some(2.25)
    );
    assert_eq!(j["scalars"]["eval/fuel"][0][1].as_f64(), Some(6.5));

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

#[test]
fn a_runs_directory_loads_like_tensorboard_logdir_runs() {
    let py = python();
    require_tensorboard(&py);

    let dir = tempfile::tempdir().unwrap();
    let runs = dir.path().join("runs");
    // run-a: three updates, the second without finished episodes (NaN episode metrics) and an
    // infinite gradient norm; then resumed: a second event file in the same directory.
    let a = runs.join("run-a");
    {
        let mut log = RunLog::create(&a, "run-a").unwrap();
        for v in 1..=3 {
            let mut r = row(v);
            if v == 2 {
                r.mean_return = f64::NAN;
                r.min_flux = f64::NAN;
                r.grad_norm = f64::INFINITY;
            }
            log.append(&r).unwrap();
        }
    }
    {
        let mut log = RunLog::create(&a, "run-a").unwrap();
        log.append(&row(4)).unwrap();
    }
    // run-b, one level deeper (TensorBoard finds runs recursively).
    {
        let mut log = RunLog::create(&runs.join("sweep").join("run-b"), "run-b").unwrap();
        for v in 1..=2 {
            log.append(&row(v)).unwrap();
        }
    }
    let files_a = std::fs::read_dir(&a)
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .file_name()
                .to_string_lossy()
                .starts_with("events.out.tfevents.")
        })
        .count();
    assert_eq!(files_a, 2, "a resumed run has two event files");

    let j = run_python(&py, MULTIPLEXER, &[runs.as_os_str()]);

    let run_names: Vec<&str> = j.as_object().unwrap().keys().map(|k| k.as_str()).collect();
    assert_eq!(run_names, ["run-a", "sweep/run-b"], "{j}");

    let points = |run: &str, tag: &str| -> Vec<(u64, f64)> {
        j[run][tag]
            .as_array()
            .unwrap_or_else(|| panic!("{run} has no {tag}: {}", j[run]))
            .iter()
            .map(|p| (p[0].as_u64().unwrap(), p[1].as_f64().unwrap()))
            .collect()
    };
    let steps = |v: &[u64]| -> Vec<u64> { v.iter().map(|&v| row(v).env_steps).collect() };
    let at = |p: Vec<(u64, f64)>| -> Vec<u64> { p.into_iter().map(|(s, _)| s).collect() };

    // Both event files of run-a, in order; the NaN and infinite values are simply absent.
    assert_eq!(at(points("run-a", "ppo/approx_kl")), steps(&[1, 2, 3, 4]));
    assert_eq!(
        at(points("run-a", "throughput/version")),
        steps(&[1, 2, 3, 4])
    );
    assert_eq!(
        at(points("run-a", "episode/mean_return")),
        steps(&[1, 3, 4])
    );
    assert_eq!(at(points("run-a", "episode/min_flux")), steps(&[1, 3, 4]));
    assert_eq!(at(points("run-a", "ppo/grad_norm")), steps(&[1, 3, 4]));
    let returns = points("run-a", "episode/mean_return");
    for (p, v) in returns.iter().zip([1, 3, 4]) {
        assert_eq!(p.1, row(v).mean_return as f32 as f64);
    }
    assert_eq!(
        points("run-a", "throughput/version")
            .iter()
            .map(|p| p.1)
            .collect::<Vec<_>>(),
        [1.0, 2.0, 3.0, 4.0]
    );

    assert_eq!(
        at(points("sweep/run-b", "episode/mean_return")),
        steps(&[1, 2])
    );
    for field in &UpdateRow::FIELDS[2..] {
        assert_eq!(
            points("sweep/run-b", &update_tag(field)).len(),
            2,
            "run-b: {field}"
        );
    }
}

/// Runs `python -c script args...` and parses the JSON object it prints on its last line.
fn run_python(py: &str, script: &str, args: &[&std::ffi::OsStr]) -> Value {
    let out = Command::new(py)
        .arg("-c")
        .arg(script)
        .args(args)
        .output()
        .expect("run python3");
    assert!(
        out.status.success(),
        "python tensorboard failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    serde_json::from_str(stdout.lines().last().unwrap_or(""))
        .unwrap_or_else(|e| panic!("python printed no JSON ({e}):\n{stdout}"))
}
