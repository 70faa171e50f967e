//! End-to-end training over loopback with real learner and worker processes.

use std::time::Duration;

use tests::*;

/// (1) A learner and 2 workers train at least 5 versions; versions rise monotonically; each batch
/// carries the version that produced it; the workers leave when training is over.
#[test]
fn two_workers_train_five_versions() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let mut learner = start_learner(
        &run,
        &tiny_config(6, "batches_per_update = 2", ""),
        None,
        &[],
    );
    let mut a = start_worker(dir.path(), &learner.url(), "wa", &[]);
    let mut b = start_worker(dir.path(), &learner.url(), "wb", &[]);
    let status = learner.proc.wait_timeout(Duration::from_secs(90));
    assert!(
        status.is_some_and(|s| s.success()),
        "learner did not finish: {status:?}\n{}\n{}\n{}",
        learner.proc.log_tail(30),
        a.log_tail(10),
        b.log_tail(10)
    );
    let updates = read_updates(&run);
    assert_eq!(updates.len(), 6, "max_updates = 6");
    assert_sync_updates(&updates);
    assert_eq!(updates.last().unwrap()["version"].as_u64(), Some(6));
    let workers_used: std::collections::BTreeSet<u64> = updates
        .iter()
        .flat_map(|u| {
            u["batches"]
                .as_array()
                .unwrap()
                .iter()
                .map(|b| b["worker_id"].as_u64().unwrap())
        })
        .collect();
    assert_eq!(
        workers_used.len(),
        2,
        "both workers contributed: {workers_used:?}"
    );
    // batches_per_update = 2: every update waits for both.
    assert!(
        updates
            .iter()
            .all(|u| u["batches"].as_array().unwrap().len() == 2),
        "{updates:?}"
    );
    // Finished: the workers exit on their own, successfully.
    for w in [&mut a, &mut b] {
        let s = w.wait_timeout(Duration::from_secs(10));
        assert!(
            s.is_some_and(|s| s.success()),
            "worker did not exit cleanly: {s:?}\n{}",
            w.log_tail(20)
        );
    }
    let status = read_status(&run).expect("status.json");
    assert_eq!(status["policy_version"].as_u64(), Some(6));
    assert_eq!(status["finished"].as_bool(), Some(true));
    let rejected: u64 = status["rejects"]
        .as_object()
        .unwrap()
        .values()
        .map(|v| v.as_u64().unwrap())
        .sum();
    assert_eq!(
        rejected,
        0,
        "honest workers are never rejected: {status}\n{}",
        learner.proc.log_tail(80)
    );
}

/// (2) A worker killed with SIGKILL mid-run: the learner notes the loss and the iteration
/// completes with the other worker within the configured timeout; a worker joining mid-run gets
/// the current weights (its batches are accepted by the sync barrier, which only takes batches
/// of the current version).
#[test]
fn killed_worker_does_not_stall_and_newcomer_gets_current_weights() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    // Bigger batches so that a worker is most likely mid-batch when it is killed.
    let cfg = tiny_config(0, "", "sync_timeout_secs = 3.0\n")
        .replace("rollout_steps = 16", "rollout_steps = 200");
    let mut learner = start_learner(&run, &cfg, None, &[]);
    let _a = start_worker(dir.path(), &learner.url(), "steady", &[]);
    let mut b = start_worker(dir.path(), &learner.url(), "doomed", &[]);
    assert!(
        wait_until(Duration::from_secs(60), || read_updates(&run).len() >= 3),
        "no progress\n{}",
        learner.proc.log_tail(30)
    );
    // The newest version written before the kill: the learner may have made one more update
    // (and sent its weights) before writing it, so the doomed worker held at most version
    // `known + 1` when it died.
    let known = read_updates(&run)
        .last()
        .and_then(|u| u["version"].as_u64())
        .unwrap();
    b.kill();
    let killed_at = read_updates(&run).len();
    assert!(
        wait_until(Duration::from_secs(30), || read_updates(&run).len()
            >= killed_at + 2),
        "training stalled after the kill\n{}",
        learner.proc.log_tail(30)
    );
    let after_kill = read_updates(&run);
    // The update right after the kill waited at most the barrier timeout on top of what an
    // update waits for its batches anyway (the collection, slower on a loaded machine; the first
    // update also waits for the joins), plus slack.
    let usual = after_kill[1..killed_at]
        .iter()
        .map(|u| u["wait_secs"].as_f64().unwrap())
        .fold(0.0, f64::max);
    for u in &after_kill[killed_at..] {
        assert!(
            u["wait_secs"].as_f64().unwrap() < usual + 3.0 + 2.0,
            "waited too long (an update before the kill waited {usual:.2} s): {u}"
        );
    }
    let c = start_worker(dir.path(), &learner.url(), "newcomer", &[]);
    // Wait until the newcomer's batches are used, then stop the learner gracefully (SIGTERM).
    let newcomer_id = || {
        read_status(&run).and_then(|s| {
            s["workers"]
                .as_array()?
                .iter()
                .find(|w| w["name"] == "newcomer")
                .and_then(|w| w["id"].as_u64())
        })
    };
    let newcomer_used = || {
        newcomer_id().is_some_and(|id| {
            read_updates(&run).iter().any(|u| {
                u["batches"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .any(|b| b["worker_id"] == id)
            })
        })
    };
    assert!(
        wait_until(Duration::from_secs(60), newcomer_used),
        "the newcomer's batches were never used\n{}\n{}",
        learner.proc.log_tail(30),
        c.log_tail(20)
    );
    learner.proc.terminate();
    let status = learner.proc.wait_timeout(Duration::from_secs(30));
    assert!(
        status.is_some_and(|s| s.success()),
        "learner did not stop cleanly on SIGTERM: {status:?}\n{}",
        learner.proc.log_tail(30)
    );
    let updates = read_updates(&run);
    assert_sync_updates(&updates);
    let status = read_status(&run).unwrap();
    let workers = status["workers"].as_array().unwrap();
    let row = |name: &str| {
        workers
            .iter()
            .find(|w| w["name"] == name)
            .unwrap_or_else(|| panic!("{name} listed: {status}"))
    };
    let doomed = row("doomed")["id"].as_u64().unwrap();
    assert_eq!(row("doomed")["state"], "gone");
    // No batch of the killed worker collected with weights newer than it can have held: a
    // batch already in flight when it died may still be used, nothing after.
    for u in &updates {
        for b in u["batches"].as_array().unwrap() {
            if b["worker_id"] == doomed {
                let v = b["policy_version"].as_u64().unwrap();
                assert!(
                    v <= known + 1,
                    "a batch of the killed worker from version {v}, it died at version \
                     {known} or {}: {u}",
                    known + 1
                );
            }
        }
    }
    // The sync barrier only takes batches of the current version, so the newcomer's used batches
    // prove it collected with the weights current when it joined (checked per batch above).
    assert!(
        c.log_text().contains("joined the learner"),
        "{}",
        c.log_tail(20)
    );
}

/// (6) Synchronous mode with one worker and fixed seeds is reproducible: the same final weights
/// twice.
#[test]
fn sync_mode_with_one_worker_is_reproducible() {
    let dir = tempfile::tempdir().unwrap();
    let mut finals = Vec::new();
    for i in 0..2 {
        let run = dir.path().join(format!("run{i}"));
        let mut learner = start_learner(&run, &tiny_config(4, "", ""), None, &[]);
        let _w = start_worker(dir.path(), &learner.url(), &format!("solo{i}"), &[]);
        let status = learner.proc.wait_timeout(Duration::from_secs(60));
        assert!(
            status.is_some_and(|s| s.success()),
            "{status:?}\n{}",
            learner.proc.log_tail(30)
        );
        let ckpt = run
            .join("checkpoints")
            .join("ckpt-000000000004")
            .join("weights.safetensors");
        let bytes = std::fs::read(&ckpt).unwrap_or_else(|e| panic!("{}: {e}", ckpt.display()));
        finals.push(learner::PolicyWeights::from_bytes(&bytes).unwrap());
    }
    // Compared decoded: the safetensors header's key order is not stable across processes.
    assert_eq!(finals[0].version, 4);
    assert!(
        finals[0].params == finals[1].params,
        "the two runs ended with different parameters"
    );
    assert!(
        finals[0].obs_rms == finals[1].obs_rms,
        "the two runs ended with different normalisers"
    );
}

/// Async mode: workers collect back to back; every batch used is at most `max_policy_lag`
/// versions behind the version it updated.
#[test]
fn async_mode_bounds_the_policy_lag() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let cfg = tiny_config(
        8,
        "batches_per_update = 2",
        "mode = \"async\"\nmax_policy_lag = 1\n",
    );
    let mut learner = start_learner(&run, &cfg, None, &[]);
    let _a = start_worker(dir.path(), &learner.url(), "wa", &[]);
    let _b = start_worker(dir.path(), &learner.url(), "wb", &[]);
    let status = learner.proc.wait_timeout(Duration::from_secs(90));
    assert!(
        status.is_some_and(|s| s.success()),
        "{status:?}\n{}",
        learner.proc.log_tail(30)
    );
    let updates = read_updates(&run);
    assert_eq!(updates.len(), 8);
    let mut last = 0;
    for u in &updates {
        let (version, from) = (
            u["version"].as_u64().unwrap(),
            u["from_version"].as_u64().unwrap(),
        );
        assert_eq!(version, from + 1);
        assert!(version > last);
        last = version;
        let batches = u["batches"].as_array().unwrap();
        assert_eq!(batches.len(), 2, "{u}");
        for b in batches {
            let v = b["policy_version"].as_u64().unwrap();
            assert!(v <= from && from - v <= 1, "lag above 1: {u}");
        }
    }
}
