//! A worker joined to a real learner (`learner train` as a process, no local workers) logs
//! "worker progress" every `WorkerConfig::progress_every` (`worker --progress-every`) with its
//! batch and env-step totals and rates; with the JSON format (`worker --log-format json`, the
//! same `worker::logging` set-up the binary uses) every line is one JSON object.

use std::io::Write;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde_json::Value;
use worker::logging::LogFormat;

/// A run file small enough for a test: 2 envs x 16 steps per batch, tiny networks, no end.
const RUN: &str = r#"
scenario = "shockwave"
seed = 7
n_envs = 2
rollout_steps = 16
total_env_steps = 100000000
checkpoint_every = 1000
keep_checkpoints = 1
eval_episodes = 1

[ppo]
n_minibatches = 2
update_epochs = 1
actor_hidden = [8]
critic_hidden = [8]

[distributed]
heartbeat_secs = 1
worker_timeout_secs = 10.0
"#;

/// The learner process, killed when dropped.
struct Learner {
    child: Child,
    log: std::path::PathBuf,
}

impl Drop for Learner {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Learner {
    fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }
}

/// Starts `learner train` in `dir/run` and returns it with its `http://` address.
fn start_learner(dir: &Path) -> (Learner, String) {
    let run_dir = dir.join("run");
    let config = dir.join("run.toml");
    std::fs::write(&config, RUN).unwrap();
    let log = dir.join("learner.log");
    let out = std::fs::File::create(&log).unwrap();
    let child = Command::new(env!("CARGO_BIN_EXE_learner"))
        .args([
            "train",
            "--local-workers",
            "0",
            "--no-eval",
            "--no-dashboard",
        ])
        .args(["--listen", "127.0.0.1:0", "--config"])
        .arg(&config)
        .arg("--run-dir")
        .arg(&run_dir)
        .env_remove("WAVEBREAK_TOKEN")
        .env("RUST_LOG", "info")
        .stdin(Stdio::null())
        .stdout(out.try_clone().unwrap())
        .stderr(out)
        .spawn()
        .unwrap();
    let mut learner = Learner { child, log };
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        if let Some(addr) = std::fs::read_to_string(run_dir.join("learner.addr"))
            .ok()
            .and_then(|s| s.trim().parse::<std::net::SocketAddr>().ok())
        {
            return (learner, format!("http://{addr}"));
        }
        assert!(
            learner.child.try_wait().unwrap().is_none(),
            "the learner exited before listening:\n{}",
            learner.log()
        );
        assert!(
            Instant::now() < deadline,
            "the learner did not listen within 30 s:\n{}",
            learner.log()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Where the subscriber writes: every event is one `write_all` of a whole line.
#[derive(Clone, Default)]
struct Captured(Arc<Mutex<Vec<u8>>>);

impl Write for Captured {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0.lock().unwrap().extend_from_slice(buf);
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl<'a> tracing_subscriber::fmt::MakeWriter<'a> for Captured {
    type Writer = Captured;
    fn make_writer(&'a self) -> Captured {
        self.clone()
    }
}

impl Captured {
    fn text(&self) -> String {
        String::from_utf8(self.0.lock().unwrap().clone()).unwrap()
    }

    /// Every line, each parsed as one JSON object.
    fn json_lines(&self) -> Vec<Value> {
        self.text()
            .lines()
            .map(|l| {
                let v: Value = serde_json::from_str(l)
                    .unwrap_or_else(|e| panic!("a log line that is not JSON ({e}): {l:?}"));
                assert!(v.is_object() && v["fields"]["message"].is_string(), "{l}");
                v
            })
            .collect()
    }

    /// The "worker progress" events' fields, in order.
    fn progress(&self) -> Vec<Value> {
        self.json_lines()
            .into_iter()
            .filter(|v| v["fields"]["message"] == "worker progress")
            .map(|v| v["fields"].clone())
            .collect()
    }
}

#[test]
fn worker_joined_to_a_learner_logs_progress_with_batch_and_step_rates() {
    let logs = Captured::default();
    worker::logging::init_with_writer(LogFormat::Json, logs.clone());
    let dir = tempfile::tempdir().unwrap();
    let (learner, url) = start_learner(dir.path());

    let mut config = worker::WorkerConfig::new(url);
    config.envs = 2;
    config.name = "progress-test".into();
    config.progress_every = Duration::from_millis(300);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let task = rt.spawn(worker::run(config, async {
        let _ = stopped.await;
    }));

    // Three progress lines after the first batch went out.
    let deadline = Instant::now() + Duration::from_secs(60);
    while logs
        .progress()
        .iter()
        .filter(|p| p["batches"].as_u64().is_some_and(|b| b > 0))
        .count()
        < 3
    {
        assert!(
            Instant::now() < deadline,
            "no progress with batches within 60 s\nworker:\n{}\nlearner:\n{}",
            logs.text(),
            learner.log()
        );
        assert!(!task.is_finished(), "the worker stopped:\n{}", logs.text());
        std::thread::sleep(Duration::from_millis(50));
    }
    let _ = stop.send(());
    let outcome = rt
        .block_on(async { tokio::time::timeout(Duration::from_secs(10), task).await })
        .expect("the worker stops within 10 s of the shutdown signal")
        .unwrap();
    assert_eq!(outcome.unwrap(), worker::Outcome::Stopped);

    // Every line the worker logged is one JSON object (json_lines checks), the join among them.
    let lines = logs.json_lines();
    let joined = lines
        .iter()
        .find(|v| v["fields"]["message"] == "joined the learner")
        .unwrap_or_else(|| panic!("no join event:\n{}", logs.text()));
    assert_eq!(joined["level"], "INFO");
    let worker_id = joined["fields"]["worker_id"].as_u64().unwrap();

    let progress = logs.progress();
    assert!(progress.len() >= 3, "{progress:#?}");
    for p in &progress {
        assert_eq!(p["worker_id"].as_u64(), Some(worker_id), "{p}");
        for k in ["batches", "env_steps"] {
            assert!(p[k].is_u64(), "{k} is a count: {p}");
        }
        for k in ["batches_per_sec", "env_steps_per_sec", "interval_secs"] {
            assert!(
                p[k].as_f64().is_some_and(|x| x.is_finite() && x >= 0.0),
                "{k} is a rate: {p}"
            );
        }
        // The interval asked for, give or take scheduling (a batch may hold up a tick).
        let interval = p["interval_secs"].as_f64().unwrap();
        assert!(
            (0.15..5.0).contains(&interval),
            "interval_secs {interval}: {p}"
        );
    }
    for w in progress.windows(2) {
        let (a, b) = (&w[0], &w[1]);
        let batches = b["batches"].as_u64().unwrap() - a["batches"].as_u64().unwrap();
        let steps = b["env_steps"].as_u64().unwrap() - a["env_steps"].as_u64().unwrap();
        let secs = b["interval_secs"].as_f64().unwrap();
        // The rates are the counts of the interval over its length (rounded in the log).
        let bps = b["batches_per_sec"].as_f64().unwrap();
        let sps = b["env_steps_per_sec"].as_f64().unwrap();
        assert!(
            (bps - batches as f64 / secs).abs() < 0.01 + 0.01 * bps,
            "{a}\n{b}"
        );
        assert!(
            (sps - steps as f64 / secs).abs() < 1.0 + 0.01 * sps,
            "{a}\n{b}"
        );
        // 2 envs x 16 steps per batch.
        assert_eq!(steps, batches * 32, "{a}\n{b}");
    }
    let busy = progress
        .iter()
        .filter(|p| p["batches_per_sec"].as_f64().unwrap() > 0.0)
        .count();
    assert!(busy >= 1, "some interval had batches: {progress:#?}");
    assert!(
        progress
            .iter()
            .all(|p| p["env_steps_per_sec"].as_f64().unwrap() > 0.0
                || p["batches_per_sec"].as_f64().unwrap() == 0.0),
        "{progress:#?}"
    );
    drop(learner);
}
