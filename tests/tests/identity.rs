//! Worker identities no one else can take (issue 26): a tokens file binds each worker's name to
//! its own token, mutual TLS binds it to its client certificate. A credential cannot claim
//! another worker's name (PERMISSION_DENIED), so it can neither work under it nor get it
//! quarantined; revoking one credential ends that worker alone; and with mutual TLS a client
//! without a certificate from the client CA gets no session at all.

use std::path::Path;
use std::time::Duration;

use proto::v1::{self, learner_client::LearnerClient, learner_message, worker_message};
use server::auth::tokens_file_line;
use tests::*;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::transport::{Certificate, ClientTlsConfig, Endpoint, Identity};
use tonic::{Code, Request};

/// An open session: what to send on, what comes back, the assignment.
struct Joined {
    tx: mpsc::Sender<v1::WorkerMessage>,
    inbound: tonic::Streaming<v1::LearnerMessage>,
    assignment: v1::Assignment,
}

fn join_msg(name: &str) -> v1::WorkerMessage {
    v1::WorkerMessage {
        kind: Some(worker_message::Kind::Join(v1::Join {
            name: name.into(),
            max_envs: 2,
            protocol_version: proto::PROTOCOL_VERSION,
        })),
    }
}

/// Joins at `endpoint` as `name` with `token`; `Err` is the status that refused it (a
/// connection that fails, e.g. a TLS handshake the learner refuses, is UNAVAILABLE).
async fn join_at(
    endpoint: Endpoint,
    token: Option<&str>,
    name: &str,
) -> Result<Joined, tonic::Status> {
    let channel = endpoint
        .connect()
        .await
        .map_err(|e| tonic::Status::unavailable(format!("connect: {e:?}")))?;
    let mut client = LearnerClient::new(channel);
    let (tx, rx) = mpsc::channel(4);
    tx.send(join_msg(name)).await.unwrap();
    let mut req = Request::new(ReceiverStream::new(rx));
    if let Some(t) = token {
        req.metadata_mut()
            .insert("authorization", format!("Bearer {t}").parse().unwrap());
    }
    let mut inbound = client.session(req).await?.into_inner();
    match inbound.message().await?.and_then(|m| m.kind) {
        Some(learner_message::Kind::Assignment(assignment)) => Ok(Joined {
            tx,
            inbound,
            assignment,
        }),
        other => panic!("expected an assignment, got {other:?}"),
    }
}

async fn join(url: &str, token: &str, name: &str) -> Result<Joined, tonic::Status> {
    join_at(
        Endpoint::from_shared(url.to_string()).unwrap(),
        Some(token),
        name,
    )
    .await
}

/// Sends a batch of the wrong shape on `s` and returns the status that ends the stream: one
/// reject, one strike towards the quarantine of the stream's name.
async fn misbehave(mut s: Joined) -> tonic::Status {
    let batch = v1::RolloutBatch {
        worker_id: s.assignment.worker_id,
        n_steps: 1,
        n_envs: 1,
        obs_dim: 1,
        act_dim: 1,
        ..Default::default()
    };
    s.tx.send(v1::WorkerMessage {
        kind: Some(worker_message::Kind::Batch(batch)),
    })
    .await
    .unwrap();
    loop {
        match tokio::time::timeout(Duration::from_secs(20), s.inbound.message())
            .await
            .expect("an answer within 20 s")
        {
            Err(status) => return status,
            Ok(Some(_)) => continue,
            Ok(None) => panic!("stream closed without a status"),
        }
    }
}

/// Accepted batches of the worker named `name` in status.json (its newest stream).
fn batches_of(run: &Path, name: &str) -> u64 {
    read_status(run)
        .and_then(|s| {
            s["workers"].as_array().and_then(|ws| {
                ws.iter()
                    .filter(|w| w["name"] == name)
                    .filter_map(|w| w["batches"].as_u64())
                    .max()
            })
        })
        .unwrap_or(0)
}

fn write_tokens(path: &Path, lines: &[(&str, &str)]) {
    let text: Vec<String> = lines.iter().map(|(n, t)| tokens_file_line(n, t)).collect();
    // Atomically, as a Kubernetes Secret volume changes: never a half-written file.
    let tmp = path.with_extension("new");
    std::fs::write(&tmp, format!("# name sha256(token)\n{}\n", text.join("\n"))).unwrap();
    std::fs::rename(&tmp, path).unwrap();
}

/// Waits (blocking this runtime thread) until `f`, at most `secs`.
fn block_until(secs: u64, f: impl FnMut() -> bool) -> bool {
    tokio::task::block_in_place(|| wait_until(Duration::from_secs(secs), f))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_tokens_file_binds_names_quarantines_and_revokes_one_worker_at_a_time() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let tokens = dir.path().join("tokens");
    write_tokens(
        &tokens,
        &[("a", "token-a"), ("b", "token-b"), ("c", "token-c")],
    );
    let cfg = tiny_config(0, "", "sync_timeout_secs = 3.0\nquarantine_after = 3\n");
    let tokens_arg = tokens.display().to_string();
    let mut learner = start_learner(&run, &cfg, None, &["--tokens-file", &tokens_arg]);
    let url = learner.url();
    let mut b = start_worker(dir.path(), &url, "b", &["--token", "token-b"]);
    let mut c = start_worker(dir.path(), &url, "c", &["--token", "token-c"]);
    assert!(
        block_until(60, || read_updates(&run).len() >= 2),
        "no training\n{}",
        learner.proc.log_tail(30)
    );

    // Credential A claiming B's name: refused, as a raw client and as a worker process (which
    // exits at once with the learner's reason).
    let e = join(&url, "token-a", "b").await.err().expect("refused");
    assert_eq!(e.code(), Code::PermissionDenied, "{e:?}");
    assert!(
        e.message().contains("bound to the name `a`"),
        "{}",
        e.message()
    );
    let mut impostor = start_worker(dir.path(), &url, "b", &["--token", "token-a"]);
    let exit = tokio::task::block_in_place(|| impostor.wait_timeout(Duration::from_secs(20)));
    assert_eq!(
        exit.and_then(|s| s.code()),
        Some(2),
        "{}",
        impostor.log_tail(10)
    );
    assert!(
        impostor.log_text().contains("PERMISSION_DENIED"),
        "{}",
        impostor.log_tail(10)
    );
    // A token no line holds is not a credential at all.
    let e = join(&url, "token-x", "x").await.err().expect("refused");
    assert_eq!(e.code(), Code::Unauthenticated, "{e:?}");

    // A misbehaves under its own name three times in a row: quarantined.
    for _ in 0..3 {
        let s = join(&url, "token-a", "a").await.expect("a joins as a");
        assert_eq!(misbehave(s).await.code(), Code::InvalidArgument);
    }
    let e = join(&url, "token-a", "a").await.err().expect("quarantined");
    assert_eq!(e.code(), Code::Unavailable, "{e:?}");
    assert!(e.message().contains("quarantined"), "{}", e.message());
    // ... and still cannot take B's name, so it cannot get B quarantined either.
    let e = join(&url, "token-a", "b").await.err().expect("refused");
    assert_eq!(e.code(), Code::PermissionDenied, "{e:?}");

    // B (and C) keep training while A serves its quarantine.
    let (updates, b_batches) = (read_updates(&run).len(), batches_of(&run, "b"));
    assert!(
        block_until(60, || read_updates(&run).len() >= updates + 2
            && batches_of(&run, "b") > b_batches),
        "B stopped training while A is quarantined\n{}\n{}",
        learner.proc.log_tail(30),
        b.log_tail(10)
    );
    let status = read_status(&run).unwrap();
    let quarantined: Vec<&str> = status["quarantined"]
        .as_array()
        .unwrap()
        .iter()
        .map(|q| q["name"].as_str().unwrap())
        .collect();
    assert_eq!(quarantined, ["a"], "{status}");
    assert!(rejects(&status, "permission_denied") >= 3, "{status}");
    assert!(
        b.running() && c.running(),
        "{}\n{}",
        b.log_tail(10),
        c.log_tail(10)
    );

    // Revoke C and admit D, without a restart: C's stream ends and C exits with the reason; its
    // token is refused on the next stream; B trains on, and D joins.
    write_tokens(
        &tokens,
        &[("a", "token-a"), ("b", "token-b"), ("d", "token-d")],
    );
    let exit = tokio::task::block_in_place(|| c.wait_timeout(Duration::from_secs(20)));
    assert_eq!(exit.and_then(|s| s.code()), Some(2), "{}", c.log_tail(10));
    assert!(c.log_text().contains("revoked"), "{}", c.log_tail(10));
    let e = join(&url, "token-c", "c").await.err().expect("revoked");
    assert_eq!(e.code(), Code::Unauthenticated, "{e:?}");
    let d = start_worker(dir.path(), &url, "d", &["--token", "token-d"]);
    let (updates, b_batches) = (read_updates(&run).len(), batches_of(&run, "b"));
    assert!(
        block_until(60, || read_updates(&run).len() >= updates + 2
            && batches_of(&run, "b") > b_batches
            && batches_of(&run, "d") >= 1),
        "B and D should train after C's revocation\n{}\n{}\n{}",
        learner.proc.log_tail(30),
        b.log_tail(10),
        d.log_tail(10)
    );
    assert!(b.running(), "{}", b.log_tail(10));
    assert!(learner.proc.running(), "{}", learner.proc.log_tail(30));
    assert!(
        learner.proc.log_text().contains("reloaded the tokens file"),
        "{}",
        learner.proc.log_tail(30)
    );
    assert_sync_updates(&read_updates(&run));
}

/// A TLS endpoint at the learner trusting `ca`, with an optional client certificate.
fn tls_endpoint(url: &str, ca: &Path, client: Option<&CertFiles>) -> Endpoint {
    let mut tls = ClientTlsConfig::new()
        .ca_certificate(Certificate::from_pem(std::fs::read(ca).unwrap()))
        .domain_name("localhost");
    if let Some(c) = client {
        tls = tls.identity(Identity::from_pem(
            std::fs::read(&c.cert).unwrap(),
            std::fs::read(&c.key).unwrap(),
        ));
    }
    Endpoint::from_shared(url.to_string())
        .unwrap()
        .connect_timeout(Duration::from_secs(5))
        .tls_config(tls)
        .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn mutual_tls_admits_only_the_client_ca_and_binds_the_name_to_the_certificate() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let pki = Pki::new(&dir.path().join("pki"));
    let server = pki.learner();
    let w_a = pki.client("w-a", &["w-a"], false);
    let w_b = pki.client("w-b", &["w-b"], false);
    // Claims w-a's name, from a CA the learner does not trust.
    let rogue = pki.client("rogue", &["w-a"], true);
    let cfg = tiny_config(0, "batches_per_update = 1", "sync_timeout_secs = 3.0\n");
    let (cert, key, ca) = (
        server.cert.display().to_string(),
        server.key.display().to_string(),
        pki.ca().display().to_string(),
    );
    let mut learner = start_learner(
        &run,
        &cfg,
        None,
        &[
            "--tls-cert",
            &cert,
            "--tls-key",
            &key,
            "--tls-client-ca",
            &ca,
        ],
    );
    let url = format!("https://{}", learner.addr);
    let (wa_cert, wa_key) = (
        w_a.cert.display().to_string(),
        w_a.key.display().to_string(),
    );
    let worker = start_worker(
        dir.path(),
        &url,
        "w-a",
        &[
            "--tls-ca",
            &ca,
            "--tls-domain",
            "localhost",
            "--tls-cert",
            &wa_cert,
            "--tls-key",
            &wa_key,
        ],
    );
    assert!(
        block_until(60, || read_updates(&run).len() >= 2),
        "the worker with a certificate of the client CA trains\n{}\n{}",
        learner.proc.log_tail(30),
        worker.log_tail(20)
    );

    // No client certificate: UNAUTHENTICATED (the TLS layer lets it through so that health
    // probes work; the learner service refuses it). One from another CA: the TLS handshake
    // fails (the learner's alert is `UnknownCA`), so the call fails with its connection, before
    // the learner answers any gRPC. Which code the client's tonic gives that depends on when its
    // TLS 1.3 handshake noticed: UNAVAILABLE, CANCELLED or UNKNOWN, each with a transport error
    // as its source, never a status sent by the learner. No session either way.
    let e = join_at(tls_endpoint(&url, &pki.ca(), None), None, "w-a")
        .await
        .err()
        .expect("no certificate: a session");
    assert_eq!(e.code(), Code::Unauthenticated, "{e:?}");
    assert!(
        e.message().contains("no client certificate"),
        "{}",
        e.message()
    );
    let e = join_at(tls_endpoint(&url, &pki.ca(), Some(&rogue)), None, "w-a")
        .await
        .err()
        .expect("another CA: a session");
    assert!(
        matches!(
            e.code(),
            Code::Unavailable | Code::Cancelled | Code::Unknown
        ) && format!("{e:?}").contains("Transport"),
        "another CA: {e:?}"
    );
    // A real worker without a certificate stops at once with the learner's reason.
    let mut bare = start_worker(
        dir.path(),
        &url,
        "w-a",
        &["--tls-ca", &ca, "--tls-domain", "localhost"],
    );
    let exit = tokio::task::block_in_place(|| bare.wait_timeout(Duration::from_secs(20)));
    assert_eq!(
        exit.and_then(|s| s.code()),
        Some(2),
        "{}",
        bare.log_tail(10)
    );
    assert!(
        bare.log_text().contains("no client certificate"),
        "{}",
        bare.log_tail(10)
    );
    // A good certificate claiming another name: PERMISSION_DENIED, both ways.
    for (client, name) in [(&w_b, "w-a"), (&w_a, "w-b")] {
        let e = join_at(tls_endpoint(&url, &pki.ca(), Some(client)), None, name)
            .await
            .err()
            .expect("refused");
        assert_eq!(e.code(), Code::PermissionDenied, "{e:?}");
        assert!(
            e.message().contains("the client certificate is for"),
            "{}",
            e.message()
        );
    }
    // w-b's own name is fine: its certificate is a credential like w-a's.
    let s = join_at(tls_endpoint(&url, &pki.ca(), Some(&w_b)), None, "w-b")
        .await
        .expect("w-b joins as itself");
    drop(s);

    // status.json is written at every update; the refusals are counted in it by the next ones.
    assert!(
        block_until(30, || read_status(&run)
            .is_some_and(|s| rejects(&s, "permission_denied") >= 2)),
        "{}",
        learner.proc.log_tail(30)
    );
    let status = read_status(&run).unwrap();
    let names: std::collections::BTreeSet<&str> = status["workers"]
        .as_array()
        .unwrap()
        .iter()
        .map(|w| w["name"].as_str().unwrap())
        .collect();
    assert!(
        names.iter().all(|n| ["w-a", "w-b"].contains(n)),
        "only certificate holders under their own names had sessions: {status}"
    );
    // Health probes need no certificate.
    let channel = tls_endpoint(&url, &pki.ca(), None).connect().await.unwrap();
    let health = tonic_health::pb::health_client::HealthClient::new(channel)
        .check(tonic_health::pb::HealthCheckRequest {
            service: "wavebreak.v1.Learner".into(),
        })
        .await
        .expect("a health answer without a client certificate");
    assert_eq!(health.into_inner().status, 1, "SERVING");
    assert!(learner.proc.running(), "{}", learner.proc.log_tail(30));
}
