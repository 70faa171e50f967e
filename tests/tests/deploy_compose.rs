//! The Docker Compose cluster on a real Docker engine: build the image offline, bring up a learner
//! and 2 workers, train, lose a worker, restart the learner (it resumes and the workers rejoin by
//! themselves), scale to 4 workers, refuse a wrong token, tear down.
//!
//! Bounded in time: the whole test has a budget ([`BUDGET`], well under the kill of its nextest
//! override in .config/nextest.toml), every docker and docker-compose call runs under coreutils
//! `timeout`, and a guard tears the cluster down even when an assertion fails. A run killed
//! before its guard ran (nextest's timeout, a SIGKILL) leaves its project behind; the next run
//! removes the projects, containers and images of dead runs first ([`remove_stale_runs`]).
//!
//! The image is built from the binaries this test run already compiled
//! (`deploy/build-image.sh --bin-dir`). The CLI is `docker-compose` (Compose v1), the one CI has.

use std::collections::BTreeSet;
use std::io::{Read as _, Write as _};
use std::net::{TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

/// Every project, container and image name of this test starts with this (then the test's pid).
const PREFIX: &str = "wbtest";
/// Repository of the test images (`wavebreak-test:<pid>`).
const IMAGE_REPO: &str = "wavebreak-test";
/// Label on the containers this test starts outside Compose (value: the project).
const LABEL: &str = "wavebreak-test.project";
/// Compose's project label.
const COMPOSE_LABEL: &str = "com.docker.compose.project";
/// The whole test, build included. The nextest override kills the test at 900 s; the guard's
/// teardown after a failed wait takes at most ~3 minutes more.
const BUDGET: Duration = Duration::from_secs(480);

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

/// Runs `program args` under `timeout` (SIGTERM at `limit`, SIGKILL 5 s later, to the whole
/// process group), in the repository, with `envs` added. Exit code 124: timed out.
fn run_for(limit: Duration, program: &str, args: &[&str], envs: &[(String, String)]) -> Output {
    let secs = limit.as_secs().max(1).to_string();
    let mut cmd = Command::new("timeout");
    cmd.args(["-k", "5", &secs, program])
        .args(args)
        .current_dir(repo())
        .stdin(Stdio::null());
    for (k, v) in envs {
        cmd.env(k, v);
    }
    cmd.output()
        .unwrap_or_else(|e| panic!("running {program} {args:?}: {e}"))
}

fn out_text(out: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

/// Panics unless `out` is a success; returns its stdout.
fn ok(what: &str, out: Output) -> String {
    match out.status.code() {
        Some(0) => String::from_utf8_lossy(&out.stdout).into_owned(),
        Some(124) => panic!("{what}: timed out\n{}", out_text(&out)),
        code => panic!("{what}: failed ({code:?})\n{}", out_text(&out)),
    }
}

/// `docker ARGS` with a limit, stdout on success.
fn docker(limit: Duration, args: &[&str]) -> String {
    ok(
        &format!("docker {args:?}"),
        run_for(limit, "docker", args, &[]),
    )
}

fn lines(text: &str) -> Vec<String> {
    text.lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .map(String::from)
        .collect()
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

/// Whether the run of this test with process id `pid` is still going (a live process whose
/// executable is a deploy_compose test binary: a recycled pid of something else is not).
fn run_alive(pid: &str) -> bool {
    pid.parse::<u32>().is_ok_and(|pid| {
        std::fs::read_link(format!("/proc/{pid}/exe")).is_ok_and(|exe| {
            exe.file_name()
                .is_some_and(|n| n.to_string_lossy().starts_with("deploy_compose"))
        })
    })
}

/// Project name `wbtest<pid>` of a run that is no longer going.
fn stale_project(project: &str) -> bool {
    project
        .strip_prefix(PREFIX)
        .is_some_and(|pid| !pid.is_empty() && !run_alive(pid))
}

/// `(id, label value)` of the objects `docker <what> ls` lists with label `key`.
fn labelled(what: &str, key: &str) -> Vec<(String, String)> {
    let filter = format!("label={key}");
    let field = if what == "volume" { "Name" } else { "ID" };
    let format = format!("{{{{.{field}}}}}\t{{{{.Label \"{key}\"}}}}");
    let args: Vec<&str> = match what {
        "container" => vec!["ps", "-a", "--filter", &filter, "--format", &format],
        _ => vec![what, "ls", "--filter", &filter, "--format", &format],
    };
    lines(&docker(Duration::from_secs(30), &args))
        .into_iter()
        .filter_map(|l| {
            let (id, value) = l.split_once('\t')?;
            Some((id.to_string(), value.to_string()))
        })
        .collect()
}

/// Removes what runs of this test that were killed before their guard ran left behind:
/// containers, networks and volumes of their projects, and their images. Runs still going (a
/// colleague's, on the same engine) are left alone.
fn remove_stale_runs() {
    let mut containers: Vec<String> = Vec::new();
    for key in [COMPOSE_LABEL, LABEL] {
        containers.extend(
            labelled("container", key)
                .into_iter()
                .filter(|(_, p)| stale_project(p))
                .map(|(id, _)| id),
        );
    }
    if !containers.is_empty() {
        eprintln!("removing {} stale containers", containers.len());
        let mut args = vec!["rm", "-f", "-v"];
        args.extend(containers.iter().map(String::as_str));
        let _ = run_for(Duration::from_secs(60), "docker", &args, &[]);
    }
    for what in ["network", "volume"] {
        for (id, p) in labelled(what, COMPOSE_LABEL) {
            if stale_project(&p) {
                eprintln!("removing stale {what} {id} of {p}");
                let _ = run_for(Duration::from_secs(30), "docker", &[what, "rm", &id], &[]);
            }
        }
    }
    let images = docker(
        Duration::from_secs(30),
        &[
            "images",
            "--filter",
            &format!("reference={IMAGE_REPO}"),
            "--format",
            "{{.Repository}}:{{.Tag}}",
        ],
    );
    for image in lines(&images) {
        if let Some((_, pid)) = image.split_once(':')
            && !run_alive(pid)
        {
            eprintln!("removing stale image {image}");
            let _ = run_for(
                Duration::from_secs(60),
                "docker",
                &["rmi", "-f", &image],
                &[],
            );
        }
    }
}

fn version(s: &Value) -> u64 {
    s["policy_version"].as_u64().unwrap_or(0)
}

fn env_steps(s: &Value) -> u64 {
    s["env_steps"].as_u64().unwrap_or(0)
}

/// Names of the workers the status lists as connected (any state but `gone`).
fn live_workers(s: &Value) -> BTreeSet<String> {
    s["workers"]
        .as_array()
        .map(|w| {
            w.iter()
                .filter(|w| w["state"] != "gone")
                .filter_map(|w| w["name"].as_str().map(String::from))
                .collect()
        })
        .unwrap_or_default()
}

fn unauthenticated(s: &Value) -> u64 {
    s["rejects"]["unauthenticated"].as_u64().unwrap_or(0)
}

/// A worker's name in the learner's status: its container's host name, the short container id.
fn short(id: &str) -> String {
    id.chars().take(12).collect()
}

struct Cluster {
    project: String,
    image: String,
    env: Vec<(String, String)>,
    dashboard_port: u16,
    /// The container of the wrong-token worker (started with `docker run`).
    intruder: String,
    start: Instant,
}

impl Cluster {
    /// Time left of the test's budget (at least 1 s, so a last call can still report).
    fn left(&self) -> Duration {
        BUDGET
            .saturating_sub(self.start.elapsed())
            .max(Duration::from_secs(1))
    }

    /// `docker-compose ARGS` within `limit` (diagnostics: not capped by the budget).
    fn compose_for(&self, limit: Duration, args: &[&str]) -> Output {
        let mut all = vec!["-p", &self.project, "-f", "deploy/compose.yaml"];
        all.extend_from_slice(args);
        run_for(limit, "docker-compose", &all, &self.env)
    }

    /// `docker-compose ARGS`, which must succeed within `limit` and the budget.
    fn compose(&self, limit: Duration, args: &[&str]) -> String {
        ok(
            &format!("docker-compose {args:?}"),
            self.compose_for(limit.min(self.left()), args),
        )
    }

    /// Container ids of the worker service.
    fn worker_ids(&self) -> Vec<String> {
        lines(&self.compose(Duration::from_secs(30), &["ps", "-q", "worker"]))
    }

    fn logs(&self, service: &str) -> String {
        out_text(&self.compose_for(
            Duration::from_secs(30),
            &["logs", "--no-color", "--tail", "5000", service],
        ))
    }

    fn status(&self) -> Option<Value> {
        serde_json::from_str(&http_get(self.dashboard_port, "/api/status")?).ok()
    }

    /// The current status (retried for a while: a poll can fail while the engine is busy).
    fn current(&self) -> Value {
        self.wait_for("a status", Duration::from_secs(30), |_| true)
    }

    /// Polls the status until `pred` holds, or panics (after at most `limit`, or what is left of
    /// the budget) with the last status and the logs.
    fn wait_for(&self, what: &str, limit: Duration, mut pred: impl FnMut(&Value) -> bool) -> Value {
        let limit = limit.min(self.left());
        let start = Instant::now();
        let mut last = None;
        while start.elapsed() < limit {
            if let Some(s) = self.status() {
                if pred(&s) {
                    if what != "a status" {
                        eprintln!(
                            "[{:5.1}s] {what}: version {}, {} workers",
                            self.start.elapsed().as_secs_f64(),
                            version(&s),
                            live_workers(&s).len()
                        );
                    }
                    return s;
                }
                last = Some(s);
            }
            std::thread::sleep(Duration::from_millis(200));
        }
        let logs = out_text(&self.compose_for(
            Duration::from_secs(30),
            &["logs", "--no-color", "--tail", "40"],
        ));
        panic!(
            "timed out after {limit:?} waiting for {what}; last status: {last:?}\nlogs:\n{logs}"
        );
    }

    /// Containers, networks and volumes with this project's label.
    fn leftovers(&self) -> (Vec<String>, Vec<String>, Vec<String>) {
        let mine = |what| {
            labelled(what, COMPOSE_LABEL)
                .into_iter()
                .filter(|(_, p)| *p == self.project)
                .map(|(id, _)| id)
                .collect::<Vec<_>>()
        };
        (mine("container"), mine("network"), mine("volume"))
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        // Fixed limits, not the budget: a failed wait has used the budget up.
        let quiet = |limit, program, args: &[&str], env: &[(String, String)]| {
            let _ = run_for(Duration::from_secs(limit), program, args, env);
        };
        quiet(30, "docker", &["rm", "-f", "-v", &self.intruder], &[]);
        quiet(
            120,
            "docker-compose",
            &[
                "-p",
                &self.project,
                "-f",
                "deploy/compose.yaml",
                "down",
                "-v",
                "--remove-orphans",
                "-t",
                "2",
            ],
            &self.env,
        );
        quiet(60, "docker", &["rmi", "-f", &self.image], &[]);
    }
}

fn docker_available() -> bool {
    run_for(Duration::from_secs(30), "docker", &["info"], &[])
        .status
        .success()
}

/// `docker inspect -f FORMAT ID`, trimmed.
fn inspect(id: &str, format: &str) -> String {
    docker(Duration::from_secs(30), &["inspect", "-f", format, id])
        .trim()
        .to_string()
}

/// Names of the volumes (named and anonymous) mounted in the containers `ids`.
fn mounted_volumes(ids: &[String]) -> BTreeSet<String> {
    let mut args = vec!["inspect", "-f", "{{range .Mounts}}{{.Name}} {{end}}"];
    args.extend(ids.iter().map(String::as_str));
    docker(Duration::from_secs(30), &args)
        .split_whitespace()
        .map(String::from)
        .collect()
}

/// The JSON log lines (`--log-format=json`) of `docker-compose logs` whose message is `message`.
fn log_events(logs: &str, message: &str) -> Vec<Value> {
    logs.lines()
        .filter_map(|l| l.find('{').map(|i| &l[i..]))
        .filter_map(|l| serde_json::from_str::<Value>(l).ok())
        .filter(|e| e["fields"]["message"] == message)
        .collect()
}

#[test]
fn compose_cluster_trains_survives_faults_and_tears_down() {
    let start = Instant::now();
    assert!(
        docker_available(),
        "this test needs a running Docker engine (`docker info` failed)"
    );
    remove_stale_runs();
    let pid = std::process::id();
    let project = format!("{PREFIX}{pid}");
    let image = format!("{IMAGE_REPO}:{pid}");
    let dashboard_port = free_port();
    // The guard exists before anything is made, so everything made is removed.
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
            // Small workers: up to 4 of them and the learner share CI's 2 cores.
            ("WAVEBREAK_WORKER_ENVS".into(), "8".into()),
        ],
        dashboard_port,
        intruder: format!("{project}-wrong-token"),
        start,
    };
    let bins = bin_dir();
    let script = repo().join("deploy/build-image.sh");
    ok(
        "deploy/build-image.sh",
        run_for(
            Duration::from_secs(240).min(cluster.left()),
            "bash",
            &[
                script.to_str().unwrap(),
                "--tag",
                &image,
                "--bin-dir",
                bins.to_str().unwrap(),
            ],
            &[],
        ),
    );
    eprintln!("[{:5.1}s] image built", start.elapsed().as_secs_f64());

    // 1. Two workers join and training advances at least 3 versions.
    cluster.compose(
        Duration::from_secs(180),
        &["up", "-d", "--scale", "worker=2"],
    );
    let workers = cluster.worker_ids();
    assert_eq!(
        workers.len(),
        2,
        "compose should run 2 workers: {workers:?}"
    );
    let names: BTreeSet<String> = workers.iter().map(|w| short(w)).collect();
    cluster.wait_for(
        "2 workers joined and 3 policy versions",
        Duration::from_secs(180),
        |s| version(s) >= 3 && live_workers(s) == names,
    );

    // 2. Kill one worker: the learner marks it gone and trains on with the other.
    let (victim, survivor) = (workers[0].clone(), workers[1].clone());
    let before = version(&cluster.current());
    docker(Duration::from_secs(30), &["kill", &victim]);
    let s = cluster.wait_for(
        "training to go on with 1 worker after a kill",
        Duration::from_secs(120),
        |s| version(s) >= before + 2 && live_workers(s) == BTreeSet::from([short(&survivor)]),
    );
    let victim_row = s["workers"]
        .as_array()
        .unwrap()
        .iter()
        .find(|w| w["name"] == short(&victim).as_str());
    assert!(
        victim_row.is_none_or(|w| w["state"] == "gone"),
        "the killed worker should be gone: {victim_row:?}"
    );
    assert_eq!(
        inspect(&victim, "{{.State.Running}}"),
        "false",
        "docker restarted the killed worker"
    );

    // 3. Restart the learner: a new process resumes from its checkpoint and the worker rejoins
    //    by itself.
    let s = cluster.current();
    let (v0, steps0, started0) = (version(&s), env_steps(&s), s["started_unix"].as_f64());
    assert!(v0 >= 5, "too few versions before the restart: {s}");
    assert!(started0.is_some(), "the status has no started_unix: {s}");
    cluster.compose(Duration::from_secs(90), &["restart", "-t", "20", "learner"]);
    // The new process's dashboard starts before the checkpoint is loaded (version 0): the first
    // sample of the new process with a version must show the resumed counters, where a fresh
    // run would count 1, 2, ...
    let first = cluster.wait_for(
        "the new learner process to report a version",
        Duration::from_secs(90),
        |s| s["started_unix"].as_f64() != started0 && version(s) > 0,
    );
    assert!(
        version(&first) >= v0 && env_steps(&first) >= steps0,
        "the restarted learner did not resume (before: version {v0}, {steps0} env steps): {first}"
    );
    let logs = cluster.logs("learner");
    let resumed = log_events(&logs, "resumed from checkpoint");
    assert_eq!(
        resumed.len(),
        1,
        "the learner should log one resume:\n{logs}"
    );
    let resumed_version = resumed[0]["fields"]["version"].as_u64().unwrap();
    assert!(resumed_version >= v0, "resumed {resumed_version} < {v0}");
    eprintln!(
        "before the restart: version {v0}, {steps0} env steps; resumed version {resumed_version}; \
         first sample of the new process: version {}, {} env steps",
        version(&first),
        env_steps(&first)
    );
    assert_eq!(
        log_events(&logs, "resume: no checkpoint found, starting fresh").len(),
        1,
        "only the first start should find no checkpoint:\n{logs}"
    );
    cluster.wait_for(
        "the surviving worker to rejoin and training to go on",
        Duration::from_secs(120),
        |s| {
            version(s) >= resumed_version + 2
                && live_workers(s) == BTreeSet::from([short(&survivor)])
        },
    );
    assert_eq!(
        inspect(&survivor, "{{.RestartCount}} {{.State.Running}}"),
        "0 true",
        "the worker should have reconnected by itself, not been restarted by docker"
    );

    // 4. `--scale worker=4`: the killed worker starts again and two new ones join.
    let v = version(&cluster.current());
    cluster.compose(
        Duration::from_secs(120),
        &["up", "-d", "--no-recreate", "--scale", "worker=4", "worker"],
    );
    let workers = cluster.worker_ids();
    assert_eq!(
        workers.len(),
        4,
        "compose should run 4 workers: {workers:?}"
    );
    let names: BTreeSet<String> = workers.iter().map(|w| short(w)).collect();
    cluster.wait_for(
        "4 workers joined and training going on",
        Duration::from_secs(120),
        |s| version(s) >= v + 2 && live_workers(s) == names,
    );

    // 5. A worker with a wrong token is refused: it exits 2 at once (no retry loop), says why,
    //    and the learner counts and logs the refusal.
    let refused_before = unauthenticated(&cluster.current());
    let network = format!("{project}_default");
    let label = format!("{LABEL}={project}");
    let out = run_for(
        Duration::from_secs(60).min(cluster.left()),
        "docker",
        &[
            "run",
            "--name",
            &cluster.intruder,
            "--label",
            &label,
            "--network",
            &network,
            "--entrypoint",
            "/usr/local/bin/worker",
            &image,
            "--connect",
            "http://learner:50051",
            "--token",
            "wrong-token",
        ],
        &[],
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(
        out.status.code(),
        Some(2),
        "a wrong-token worker should exit 2 by itself (124: it kept retrying):\n{stderr}"
    );
    assert_eq!(inspect(&cluster.intruder, "{{.State.ExitCode}}"), "2");
    assert!(
        stderr.contains("UNAUTHENTICATED") && stderr.contains("wrong token"),
        "the worker should say the learner refused its token:\n{stderr}"
    );
    cluster.wait_for(
        "the learner to count the refusal",
        Duration::from_secs(15),
        |s| unauthenticated(s) > refused_before,
    );
    let logs = cluster.logs("learner");
    assert!(
        log_events(&logs, "refused a request without a valid token")
            .iter()
            .any(|e| e["fields"]["reason"] == "wrong token"),
        "the learner should log the refusal:\n{logs}"
    );
    let mut volumes_used = mounted_volumes(std::slice::from_ref(&cluster.intruder));
    docker(
        Duration::from_secs(30),
        &["rm", "-f", "-v", &cluster.intruder],
    );

    // 6. Down leaves no containers, networks or volumes behind. Positive control first: the
    //    label filter does find the cluster.
    let (containers, networks, volumes) = cluster.leftovers();
    assert_eq!(
        containers.len(),
        5,
        "the label filter should find the learner and 4 workers: {containers:?}"
    );
    assert_eq!(networks.len(), 1, "the project network: {networks:?}");
    assert_eq!(volumes.len(), 1, "the runs volume: {volumes:?}");
    // The image declares VOLUME /runs: every container has a volume there, named (the learner's)
    // or anonymous (the workers' and the wrong-token worker's); none may outlive the test.
    volumes_used.extend(mounted_volumes(&containers));
    assert!(volumes_used.contains(&volumes[0]), "{volumes_used:?}");
    assert!(
        volumes_used.len() >= 6,
        "one volume per container: {volumes_used:?}"
    );
    cluster.compose(
        Duration::from_secs(120),
        &["down", "-v", "--remove-orphans", "-t", "2"],
    );
    let (containers, networks, volumes) = cluster.leftovers();
    assert!(
        containers.is_empty(),
        "containers left behind: {containers:?}"
    );
    assert!(networks.is_empty(), "networks left behind: {networks:?}");
    assert!(volumes.is_empty(), "volumes left behind: {volumes:?}");
    let all_volumes: BTreeSet<String> =
        lines(&docker(Duration::from_secs(30), &["volume", "ls", "-q"]))
            .into_iter()
            .collect();
    let kept: Vec<&String> = volumes_used.intersection(&all_volumes).collect();
    assert!(kept.is_empty(), "volumes left behind: {kept:?}");
    let intruder = docker(
        Duration::from_secs(30),
        &["ps", "-aq", "--filter", &format!("label={label}")],
    );
    assert!(intruder.trim().is_empty(), "left behind: {intruder}");
    eprintln!("[{:5.1}s] torn down", start.elapsed().as_secs_f64());
}
