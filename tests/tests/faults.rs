//! The learner dies and comes back: workers reconnect by themselves, training resumes from the
//! newest checkpoint, and no checkpoint is corrupt.

use std::time::Duration;

use tests::*;

/// (3) SIGKILL the learner, restart it on the same address with --resume.
#[test]
fn learner_restart_resumes_and_workers_reconnect() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let cfg =
        tiny_config(0, "", "").replace("total_env_steps = 1000000", "total_env_steps = 100000000");
    let mut first = start_learner(&run, &cfg, None, &[]);
    let addr = first.addr;
    let url = first.url();
    let mut a = start_worker(dir.path(), &url, "wa", &[]);
    let mut b = start_worker(dir.path(), &url, "wb", &[]);
    assert!(
        wait_until(Duration::from_secs(60), || read_updates(&run).len() >= 5),
        "no progress\n{}",
        first.proc.log_tail(30)
    );
    first.proc.kill();
    let before = read_updates(&run).len();
    let store = learner::CheckpointStore::new(run.join("checkpoints"), 3).unwrap();
    let newest = store.list().unwrap();
    assert!(!newest.is_empty(), "checkpoints were written");
    // The checkpoints a resume can choose from (the newest `keep_checkpoints` = 3) all load
    // (digests, shapes): a kill never leaves a corrupt one there. Older directories may be half
    // deleted when the kill lands inside the learner crate's pruning (remove_dir_all is not
    // atomic), so they are not checked here.
    for ckpt in newest.iter().take(3) {
        learner::PpoLearner::load_checkpoint(&store, ckpt)
            .unwrap_or_else(|e| panic!("{}: {e}", ckpt.display()));
    }
    let (_, meta) = learner::PpoLearner::load_latest(&store)
        .unwrap()
        .expect("a good checkpoint");
    let resume_version = meta.policy_version;
    assert!(resume_version >= 2);

    // The workers are now retrying on their own; bring the learner back on the same port.
    // batches_per_update = 2: the resumed run waits until both workers have rejoined.
    let cfg2 = cfg.replace("max_updates = 0", "max_updates = 3").replace(
        "rollout_steps = 16\n",
        "rollout_steps = 16\nbatches_per_update = 2\n",
    );
    let mut second = start_learner(&run, &cfg2, Some(addr), &["--resume"]);
    let status = second.proc.wait_timeout(Duration::from_secs(90));
    assert!(
        status.is_some_and(|s| s.success()),
        "resumed learner did not finish: {status:?}\n{}\n{}",
        second.proc.log_tail(30),
        a.log_tail(20)
    );
    let updates = read_updates(&run);
    let resumed = &updates[before..];
    assert_eq!(resumed.len(), 3, "{resumed:?}");
    assert_eq!(
        resumed[0]["from_version"].as_u64(),
        Some(resume_version),
        "continues from the checkpoint's version"
    );
    assert_sync_updates(resumed);
    assert!(
        resumed[0]["env_steps"].as_u64().unwrap() > meta.env_steps,
        "env steps continue too"
    );
    for w in [&mut a, &mut b] {
        let s = w.wait_timeout(Duration::from_secs(10));
        assert!(s.is_some_and(|s| s.success()), "{s:?}\n{}", w.log_tail(20));
        assert!(
            w.log_text().contains("reconnecting"),
            "the worker noticed and reconnected\n{}",
            w.log_tail(20)
        );
    }
    for ckpt in store.list().unwrap().iter().take(3) {
        learner::PpoLearner::load_checkpoint(&store, ckpt)
            .unwrap_or_else(|e| panic!("{}: {e}", ckpt.display()));
    }
}
