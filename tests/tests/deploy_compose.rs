//! The Docker Compose cluster on a real Docker engine: build the image offline, bring up a learner
//! and 2 workers, train, lose a worker, restart the learner, refuse a wrong token, tear down.
//!
//! Everything is bounded in time and torn down by a guard, even when an assertion fails. The image
//! is built from the binaries this test run already compiled (`deploy/build-image.sh --bin-dir`).

use std::io::{Read as _, Write as _};
use std::net::{TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .canonicalize()
        .unwrap()
}

/// target/<profile>/ of this test run: the test binary lives in target/<profile>/deps/.
fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let dir = exe.parent().and_then(Path::parent).unwrap().to_path_buf();
    for b in ["learner", "worker"] {
        assert!(
            dir.join(b).exists(),
            "{} not built: run the workspace tests (cargo nextest run --workspace) so cargo builds it",
            dir.join(b).display()
        );
    }
    dir
}

fn run(cmd: &mut Command) -> Output {
    cmd.stdin(Stdio::null())
        .output()
        .unwrap_or_else(|e| panic!("running {cmd:?}: {e}"))
}

fn ok(cmd: &mut Command) -> String {
    let out = run(cmd);
    assert!(
        out.status.success(),
        "{cmd:?} failed: {}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A minimal HTTP/1.1 GET on loopback (no client crate needed for one JSON document).
fn http_get(port: u16, path: &str) -> Option<String> {
    let mut s =
        TcpStream::connect_timeout(&([127, 0, 0, 1], port).into(), Duration::from_secs(2)).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(5))).ok()?;
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n"
    )
    .ok()?;
    let mut buf = String::new();
    s.read_to_string(&mut buf).ok()?;
    let (head, body) = buf.split_once("\r\n\r\n")?;
    if !head.starts_with("HTTP/1.1 200") {
        return None;
    }
    Some(body.to_string())
}

struct Cluster {
    project: String,
    image: String,
    env: Vec<(String, String)>,
    dashboard_port: u16,
}

impl Cluster {
    fn compose(&self) -> Command {
        let mut c = Command::new("docker-compose");
        c.current_dir(repo())
            .args(["-p", &self.project, "-f", "deploy/compose.yaml"]);
        for (k, v) in &self.env {
            c.env(k, v);
        }
        c
    }

    fn status(&self) -> Option<serde_json::Value> {
        serde_json::from_str(&http_get(self.dashboard_port, "/api/status")?).ok()
    }

    fn version(&self) -> Option<u64> {
        self.status()?.get("policy_version")?.as_u64()
    }

    /// Waits until `pred` holds for the status, or panics with the last status and the logs.
    fn wait_for(
        &self,
        what: &str,
        limit: Duration,
        pred: impl Fn(&serde_json::Value) -> bool,
    ) -> serde_json::Value {
        let start = Instant::now();
        let mut last = None;
        while start.elapsed() < limit {
            if let Some(s) = self.status() {
                if pred(&s) {
                    return s;
                }
                last = Some(s);
            }
            std::thread::sleep(Duration::from_millis(500));
        }
        let logs = run(self.compose().args(["logs", "--no-color", "--tail", "40"]));
        panic!(
            "timed out after {limit:?} waiting for {what}; last status: {last:?}\nlogs:\n{}{}",
            String::from_utf8_lossy(&logs.stdout),
            String::from_utf8_lossy(&logs.stderr)
        );
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        let _ = run(self
            .compose()
            .args(["down", "-v", "--remove-orphans", "-t", "2"]));
        let _ = run(Command::new("docker").args(["rmi", "-f", &self.image]));
    }
}

fn docker_available() -> bool {
    Command::new("docker")
        .arg("info")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

#[test]
fn compose_cluster_trains_survives_faults_and_tears_down() {
    assert!(
        docker_available(),
        "this test needs a running Docker engine (`docker info` failed)"
    );
    let pid = std::process::id();
    let project = format!("wbtest{pid}");
    let image = format!("wavebreak-test:{pid}");
    ok(Command::new("bash")
        .arg(repo().join("deploy/build-image.sh"))
        .args(["--tag", &image, "--bin-dir"])
        .arg(bin_dir()));

    let dashboard_port = free_port();
    let cluster = Cluster {
        project: project.clone(),
        image: image.clone(),
        env: vec![
            ("WAVEBREAK_IMAGE".into(), image.clone()),
            ("WAVEBREAK_TOKEN".into(), "compose-test-secret".into()),
            ("WAVEBREAK_GRPC_PORT".into(), free_port().to_string()),
            (
                "WAVEBREAK_DASHBOARD_PORT".into(),
                dashboard_port.to_string(),
            ),
            ("WAVEBREAK_WORKER_ENVS".into(), "8".into()),
        ],
        dashboard_port,
    };
    ok(cluster.compose().args(["up", "-d", "--scale", "worker=2"]));

    // 1. Training advances at least 3 versions with 2 workers.
    let s = cluster.wait_for("3 policy versions", Duration::from_secs(240), |s| {
        s["policy_version"].as_u64().unwrap_or(0) >= 3
    });
    assert!(s["workers"].is_array(), "status has no workers list: {s}");

    // 2. Kill one worker: training continues with the other.
    let w1 = ok(cluster.compose().args(["ps", "-q", "worker"]));
    let victim = w1.lines().next().expect("no worker container").to_string();
    ok(Command::new("docker").args(["kill", &victim]));
    let before = cluster.version().unwrap();
    cluster.wait_for(
        "training to go on after a worker was killed",
        Duration::from_secs(120),
        |s| s["policy_version"].as_u64().unwrap_or(0) >= before + 2,
    );

    // 3. Restart the learner: it resumes from its checkpoint and the workers rejoin by themselves.
    let before = cluster.version().unwrap();
    ok(cluster.compose().args(["restart", "-t", "5", "learner"]));
    let s = cluster.wait_for(
        "the learner to resume and train on",
        Duration::from_secs(180),
        |s| {
            s["policy_version"].as_u64().unwrap_or(0) > before
                && s["workers"].as_array().is_some_and(|w| !w.is_empty())
        },
    );
    assert!(
        s["policy_version"].as_u64().unwrap() > before,
        "did not resume: {s}"
    );

    // 4. A worker with a wrong token is refused and exits non-zero (no retry loop).
    let network = format!("{project}_default");
    let out = run(Command::new("timeout")
        .args(["60", "docker", "run", "--rm", "--network", &network])
        .args([
            "--entrypoint",
            "/usr/local/bin/worker",
            &image,
            "--connect",
            "http://learner:50051",
            "--token",
            "wrong-token",
        ]));
    let code = out.status.code();
    assert!(
        code.is_some_and(|c| c != 0 && c != 124),
        "a wrong-token worker should exit non-zero by itself, got {code:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );

    // 5. Down leaves no containers or networks behind.
    ok(cluster
        .compose()
        .args(["down", "-v", "--remove-orphans", "-t", "2"]));
    let label = format!("label=com.docker.compose.project={project}");
    let left = ok(Command::new("docker").args(["ps", "-aq", "--filter", &label]));
    assert!(left.trim().is_empty(), "containers left behind: {left}");
    let nets = ok(Command::new("docker").args(["network", "ls", "-q", "--filter", &label]));
    assert!(nets.trim().is_empty(), "networks left behind: {nets}");
}
