//! The training loop is written once and a run is kept once: the learner service with two
//! workers (real gRPC over loopback, the `worker` library) and `run::local::train` with two
//! in-process collectors train the same run file to the same weights, bit for bit, and keep the
//! run directory the same way (`run::rundir::prepare` and `run::observer::RunObserver` on both:
//! config.toml, status.json, updates.jsonl, checkpoints; a fresh start sets the earlier run
//! aside, `--resume` continues it, an updates.jsonl that cannot be written stops the run).

use std::path::Path;

use learner::{TrainConfig, UpdateReport};
use run::config::{DistributedConfig, RunConfig};
use run::observer::RunObserver;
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

fn run_config(cfg: &TrainConfig) -> RunConfig {
    RunConfig {
        train: cfg.clone(),
        distributed: DistributedConfig {
            sync_timeout_secs: SYNC_TIMEOUT_SECS,
            ..DistributedConfig::default()
        },
    }
}

/// How one path's run ended.
struct Ran {
    weights: Result<learner::PolicyWeights, String>,
    status: Option<run::status::StatusSnapshot>,
}

/// Trains `cfg` in `dir` with the service and `n_workers` workers (`resume` as `--resume`).
async fn distributed_in(dir: &Path, cfg: &TrainConfig, n_workers: usize, resume: bool) -> Ran {
    let run = run_config(cfg);
    let checkpoints = match run::rundir::prepare(dir, &run, resume, false) {
        Ok(c) => c,
        Err(e) => {
            return Ran {
                weights: Err(e.to_string()),
                status: None,
            };
        }
    };
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let config = ServeConfig {
        scenario: sim::Scenario::load(&cfg.scenario).unwrap(),
        run,
        checkpoints,
        resume,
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
    let observer = RunObserver::without_dashboard(dir);
    let out = serve(listener, config, observer, std::future::pending::<()>()).await;
    let _ = stop_tx.send(true);
    for w in workers {
        let _ = w.await;
    }
    match out {
        Ok(out) => {
            assert!(out.finished);
            Ran {
                weights: Ok(out.weights),
                status: Some(out.status),
            }
        }
        Err(e) => Ran {
            weights: Err(e.to_string()),
            status: None,
        },
    }
}

/// Trains `cfg` in `dir` in this process (`resume` as `--resume`); the reports it observed.
fn local_in(dir: &Path, cfg: &TrainConfig, resume: bool) -> (Ran, Vec<UpdateReport>) {
    let run = run_config(cfg);
    let checkpoints = match run::rundir::prepare(dir, &run, resume, false) {
        Ok(c) => c,
        Err(e) => {
            let ran = Ran {
                weights: Err(e.to_string()),
                status: None,
            };
            return (ran, Vec::new());
        }
    };
    let reports = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
    let mut observer = RunObserver::without_dashboard(dir).with_hook(Box::new({
        let reports = reports.clone();
        move |r: &UpdateReport| reports.lock().unwrap().push(r.clone())
    }));
    let scenario = sim::Scenario::load(&cfg.scenario).unwrap();
    let out = run::local::train(&run, scenario, checkpoints, resume, &mut observer);
    let status = observer.status().snapshot();
    let reports = reports.lock().unwrap().clone();
    let ran = match out {
        Ok(o) => Ran {
            weights: Ok(o.weights),
            status: Some(status),
        },
        Err(e) => Ran {
            weights: Err(e.to_string()),
            status: None,
        },
    };
    (ran, reports)
}

/// Trains `cfg` with the service and `n_workers` workers; every update must have used exactly
/// `batches_per_update` batches without a barrier time-out. Returns the weights and the
/// updates' `wait_secs`.
async fn distributed(cfg: &TrainConfig, n_workers: usize) -> (learner::PolicyWeights, Vec<f64>) {
    let dir = tempfile::tempdir().unwrap();
    let ran = distributed_in(dir.path(), cfg, n_workers, false).await;
    let status = ran.status.unwrap();
    assert_eq!(
        status.rejects.values().sum::<u64>(),
        0,
        "{:?}",
        status.rejects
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
    (ran.weights.unwrap(), waits)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn local_and_distributed_training_give_the_same_weights() {
    let cfg = run_file();
    let (remote, _) = distributed(&cfg, 2).await;
    let local_cfg = cfg.clone();
    let (local, reports) = tokio::task::spawn_blocking(move || {
        let dir = tempfile::tempdir().unwrap();
        local_in(dir.path(), &local_cfg, false)
    })
    .await
    .unwrap();
    assert_eq!(reports.len(), 4);
    assert!(
        reports
            .iter()
            .all(|r| r.batches.len() == 2 && r.stats.samples == 96)
    );
    let local = local.weights.unwrap();
    assert_eq!((local.version, remote.version), (4, 4));
    assert_eq!(
        local.to_bytes(),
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

/// What a run directory holds after a run: the sorted names of its files and folders, those of
/// `previous/`, and the number of lines of updates.jsonl.
fn layout(dir: &Path) -> (Vec<String>, Vec<String>, usize) {
    let names = |d: &Path| -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(d)
            .map(|rd| {
                rd.flatten()
                    .map(|e| e.file_name().to_string_lossy().into_owned())
                    .collect()
            })
            .unwrap_or_default();
        v.sort();
        v
    };
    let lines = std::fs::read_to_string(dir.join("updates.jsonl"))
        .map(|t| t.lines().count())
        .unwrap_or(0);
    (names(dir), names(&dir.join("previous")), lines)
}

/// Both paths keep a run identically: the same files after a run, after a second run without
/// `--resume` (the first set aside into previous/), after a resumed run (it continues from the
/// checkpoint: no new updates when the budget is spent, updates.jsonl kept), and the same status
/// fields; an updates.jsonl that cannot be written stops both with an error naming it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn both_paths_keep_a_run_identically() {
    let mut cfg = run_file();
    cfg.total_env_steps = 2 * 2 * 3 * 16;
    let (remote_dir, local_dir) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let local = |resume: bool| {
        let (dir, cfg) = (local_dir.path().to_path_buf(), cfg.clone());
        tokio::task::spawn_blocking(move || local_in(&dir, &cfg, resume).0)
    };
    for (step, resume) in [
        ("first run", false),
        ("fresh start", false),
        ("resume", true),
    ] {
        let remote = distributed_in(remote_dir.path(), &cfg, 2, resume).await;
        let here = local(resume).await.unwrap();
        let (r, l) = (layout(remote_dir.path()), layout(local_dir.path()));
        assert_eq!(r, l, "{step}: the run directories differ");
        assert_eq!(r.2, 2, "{step}: updates.jsonl has this run's two updates");
        assert!(r.0.contains(&"status.json".to_string()), "{step}: {r:?}");
        assert!(r.0.contains(&"config.toml".to_string()), "{step}: {r:?}");
        assert!(r.0.contains(&"checkpoints".to_string()), "{step}: {r:?}");
        if step == "first run" {
            assert!(r.1.is_empty(), "nothing set aside yet: {r:?}");
        } else {
            assert!(r.1.contains(&"updates.jsonl".to_string()), "{step}: {r:?}");
        }
        let (rs, ls) = (remote.status.unwrap(), here.status.unwrap());
        assert_eq!(
            (rs.policy_version, rs.env_steps, rs.finished),
            (ls.policy_version, ls.env_steps, ls.finished),
            "{step}"
        );
        let on_disk: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(local_dir.path().join("status.json")).unwrap(),
        )
        .unwrap();
        assert_eq!(on_disk["finished"], true, "{step}: {on_disk}");
        assert_eq!(on_disk["policy_version"], 2, "{step}: {on_disk}");
    }
    // updates.jsonl as a directory cannot be appended to: both paths stop at the first update,
    // naming it (the run is resumed over no checkpoints, so `prepare` leaves the directory).
    for dir in [remote_dir.path(), local_dir.path()] {
        run::rundir::set_aside_previous_run(dir).unwrap();
        std::fs::create_dir_all(dir.join("updates.jsonl")).unwrap();
    }
    let remote = distributed_in(remote_dir.path(), &cfg, 2, true).await;
    let here = local(true).await.unwrap();
    for (path, ran) in [("service", remote), ("in process", here)] {
        let err = ran.weights.expect_err(path);
        assert!(err.contains("updates.jsonl"), "{path}: {err}");
    }
}

/// Over agents (issue 25): on `highway-waves`, AVs that enter with the demand and leave at the
/// exit, each an agent of one shared policy (the road-observed built-in is trained per AV,
/// `sim::Scenario::for_control`), the service with two workers and the in-process loop train
/// the same weights bit for bit: the batches carry the agent layout over the wire, the learner
/// re-derives and re-checks it, and GAE runs per AV lifetime on both paths.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn over_agents_on_highway_waves_both_paths_give_the_same_weights() {
    let cfg = TrainConfig {
        scenario: "highway-waves".into(),
        n_envs: 1,
        rollout_steps: 8,
        // About 2 x 8 x 40 agent-steps per update: three updates.
        total_env_steps: 1_500,
        checkpoint_every: 0,
        eval_episodes: 0,
        ..run_file()
    };
    let dir = tempfile::tempdir().unwrap();
    let remote = distributed_in(dir.path(), &cfg, 2, false).await;
    let status = remote.status.unwrap();
    assert_eq!(
        status.rejects.values().sum::<u64>(),
        0,
        "{:?}",
        status.rejects
    );
    let remote = remote.weights.unwrap();
    let local_cfg = cfg.clone();
    let (local, reports) = tokio::task::spawn_blocking(move || {
        let dir = tempfile::tempdir().unwrap();
        local_in(dir.path(), &local_cfg, false)
    })
    .await
    .unwrap();
    let local = local.weights.unwrap();
    assert!(local.version >= 2, "{}", local.version);
    assert_eq!(local.version, remote.version);
    // A per-AV policy: the agent row of sim::AGENT_WINDOW in, one desired speed out.
    let want = sim::Scenario::load("highway-waves")
        .unwrap()
        .for_control()
        .agent_obs_dim();
    assert_eq!((local.arch.obs_dim, local.arch.act_dim), (want, 1));
    // Samples are agent-steps: more than one per (env, decision) with 5% of AVs on the road.
    assert!(
        reports.iter().all(|r| r.stats.samples > 2 * 8),
        "{:?}",
        reports.iter().map(|r| r.stats.samples).collect::<Vec<_>>()
    );
    assert_eq!(
        local.to_bytes(),
        remote.to_bytes(),
        "the same run file trains the same shared policy on both paths"
    );
}
