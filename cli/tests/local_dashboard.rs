//! `learner train --local` with its dashboard and run log, and resumed runs' chart history:
//!
//! - an in-process run serves `/api/status` (mode `local`, the `in-process` worker row, a rising
//!   policy version, PPO diagnostics, the learning curve's episode metrics, an evaluation's
//!   time-space diagram during training) and `/metrics`, writes metrics.csv (one row per update,
//!   episode metrics consistent with the episodes' physics and reward), a TensorBoard event file
//!   and the resolved config.toml, and logs one readable progress line per update on stderr;
//! - a resumed run, `--local` or distributed, shows the first run's rows on `/api/status` (what the
//!   page's charts draw) from start-up and appends to the same metrics.csv, with a new event file.

use std::path::{Path, PathBuf};

use std::time::{Duration, Instant};

/// 2048 env steps per update, about 50 ms each at opt-level 2.
const LOCAL: &str = "n_envs = 8\nrollout_steps = 256\neval_episodes = 1\n[ppo]\nn_minibatches = 4\nupdate_epochs = 4\n";
const STEPS_PER_UPDATE: u64 = 8 * 256;

/// The tiny distributed run of dashboard_live.rs.
const TINY: &str = "n_envs = 2\nrollout_steps = 16\neval_episodes = 1\n[ppo]\nn_minibatches = 2\nupdate_epochs = 1\nactor_hidden = [16]\ncritic_hidden = [16]\n[distributed]\nheartbeat_secs = 1\n";

mod common;
use common::LearnerRun as Run;

/// Starts `learner train --config <config> --run-dir <run> <extra>` with `RUST_LOG=info`; logs
/// go to `<logs>.stdout` / `<logs>.stderr`.
fn start(config: &Path, run: &Path, logs: &Path, extra: &[&str]) -> Run {
    let _ = std::fs::remove_file(run.join("dashboard.addr"));
    let mut args: Vec<&std::ffi::OsStr> = vec![
        "--config".as_ref(),
        config.as_os_str(),
        "--run-dir".as_ref(),
        run.as_os_str(),
    ];
    args.extend(extra.iter().map(std::ffi::OsStr::new));
    Run::train(&args, &[("RUST_LOG", "info")], logs)
}

use dashboard::testing::http_get;

/// metrics.csv as (version, env_steps, approx_kl) per row, after checking the header.
fn csv_rows(run: &Path) -> Vec<(u64, u64, f64)> {
    let csv = std::fs::read_to_string(run.join("metrics.csv")).expect("metrics.csv");
    let mut lines = csv.lines();
    assert_eq!(
        lines.next().unwrap(),
        dashboard::UpdateRow::FIELDS.join(",")
    );
    let kl = dashboard::UpdateRow::FIELDS
        .iter()
        .position(|f| *f == "approx_kl")
        .unwrap();
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            assert_eq!(f.len(), dashboard::UpdateRow::FIELDS.len(), "{l}");
            (
                f[0].parse().unwrap(),
                f[1].parse().unwrap(),
                f[kl].parse().unwrap(),
            )
        })
        .collect()
}

/// The run directory's TensorBoard event files, oldest name first.
fn event_files(run: &Path) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(run)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| {
            p.file_name()
                .unwrap()
                .to_string_lossy()
                .starts_with("events.out.tfevents.")
        })
        .collect();
    files.sort();
    files
}

/// `(step, value)` of every `tag` scalar in an event file.
fn scalars(file: &Path, tag: &str) -> Vec<(i64, f32)> {
    dashboard::tensorboard::read_events(file)
        .expect("event file reads back")
        .iter()
        .flat_map(|e| {
            e.scalars
                .iter()
                .filter(|s| s.tag == tag)
                .map(move |s| (e.step, s.value))
        })
        .collect()
}

/// Checks one update's episode metrics against what shockwave's episodes can say: min flux in
/// (0, f_max], average speed in (0, V_max], speed TV >= 0, and the mean return consistent with
/// the reward, `return = sum over 40 steps of w1 min_flux + w2 ego_speed - w3 dev` with the AVs'
/// speed in [0, V_max] and dev the scenario's deviation term, the speed std across vehicles
/// (`std`: given where the row has it; metrics.csv rows do not, and then only 0 <= std <= V_max / 2
/// is known).
fn assert_plausible_episode_metrics(
    what: &str,
    ret: f64,
    min_flux: f64,
    avg: f64,
    tv: f64,
    std: Option<f64>,
) {
    let sc = sim::Scenario::load("shockwave").unwrap();
    assert_eq!(sc.reward().deviation, sim::Deviation::Std);
    let (v_max, f_max) = (sc.v_max(), 0.25 * sc.v_max() * sc.rho_max());
    let [w1, w2, w3] = sc.reward_weights();
    let steps = f64::from(sc.episode_steps());
    assert!(
        min_flux > 0.0 && min_flux <= f_max,
        "{what}: min_flux {min_flux}"
    );
    assert!(avg > 0.0 && avg <= v_max, "{what}: avg_speed {avg}");
    assert!(tv >= 0.0 && tv.is_finite(), "{what}: speed_tv {tv}");
    let (dev_lo, dev_hi) = match std {
        Some(s) => {
            assert!((0.0..=0.5 * v_max).contains(&s), "{what}: speed_std {s}");
            (s, s)
        }
        None => (0.0, 0.5 * v_max),
    };
    let lo = steps * (w1 * min_flux - w3 * dev_hi);
    let hi = steps * (w1 * min_flux + w2 * v_max - w3 * dev_lo);
    assert!(
        ret >= lo - 1e-9 && ret <= hi + 1e-9,
        "{what}: mean_return {ret} outside [{lo}, {hi}] (min_flux {min_flux}, speed_tv {tv})"
    );
}

/// `(version, env_steps, approx_kl)` of the status's update rows.
fn status_rows(s: &serde_json::Value) -> Vec<(u64, u64, Option<f64>)> {
    s["updates"]
        .as_array()
        .expect("updates")
        .iter()
        .map(|u| {
            (
                u["version"].as_u64().unwrap(),
                u["env_steps"].as_u64().unwrap(),
                u["approx_kl"].as_f64(),
            )
        })
        .collect()
}

#[test]
fn local_training_serves_the_dashboard_and_writes_the_run_directory() {
    let t0 = Instant::now();
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("local.toml");
    std::fs::write(&config, LOCAL).unwrap();
    let run_dir = dir.path().join("run");
    let updates = 40u64;
    let budget = (updates * STEPS_PER_UPDATE).to_string();
    let mut run = start(
        &config,
        &run_dir,
        &dir.path().join("learner"),
        &[
            "--local",
            "--dashboard",
            "127.0.0.1:0",
            "--no-eval",
            "--total-env-steps",
            &budget,
        ],
    );
    run.wait_dashboard(&run_dir);

    // Follow the page's data while the run lasts.
    let mut versions: Vec<u64> = Vec::new();
    let mut with_update = None;
    let mut with_eval = None;
    let mut eval_png = None;
    let mut metrics_ok = false;
    while run.exited().is_none() {
        if let Some(s) = run.status("?max_updates=20") {
            let v = s["policy_version"].as_u64().unwrap();
            if versions.last() != Some(&v) {
                versions.push(v);
            }
            if with_eval.is_none() && s["has_eval_png"] == true {
                eval_png = http_get(run.dashboard.unwrap(), "/eval.png");
                with_eval = Some(s.clone());
            }
            if v >= 1 && with_update.is_none() {
                with_update = Some(s);
            }
            if v >= 1
                && !metrics_ok
                && let Some((200, text)) = http_get(run.dashboard.unwrap(), "/metrics")
            {
                let fams = dashboard::testing::parse_prometheus(&text);
                for f in ["wavebreak_policy_version", "wavebreak_approx_kl"] {
                    assert!(
                        fams.get(f).is_some_and(|f| !f.samples.is_empty()),
                        "{f} missing:\n{text}"
                    );
                }
                metrics_ok = true;
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    run.wait_success(Duration::from_secs(5));
    assert!(
        versions.windows(2).all(|w| w[0] < w[1]),
        "the version never goes back: {versions:?}"
    );
    assert!(
        versions.iter().filter(|&&v| v > 0).count() >= 2,
        "saw the policy version rise while training: {versions:?}"
    );
    assert!(metrics_ok, "/metrics was read during training");
    let s = with_update.expect("a status after the first update");
    assert_eq!(s["mode"], "local", "{s}");
    assert_eq!(s["run_name"], "run", "{s}");
    assert_eq!(
        s["target_env_steps"].as_u64(),
        Some(updates * STEPS_PER_UPDATE)
    );
    assert!(s["env_steps"].as_u64().unwrap() >= STEPS_PER_UPDATE, "{s}");
    assert!(s["env_steps_per_sec"].as_f64().unwrap() > 0.0, "{s}");
    let workers = s["workers"].as_array().unwrap();
    assert_eq!(workers.len(), 1, "{s}");
    assert_eq!(workers[0]["name"], "in-process", "{s}");
    assert_eq!(workers[0]["envs"], 8, "{s}");
    assert_eq!(workers[0]["state"], "active", "{s}");
    let u = s["updates"].as_array().unwrap().last().unwrap();
    for key in [
        "approx_kl",
        "clip_frac",
        "entropy",
        "explained_variance",
        "policy_loss",
        "value_loss",
        "grad_norm",
        "learning_rate",
        "env_steps_per_sec",
        "mean_lag",
        // The learning curve: every 256-step batch finishes 40-step episodes.
        "mean_return",
        "min_flux",
        "avg_speed",
        "speed_tv",
    ] {
        assert!(u[key].is_number(), "{key}: {u}");
    }
    let f = |k: &str| u[k].as_f64().unwrap();
    assert_plausible_episode_metrics(
        "/api/status",
        f("mean_return"),
        f("min_flux"),
        f("avg_speed"),
        f("speed_tv"),
        Some(f("speed_std")),
    );

    // An evaluation during training (--no-eval skips only the final one): the newest policy's
    // time-space diagram on the page, its episode in eval/ and its scalars in TensorBoard.
    let e = with_eval.expect("an evaluation on /api/status while training");
    let ev = &e["latest_eval"];
    assert!(ev["version"].as_u64().is_some_and(|v| v >= 1), "{e}");
    assert_eq!(ev["episodes"], 1, "{e}");
    assert_plausible_episode_metrics(
        "latest_eval",
        ev["mean_return"].as_f64().unwrap(),
        ev["min_flux"].as_f64().unwrap(),
        ev["avg_speed"].as_f64().unwrap(),
        ev["speed_tv"].as_f64().unwrap(),
        ev["speed_std"].as_f64(),
    );
    let (code, png) = eval_png.expect("/eval.png answers");
    assert_eq!(code, 200);
    assert!(png.len() > 1000, "{} bytes", png.len());
    let png = std::fs::read(run_dir.join("eval/time_space.png")).expect("eval/time_space.png");
    assert!(png.starts_with(b"\x89PNG\r\n\x1a\n"));

    // metrics.csv: one row per update, versions 1..=N at 2048 env steps each.
    let rows = csv_rows(&run_dir);
    assert_eq!(rows.len() as u64, updates, "{:?}", run.stdout());
    for (i, (v, steps, _)) in rows.iter().enumerate() {
        assert_eq!(*v, i as u64 + 1);
        assert_eq!(*steps, (i as u64 + 1) * STEPS_PER_UPDATE);
    }
    // Every row has the learning curve's episode metrics (this update's finished episodes), and
    // the page's rows are metrics.csv's.
    let history = dashboard::read_metrics(&run_dir).unwrap();
    assert_eq!(history.skipped_lines, 0);
    for r in &history.rows {
        assert_plausible_episode_metrics(
            &format!("metrics.csv v{}", r.version),
            r.mean_return,
            r.min_flux,
            r.avg_speed,
            r.speed_tv,
            None,
        );
    }
    let csv_row = history
        .rows
        .iter()
        .find(|r| r.version == u["version"].as_u64().unwrap())
        .unwrap();
    for (key, csv) in [
        ("mean_return", csv_row.mean_return),
        ("min_flux", csv_row.min_flux),
        ("avg_speed", csv_row.avg_speed),
        ("speed_tv", csv_row.speed_tv),
    ] {
        assert!(
            (f(key) - csv).abs() <= 1e-9 * csv.abs().max(1.0),
            "{key}: {u} vs {csv_row:?}"
        );
    }

    // TensorBoard: one event file, one ppo/approx_kl per update at step = env_steps, the same
    // values as metrics.csv; the evaluation's eval/mean_return.
    let files = event_files(&run_dir);
    assert_eq!(files.len(), 1, "{files:?}");
    let kl = scalars(&files[0], "ppo/approx_kl");
    assert_eq!(kl.len(), rows.len());
    for ((step, value), (_, steps, csv_kl)) in kl.iter().zip(&rows) {
        assert_eq!(*step as u64, *steps);
        assert_eq!(*value, *csv_kl as f32);
    }
    assert!(
        !scalars(&files[0], "eval/mean_return").is_empty(),
        "the evaluation during training is in TensorBoard"
    );

    // The resolved run: the config file with the flags applied.
    let text = std::fs::read_to_string(run_dir.join("config.toml")).expect("config.toml");
    let resolved = run::config::RunConfig::from_toml_str(&text, "config.toml").unwrap();
    assert_eq!(resolved.train.total_env_steps, updates * STEPS_PER_UPDATE);
    assert_eq!(
        (resolved.train.n_envs, resolved.train.rollout_steps),
        (8, 256)
    );
    assert_eq!(resolved.train.ppo.update_epochs, 4);

    // One readable progress line per update on stderr (text, no colours in a file, no fields).
    let stderr = run.stderr();
    let progress: Vec<&str> = stderr
        .lines()
        .filter(|l| l.contains(" INFO update "))
        .collect();
    assert_eq!(progress.len() as u64, updates, "{stderr}");
    let last = progress.last().unwrap();
    assert!(
        last.contains(&format!(
            "update {updates:>4}  env steps {:>9}  return ",
            updates * STEPS_PER_UPDATE
        )),
        "{last}"
    );
    assert!(
        last.contains("min flux 0.") && last.contains(" steps/s"),
        "{last}"
    );
    assert!(
        !last.contains("version=") && !stderr.contains('\x1b'),
        "{stderr}"
    );
    assert!(
        !run.stdout().lines().any(|l| l.starts_with("update ")),
        "progress is not printed twice"
    );
    eprintln!("took {:?}", t0.elapsed());
}

#[test]
fn a_resumed_local_run_starts_with_the_first_runs_history() {
    let t0 = Instant::now();
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("local.toml");
    std::fs::write(&config, LOCAL).unwrap();
    let run_dir = dir.path().join("run");

    // First run: 5 updates, no dashboard (the run log is written all the same).
    let first = 5u64;
    let mut run = start(
        &config,
        &run_dir,
        &dir.path().join("first"),
        &[
            "--local",
            "--no-dashboard",
            "--no-eval",
            "--total-env-steps",
            &(first * STEPS_PER_UPDATE).to_string(),
        ],
    );
    run.wait_success(Duration::from_secs(30));
    assert!(!run_dir.join("dashboard.addr").exists());
    let before = csv_rows(&run_dir);
    assert_eq!(before.len() as u64, first);
    assert_eq!(event_files(&run_dir).len(), 1);

    // Resumed: the charts' data holds the first run's rows before this run's first update.
    let total = first + 40;
    let mut run = start(
        &config,
        &run_dir,
        &dir.path().join("second"),
        &[
            "--local",
            "--resume",
            "--dashboard",
            "127.0.0.1:0",
            "--no-eval",
            "--total-env-steps",
            &(total * STEPS_PER_UPDATE).to_string(),
        ],
    );
    run.wait_dashboard(&run_dir);
    let mut early = None;
    let mut later = None;
    while run.exited().is_none() {
        if let Some(s) = run.status("") {
            let v = s["policy_version"].as_u64().unwrap();
            if early.is_none() {
                early = Some(s);
            } else if v > first + 1 {
                later = Some(s);
                break;
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let early = early.expect("a status while the resumed run trained");
    let rows = status_rows(&early);
    assert!(
        rows.len() as u64 >= first,
        "history restored at start-up: {rows:?}"
    );
    for ((v, steps, kl), (cv, csteps, ckl)) in rows.iter().zip(&before) {
        assert_eq!((v, steps), (cv, csteps));
        assert_eq!(kl.map(|k| k as f32), Some(*ckl as f32));
    }
    let later = later.expect("a status after the resumed run's first updates");
    let rows = status_rows(&later);
    let versions: Vec<u64> = rows.iter().map(|r| r.0).collect();
    assert_eq!(
        versions,
        (1..=versions.len() as u64).collect::<Vec<_>>(),
        "one curve: the first run's rows, then this run's"
    );
    run.wait_success(Duration::from_secs(30));

    // The same metrics.csv, appended to; a second event file holding this run's updates.
    let after = csv_rows(&run_dir);
    assert_eq!(after.len() as u64, total);
    assert_eq!(&after[..before.len()], &before[..]);
    assert!(
        after
            .iter()
            .enumerate()
            .all(|(i, r)| r.0 == i as u64 + 1 && r.1 == (i as u64 + 1) * STEPS_PER_UPDATE),
        "{after:?}"
    );
    let files = event_files(&run_dir);
    assert_eq!(files.len(), 2, "{files:?}");
    let second: Vec<i64> = files
        .iter()
        .map(|f| scalars(f, "ppo/approx_kl"))
        .find(|kl| kl.len() as u64 == total - first)
        .expect("the resumed run's event file")
        .iter()
        .map(|(step, _)| *step)
        .collect();
    assert_eq!(second[0] as u64, (first + 1) * STEPS_PER_UPDATE);
    eprintln!("took {:?}", t0.elapsed());
}

#[test]
fn a_resumed_distributed_run_starts_with_the_first_runs_history() {
    let t0 = Instant::now();
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("tiny.toml");
    std::fs::write(&config, TINY).unwrap();
    let run_dir = dir.path().join("run");
    let common = [
        "--listen",
        "127.0.0.1:0",
        "--local-workers",
        "1",
        "--no-eval",
    ];

    let mut run = start(
        &config,
        &run_dir,
        &dir.path().join("first"),
        &[&common[..], &["--no-dashboard", "--max-updates", "3"]].concat(),
    );
    run.wait_success(Duration::from_secs(60));
    let before = csv_rows(&run_dir);
    assert_eq!(before.len(), 3);

    let mut run = start(
        &config,
        &run_dir,
        &dir.path().join("second"),
        &[
            &common[..],
            &[
                "--resume",
                "--dashboard",
                "127.0.0.1:0",
                "--max-updates",
                "1000000",
            ],
        ]
        .concat(),
    );
    run.wait_dashboard(&run_dir);
    let deadline = Instant::now() + Duration::from_secs(30);
    let (early, later) = {
        let mut early: Option<serde_json::Value> = None;
        loop {
            assert!(Instant::now() < deadline, "no update after the resume");
            assert!(run.exited().is_none(), "{}", run.stderr());
            if let Some(s) = run.status("") {
                let v = s["policy_version"].as_u64().unwrap();
                match early.take() {
                    None => early = Some(s),
                    Some(e) if v >= 5 && status_rows(&s).last().is_some_and(|r| r.0 >= 5) => {
                        break (e, s);
                    }
                    Some(e) => early = Some(e),
                }
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    };
    let rows = status_rows(&early);
    assert!(rows.len() >= 3, "history restored at start-up: {early}");
    for ((v, steps, kl), (cv, csteps, ckl)) in rows.iter().zip(&before) {
        assert_eq!((v, steps), (cv, csteps));
        assert_eq!(kl.map(|k| k as f32), Some(*ckl as f32));
    }
    let versions: Vec<u64> = status_rows(&later).iter().map(|r| r.0).collect();
    assert_eq!(
        versions,
        (1..=versions.len() as u64).collect::<Vec<_>>(),
        "one curve: the first run's rows, then this run's"
    );
    run.terminate();
    run.wait_success(Duration::from_secs(30));
    let after = csv_rows(&run_dir);
    assert_eq!(&after[..3], &before[..], "metrics.csv appended to");
    assert!(after.len() >= 5);
    assert_eq!(event_files(&run_dir).len(), 2);
    eprintln!("took {:?}", t0.elapsed());
}

#[test]
fn a_fresh_run_in_an_old_run_directory_sets_the_old_record_aside() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("tiny.toml");
    std::fs::write(&config, TINY).unwrap();
    let run_dir = dir.path().join("run");
    let args = |updates: &'static str| {
        vec![
            "--listen",
            "127.0.0.1:0",
            "--local-workers",
            "1",
            "--no-eval",
            "--no-dashboard",
            "--max-updates",
            updates,
        ]
    };
    let mut run = start(&config, &run_dir, &dir.path().join("first"), &args("3"));
    run.wait_success(Duration::from_secs(60));
    assert_eq!(csv_rows(&run_dir).len(), 3);
    let first_events = event_files(&run_dir);
    assert_eq!(first_events.len(), 1);

    // No --resume: a new run from version 0, whose record must not be appended to the old one.
    let mut run = start(&config, &run_dir, &dir.path().join("second"), &args("2"));
    run.wait_success(Duration::from_secs(60));
    let rows = csv_rows(&run_dir);
    assert_eq!(
        rows.iter().map(|r| r.0).collect::<Vec<_>>(),
        vec![1, 2],
        "metrics.csv holds only the new run"
    );
    let previous = run_dir.join("previous");
    assert_eq!(
        csv_rows(&previous).len(),
        3,
        "the old rows are in previous/"
    );
    assert_eq!(event_files(&previous).len(), 1);
    assert_eq!(
        event_files(&run_dir).len(),
        1,
        "one event file of the new run"
    );
    assert!(previous.join("checkpoints").is_dir());
}
