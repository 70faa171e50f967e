//! Fixtures shared by the CLI tests of `server/tests`: a shockwave in miniature, a two-update
//! training run file, and untrained 8-wide checkpoints for it.
#![allow(dead_code)] // each test binary uses a subset

use std::path::{Path, PathBuf};

use learner::{CheckpointMeta, CheckpointStore, PpoConfig, PpoLearner};

/// 20 cells, `steps` control steps of one PDE step each (interval 0.045): a shockwave in
/// miniature, named `name`.
pub fn tiny_scenario_toml(name: &str, steps: u32) -> String {
    format!(
        r#"
name = "{name}"
[road]
length = 1.0
cells = 20
boundary = "open"
[initial]
segments = [
  {{ from = 0.0, to = 0.4, rho_range = [0.6, 0.7] }},
  {{ from = 0.4, to = 0.6, rho_range = [0.85, 0.95] }},
  {{ from = 0.6, to = 1.0, rho = 0.55 }},
]
[[av]]
position_range = [0.05, 0.2]
alpha = 0.6
speed = 1.0
[time]
horizon = {horizon:.6}
cfl = 0.9
save_every = 0.045
[control]
interval = 0.045
sensors = 5
"#,
        horizon = 0.045 * f64::from(steps)
    )
}

/// Writes [`tiny_scenario_toml`] to `<dir>/<name>.toml` and returns the path.
pub fn write_tiny_scenario(dir: &Path, name: &str, steps: u32) -> PathBuf {
    let p = dir.join(format!("{name}.toml"));
    std::fs::write(&p, tiny_scenario_toml(name, steps)).unwrap();
    p
}

/// The scenario of [`tiny_scenario_toml`].
pub fn tiny_scenario(name: &str, steps: u32) -> sim::Scenario {
    sim::Scenario::from_toml_str(&tiny_scenario_toml(name, steps), &format!("{name}.toml")).unwrap()
}

/// Two updates of 20 samples with 8-wide networks.
pub const TINY_TRAIN: &str = r#"
n_envs = 2
rollout_steps = 10
total_env_steps = 40
checkpoint_every = 1
eval_episodes = 1
[ppo]
actor_hidden = [8]
critic_hidden = [8]
update_epochs = 1
n_minibatches = 2
"#;

/// Saves an untrained 8-wide policy for `sc` in `<dir>/checkpoints` and returns the
/// checkpoint's directory. `init_action_mean` is the mean head's bias (1.0: about V_max).
pub fn untrained_checkpoint(dir: &Path, sc: &sim::Scenario, init_action_mean: f32) -> PathBuf {
    let cfg = PpoConfig {
        actor_hidden: vec![8],
        critic_hidden: vec![8],
        init_action_mean,
        ..PpoConfig::default()
    };
    let learner = PpoLearner::new(cfg, sc.obs_dim(), sc.act_dim(), 7).unwrap();
    let store = CheckpointStore::new(dir.join("checkpoints"), 2).unwrap();
    learner
        .save_checkpoint(&store, &CheckpointMeta::new(0, vec![7], 0.0, None, None))
        .unwrap()
}

/// A `learner train` child process whose stdout and stderr go to `<logs>.stdout` and
/// `<logs>.stderr`; killed when dropped.
pub struct LearnerRun {
    /// The process.
    pub child: std::process::Child,
    logs: PathBuf,
    /// The dashboard's address, once [`LearnerRun::wait_dashboard`] has read it.
    pub dashboard: Option<std::net::SocketAddr>,
}

impl Drop for LearnerRun {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl LearnerRun {
    /// Runs `learner train <args>` with `envs` added to the environment (no token in it, stdin
    /// closed).
    pub fn train(args: &[&std::ffi::OsStr], envs: &[(&str, &str)], logs: &Path) -> LearnerRun {
        let child = std::process::Command::new(env!("CARGO_BIN_EXE_learner"))
            .arg("train")
            .args(args)
            .envs(envs.iter().copied())
            .env_remove("WAVEBREAK_TOKEN")
            .stdin(std::process::Stdio::null())
            .stdout(std::fs::File::create(logs.with_extension("stdout")).unwrap())
            .stderr(std::fs::File::create(logs.with_extension("stderr")).unwrap())
            .spawn()
            .unwrap();
        LearnerRun {
            child,
            logs: logs.to_owned(),
            dashboard: None,
        }
    }

    /// What the process wrote on stdout so far.
    pub fn stdout(&self) -> String {
        std::fs::read_to_string(self.logs.with_extension("stdout")).unwrap_or_default()
    }

    /// What the process wrote on stderr so far.
    pub fn stderr(&self) -> String {
        std::fs::read_to_string(self.logs.with_extension("stderr")).unwrap_or_default()
    }

    /// Waits for `<run_dir>/dashboard.addr` (written before training starts).
    pub fn wait_dashboard(&mut self, run_dir: &Path) -> std::net::SocketAddr {
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(30);
        loop {
            if let Some(a) = std::fs::read_to_string(run_dir.join("dashboard.addr"))
                .ok()
                .and_then(|s| s.trim().parse().ok())
            {
                self.dashboard = Some(a);
                return a;
            }
            assert!(
                self.exited().is_none(),
                "learner exited before serving the dashboard: {}",
                self.stderr()
            );
            assert!(
                std::time::Instant::now() < deadline,
                "no dashboard.addr within 30 s"
            );
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
    }

    /// GET `path` on the dashboard.
    pub fn get(&self, path: &str) -> Option<(u16, String)> {
        dashboard::testing::http_get(self.dashboard?, path)
    }

    /// `/api/status<query>`, when the dashboard answers 200.
    pub fn status(&self, query: &str) -> Option<serde_json::Value> {
        let (code, body) = self.get(&format!("/api/status{query}"))?;
        (code == 200).then(|| serde_json::from_str(&body).expect("/api/status is JSON"))
    }

    /// Polls `/api/status` until `pred` holds (90 s at most).
    pub fn wait_status(
        &self,
        what: &str,
        pred: impl Fn(&serde_json::Value) -> bool,
    ) -> serde_json::Value {
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(90);
        let mut last = None;
        while std::time::Instant::now() < deadline {
            if let Some(s) = self.status("") {
                if pred(&s) {
                    return s;
                }
                last = Some(s);
            }
            std::thread::sleep(std::time::Duration::from_millis(100));
        }
        panic!("timed out waiting for {what}; last status {last:?}");
    }

    /// The exit status, if the process has exited.
    pub fn exited(&mut self) -> Option<std::process::ExitStatus> {
        self.child.try_wait().unwrap()
    }

    /// Waits for the process to exit (`limit` at most).
    pub fn wait_exit(&mut self, limit: std::time::Duration) -> std::process::ExitStatus {
        let deadline = std::time::Instant::now() + limit;
        loop {
            if let Some(s) = self.exited() {
                return s;
            }
            assert!(
                std::time::Instant::now() < deadline,
                "learner did not exit within {limit:?}"
            );
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
    }

    /// Waits for a successful exit (`limit` at most), showing the logs otherwise.
    pub fn wait_success(&mut self, limit: std::time::Duration) {
        let status = self.wait_exit(limit);
        assert!(
            status.success(),
            "{status}\n{}\n{}",
            self.stdout(),
            self.stderr()
        );
    }

    /// SIGTERM: the learner stops cleanly on it.
    pub fn terminate(&self) {
        let _ = std::process::Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status();
    }
}
