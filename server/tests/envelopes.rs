//! What a session answers to envelopes that are not what the protocol expects, in-process (no
//! binaries): the refusals, their codes, texts and counters are those the session gave before it
//! matched on `proto::WorkerMsg` instead of protobuf's oneof.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};

use proto::v1::{self, learner_client::LearnerClient, learner_message, worker_message};
use run::config::DistributedConfig;
use server::registry::Registry;
use server::service::LearnerService;
use server::state::{AssignmentTemplate, PolicyHistory, Published, Shared};
use server::status::Counters;
use tokio::sync::{mpsc, watch};
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Code, Status};

/// A service on a local port; the shutdown sender keeps it up.
struct Learner {
    url: String,
    shared: Arc<Shared>,
    _stop: watch::Sender<bool>,
    _batches: mpsc::Receiver<server::state::Accepted>,
}

async fn learner() -> Learner {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (published, _) = watch::channel(Published {
        version: 0,
        weights: Default::default(),
        finished: false,
    });
    let (stop_tx, stop_rx) = watch::channel(false);
    let (batch_tx, batch_rx) = mpsc::channel(4);
    let shared = Arc::new(Shared {
        // No quarantine in the way of the next case's Join under the same name.
        dist: DistributedConfig {
            quarantine_after: 1000,
            ..DistributedConfig::default()
        },
        template: AssignmentTemplate {
            scenario_toml: String::new(),
            n_envs: 2,
            rollout_steps: 4,
            min_envs: 1,
            obs_dim: 3,
            act_dim: 1,
            agents: false,
            seed: 1,
            start_version: 0,
            reward_range: (-1.0, 0.0),
            episode_steps: 100,
        },
        counters: Arc::new(Counters::default()),
        registry: Mutex::new(Registry::new(16)),
        published,
        batches: batch_tx,
        shutdown: stop_rx.clone(),
        policies: Mutex::new(PolicyHistory::new(1)),
        credentials: server::auth::Credentials::Open,
        client_certs: false,
    });
    let svc = v1::learner_server::LearnerServer::new(LearnerService::new(shared.clone()));
    let mut stop = stop_rx;
    tokio::spawn(
        server::serve::server_builder()
            .add_service(svc)
            .serve_with_incoming_shutdown(
                server::serve::accepted_without_nagle(listener),
                async move {
                    let _ = stop.wait_for(|s| *s).await;
                },
            ),
    );
    Learner {
        url: format!("http://{addr}"),
        shared,
        _stop: stop_tx,
        _batches: batch_rx,
    }
}

fn join(max_envs: u32, protocol_version: u32) -> v1::WorkerMessage {
    v1::WorkerMessage {
        kind: Some(worker_message::Kind::Join(v1::Join {
            name: "raw".into(),
            max_envs,
            protocol_version,
        })),
    }
}

fn good_join() -> v1::WorkerMessage {
    join(2, proto::PROTOCOL_VERSION)
}

/// Sends `msgs` on a new stream and returns how it ends: refused at once, or the status that
/// closes it after the Assignment and the first PolicyUpdate.
async fn session(url: &str, msgs: Vec<v1::WorkerMessage>) -> Status {
    let mut client = LearnerClient::connect(url.to_string()).await.unwrap();
    let (tx, rx) = mpsc::channel(8);
    for m in msgs {
        tx.send(m).await.unwrap();
    }
    let mut inbound = match client.session(ReceiverStream::new(rx)).await {
        Err(status) => return status,
        Ok(r) => r.into_inner(),
    };
    let first = inbound.message().await.unwrap().and_then(|m| m.kind);
    assert!(
        matches!(first, Some(learner_message::Kind::Assignment(_))),
        "{first:?}"
    );
    loop {
        match inbound.message().await {
            Ok(Some(_)) => {}
            Ok(None) => panic!("the stream closed without a status"),
            Err(status) => {
                drop(tx);
                return status;
            }
        }
    }
}

fn rejects(l: &Learner) -> BTreeMap<&'static str, u64> {
    l.shared.counters.rejects()
}

#[tokio::test]
async fn the_first_message_must_be_a_join() {
    let l = learner().await;
    let heartbeat = v1::WorkerMessage {
        kind: Some(worker_message::Kind::Heartbeat(v1::Heartbeat {
            unix_millis: 1,
        })),
    };
    for first in [v1::WorkerMessage { kind: None }, heartbeat] {
        let s = session(&l.url, vec![first]).await;
        assert_eq!(s.code(), Code::FailedPrecondition, "{s:?}");
        assert_eq!(s.message(), "the first message must be a Join");
    }
    assert_eq!(rejects(&l).get("protocol"), Some(&2));
}

#[tokio::test]
async fn a_join_that_does_not_convert_is_refused_with_its_field() {
    let l = learner().await;
    let s = session(&l.url, vec![join(0, proto::PROTOCOL_VERSION)]).await;
    assert_eq!(s.code(), Code::FailedPrecondition, "{s:?}");
    assert_eq!(
        s.message(),
        "field `Join.max_envs` is 0, expected at least 1"
    );
    let s = session(&l.url, vec![join(2, 99)]).await;
    assert_eq!(s.code(), Code::FailedPrecondition, "{s:?}");
    assert!(s.message().contains("protocol version"), "{s:?}");
    assert!(
        s.message().contains("`Join.protocol_version` is 99"),
        "{s:?}"
    );
    let r = rejects(&l);
    assert_eq!(
        (r.get("protocol"), r.get("protocol_version")),
        (Some(&1), Some(&1))
    );
}

#[tokio::test]
async fn after_the_join_an_empty_envelope_and_a_second_join_end_the_stream() {
    let l = learner().await;
    let s = session(&l.url, vec![good_join(), v1::WorkerMessage { kind: None }]).await;
    assert_eq!(s.code(), Code::FailedPrecondition, "{s:?}");
    assert_eq!(
        s.message(),
        "batch rejected (protocol): an empty WorkerMessage"
    );
    // A second Join, whether or not it would convert on its own.
    for second in [good_join(), join(0, 99)] {
        let s = session(&l.url, vec![good_join(), second]).await;
        assert_eq!(s.code(), Code::FailedPrecondition, "{s:?}");
        assert_eq!(s.message(), "batch rejected (protocol): a second Join");
    }
    let r = rejects(&l);
    assert_eq!(
        (r.get("protocol"), r.get("protocol_version")),
        (Some(&3), None)
    );
}

#[tokio::test]
async fn heartbeats_keep_a_stream_open() {
    let l = learner().await;
    let heartbeat = || v1::WorkerMessage {
        kind: Some(worker_message::Kind::Heartbeat(v1::Heartbeat {
            unix_millis: 1,
        })),
    };
    // Two heartbeats, then the empty envelope: only that one ends the stream.
    let s = session(
        &l.url,
        vec![
            good_join(),
            heartbeat(),
            heartbeat(),
            v1::WorkerMessage { kind: None },
        ],
    )
    .await;
    assert_eq!(
        s.message(),
        "batch rejected (protocol): an empty WorkerMessage"
    );
    assert_eq!(rejects(&l).get("protocol"), Some(&1));
}
