//! The training loop is written once: the learner service with two workers (real gRPC over
//! loopback, the `worker` library) and `learner::train_local_with` with two in-process
//! collectors train the same run file to the same weights, bit for bit.

use learner::{Limits, TrainConfig, UpdateReport};
use server::config::{DistributedConfig, RunConfig};
use server::serve::{ServeConfig, serve};

fn run_file() -> TrainConfig {
    TrainConfig {
        scenario: "shockwave".into(),
        seed: 11,
        n_envs: 3,
        rollout_steps: 16,
        batches_per_update: 2,
        total_env_steps: 4 * 2 * 3 * 16,
        checkpoint_every: 2,
        eval_episodes: 1,
        ppo: learner::PpoConfig {
            actor_hidden: vec![8],
            critic_hidden: vec![8],
            n_minibatches: 4,
            update_epochs: 2,
            ..learner::PpoConfig::default()
        },
        ..TrainConfig::default()
    }
}

/// The sync barrier's time-out of these runs.
const SYNC_TIMEOUT_SECS: f64 = 2.0;

/// Trains `cfg` with the service and `n_workers` workers; every update must have used exactly
/// `batches_per_update` batches without a barrier time-out. Returns the weights and the
/// updates' `wait_secs`.
async fn distributed(cfg: &TrainConfig, n_workers: usize) -> (learner::PolicyWeights, Vec<f64>) {
    let dir = tempfile::tempdir().unwrap();
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let config = ServeConfig {
        scenario: sim::Scenario::load(&cfg.scenario).unwrap(),
        run: RunConfig {
            train: cfg.clone(),
            distributed: DistributedConfig {
                sync_timeout_secs: SYNC_TIMEOUT_SECS,
                ..DistributedConfig::default()
            },
        },
        run_dir: dir.path().to_path_buf(),
        resume: false,
        token: None,
        tokens_file: None,
        tls: None,
    };
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let mut workers = Vec::new();
    for i in 0..n_workers {
        let mut wc = worker::WorkerConfig::new(format!("http://{addr}"));
        wc.envs = cfg.n_envs;
        wc.name = format!("w{i}");
        let mut rx = stop_rx.clone();
        workers.push(tokio::spawn(worker::run(wc, async move {
            let _ = rx.wait_for(|s| *s).await;
        })));
    }
    let out = serve(listener, config, std::future::pending::<()>())
        .await
        .expect("serve");
    let _ = stop_tx.send(true);
    for w in workers {
        let _ = w.await;
    }
    assert!(out.finished);
    assert_eq!(
        out.status.rejects.values().sum::<u64>(),
        0,
        "{:?}",
        out.status.rejects
    );
    // Every update used the run's batch (updates.jsonl, the loop's own report).
    let lines = std::fs::read_to_string(dir.path().join("updates.jsonl")).unwrap();
    assert_eq!(lines.lines().count(), 4, "{lines}");
    let mut waits = Vec::new();
    for line in lines.lines() {
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        let batches = v["batches"].as_array().unwrap();
        assert_eq!(batches.len(), cfg.batches_per_update, "{line}");
        assert_eq!(v["timed_out"], false, "{line}");
        let mut workers: Vec<u64> = batches
            .iter()
            .map(|b| b["worker_id"].as_u64().unwrap())
            .collect();
        workers.dedup();
        assert_eq!(
            workers.len(),
            n_workers.min(cfg.batches_per_update),
            "{line}"
        );
        waits.push(v["wait_secs"].as_f64().unwrap());
    }
    (out.weights, waits)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn local_and_distributed_training_give_the_same_weights() {
    let cfg = run_file();
    let (remote, _) = distributed(&cfg, 2).await;
    let local_cfg = cfg.clone();
    let (local, reports) = tokio::task::spawn_blocking(move || {
        let dir = tempfile::tempdir().unwrap();
        let mut reports: Vec<UpdateReport> = Vec::new();
        let out = learner::train_local_with(
            &local_cfg,
            sim::Scenario::load(&local_cfg.scenario).unwrap(),
            Some(dir.path()),
            Limits::default(),
            &mut |r: &UpdateReport| reports.push(r.clone()),
        )
        .unwrap();
        (out, reports)
    })
    .await
    .unwrap();
    assert_eq!(reports.len(), 4);
    assert!(
        reports
            .iter()
            .all(|r| r.batches.len() == 2 && r.stats.samples == 96)
    );
    assert_eq!((local.updates, remote.version), (4, 4));
    assert_eq!(
        local.weights.to_bytes(),
        remote.to_bytes(),
        "the same run file trains the same policy on both paths"
    );
}

/// A fleet smaller than the run's batch (one worker, `batches_per_update = 2`, as after a worker
/// of the default run died) is sent each version again: every update still has two batches.
/// Only the first update waits out the barrier's time-out (for workers that may still join);
/// the later ones ask the lone worker again at once.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_lone_worker_collects_the_whole_batch() {
    let cfg = run_file();
    let (weights, waits) = distributed(&cfg, 1).await;
    assert_eq!(weights.version, 4);
    assert!(waits[0] >= SYNC_TIMEOUT_SECS, "{waits:?}");
    assert!(
        waits[1..].iter().all(|&w| w < SYNC_TIMEOUT_SECS),
        "{waits:?}"
    );
}
