//! Helpers of the cross-process end-to-end tests (the tests themselves are in `tests/tests/`).
//!
//! They run the real `learner` and `worker` binaries as child processes over loopback: find the
//! binaries next to the test executable, start them with a tiny run file, read what the learner
//! writes to its run directory (learner.addr, updates.jsonl, status.json, checkpoints), and speak
//! the raw protocol as a hostile client would. Every child is killed when its handle drops and
//! every wait is bounded. This crate knows nothing of the learner's internals beyond its files.
//!
//! # Layout
//! - [`bin`]: path of a workspace binary.
//! - [`Proc`]: a child process, killed on drop, with its log.
//! - [`Learner`], [`start_learner`], [`start_worker`]: the two programs.
//! - [`read_updates`], [`read_status`], [`wait_until`]: observing a run.
//! - [`tiny_config`]: a run file small enough for a test.
//! - [`RawMessage`], [`raw_session`]: a session whose messages are bytes made by hand (fields no
//!   current peer can send).
//! - [`Pki`]: certificate authorities and certificates made at test time (rcgen), for TLS.

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// Path of the workspace binary `name` (`learner` or `worker`) in this test's target directory.
///
/// Cargo builds a package's binaries only for that package's own integration tests, so these
/// exist when the test run included `-p learner-cli -p worker` (or `--workspace`).
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("current_exe");
    // target/<profile>/deps/e2e-<hash> -> target/<profile>/<name>
    let profile_dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("test executable in target/<profile>/deps");
    let path = profile_dir.join(format!("{name}{}", std::env::consts::EXE_SUFFIX));
    assert!(
        path.is_file(),
        "{} not found: build the binaries first, e.g. `cargo test -p learner-cli -p worker -p tests` or `cargo build --bins`",
        path.display()
    );
    path
}

/// A child process that is killed (SIGKILL) and reaped when dropped.
pub struct Proc {
    /// Name for messages.
    pub name: String,
    child: Option<Child>,
    /// Where its stdout and stderr go.
    pub log: PathBuf,
}

impl Proc {
    /// Starts `cmd` with stdout and stderr appended to `log`.
    pub fn spawn(name: &str, mut cmd: Command, log: PathBuf) -> Proc {
        let out = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&log)
            .expect("open log");
        let err = out.try_clone().expect("clone log");
        cmd.stdin(Stdio::null()).stdout(out).stderr(err);
        let child = cmd
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {name}: {e}"));
        Proc {
            name: name.to_string(),
            child: Some(child),
            log,
        }
    }

    /// Process id.
    pub fn id(&self) -> u32 {
        self.child.as_ref().map_or(0, Child::id)
    }

    /// SIGKILL now and reap.
    pub fn kill(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }

    /// Sends SIGTERM (via kill(1)).
    pub fn terminate(&self) {
        let _ = Command::new("kill")
            .arg("-TERM")
            .arg(self.id().to_string())
            .status();
    }

    /// Waits at most `timeout` for the process to exit.
    pub fn wait_timeout(&mut self, timeout: Duration) -> Option<ExitStatus> {
        let deadline = Instant::now() + timeout;
        let child = self.child.as_mut()?;
        loop {
            match child.try_wait() {
                Ok(Some(status)) => {
                    self.child = None;
                    return Some(status);
                }
                Ok(None) if Instant::now() < deadline => {
                    std::thread::sleep(Duration::from_millis(50))
                }
                _ => return None,
            }
        }
    }

    /// Whether it still runs.
    pub fn running(&mut self) -> bool {
        match self.child.as_mut() {
            Some(c) => matches!(c.try_wait(), Ok(None)),
            None => false,
        }
    }

    /// The last lines of its log, for failure messages.
    pub fn log_tail(&self, lines: usize) -> String {
        let text = std::fs::read_to_string(&self.log).unwrap_or_default();
        let all: Vec<&str> = text.lines().collect();
        let start = all.len().saturating_sub(lines);
        format!(
            "--- {} ({}) ---\n{}",
            self.name,
            self.log.display(),
            all[start..].join("\n")
        )
    }

    /// The whole log.
    pub fn log_text(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        self.kill();
    }
}

/// A running learner process.
pub struct Learner {
    /// The process.
    pub proc: Proc,
    /// Where it listens.
    pub addr: SocketAddr,
    /// Its run directory.
    pub run_dir: PathBuf,
}

impl Learner {
    /// `http://addr` for workers.
    pub fn url(&self) -> String {
        format!("http://{}", self.addr)
    }
}

/// A run file small enough for a test: 2 envs x 16 steps per worker, tiny networks, stop after
/// `max_updates` updates (0: no limit). `extra_distributed` lines are appended to the
/// `[distributed]` table.
pub fn tiny_config(max_updates: u64, extra_top: &str, extra_distributed: &str) -> String {
    format!(
        r#"scenario = "shockwave"
seed = 7
n_envs = 2
rollout_steps = 16
total_env_steps = 1000000
checkpoint_every = 2
keep_checkpoints = 3
eval_episodes = 1
{extra_top}

[ppo]
n_minibatches = 2
update_epochs = 2
actor_hidden = [16]
critic_hidden = [16]

[distributed]
heartbeat_secs = 1
worker_timeout_secs = 10.0
max_updates = {max_updates}
{extra_distributed}
"#
    )
}

/// Starts `learner train` with `config_toml` in `run_dir` (no local workers, no evaluation) and
/// waits for it to listen. `listen` defaults to `127.0.0.1:0`.
pub fn start_learner(
    run_dir: &Path,
    config_toml: &str,
    listen: Option<SocketAddr>,
    extra: &[&str],
) -> Learner {
    std::fs::create_dir_all(run_dir).expect("run dir");
    let config = run_dir.with_extension("toml");
    std::fs::write(&config, config_toml).expect("write config");
    let addr_file = run_dir.join("learner.addr");
    let _ = std::fs::remove_file(&addr_file);
    let listen = listen.map_or("127.0.0.1:0".to_string(), |a| a.to_string());
    let mut cmd = Command::new(bin("learner"));
    cmd.args([
        "train",
        "--local-workers",
        "0",
        "--no-eval",
        "--dashboard",
        "127.0.0.1:0",
        "--listen",
        &listen,
    ])
    .arg("--config")
    .arg(&config)
    .arg("--run-dir")
    .arg(run_dir)
    .args(extra)
    .env_remove("WAVEBREAK_TOKEN")
    // WB_TEST_LEARNER_LOG (say `server=debug,info`) raises the learner's log level when a
    // test is being debugged; its log tail is in the failure messages.
    .env(
        "RUST_LOG",
        std::env::var("WB_TEST_LEARNER_LOG").unwrap_or_else(|_| "info".into()),
    );
    let log = run_dir.with_extension("learner.log");
    let mut proc = Proc::spawn("learner", cmd, log);
    let deadline = Instant::now() + Duration::from_secs(30);
    let addr = loop {
        if let Some(addr) = std::fs::read_to_string(&addr_file)
            .ok()
            .and_then(|s| s.trim().parse().ok())
        {
            break addr;
        }
        assert!(
            proc.running(),
            "learner exited before listening\n{}",
            proc.log_tail(40)
        );
        assert!(
            Instant::now() < deadline,
            "learner did not listen within 30 s\n{}",
            proc.log_tail(40)
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    Learner {
        proc,
        addr,
        run_dir: run_dir.to_path_buf(),
    }
}

/// Starts `worker --connect url --name name` with `extra` flags; its log goes next to `dir`.
pub fn start_worker(dir: &Path, url: &str, name: &str, extra: &[&str]) -> Proc {
    let mut cmd = Command::new(bin("worker"));
    cmd.args([
        "--connect",
        url,
        "--name",
        name,
        "--envs",
        "2",
        "--max-backoff-ms",
        "500",
    ])
    .args(extra)
    .env_remove("WAVEBREAK_TOKEN")
    .env("RUST_LOG", "info");
    Proc::spawn(name, cmd, dir.join(format!("{name}.log")))
}

/// The parsed lines of `<run_dir>/updates.jsonl` (a torn last line is skipped).
pub fn read_updates(run_dir: &Path) -> Vec<serde_json::Value> {
    let Ok(f) = std::fs::File::open(run_dir.join("updates.jsonl")) else {
        return Vec::new();
    };
    BufReader::new(f)
        .lines()
        .map_while(Result::ok)
        .filter_map(|l| serde_json::from_str(&l).ok())
        .collect()
}

/// `<run_dir>/status.json`, if written yet.
pub fn read_status(run_dir: &Path) -> Option<serde_json::Value> {
    let text = std::fs::read_to_string(run_dir.join("status.json")).ok()?;
    serde_json::from_str(&text).ok()
}

/// Polls `f` every 50 ms until it is true or `timeout` passes; returns whether it became true.
pub fn wait_until(timeout: Duration, mut f: impl FnMut() -> bool) -> bool {
    let deadline = Instant::now() + timeout;
    loop {
        if f() {
            return true;
        }
        if Instant::now() >= deadline {
            return false;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// The reject count for `reason` in a status.json value (0 if absent).
pub fn rejects(status: &serde_json::Value, reason: &str) -> u64 {
    status["rejects"][reason].as_u64().unwrap_or(0)
}

/// Asserts the common invariants of a sync run's updates.jsonl: versions rise by one, and each
/// batch was produced by the version the update started from.
pub fn assert_sync_updates(updates: &[serde_json::Value]) {
    let mut last: Option<u64> = None;
    for u in updates {
        let version = u["version"].as_u64().expect("version");
        let from = u["from_version"].as_u64().expect("from_version");
        assert_eq!(
            version,
            from + 1,
            "an update advances the version by one: {u}"
        );
        if let Some(prev) = last {
            assert!(
                version > prev,
                "versions rise monotonically: {prev} then {version}"
            );
        }
        last = Some(version);
        let batches = u["batches"].as_array().expect("batches");
        assert!(
            !batches.is_empty(),
            "an update uses at least one batch: {u}"
        );
        for b in batches {
            assert_eq!(
                b["policy_version"].as_u64(),
                Some(from),
                "batch carries the version that produced it: {u}"
            );
        }
    }
}

/// A message sent as the bytes it holds: a protobuf encoding made by hand, e.g. with a field the
/// protocol no longer has. (Decoding one keeps nothing.)
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RawMessage(pub Vec<u8>);

impl prost::Message for RawMessage {
    fn encode_raw(&self, buf: &mut impl prost::bytes::BufMut) {
        buf.put_slice(&self.0);
    }

    fn merge_field(
        &mut self,
        tag: u32,
        wire_type: prost::encoding::WireType,
        buf: &mut impl prost::bytes::Buf,
        ctx: prost::encoding::DecodeContext,
    ) -> Result<(), prost::DecodeError> {
        prost::encoding::skip_field(wire_type, tag, buf, ctx)
    }

    fn encoded_len(&self) -> usize {
        self.0.len()
    }

    fn clear(&mut self) {
        self.0.clear();
    }
}

/// Opens `wavebreak.v1.Learner/Session` at `url` sending the raw messages of `rx` (each the
/// encoding of a `WorkerMessage`, or anything else), with `token` as the bearer token. A
/// connection that fails is UNAVAILABLE.
pub async fn raw_session(
    url: &str,
    token: Option<&str>,
    rx: tokio::sync::mpsc::Receiver<RawMessage>,
) -> Result<tonic::Streaming<proto::v1::LearnerMessage>, tonic::Status> {
    let endpoint = tonic::transport::Endpoint::from_shared(url.to_string()).expect("a URL");
    raw_session_at(endpoint, token, rx).await
}

/// [`raw_session`] over `endpoint` (say, with a TLS configuration).
pub async fn raw_session_at(
    endpoint: tonic::transport::Endpoint,
    token: Option<&str>,
    rx: tokio::sync::mpsc::Receiver<RawMessage>,
) -> Result<tonic::Streaming<proto::v1::LearnerMessage>, tonic::Status> {
    let channel = endpoint
        .connect()
        .await
        .map_err(|e| tonic::Status::unavailable(e.to_string()))?;
    let mut grpc = tonic::client::Grpc::new(channel);
    grpc.ready()
        .await
        .map_err(|e| tonic::Status::unavailable(e.to_string()))?;
    let mut req = tonic::Request::new(tokio_stream::wrappers::ReceiverStream::new(rx));
    if let Some(t) = token {
        req.metadata_mut()
            .insert("authorization", format!("Bearer {t}").parse().unwrap());
    }
    let path =
        tonic::codegen::http::uri::PathAndQuery::from_static("/wavebreak.v1.Learner/Session");
    let codec = tonic_prost::ProstCodec::<RawMessage, proto::v1::LearnerMessage>::default();
    grpc.streaming(req, path, codec)
        .await
        .map(|r| r.into_inner())
}

/// Certificates made at test time: a CA, the learner's certificate for `localhost` signed by
/// it, and client certificates signed by it or by another CA. Everything (private keys
/// included) is written to a temporary directory only.
pub struct Pki {
    dir: PathBuf,
    ca: rcgen::CertifiedIssuer<'static, rcgen::KeyPair>,
    other: rcgen::CertifiedIssuer<'static, rcgen::KeyPair>,
}

/// Paths of a certificate and its key.
#[derive(Clone, Debug)]
pub struct CertFiles {
    /// PEM certificate.
    pub cert: PathBuf,
    /// PEM private key.
    pub key: PathBuf,
}

impl Pki {
    /// Two CAs (`ca.pem`, `other-ca.pem`) and the learner's certificate (`learner.pem`,
    /// `learner.key`, for `localhost` and 127.0.0.1), in `dir`.
    pub fn new(dir: &Path) -> Pki {
        let ca_params = |cn: &str| {
            let mut p = rcgen::CertificateParams::new(Vec::<String>::new()).unwrap();
            p.is_ca = rcgen::IsCa::Ca(rcgen::BasicConstraints::Unconstrained);
            p.distinguished_name
                .push(rcgen::DnType::CommonName, cn.to_string());
            p.key_usages = vec![
                rcgen::KeyUsagePurpose::KeyCertSign,
                rcgen::KeyUsagePurpose::DigitalSignature,
            ];
            p
        };
        let ca = rcgen::CertifiedIssuer::self_signed(
            ca_params("wavebreak test CA"),
            rcgen::KeyPair::generate().unwrap(),
        )
        .unwrap();
        let other = rcgen::CertifiedIssuer::self_signed(
            ca_params("another CA"),
            rcgen::KeyPair::generate().unwrap(),
        )
        .unwrap();
        std::fs::create_dir_all(dir).unwrap();
        std::fs::write(dir.join("ca.pem"), ca.pem()).unwrap();
        std::fs::write(dir.join("other-ca.pem"), other.pem()).unwrap();
        let pki = Pki {
            dir: dir.to_path_buf(),
            ca,
            other,
        };
        pki.issue(
            "learner",
            &["localhost", "127.0.0.1"],
            rcgen::ExtendedKeyUsagePurpose::ServerAuth,
            false,
        );
        pki
    }

    /// `ca.pem`: the CA of the learner's and the clients' certificates.
    pub fn ca(&self) -> PathBuf {
        self.dir.join("ca.pem")
    }

    /// The learner's certificate and key.
    pub fn learner(&self) -> CertFiles {
        CertFiles {
            cert: self.dir.join("learner.pem"),
            key: self.dir.join("learner.key"),
        }
    }

    /// A client certificate for the DNS names `names`, signed by the CA (or by the other CA).
    pub fn client(&self, file: &str, names: &[&str], other_ca: bool) -> CertFiles {
        self.issue(
            file,
            names,
            rcgen::ExtendedKeyUsagePurpose::ClientAuth,
            other_ca,
        )
    }

    fn issue(
        &self,
        file: &str,
        names: &[&str],
        usage: rcgen::ExtendedKeyUsagePurpose,
        other_ca: bool,
    ) -> CertFiles {
        let sans: Vec<String> = names.iter().map(|n| n.to_string()).collect();
        let mut p = rcgen::CertificateParams::new(sans).unwrap();
        p.distinguished_name
            .push(rcgen::DnType::CommonName, names[0].to_string());
        p.extended_key_usages = vec![usage];
        let key = rcgen::KeyPair::generate().unwrap();
        let issuer = if other_ca { &self.other } else { &self.ca };
        let cert = p.signed_by(&key, issuer).unwrap();
        let files = CertFiles {
            cert: self.dir.join(format!("{file}.pem")),
            key: self.dir.join(format!("{file}.key")),
        };
        std::fs::write(&files.cert, cert.pem()).unwrap();
        std::fs::write(&files.key, key.serialize_pem()).unwrap();
        files
    }
}
