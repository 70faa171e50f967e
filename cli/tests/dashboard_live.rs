//! A real `learner train` with its dashboard: `/api/status` follows the training (policy version
//! rising, env steps, the workers table), `/metrics` parses as Prometheus text, the run
//! directory gets metrics.csv rows and a TensorBoard event file that `dashboard::tensorboard`
//! reads; the page renders the real training in headless Chromium (screenshot kept under
//! `target/test-artifacts/`), learning curve included, distributed and `--local`; and
//! `--log-format json` writes one JSON object per stderr line, a progress event per update among
//! them, which `RUST_LOG` filters by its target.

use dashboard::testing::{
    HEADLESS_CHROMIUM_FLAGS, artifact_dir, chromium, element, parse_prometheus, text_of,
};
use std::io::Read as _;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn learner() -> Command {
    Command::new(env!("CARGO_BIN_EXE_learner"))
}

const TINY: &str = "n_envs = 2\nrollout_steps = 16\neval_episodes = 1\n[ppo]\nn_minibatches = 2\nupdate_epochs = 1\nactor_hidden = [16]\ncritic_hidden = [16]\n[distributed]\nheartbeat_secs = 1\n";

/// For `--local`: 40-step batches, so every update finishes shockwave's 40-step episodes.
const LOCAL_TINY: &str = "n_envs = 4\nrollout_steps = 40\neval_episodes = 1\n[ppo]\nn_minibatches = 2\nupdate_epochs = 1\nactor_hidden = [16]\ncritic_hidden = [16]\n";

/// Target of the per-update progress events.
const PROGRESS: &str = "wavebreak::progress";

/// The learning curve's charts (episode metrics), by DOM id.
const CURVE_CHARTS: [&str; 4] = [
    "chart-return",
    "chart-min-flux",
    "chart-avg-speed",
    "chart-speed-tv",
];

mod common;
use common::LearnerRun;

/// A `learner train` child with its run directory, killed when dropped.
struct Run {
    process: LearnerRun,
    dir: PathBuf,
}

impl std::ops::Deref for Run {
    type Target = LearnerRun;
    fn deref(&self) -> &LearnerRun {
        &self.process
    }
}

impl std::ops::DerefMut for Run {
    fn deref_mut(&mut self) -> &mut LearnerRun {
        &mut self.process
    }
}

impl Run {
    /// The distributed path: the service with one in-process worker, on TINY.
    fn start(dir: &Path, extra: &[&str]) -> Run {
        let args = [
            &["--listen", "127.0.0.1:0", "--local-workers", "1"][..],
            extra,
        ]
        .concat();
        Run::spawn(dir, TINY, &args)
    }

    /// `learner train --dashboard 127.0.0.1:0 --config <config> --run-dir <dir>/run <extra>`
    /// (logs in `<dir>/learner.stdout` and `.stderr`); returns once the dashboard is up.
    fn spawn(dir: &Path, config_text: &str, extra: &[&str]) -> Run {
        let config = dir.join("tiny.toml");
        std::fs::write(&config, config_text).unwrap();
        let run = dir.join("run");
        let mut args: Vec<&std::ffi::OsStr> = vec![
            "--dashboard".as_ref(),
            "127.0.0.1:0".as_ref(),
            "--config".as_ref(),
            config.as_os_str(),
            "--run-dir".as_ref(),
            run.as_os_str(),
        ];
        args.extend(extra.iter().map(std::ffi::OsStr::new));
        let mut process = LearnerRun::train(&args, &[], &dir.join("learner"));
        process.wait_dashboard(&run);
        Run { process, dir: run }
    }
}

#[test]
fn real_training_feeds_the_dashboard_and_the_run_directory() {
    let t0 = Instant::now();
    let dir = tempfile::tempdir().unwrap();
    let mut run = Run::start(dir.path(), &["--max-updates", "1000000", "--no-eval"]);

    let first = run.wait_status("policy version 2 and a worker", |s| {
        s["policy_version"].as_u64().unwrap_or(0) >= 2
            && s["workers"].as_array().is_some_and(|w| !w.is_empty())
    });
    let v1 = first["policy_version"].as_u64().unwrap();
    assert!(first["env_steps"].as_u64().unwrap() > 0, "{first}");
    assert_eq!(first["mode"], "sync");
    assert!(first["target_env_steps"].as_u64().unwrap() > 0, "{first}");
    let w = &first["workers"][0];
    assert_eq!(w["name"], "local-0", "{first}");
    assert!(w["id"].is_u64() && w["envs"].as_u64() == Some(2), "{first}");
    assert!(
        w["addr"]
            .as_str()
            .is_some_and(|a| a.parse::<SocketAddr>().is_ok()),
        "{first}"
    );
    assert!(first["updates"].as_array().is_some_and(|u| !u.is_empty()));
    assert!(first["rejects"].is_object() && first["batch_lag"]["mean"].is_number());
    let later = run.wait_status("the version to rise", |s| {
        s["policy_version"].as_u64().unwrap_or(0) > v1
    });
    let u = later["updates"].as_array().unwrap().last().unwrap().clone();
    for key in [
        "approx_kl",
        "clip_frac",
        "entropy",
        "explained_variance",
        "value_loss",
        "learning_rate",
    ] {
        assert!(u[key].is_number(), "{key}: {u}");
    }

    let (code, metrics) = run.get("/metrics").expect("/metrics answers");
    assert_eq!(code, 200);
    let fams = parse_prometheus(&metrics);
    for f in [
        "wavebreak_policy_version",
        "wavebreak_env_steps_total",
        "wavebreak_workers",
        "wavebreak_approx_kl",
    ] {
        assert!(
            fams.get(f).is_some_and(|f| !f.samples.is_empty()),
            "{f} missing:\n{metrics}"
        );
    }
    assert_eq!(run.get("/healthz").map(|r| r.0), Some(200));

    run.terminate();
    let status = run.wait_exit(Duration::from_secs(60));
    assert!(status.success(), "{status}: {}", run.stderr());
    let updates = std::fs::read_to_string(run.dir.join("updates.jsonl"))
        .unwrap()
        .lines()
        .count();
    assert!(updates >= 3);

    // metrics.csv: the header, then one row per update.
    let csv = std::fs::read_to_string(run.dir.join("metrics.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(
        lines.next().unwrap(),
        dashboard::UpdateRow::FIELDS.join(",")
    );
    let rows: Vec<&str> = lines.collect();
    assert_eq!(rows.len(), updates);
    assert!(
        rows.iter()
            .enumerate()
            .all(|(i, r)| r.starts_with(&format!("{},", i + 1))),
        "{csv}"
    );

    // TensorBoard: our reader decodes every record, the scalars are there at step = env_steps.
    let evs = read_tensorboard(&run.dir);
    let kl: Vec<_> = evs
        .iter()
        .flat_map(|e| e.scalars.iter().map(move |s| (e.step, s)))
        .filter(|(_, s)| s.tag == "ppo/approx_kl")
        .collect();
    assert_eq!(kl.len(), updates, "one ppo/approx_kl per update");
    assert!(kl.windows(2).all(|w| w[0].0 < w[1].0), "steps rise");
    assert!(run.dir.join("config.toml").is_file());
    eprintln!("took {:?}", t0.elapsed());
}

/// Every line of a `--log-format json` stderr, parsed (each must be one JSON object with a level
/// and a timestamp).
fn json_lines(stderr: &str) -> Vec<serde_json::Value> {
    stderr
        .lines()
        .map(|line| {
            let v: serde_json::Value =
                serde_json::from_str(line).unwrap_or_else(|e| panic!("not JSON ({e}): {line:?}"));
            assert!(v.is_object(), "{line}");
            assert!(
                v["level"].is_string() && v["timestamp"].is_string(),
                "{line}"
            );
            v
        })
        .collect()
}

/// Every record of the run directory's one event file.
fn read_tensorboard(dir: &Path) -> Vec<dashboard::tensorboard::Event> {
    let events: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| {
            p.file_name()
                .unwrap()
                .to_string_lossy()
                .starts_with("events.out.tfevents.")
        })
        .collect();
    assert_eq!(events.len(), 1, "{events:?}");
    dashboard::tensorboard::read_events(&events[0]).expect("events file reads back")
}

#[test]
fn a_taken_dashboard_port_is_a_clear_error() {
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = taken.local_addr().unwrap().to_string();
    let dir = tempfile::tempdir().unwrap();
    let out = learner()
        .args([
            "train",
            "--listen",
            "127.0.0.1:0",
            "--local-workers",
            "0",
            "--dashboard",
            &addr,
        ])
        .arg("--run-dir")
        .arg(dir.path().join("run"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains(&addr) && err.contains("--dashboard") && err.contains("--no-dashboard"),
        "{err}"
    );
}

#[test]
fn json_logs_are_one_object_per_line() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("tiny.toml");
    std::fs::write(&config, TINY).unwrap();
    let out = learner()
        .args([
            "train",
            "--log-format",
            "json",
            "--listen",
            "127.0.0.1:0",
            "--dashboard",
            "127.0.0.1:0",
            "--local-workers",
            "2",
            "--max-updates",
            "3",
            "--config",
        ])
        .arg(&config)
        .arg("--run-dir")
        .arg(dir.path().join("run"))
        .env("RUST_LOG", "info,server=debug,worker=debug")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let events = json_lines(&stderr);
    let n = events.len();
    let messages: Vec<String> = events
        .iter()
        .map(|v| v["fields"]["message"].as_str().unwrap_or("").to_string())
        .collect();
    assert!(n >= 5, "only {n} log lines:\n{stderr}");
    for m in [
        "listening",
        "dashboard",
        "joined the learner",
        "worker joined",
    ] {
        assert!(
            messages.iter().any(|x| x == m),
            "no {m:?} event in {messages:?}"
        );
    }
    // One progress event per update: the readable line as the message, the numbers as fields
    // (the episode means only when episodes finished in the update's batches).
    let progress: Vec<&serde_json::Value> =
        events.iter().filter(|v| v["target"] == PROGRESS).collect();
    assert_eq!(progress.len(), 3, "{stderr}");
    for (i, p) in progress.iter().enumerate() {
        let f = &p["fields"];
        let version = i as u64 + 1;
        assert_eq!(p["level"], "INFO", "{p}");
        assert_eq!(f["version"].as_u64(), Some(version), "{p}");
        assert!(
            f["message"]
                .as_str()
                .unwrap()
                .starts_with(&format!("update {version:>4}  env steps ")),
            "{p}"
        );
        for k in [
            "env_steps",
            "workers",
            "episodes",
            "approx_kl",
            "clip_frac",
            "explained_variance",
            "entropy",
            "value_loss",
            "steps_per_sec",
        ] {
            assert!(f[k].is_number(), "{k}: {p}");
        }
        let finished = f["episodes"].as_u64().unwrap() > 0;
        for k in ["mean_return", "min_flux", "avg_speed", "speed_tv"] {
            assert_eq!(f[k].is_number(), finished, "{k}: {p}");
        }
    }
    assert!(
        progress
            .iter()
            .any(|p| p["fields"]["min_flux"].as_f64().is_some_and(|x| x > 0.0)),
        "4 episodes of 40 steps finish by the third update: {progress:?}"
    );
    // RUST_LOG filters the progress events by their target (cheap --local runs, 2 updates).
    for (i, (filter, progress_shown, info_shown)) in [
        ("warn,wavebreak::progress=info", true, false),
        ("info,wavebreak::progress=off", false, true),
    ]
    .into_iter()
    .enumerate()
    {
        let out = learner()
            .args([
                "train",
                "--local",
                "--log-format",
                "json",
                "--dashboard",
                "127.0.0.1:0",
                "--eval-every-secs",
                "0",
                "--no-eval",
                "--total-env-steps",
                "64",
                "--config",
            ])
            .arg(&config)
            .arg("--run-dir")
            .arg(dir.path().join(format!("filtered-{i}")))
            .env("RUST_LOG", filter)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{stderr}");
        let events = json_lines(&stderr);
        let versions: Vec<u64> = events
            .iter()
            .filter(|v| v["target"] == PROGRESS)
            .map(|v| v["fields"]["version"].as_u64().unwrap())
            .collect();
        let expected: &[u64] = if progress_shown { &[1, 2] } else { &[] };
        assert_eq!(versions, expected, "RUST_LOG={filter}: {stderr}");
        assert_eq!(
            events.iter().any(|v| v["fields"]["message"] == "dashboard"),
            info_shown,
            "RUST_LOG={filter}: {stderr}"
        );
    }

    // The finished run evaluated once for the dashboard: the diagram and eval/ scalars.
    let run = dir.path().join("run");
    let png = std::fs::read(run.join("eval/time_space.png")).unwrap();
    assert!(png.starts_with(b"\x89PNG\r\n\x1a\n"));
    let evs = read_tensorboard(&run);
    assert!(
        evs.iter()
            .any(|e| e.scalars.iter().any(|s| s.tag == "eval/mean_return")),
        "final evaluation recorded"
    );
    assert_eq!(
        std::fs::read_to_string(run.join("metrics.csv"))
            .unwrap()
            .lines()
            .count(),
        4,
        "header and 3 rows"
    );
}

/// A status row with the learning curve's episode metrics (an update in which episodes finished).
fn has_episode_row(s: &serde_json::Value) -> bool {
    s["updates"]
        .as_array()
        .is_some_and(|u| u.iter().any(|u| u["min_flux"].as_f64().is_some()))
}

/// Loads the dashboard in headless Chromium (DOM kept as `target/test-artifacts/<name>-dom.html`,
/// a screenshot as `<name>.png` with `screenshot`) and checks what a live run shows: the header,
/// a drawn line with points on every chart of `charts` and the learning curve, the worker row
/// and the newest evaluation's diagram. Returns the points drawn on each chart checked.
fn check_page(
    run: &Run,
    name: &str,
    mode: &str,
    worker: &str,
    charts: &[&str],
    screenshot: bool,
) -> std::collections::BTreeMap<String, usize> {
    let url = format!("http://{}/", run.dashboard.expect("the dashboard is up"));
    let shots = artifact_dir();
    let dom = run_chromium(&url, &["--dump-dom".to_owned()]);
    std::fs::write(shots.join(format!("{name}-dom.html")), &dom).unwrap();
    if screenshot {
        let shot = shots.join(format!("{name}.png"));
        let _ = std::fs::remove_file(&shot);
        run_chromium(
            &url,
            &[
                format!("--screenshot={}", shot.display()),
                "--window-size=1280,1700".to_owned(),
            ],
        );
        let png = std::fs::read(&shot).expect("screenshot written");
        assert!(png.starts_with(b"\x89PNG\r\n\x1a\n"));
        eprintln!("screenshot: {}", shot.display());
    }
    let polls: u32 = text_of(&dom, "poll-count").parse().unwrap();
    assert!(polls >= 2, "page polled {polls} times");
    let shown: u64 = text_of(&dom, "policy-version").parse().unwrap();
    assert!(shown >= 3, "{shown}");
    assert_eq!(text_of(&dom, "run-name"), "run");
    assert_eq!(text_of(&dom, "mode"), mode);
    assert_eq!(text_of(&dom, "connection"), "live");
    let mut drawn = std::collections::BTreeMap::new();
    for chart in charts.iter().chain(&CURVE_CHARTS) {
        let fig = element(&dom, chart, "figure");
        let points: usize = fig
            .split("data-points=\"")
            .nth(1)
            .and_then(|r| r.split('"').next())
            .and_then(|n| n.parse().ok())
            .unwrap_or_else(|| panic!("#{chart} has no chart: {fig}"));
        assert!(
            points >= 1 && fig.contains("<svg") && fig.contains("<polyline"),
            "#{chart} has no data: {fig}"
        );
        drawn.insert(chart.to_string(), points);
    }
    let workers = element(&dom, "workers", "table");
    assert!(workers.matches("data-worker-id=").count() >= 1, "{workers}");
    assert!(workers.contains(worker), "{workers}");
    let img_at = dom.find("id=\"eval-img\"").unwrap();
    let img_tag =
        &dom[dom[..img_at].rfind('<').unwrap()..img_at + dom[img_at..].find('>').unwrap()];
    assert!(img_tag.contains("src=\"/eval.png?v="), "{img_tag}");
    assert!(!img_tag.contains("hidden"), "{img_tag}");
    assert!(
        text_of(&dom, "eval-summary").starts_with("policy v"),
        "{}",
        text_of(&dom, "eval-summary")
    );
    drawn
}

#[test]
fn the_page_shows_real_training_in_headless_chromium() {
    let dir = tempfile::tempdir().unwrap();
    let run = Run::start(dir.path(), &["--max-updates", "100000", "--no-eval"]);
    // The first update triggers an evaluation for the page's time-space diagram; episodes (40
    // steps) first finish in the third update (16 steps each).
    run.wait_status("3 versions, episodes and an evaluation", |s| {
        s["policy_version"].as_u64().unwrap_or(0) >= 3
            && s["has_eval_png"] == true
            && has_episode_row(s)
    });
    let (code, png) = run.get("/eval.png").expect("/eval.png answers");
    assert_eq!(code, 200);
    assert!(png.len() > 1000);
    check_page(
        &run,
        "dashboard-live",
        "sync",
        "local-0",
        &[
            "chart-approx-kl",
            "chart-entropy",
            "chart-value-loss",
            "chart-steps-per-sec",
        ],
        true,
    );
    run.terminate();
    let mut run = run;
    let status = run.wait_exit(Duration::from_secs(30));
    assert!(status.success(), "SIGTERM ends the run cleanly: {status}");
}

/// `learner train --local` on the page: the same learning curve (episode metrics of every
/// update) and an evaluation's diagram during training (`--no-eval` skips only the final one).
#[test]
fn the_page_shows_local_training_in_headless_chromium() {
    let dir = tempfile::tempdir().unwrap();
    let run = Run::spawn(dir.path(), LOCAL_TINY, &["--local", "--no-eval"]);
    let s = run.wait_status("3 versions and an evaluation", |s| {
        s["policy_version"].as_u64().unwrap_or(0) >= 3
            && s["has_eval_png"] == true
            && has_episode_row(s)
    });
    assert_eq!(s["mode"], "local", "{s}");
    assert!(s["latest_eval"]["version"].as_u64().unwrap() >= 1, "{s}");
    let drawn = check_page(
        &run,
        "dashboard-local",
        "local",
        "in-process",
        &["chart-approx-kl", "chart-steps-per-sec"],
        false,
    );
    // Every update finishes episodes here, so the curve has a point wherever KL has one.
    for chart in CURVE_CHARTS {
        assert_eq!(drawn[chart], drawn["chart-approx-kl"], "{drawn:?}");
    }
    // `--local` has no signal handler; the drop kills it.
}

fn run_chromium(url: &str, extra: &[String]) -> String {
    let profile = tempfile::tempdir().unwrap();
    let mut child = Command::new(chromium())
        .args(HEADLESS_CHROMIUM_FLAGS)
        .arg(format!("--user-data-dir={}", profile.path().display()))
        .args(extra)
        .arg(url)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("chromium starts");
    let mut out = String::new();
    let mut stdout = child.stdout.take().unwrap();
    let reader = std::thread::spawn(move || {
        let _ = stdout.read_to_string(&mut out);
        out
    });
    let deadline = Instant::now() + Duration::from_secs(90);
    loop {
        if let Some(s) = child.try_wait().unwrap() {
            assert!(s.success(), "chromium failed: {s}");
            break;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            panic!("chromium did not finish within 90 s");
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    reader.join().unwrap()
}
