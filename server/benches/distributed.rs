//! Distributed-training benchmark (a bench binary that prints figures; it asserts nothing).
//!
//! `cargo bench -p server --bench distributed` measures, on this machine:
//! 1. end-to-end env-steps/s of training: `run::local::train` (one process, no network)
//!    against `server::serve::serve` with 1 and 2 in-process workers over loopback gRPC, same
//!    per-collector shape and the same number of updates;
//! 2. the learner's ingest rate: synthetic workers stream pre-built valid batches as fast as
//!    they can; the service decodes, converts, validates, re-scores (`learner::trust::recompute`)
//!    and queues them (the trainer is replaced by a counter), env-steps/s;
//! 3. bytes per env-step on the wire: a real collected batch's encoded size, and a policy update's.
//!
//! `WAVEBREAK_BENCH_UPDATES` (default 10) sets the updates of part 1.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use learner::{Collector, Policy, PpoLearner, Rollout, TrainConfig};
use prost::Message;
use proto::convert::TaggedRollout;
use proto::v1::{self, learner_client::LearnerClient, learner_message, worker_message};
use rand::SeedableRng;
use run::config::{DistributedConfig, RunConfig};
use server::registry::Registry;
use server::serve::{ServeConfig, serve};
use server::service::LearnerService;
use server::state::{AssignmentTemplate, PolicyHistory, Published, Shared};
use server::status::Counters;
use tokio::sync::{mpsc, watch};
use tokio_stream::wrappers::ReceiverStream;

fn train_config(updates: u64, workers: u64) -> TrainConfig {
    let mut cfg = TrainConfig::default();
    cfg.total_env_steps = updates * workers * (cfg.n_envs * cfg.rollout_steps) as u64;
    cfg.checkpoint_every = 0;
    cfg.eval_episodes = 0;
    cfg
}

fn local(updates: u64) -> f64 {
    let cfg = train_config(updates, 1);
    let dir = tempfile::tempdir().unwrap();
    let t0 = Instant::now();
    let run = RunConfig {
        train: cfg.clone(),
        distributed: DistributedConfig::default(),
    };
    let checkpoints = run::rundir::prepare(dir.path(), &run, false, false).expect("run dir");
    let scenario = sim::Scenario::load(&cfg.scenario).unwrap();
    let mut observer = run::observer::RunObserver::without_dashboard(dir.path());
    let out = run::local::train(&run, scenario, checkpoints, false, &mut observer).expect("train");
    out.env_steps as f64 / t0.elapsed().as_secs_f64()
}

async fn distributed(updates: u64, workers: usize) -> f64 {
    let mut run = RunConfig {
        train: train_config(updates, workers as u64),
        distributed: DistributedConfig::default(),
    };
    run.train.batches_per_update = workers;
    let dir = tempfile::tempdir().unwrap();
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let config = ServeConfig {
        scenario: sim::Scenario::load(&run.train.scenario).unwrap(),
        run: run.clone(),
        checkpoints: run::rundir::prepare(dir.path(), &run, false, false).expect("run dir"),
        resume: false,
        token: None,
        tokens_file: None,
        tls: None,
    };
    let mut handles = Vec::new();
    for i in 0..workers {
        let mut wc = worker::WorkerConfig::new(format!("http://{addr}"));
        wc.envs = run.train.n_envs;
        wc.name = format!("bench-{i}");
        handles.push(tokio::spawn(worker::run(wc, std::future::pending::<()>())));
    }
    let t0 = Instant::now();
    let observer = run::observer::RunObserver::without_dashboard(dir.path());
    let out = serve(listener, config, observer, std::future::pending::<()>())
        .await
        .expect("serve");
    let rate = out.env_steps as f64 / t0.elapsed().as_secs_f64();
    for h in handles {
        let _ = h.await;
    }
    rate
}

/// `n` real batches of the default shape, collected one after the other by one collector with
/// fresh weights (what one worker's stream sends: the learner checks that their episodes follow
/// each other); the size of those weights as bytes, and the policy (to re-score them with).
fn real_batches(cfg: &TrainConfig, n: usize) -> (Vec<Rollout>, usize, Arc<Policy>) {
    let scenario = sim::Scenario::load(&cfg.scenario).unwrap();
    let ppo = PpoLearner::new(
        cfg.resolved_ppo(),
        scenario.obs_dim(),
        scenario.act_dim(),
        1,
    )
    .unwrap();
    let weights = ppo.weights();
    let policy = Policy::from_weights(&weights).unwrap();
    let mut collector = Collector::new(&scenario, cfg.n_envs, 3);
    let mut rng = rand::rngs::StdRng::seed_from_u64(5);
    let batches = (0..n)
        .map(|_| {
            let mut out = Rollout::default();
            collector
                .collect(&policy, cfg.rollout_steps, &mut rng, &mut out)
                .unwrap();
            out
        })
        .collect();
    (batches, weights.to_bytes().len(), Arc::new(policy))
}

async fn ingest(
    batches: &Arc<Vec<Rollout>>,
    policy: &Arc<Policy>,
    reward_range: (f64, f64),
    episode_steps: u32,
    clients: usize,
    batches_per_client: u64,
) -> f64 {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (published, _) = watch::channel(Published {
        version: 0,
        weights: Default::default(),
        finished: false,
    });
    let (stop_tx, stop_rx) = watch::channel(false);
    let (batch_tx, mut batch_rx) = mpsc::channel(64);
    let dist = DistributedConfig::default();
    let batch = &batches[0];
    let shared = Arc::new(Shared {
        dist: dist.clone(),
        template: AssignmentTemplate {
            scenario_toml: String::new(),
            n_envs: batch.n_envs,
            rollout_steps: batch.n_steps,
            min_envs: 1,
            obs_dim: batch.obs_dim,
            act_dim: batch.act_dim,
            agents: batch.is_agents(),
            seed: 1,
            start_version: 0,
            reward_range,
            episode_steps,
        },
        counters: Arc::new(Counters::default()),
        registry: Mutex::new(Registry::new(1024)),
        published,
        batches: batch_tx,
        shutdown: stop_rx.clone(),
        policies: Mutex::new({
            let mut h = PolicyHistory::new(1);
            h.insert(0, policy.clone());
            h
        }),
        credentials: server::auth::Credentials::Open,
        client_certs: false,
    });
    let svc = v1::learner_server::LearnerServer::new(LearnerService::new(shared.clone()))
        .max_decoding_message_size(dist.max_message_bytes);
    let mut stop = stop_rx.clone();
    let server = tokio::spawn(
        server::serve::server_builder()
            .add_service(svc)
            .serve_with_incoming_shutdown(
                server::serve::accepted_without_nagle(listener),
                async move {
                    let _ = stop.wait_for(|s| *s).await;
                },
            ),
    );
    let total = clients as u64 * batches_per_client;
    let counter = tokio::spawn(async move {
        let mut n = 0u64;
        let mut steps = 0u64;
        while n < total {
            match batch_rx.recv().await {
                Some(a) => {
                    n += 1;
                    steps += a.rollout.samples() as u64;
                }
                None => break,
            }
        }
        steps
    });
    let t0 = Instant::now();
    let mut senders = Vec::new();
    for _ in 0..clients {
        let batches = batches.clone();
        senders.push(tokio::spawn(async move {
            let channel = tonic::transport::Endpoint::from_shared(format!("http://{addr}"))
                .unwrap()
                .initial_stream_window_size(8 * 1024 * 1024)
                .initial_connection_window_size(16 * 1024 * 1024)
                .connect()
                .await
                .unwrap();
            let mut client = LearnerClient::new(channel).max_encoding_message_size(usize::MAX);
            let (tx, rx) = mpsc::channel(8);
            tx.send(v1::WorkerMessage {
                kind: Some(worker_message::Kind::Join(v1::Join {
                    name: "synthetic".into(),
                    max_envs: 1 << 20,
                    protocol_version: proto::PROTOCOL_VERSION,
                })),
            })
            .await
            .unwrap();
            let mut inbound = client
                .session(ReceiverStream::new(rx))
                .await
                .unwrap()
                .into_inner();
            let Some(learner_message::Kind::Assignment(a)) =
                inbound.message().await.unwrap().and_then(|m| m.kind)
            else {
                panic!("no assignment")
            };
            // Pre-encode nothing: building the message is the worker's cost; prost encoding on
            // the client side runs on the client's tasks, decoding on the server's.
            for seq in 0..batches_per_client {
                let msg = v1::RolloutBatch::from(TaggedRollout {
                    worker_id: a.worker_id,
                    sequence: seq,
                    rollout: batches[seq as usize].clone(),
                });
                if tx
                    .send(v1::WorkerMessage {
                        kind: Some(worker_message::Kind::Batch(msg)),
                    })
                    .await
                    .is_err()
                {
                    break;
                }
            }
            // Keep the stream open until the counter has everything.
            tokio::time::sleep(Duration::from_secs(2)).await;
            drop(inbound);
        }));
    }
    let steps = counter.await.unwrap();
    let rate = steps as f64 / t0.elapsed().as_secs_f64();
    let _ = stop_tx.send(true);
    for s in senders {
        s.abort();
    }
    let _ = server.await;
    let rejects = shared.counters.rejects();
    assert!(
        rejects.is_empty(),
        "synthetic batches were rejected: {rejects:?}"
    );
    rate
}

fn main() {
    // `cargo bench` passes --bench; there is nothing to parse.
    let updates: u64 = std::env::var("WAVEBREAK_BENCH_UPDATES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(10);
    let cfg = TrainConfig::default();
    println!("# wavebreak distributed benchmark");
    println!(
        "cores: {}",
        std::thread::available_parallelism().map_or(0, |n| n.get())
    );
    println!(
        "shape: scenario {}, {} envs x {} steps per collector, {} updates",
        cfg.scenario, cfg.n_envs, cfg.rollout_steps, updates
    );

    // The most batches one synthetic client sends below (60 / clients, one client).
    let (batches, weight_bytes, policy) = real_batches(&cfg, 60);
    let batches = Arc::new(batches);
    let batch = batches[0].clone();
    let scenario = sim::Scenario::load(&cfg.scenario).unwrap();
    let (reward_range, episode_steps) = (scenario.reward_range(), scenario.episode_steps());
    let samples = batch.samples();
    let wire = v1::RolloutBatch::from(TaggedRollout {
        worker_id: 1,
        sequence: 0,
        rollout: batch.clone(),
    });
    let batch_bytes = v1::WorkerMessage {
        kind: Some(worker_message::Kind::Batch(wire)),
    }
    .encoded_len();
    println!();
    println!("## bytes on the wire");
    println!(
        "rollout batch: {batch_bytes} bytes for {samples} env steps = {:.1} bytes/env-step",
        batch_bytes as f64 / samples as f64
    );
    println!(
        "policy update: {weight_bytes} bytes per version = {:.1} bytes/env-step with 1 worker, {:.1} with 2",
        weight_bytes as f64 / samples as f64,
        weight_bytes as f64 / (2 * samples) as f64
    );

    println!();
    println!("## learner ingest, one core, no network (decode + convert + validate)");
    let encoded = v1::WorkerMessage {
        kind: Some(worker_message::Kind::Batch(v1::RolloutBatch::from(
            TaggedRollout {
                worker_id: 1,
                sequence: 0,
                rollout: batch.clone(),
            },
        ))),
    }
    .encode_to_vec();
    let reps = 200u64;
    let t0 = Instant::now();
    for seq in 0..reps {
        let msg = v1::WorkerMessage::decode(encoded.as_slice()).unwrap();
        let Some(worker_message::Kind::Batch(b)) = msg.kind else {
            unreachable!()
        };
        let mut t = TaggedRollout::try_from(b).unwrap();
        t.sequence = seq;
        let e = server::validate::Expectation {
            worker_id: 1,
            last_sequence: seq.checked_sub(1),
            n_steps: t.rollout.n_steps,
            n_envs: t.rollout.n_envs,
            obs_dim: t.rollout.obs_dim,
            act_dim: t.rollout.act_dim,
            agents: false,
            current_version: 0,
            sent_version: Some(0),
            max_lag: 0,
            reward_range,
            episode_steps,
            // The same first batch each time: its episodes start with the stream.
            steps_before: 0,
        };
        server::validate::check_batch(1, seq, &t.rollout, &e).unwrap();
        t.rollout.validate().unwrap();
    }
    let per = t0.elapsed().as_secs_f64() / reps as f64;
    println!(
        "{:.2} ms per batch = {:.0} env-steps/s per core",
        per * 1e3,
        samples as f64 / per
    );

    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .unwrap();
    println!();
    println!(
        "## learner ingest over loopback gRPC (synthetic clients on the same cores; no PPO update)"
    );
    for clients in [1usize, 4] {
        let rate = rt.block_on(ingest(
            &batches,
            &policy,
            reward_range,
            episode_steps,
            clients,
            60 / clients as u64,
        ));
        println!("{clients} synthetic workers: {rate:.0} env-steps/s");
    }

    if std::env::var_os("WAVEBREAK_BENCH_SKIP_TRAIN").is_some() {
        return;
    }
    println!();
    println!("## end-to-end training (env-steps/s, including PPO updates)");
    let base = local(updates);
    println!("single process (run::local::train): {base:.0} env-steps/s");
    for workers in [1usize, 2] {
        let rate = rt.block_on(distributed(updates, workers));
        println!(
            "distributed, {workers} worker(s) over loopback gRPC: {rate:.0} env-steps/s ({:+.1}% vs single process)",
            100.0 * (rate / base - 1.0)
        );
    }
}
