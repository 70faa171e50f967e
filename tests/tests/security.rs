//! Authentication and hostile peers: the learner refuses, counts, and keeps training.

use std::time::Duration;

use learner::{Collector, Policy, PolicyWeights, Rollout, RunningMeanStd};
use prost::Message as _;
use proto::convert::TaggedRollout;
use proto::v1::{self, learner_client::LearnerClient, learner_message, worker_message};
use rand::SeedableRng;
use tests::*;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Code, Request};

/// Changes a good batch into a hostile one.
type Mutation = Box<dyn FnOnce(&mut v1::RolloutBatch, &RawSession)>;

const TOKEN: &str = "correct horse battery staple";

fn bearer<T>(mut req: Request<T>, token: &str) -> Request<T> {
    req.metadata_mut()
        .insert("authorization", format!("Bearer {token}").parse().unwrap());
    req
}

/// A raw protocol session, as a hostile client would hold it.
struct RawSession {
    tx: mpsc::Sender<v1::WorkerMessage>,
    inbound: tonic::Streaming<v1::LearnerMessage>,
    assignment: v1::Assignment,
    version: u64,
}

fn join_msg(protocol_version: u32) -> v1::WorkerMessage {
    v1::WorkerMessage {
        kind: Some(worker_message::Kind::Join(v1::Join {
            name: "hostile".into(),
            max_envs: 2,
            protocol_version,
        })),
    }
}

async fn open(
    url: &str,
    token: Option<&str>,
    first: v1::WorkerMessage,
) -> Result<tonic::Streaming<v1::LearnerMessage>, tonic::Status> {
    let mut client = LearnerClient::connect(url.to_string())
        .await
        .expect("connect");
    let (tx, rx) = mpsc::channel(4);
    tx.send(first).await.unwrap();
    let mut req = Request::new(ReceiverStream::new(rx));
    if let Some(t) = token {
        req = bearer(req, t);
    }
    // Keep the sender alive for the call by leaking it into the stream's lifetime: the test
    // sessions that need to send more use `join` below.
    let resp = client.session(req).await;
    drop(tx);
    resp.map(|r| r.into_inner())
}

async fn join(url: &str) -> RawSession {
    let mut client = LearnerClient::connect(url.to_string())
        .await
        .expect("connect");
    let (tx, rx) = mpsc::channel(4);
    tx.send(join_msg(proto::PROTOCOL_VERSION)).await.unwrap();
    let mut inbound = client
        .session(bearer(Request::new(ReceiverStream::new(rx)), TOKEN))
        .await
        .expect("join")
        .into_inner();
    let Some(learner_message::Kind::Assignment(assignment)) =
        inbound.message().await.unwrap().and_then(|m| m.kind)
    else {
        panic!("no assignment")
    };
    let Some(learner_message::Kind::Policy(p)) =
        inbound.message().await.unwrap().and_then(|m| m.kind)
    else {
        panic!("no weights")
    };
    RawSession {
        tx,
        inbound,
        assignment,
        version: p.version,
    }
}

/// A batch that passes every check, shaped after the assignment.
fn good_batch(s: &RawSession, obs_dim: usize, act_dim: usize) -> v1::RolloutBatch {
    let (t, e) = (
        s.assignment.rollout_steps as usize,
        s.assignment.n_envs as usize,
    );
    let n = t * e;
    v1::RolloutBatch {
        worker_id: s.assignment.worker_id,
        sequence: 0,
        policy_version: s.version,
        n_steps: t as u32,
        n_envs: e as u32,
        obs_dim: obs_dim as u32,
        act_dim: act_dim as u32,
        obs: vec![0.0; n * obs_dim],
        actions: vec![0.5; n * act_dim],
        logprobs: vec![-1.0; n],
        values: vec![0.0; n],
        rewards: vec![0.0; n],
        terminated: vec![false; n],
        truncated: vec![false; n],
        truncation_values: vec![0.0; n],
        last_values: vec![0.0; e],
        agent_counts: vec![],
        agent_envs: vec![],
        agent_ids: vec![],
        episodes: vec![],
    }
}

/// Sends `batch` on a fresh session and returns how the learner answered: the status that ended
/// the stream, or the code of a BatchRejected message.
async fn answer_to(
    url: &str,
    mutate: impl FnOnce(&mut v1::RolloutBatch, &RawSession),
) -> (Code, String) {
    let mut s = join(url).await;
    let scenario = sim::Scenario::from_toml_str(&s.assignment.scenario_toml, "assignment").unwrap();
    let mut batch = if scenario.is_agent_mode() {
        good_agent_batch(&s, scenario.policy_obs_dim())
    } else {
        good_batch(&s, scenario.obs_dim(), scenario.act_dim())
    };
    mutate(&mut batch, &s);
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
            Err(status) => return (status.code(), status.message().to_string()),
            Ok(None) => panic!("stream closed without a status"),
            Ok(Some(m)) => match m.kind {
                Some(learner_message::Kind::Rejected(r)) => return (Code::from(r.code), r.reason),
                Some(learner_message::Kind::Policy(p)) => s.version = p.version,
                other => panic!("unexpected {other:?}"),
            },
        }
    }
}

/// (4) A missing or wrong token: UNAUTHENTICATED, counted, no effect on training.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn missing_or_wrong_token_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let mut learner = start_learner(&run, &tiny_config(0, "", ""), None, &["--token", TOKEN]);
    let url = learner.url();
    let _good = start_worker(dir.path(), &url, "good", &["--token", TOKEN]);

    // A worker process with the wrong token exits at once with a clear message, no retry loop.
    let mut bad = start_worker(dir.path(), &url, "intruder", &["--token", "guess"]);
    let status = bad.wait_timeout(Duration::from_secs(15));
    assert_eq!(
        status.and_then(|s| s.code()),
        Some(2),
        "{}",
        bad.log_tail(10)
    );
    assert!(
        bad.log_text().contains("UNAUTHENTICATED"),
        "{}",
        bad.log_tail(10)
    );
    // Without a token (env var cleared by start_worker).
    let mut anon = start_worker(dir.path(), &url, "anonymous", &[]);
    assert_eq!(
        anon.wait_timeout(Duration::from_secs(15))
            .and_then(|s| s.code()),
        Some(2),
        "{}",
        anon.log_tail(10)
    );

    // Raw clients.
    let err = open(&url, None, join_msg(proto::PROTOCOL_VERSION))
        .await
        .unwrap_err();
    assert_eq!(err.code(), Code::Unauthenticated);
    let err = open(&url, Some("Bearer-not"), join_msg(proto::PROTOCOL_VERSION))
        .await
        .unwrap_err();
    assert_eq!(err.code(), Code::Unauthenticated);

    // Training ran throughout; stop it (SIGTERM) and look at what it did.
    let exit = tokio::task::spawn_blocking(move || {
        learner.proc.terminate();
        let s = learner.proc.wait_timeout(Duration::from_secs(30));
        (s, learner.proc.log_tail(30))
    })
    .await
    .unwrap();
    assert!(
        exit.0.is_some_and(|s| s.success()),
        "{:?}\n{}",
        exit.0,
        exit.1
    );
    let updates = read_updates(&run);
    assert!(!updates.is_empty(), "training went on");
    assert_sync_updates(&updates);
    let status = read_status(&run).unwrap();
    assert!(rejects(&status, "unauthenticated") >= 4, "{status}");
    let names: Vec<&str> = status["workers"]
        .as_array()
        .unwrap()
        .iter()
        .map(|w| w["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["good"], "refused peers never registered");
}

/// (5) A hostile client sends wrong lengths, NaN/inf, out-of-range actions, stale and future
/// versions, an unknown worker id, an oversized message: each gets a fitting status code,
/// training goes on, and the rejects are counted.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hostile_batches_get_fitting_codes_and_training_goes_on() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let cfg = tiny_config(
        0,
        "",
        // Every hostile case joins under the same name: no quarantine here (robust.rs tests it).
        "sync_timeout_secs = 1.0\nmax_message_bytes = 1048576\nquarantine_after = 0\n",
    );
    let mut learner = start_learner(&run, &cfg, None, &["--token", TOKEN]);
    let url = learner.url();
    let good = start_worker(dir.path(), &url, "good", &["--token", TOKEN]);

    let cases: Vec<(&str, Code, Mutation)> = vec![
        (
            "short obs",
            Code::InvalidArgument,
            Box::new(|b, _| {
                b.obs.pop();
            }),
        ),
        (
            "wrong n_envs",
            Code::InvalidArgument,
            Box::new(|b, _| b.n_envs += 1),
        ),
        (
            "NaN value",
            Code::InvalidArgument,
            Box::new(|b, _| b.values[3] = f32::NAN),
        ),
        (
            "inf reward",
            Code::InvalidArgument,
            Box::new(|b, _| b.rewards[0] = f32::INFINITY),
        ),
        (
            "action out of range",
            Code::InvalidArgument,
            Box::new(|b, _| b.actions[1] = 1.0e9),
        ),
        (
            "log-prob out of range",
            Code::InvalidArgument,
            Box::new(|b, _| b.logprobs[1] = 1.0e6),
        ),
        (
            "future version",
            Code::InvalidArgument,
            Box::new(|b, _| b.policy_version += 5),
        ),
        (
            "unknown worker id",
            Code::FailedPrecondition,
            Box::new(|b, _| b.worker_id += 1000),
        ),
        (
            "oversized",
            Code::ResourceExhausted,
            Box::new(|b, _| b.obs = vec![0.0; 400_000]),
        ),
    ];
    for (what, want, mutate) in cases {
        let (code, msg) = answer_to(&url, mutate).await;
        assert_eq!(code, want, "{what}: got {code:?} ({msg})");
    }

    // Bytes that do not decode as a WorkerMessage, after a good Join: INVALID_ARGUMENT (malformed).
    let (tx, rx) = mpsc::channel(4);
    tx.send(RawMessage(
        join_msg(proto::PROTOCOL_VERSION).encode_to_vec(),
    ))
    .await
    .unwrap();
    let mut inbound = raw_session(&url, Some(TOKEN), rx).await.expect("join");
    // A batch field (2) whose 3 bytes are a truncated varint.
    tx.send(RawMessage(vec![0x12, 0x03, 0xff, 0xff, 0xff]))
        .await
        .unwrap();
    let status = loop {
        match tokio::time::timeout(Duration::from_secs(20), inbound.message())
            .await
            .expect("an answer within 20 s")
        {
            Err(status) => break status,
            Ok(Some(_)) => continue,
            Ok(None) => panic!("stream closed without a status"),
        }
    };
    assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
    drop(tx);

    // Stale: wait until the learner has moved past a version, then send a batch of the old one.
    let mut s = join(&url).await;
    let old = s.version;
    while s.version == old {
        match tokio::time::timeout(Duration::from_secs(30), s.inbound.message())
            .await
            .expect("a new version")
        {
            Ok(Some(v1::LearnerMessage {
                kind: Some(learner_message::Kind::Policy(p)),
            })) => s.version = p.version,
            other => panic!("unexpected {other:?}"),
        }
    }
    let scenario = sim::Scenario::from_toml_str(&s.assignment.scenario_toml, "a").unwrap();
    let mut batch = good_batch(&s, scenario.obs_dim(), scenario.act_dim());
    batch.policy_version = old;
    s.tx.send(v1::WorkerMessage {
        kind: Some(worker_message::Kind::Batch(batch)),
    })
    .await
    .unwrap();
    let rejected = loop {
        match tokio::time::timeout(Duration::from_secs(20), s.inbound.message())
            .await
            .expect("an answer")
        {
            Ok(Some(v1::LearnerMessage {
                kind: Some(learner_message::Kind::Rejected(r)),
            })) => break r,
            Ok(Some(_)) => continue,
            other => panic!("stale batch should get a BatchRejected, got {other:?}"),
        }
    };
    assert_eq!(Code::from(rejected.code), Code::FailedPrecondition);
    assert_eq!(rejected.reason, "stale_version");
    drop(s);

    // Protocol errors at join time.
    let err = open(&url, Some(TOKEN), join_msg(99)).await.unwrap_err();
    assert_eq!(err.code(), Code::FailedPrecondition, "{err:?}");
    let heartbeat = v1::WorkerMessage {
        kind: Some(worker_message::Kind::Heartbeat(v1::Heartbeat {
            unix_millis: 0,
        })),
    };
    let err = open(&url, Some(TOKEN), heartbeat).await.unwrap_err();
    assert_eq!(err.code(), Code::FailedPrecondition, "{err:?}");

    // Training goes on after the attack: two more updates.
    let after_attack = read_updates(&run).len();
    let run2 = run.clone();
    let progressed = tokio::task::spawn_blocking(move || {
        wait_until(Duration::from_secs(30), || {
            read_updates(&run2).len() >= after_attack + 2
        })
    })
    .await
    .unwrap();
    assert!(
        progressed,
        "training stalled after the hostile traffic\n{}\n{}",
        learner.proc.log_tail(40),
        good.log_tail(20)
    );
    // Training ran throughout; stop it (SIGTERM) and look at what it did.
    let exit = tokio::task::spawn_blocking(move || {
        learner.proc.terminate();
        let s = learner.proc.wait_timeout(Duration::from_secs(30));
        (s, learner.proc.log_tail(30))
    })
    .await
    .unwrap();
    assert!(
        exit.0.is_some_and(|s| s.success()),
        "{:?}\n{}",
        exit.0,
        exit.1
    );
    let updates = read_updates(&run);
    assert!(
        updates.len() >= 2,
        "training went on: {} updates",
        updates.len()
    );
    assert_sync_updates(&updates);
    let hostile_ids: Vec<u64> = {
        let status = read_status(&run).unwrap();
        status["workers"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|w| w["name"] == "hostile")
            .map(|w| w["id"].as_u64().unwrap())
            .collect()
    };
    assert!(
        updates.iter().all(|u| u["batches"]
            .as_array()
            .unwrap()
            .iter()
            .all(|b| !hostile_ids.contains(&b["worker_id"].as_u64().unwrap()))),
        "no hostile batch reached the model"
    );
    let status = read_status(&run).unwrap();
    for (reason, at_least) in [
        ("shape", 2),
        ("non_finite", 2),
        ("out_of_range", 2),
        ("future_version", 1),
        ("unknown_worker", 1),
        ("malformed", 1),
        ("oversized", 1),
        ("stale_version", 1),
        ("protocol_version", 1),
        ("protocol", 1),
    ] {
        assert!(rejects(&status, reason) >= at_least, "{reason}: {status}");
    }
}

/// Protocol 1's `ObsStatistics`, which a hostile client can still append to a batch as field 18.
#[derive(Clone, PartialEq, prost::Message)]
struct ObsStatisticsV1 {
    #[prost(double, tag = "1")]
    count: f64,
    #[prost(double, repeated, tag = "2")]
    mean: Vec<f64>,
    #[prost(double, repeated, tag = "3")]
    m2: Vec<f64>,
}

/// The field 18 of a protocol-1 `RolloutBatch`, alone: appended to an encoded batch, it merges
/// into it on the wire.
#[derive(Clone, PartialEq, prost::Message)]
struct Field18 {
    #[prost(message, optional, tag = "18")]
    obs_stats: Option<ObsStatisticsV1>,
}

/// (issue 26) Statistics that passed every bound the learner used to check (count, means in
/// [0, 1], variances under mean(1 - mean)) but lie about the batch: the learner derives its
/// normaliser's update from the batch's observations, so the fake ones change nothing and the
/// normaliser lands exactly where the honest observations put it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn fake_statistics_leave_the_normaliser_where_the_observations_put_it() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    // One batch per update, and this client the only worker: the first update is its batch's.
    let cfg = tiny_config(0, "batches_per_update = 1", "");
    let mut learner = start_learner(&run, &cfg, None, &["--token", TOKEN]);
    let (tx, rx) = mpsc::channel(4);
    tx.send(RawMessage(
        join_msg(proto::PROTOCOL_VERSION).encode_to_vec(),
    ))
    .await
    .unwrap();
    let mut inbound = raw_session(&learner.url(), Some(TOKEN), rx)
        .await
        .expect("join");
    let mut next = async || {
        tokio::time::timeout(Duration::from_secs(30), inbound.message())
            .await
            .expect("a message within 30 s")
            .expect("the stream goes on")
            .and_then(|m| m.kind)
            .expect("a message")
    };
    let learner_message::Kind::Assignment(a) = next().await else {
        panic!("no assignment")
    };
    let learner_message::Kind::Policy(p0) = next().await else {
        panic!("no weights")
    };
    let w0 = PolicyWeights::from_bytes(&p0.weights).unwrap();
    let policy = Policy::from_bytes(&p0.weights).unwrap();
    let scenario = sim::Scenario::from_toml_str(&a.scenario_toml, "assignment").unwrap();
    let mut collector = Collector::new(&scenario, a.n_envs as usize, a.env_seed);
    let mut rng = rand::rngs::StdRng::seed_from_u64(a.action_seed);
    let mut honest = Rollout::default();
    collector
        .collect(&policy, a.rollout_steps as usize, &mut rng, &mut honest)
        .unwrap();

    // The lie: every mean 0.25 away from the batch's, a small variance, the right count.
    let n = honest.samples() as f64;
    let mean: Vec<f64> = honest
        .obs_stats
        .mean
        .iter()
        .map(|&m| if m > 0.5 { m - 0.25 } else { m + 0.25 })
        .collect();
    let var: Vec<f64> = mean.iter().map(|m| (m * (1.0 - m)).min(0.01)).collect();
    let forged = RunningMeanStd {
        mean: mean.clone(),
        var: var.clone(),
        count: n,
    };
    forged
        .check_range(0.0, 1.0)
        .expect("the forged statistics are inside the bounds protocol 1 checked");
    let mut bytes = v1::RolloutBatch::from(TaggedRollout {
        worker_id: a.worker_id,
        sequence: 0,
        rollout: honest.clone(),
    })
    .encode_to_vec();
    Field18 {
        obs_stats: Some(ObsStatisticsV1 {
            count: n,
            mean,
            m2: var.iter().map(|v| v * n).collect(),
        }),
    }
    .encode(&mut bytes)
    .unwrap();
    let mut msg = Vec::new();
    prost::encoding::encode_key(2, prost::encoding::WireType::LengthDelimited, &mut msg);
    prost::encoding::encode_varint(bytes.len() as u64, &mut msg);
    msg.extend(bytes);
    tx.send(RawMessage(msg)).await.unwrap();

    // The update of version 0 uses that batch alone; version 1's normaliser is the merge of
    // version 0's with the statistics of the batch's observations.
    let w1 = loop {
        match next().await {
            learner_message::Kind::Policy(p) if p.version == 1 => {
                break PolicyWeights::from_bytes(&p.weights).unwrap();
            }
            learner_message::Kind::Policy(_) => {}
            other => panic!(
                "expected version 1, got {other:?}\n{}",
                learner.proc.log_tail(30)
            ),
        }
    };
    let mut from_observations = RunningMeanStd::default();
    policy
        .observation_stats(&honest.obs, &mut from_observations)
        .unwrap();
    let mut expected = w0.obs_rms.clone();
    expected.merge(&from_observations);
    assert_eq!(
        w1.obs_rms, expected,
        "the normaliser is exactly where the batch's observations put it"
    );
    for (i, (got, lie)) in w1.obs_rms.mean.iter().zip(&forged.mean).enumerate() {
        assert!(
            (got - lie).abs() > 0.2,
            "mean[{i}] = {got} moved to the lie {lie}"
        );
    }
    // What the collector reported with the batch (never sent) is that very summary too.
    assert_eq!(honest.obs_stats, from_observations);
    let run2 = run.clone();
    let updates = tokio::task::block_in_place(|| {
        wait_until(Duration::from_secs(10), || !read_updates(&run2).is_empty());
        read_updates(&run2)
    });
    assert_eq!(
        updates[0]["batches"][0]["worker_id"].as_u64(),
        Some(a.worker_id),
        "the update used the batch: {:?}",
        updates.first()
    );
    learner.proc.kill();
}

/// A batch over agents that passes every structural check, shaped after an assignment on a
/// scenario observed per AV: one agent per env (AV 0) at every decision, none leaving, the
/// stream's first batch (no episode ends within it).
fn good_agent_batch(s: &RawSession, obs_dim: usize) -> v1::RolloutBatch {
    let (t, e) = (
        s.assignment.rollout_steps as usize,
        s.assignment.n_envs as usize,
    );
    let n = t * e;
    v1::RolloutBatch {
        agent_counts: vec![e as u32; t],
        agent_envs: (0..n).map(|i| (i % e) as u32).collect(),
        agent_ids: vec![0; n],
        last_values: vec![],
        ..good_batch(s, obs_dim, 1)
    }
}

/// (issue 25) Hostile agent fields on a run over agents (`highway-waves`, one policy shared by
/// the AVs that enter and leave): counts that do not add up, a missing layout, an env that does
/// not exist, an AV twice in one decision, one that vanishes without its exit, one back after
/// its exit, a truncation before the time limit, an id beyond 2^32. Each is refused with
/// INVALID_ARGUMENT and the field named (reasons `shape` and `episode`), and the run goes on
/// training on the honest worker's batches.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hostile_agent_fields_are_refused_and_training_goes_on() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let cfg = tiny_config(0, "", "sync_timeout_secs = 1.0\nquarantine_after = 0\n")
        .replace("scenario = \"shockwave\"", "scenario = \"highway-waves\"");
    let mut learner = start_learner(&run, &cfg, None, &["--token", TOKEN]);
    let url = learner.url();
    let good = start_worker(dir.path(), &url, "good", &["--token", TOKEN]);

    type AgentMutation = Box<dyn FnOnce(&mut v1::RolloutBatch)>;
    let cases: Vec<(&str, &str, AgentMutation)> = vec![
        (
            "no agent layout",
            "agent_counts has 0 elements",
            Box::new(|b| b.agent_counts.clear()),
        ),
        (
            "counts that do not add up",
            "agent_envs",
            Box::new(|b| b.agent_counts[0] += 1),
        ),
        (
            "an env the batch does not have",
            "agent_envs[1] = 9",
            Box::new(|b| b.agent_envs[1] = 9),
        ),
        (
            "an AV twice in a decision",
            "two agent-steps at decision 0",
            Box::new(|b| b.agent_envs[1] = 0),
        ),
        (
            "an AV that vanishes",
            "no agent-step at decision 1",
            Box::new(|b| {
                let e = b.n_envs as usize;
                b.agent_ids[e] = 7;
            }),
        ),
        (
            "an AV back after its exit",
            "after leaving the road",
            Box::new(|b| {
                // AV 0 of env 0 leaves at decision 0, AV 1 enters for decision 1, and AV 0 is
                // back at decision 2 (in the row the batch gives env 0 there).
                let e = b.n_envs as usize;
                b.terminated[0] = true;
                b.agent_ids[e] = 1;
            }),
        ),
        (
            "a truncation before the time limit",
            "truncated[0] = true",
            Box::new(|b| {
                let e = b.n_envs as usize;
                b.truncated[..e].fill(true);
            }),
        ),
        (
            "an id beyond 2^32",
            "agent_ids[0] = 4294967296",
            Box::new(|b| b.agent_ids[0] = 1 << 32),
        ),
    ];
    for (what, detail, mutate) in cases {
        let (code, msg) = answer_to(&url, |b, _| mutate(b)).await;
        assert_eq!(code, Code::InvalidArgument, "{what}: got {code:?} ({msg})");
        assert!(msg.contains(detail), "{what}: {msg}");
    }

    // Training goes on: two more updates on the honest worker's batches.
    let after_attack = read_updates(&run).len();
    let run2 = run.clone();
    let progressed = tokio::task::spawn_blocking(move || {
        wait_until(Duration::from_secs(60), || {
            read_updates(&run2).len() >= after_attack + 2
        })
    })
    .await
    .unwrap();
    assert!(
        progressed,
        "training stalled after the hostile agent fields\n{}\n{}",
        learner.proc.log_tail(40),
        good.log_tail(20)
    );
    let status = read_status(&run).unwrap();
    assert!(rejects(&status, "shape") >= 3, "{status}");
    assert!(rejects(&status, "episode") >= 5, "{status}");
    let updates = read_updates(&run);
    let hostile_ids: Vec<u64> = status["workers"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|w| w["name"] == "hostile")
        .map(|w| w["id"].as_u64().unwrap())
        .collect();
    assert!(
        updates.iter().all(|u| u["batches"]
            .as_array()
            .unwrap()
            .iter()
            .all(|b| !hostile_ids.contains(&b["worker_id"].as_u64().unwrap()))),
        "no hostile batch reached the model"
    );
    learner.proc.kill();
}
