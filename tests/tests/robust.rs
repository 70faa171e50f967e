//! Batches that pass every shape and finiteness check but are extreme in value: the learner
//! recomputes or bounds every number, refuses them with the right reason, quarantines a
//! repeat offender, and an honest worker trains on after each. And resumes that never start over
//! silently.

use std::path::Path;
use std::time::Duration;

use learner::{Collector, Policy, Rollout};
use proto::convert::TaggedRollout;
use proto::v1::{self, learner_client::LearnerClient, learner_message, worker_message};
use rand::SeedableRng;
use tests::*;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::Code;

/// A hostile client that speaks the protocol correctly: it collects real batches with the
/// weights it was sent (the real simulator and policy, its environments stepping on from batch
/// to batch as a worker's do), so that only the mutation is wrong.
struct Hostile {
    tx: mpsc::Sender<v1::WorkerMessage>,
    inbound: tonic::Streaming<v1::LearnerMessage>,
    assignment: v1::Assignment,
    policy: Policy,
    sequence: u64,
    collector: Collector,
    rng: rand::rngs::StdRng,
}

/// Joins as `name`; `Err` is the status that refused the Join.
async fn join(url: &str, name: &str) -> Result<Hostile, tonic::Status> {
    let mut client = LearnerClient::connect(url.to_string())
        .await
        .expect("connect");
    let (tx, rx) = mpsc::channel(4);
    tx.send(v1::WorkerMessage {
        kind: Some(worker_message::Kind::Join(v1::Join {
            name: name.into(),
            max_envs: 2,
            protocol_version: proto::PROTOCOL_VERSION,
        })),
    })
    .await
    .unwrap();
    let mut inbound = client.session(ReceiverStream::new(rx)).await?.into_inner();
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
    let scenario = sim::Scenario::from_toml_str(&assignment.scenario_toml, "assignment").unwrap();
    let collector = Collector::new(&scenario, assignment.n_envs as usize, assignment.env_seed);
    let rng = rand::rngs::StdRng::seed_from_u64(assignment.action_seed);
    Ok(Hostile {
        tx,
        inbound,
        assignment,
        policy: Policy::from_bytes(&p.weights).expect("the learner's weights load"),
        sequence: 0,
        collector,
        rng,
    })
}

impl Hostile {
    /// The next real batch, with the newest version this client was sent.
    fn honest_batch(&mut self) -> Rollout {
        let steps = self.assignment.rollout_steps as usize;
        let mut out = Rollout::default();
        self.collector
            .collect(&self.policy, steps, &mut self.rng, &mut out)
            .unwrap();
        out
    }

    /// Sends one batch: the honest one, mutated. Returns its version, or None when the learner
    /// has already ended the stream (its status is then the next thing `next` reads).
    async fn try_send_batch(&mut self, mutate: &dyn Fn(&mut v1::RolloutBatch)) -> Option<u64> {
        let mut batch = v1::RolloutBatch::from(TaggedRollout {
            worker_id: self.assignment.worker_id,
            sequence: self.sequence,
            rollout: self.honest_batch(),
        });
        self.sequence += 1;
        mutate(&mut batch);
        let version = batch.policy_version;
        self.tx
            .send(v1::WorkerMessage {
                kind: Some(worker_message::Kind::Batch(batch)),
            })
            .await
            .ok()
            .map(|_| version)
    }

    /// Sends one batch on a stream that must still be open.
    async fn send_batch(&mut self, mutate: &dyn Fn(&mut v1::RolloutBatch)) -> u64 {
        self.try_send_batch(mutate)
            .await
            .expect("the learner ended the stream before an honest batch")
    }

    /// The next message: `Ok(true)` for a stale-batch notice, `Ok(false)` for a new policy
    /// (kept for the next batch), `Err` for the status that ended the stream.
    async fn next(&mut self) -> Result<bool, (Code, String)> {
        let msg = tokio::time::timeout(Duration::from_secs(20), self.inbound.message())
            .await
            .expect("an answer within 20 s");
        match msg {
            Err(status) => Err((status.code(), status.message().to_string())),
            Ok(None) => panic!("stream closed without a status"),
            Ok(Some(m)) => match m.kind {
                Some(learner_message::Kind::Rejected(r)) => {
                    assert_eq!(r.reason, "stale_version", "{r:?}");
                    Ok(true)
                }
                Some(learner_message::Kind::Policy(p)) => {
                    self.policy = Policy::from_bytes(&p.weights).unwrap();
                    Ok(false)
                }
                other => panic!("unexpected {other:?}"),
            },
        }
    }

    /// Sends the mutated honest batch and returns the status that ended the stream. A batch that
    /// went stale on its way (the sync barrier moved on while it was collected) is collected
    /// again with the new version.
    async fn refused(&mut self, mutate: &dyn Fn(&mut v1::RolloutBatch)) -> (Code, String) {
        for _ in 0..5 {
            // A stream the learner already ended (e.g. while this batch was re-collected after
            // going stale) has its status waiting: read it.
            let _ = self.try_send_batch(mutate).await;
            loop {
                match self.next().await {
                    Err(end) => return end,
                    Ok(true) => break,
                    Ok(false) => {}
                }
            }
        }
        panic!("five batches in a row went stale")
    }

    /// Sends honest batches until one is used for an update (status.json counts it for `name`).
    async fn accepted(&mut self, run: &Path, name: &str) {
        for _ in 0..5 {
            let sent = self.send_batch(&|_| {}).await;
            loop {
                match self.next().await {
                    Err(end) => panic!("an honest batch was refused: {end:?}"),
                    Ok(true) => break,
                    Ok(false) if self.policy.version() > sent => {
                        // The barrier of `sent` is over: the batch was used (status.json shows it
                        // soon) or it went stale and its notice is still queued behind this
                        // policy. Look for a moment only: this client sends no heartbeats, and
                        // the learner drops a worker silent for `worker_timeout_secs` (10 s).
                        let (run, name) = (run.to_path_buf(), name.to_string());
                        let used = tokio::task::spawn_blocking(move || {
                            wait_until(Duration::from_secs(2), || {
                                read_status(&run).is_some_and(|s| {
                                    s["workers"].as_array().is_some_and(|ws| {
                                        ws.iter().any(|w| {
                                            w["name"] == name.as_str()
                                                && w["batches"].as_u64() >= Some(1)
                                        })
                                    })
                                })
                            })
                        })
                        .await
                        .unwrap();
                        if used {
                            return;
                        }
                        // Not used: send a fresh batch of the new version (a stale notice for
                        // the old one, read later, only costs one more round).
                        break;
                    }
                    Ok(false) => {}
                }
            }
        }
        panic!("no honest batch of `{name}` was used")
    }
}

type Mutation = Box<dyn Fn(&mut v1::RolloutBatch)>;

/// The current reject count of `reason` and number of updates, once status.json exists.
fn counts(run: &Path, reason: &str) -> (u64, usize) {
    let s = read_status(run).unwrap_or_default();
    (rejects(&s, reason), read_updates(run).len())
}

/// After a hostile batch: the learner is alive, the reject counter of `reason` rose, and the
/// honest worker trained it on (two more updates, so the rising version was not only the one in
/// flight).
fn assert_trains_on(
    learner: &mut Learner,
    honest: &mut Proc,
    what: &str,
    reason: &str,
    before: (u64, usize),
) {
    let run = learner.run_dir.clone();
    let ok = wait_until(Duration::from_secs(60), || {
        let (n, u) = counts(&run, reason);
        n > before.0 && u >= before.1 + 2
    });
    let now = counts(&run, reason);
    assert!(
        ok,
        "{what}: `{reason}` {} -> {}, updates {} -> {}\n{}\n{}",
        before.0,
        now.0,
        before.1,
        now.1,
        learner.proc.log_tail(30),
        honest.log_tail(10)
    );
    assert!(learner.proc.running(), "{what}: the learner died");
    assert!(
        honest.running(),
        "{what}: the honest worker stopped (weights refused?)\n{}",
        honest.log_tail(20)
    );
    let updates = read_updates(&run);
    let versions: Vec<u64> = updates
        .iter()
        .map(|u| u["version"].as_u64().unwrap())
        .collect();
    assert!(
        versions.windows(2).all(|w| w[1] == w[0] + 1),
        "{what}: versions rise by one: {versions:?}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn extreme_but_valid_batches_are_refused_and_training_goes_on() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    // The barrier waits up to 3 s for a joined client's batch: on a loaded machine the test's
    // clients collect theirs slowly (within 1 s, `another` once missed five barriers in a row).
    let cfg = tiny_config(0, "", "sync_timeout_secs = 3.0\nquarantine_after = 3\n");
    let mut learner = start_learner(&run, &cfg, None, &[]);
    let url = learner.url();
    let mut honest = start_worker(dir.path(), &url, "honest", &[]);
    assert!(
        wait_until(Duration::from_secs(60), || read_updates(&run).len() >= 2),
        "no training\n{}",
        learner.proc.log_tail(30)
    );
    let scenario = run::scenario::load("shockwave").unwrap();
    let episode_steps = scenario.episode_steps();
    let (rlo, rhi) = scenario.reward_range();
    // Class 1b's reward of -10 is refused as out of range when the scenario cannot produce it.
    let minus_ten = if (rlo..=rhi).contains(&-10.0) {
        "inconsistent"
    } else {
        "out_of_range"
    };

    let cases: Vec<(&str, &str, Mutation)> = vec![
        // Class 1: log-probabilities inside the old accepted range that overflowed exp(new - old).
        (
            "every logprob at -1000",
            "inconsistent",
            Box::new(|b| b.logprobs.iter_mut().for_each(|l| *l = -1000.0)),
        ),
        (
            "one logprob at -100 with a reward of -10",
            minus_ten,
            Box::new(|b| {
                b.logprobs[3] = -100.0;
                b.rewards[3] = -10.0;
            }),
        ),
        // Class 2 (observation statistics that overflowed the normaliser) is gone with the
        // statistics themselves: the learner derives them from the observations (security.rs).
        // Episode flags and lengths that contradict the scenario's time limit (issue 26).
        (
            "a terminated flag mid-episode",
            "episode",
            Box::new(|b| b.terminated[3] = true),
        ),
        (
            "a truncation mid-episode",
            "episode",
            Box::new(|b| {
                let k = b.truncated.len() - 1;
                b.truncated[k] = true;
            }),
        ),
        (
            "an episode shorter than the scenario's",
            "episode",
            Box::new(move |b| {
                // Its return is one the scenario allows for that many steps: only the length
                // is wrong.
                let n = f64::from(episode_steps - 1);
                b.episodes.push(v1::EpisodeMetrics {
                    length: episode_steps - 1,
                    episode_return: 0.5 * (rlo + rhi) * n,
                    ..Default::default()
                })
            }),
        ),
        (
            "every value at 1e6",
            "inconsistent",
            Box::new(|b| b.values.iter_mut().for_each(|v| *v = 1e6)),
        ),
        (
            "last_values at -1e6",
            "out_of_range",
            Box::new(|b| b.last_values.iter_mut().for_each(|v| *v = -1e6)),
        ),
        (
            "every reward at 1e6",
            "out_of_range",
            Box::new(|b| b.rewards.iter_mut().for_each(|r| *r = 1e6)),
        ),
        (
            "an action 900 away from the mean",
            "out_of_range",
            Box::new(|b| b.actions[0] += 900.0),
        ),
        (
            // Inside the coarse limit (1.1e4) but beyond what any normaliser makes of [0, 1]
            // (at most 1e4 from the mean): refused by the recomputation's bounds.
            "a normalised observation at 10 500",
            "out_of_range",
            Box::new(|b| b.obs[5] = 10_500.0),
        ),
        (
            "an episode returning 1e9",
            "out_of_range",
            Box::new(|b| {
                b.episodes.push(v1::EpisodeMetrics {
                    episode_return: 1e9,
                    length: 10,
                    ..Default::default()
                })
            }),
        ),
    ];
    for (i, (what, reason, mutate)) in cases.into_iter().enumerate() {
        let before = counts(&run, reason);
        let mut h = join(&url, &format!("hostile-{i}")).await.expect("join");
        let (code, msg) = h.refused(&*mutate).await;
        assert_eq!(code, Code::InvalidArgument, "{what}: {msg}");
        assert!(
            msg.contains(&format!("({reason})")),
            "{what}: expected `{reason}`, got {msg}"
        );
        drop(h);
        tokio::task::block_in_place(|| {
            assert_trains_on(&mut learner, &mut honest, what, reason, before)
        });
    }

    // A repeat offender: three rejects in a row under one name, then its Joins are refused
    // (UNAVAILABLE, so a real worker retries after its backoff) and the dashboard names it.
    for _ in 0..3 {
        let mut h = join(&url, "repeat-offender").await.expect("join");
        let e = h.refused(&|b| b.values[0] += 5.0).await;
        assert!(e.1.contains("(inconsistent)"), "{e:?}");
    }
    let refused = join(&url, "repeat-offender").await.err().expect("refused");
    assert_eq!(refused.code(), Code::Unavailable, "{refused:?}");
    assert!(
        refused.message().contains("quarantined"),
        "{}",
        refused.message()
    );
    // Another name is still welcome, and an honest batch from it is used.
    let mut fine = join(&url, "another").await.expect("join");
    fine.accepted(&run, "another").await;
    drop(fine);
    let run2 = run.clone();
    let listed = tokio::task::spawn_blocking(move || {
        wait_until(Duration::from_secs(30), || {
            read_status(&run2).is_some_and(|s| {
                s["quarantined"]
                    .as_array()
                    .is_some_and(|q| q.iter().any(|q| q["name"] == "repeat-offender"))
                    && rejects(&s, "quarantined") >= 1
            })
        })
    })
    .await
    .unwrap();
    assert!(listed, "status.json lists the quarantine");
    let dash: std::net::SocketAddr = std::fs::read_to_string(run.join("dashboard.addr"))
        .unwrap()
        .trim()
        .parse()
        .unwrap();
    let api = tokio::task::spawn_blocking(move || http_get(dash, "/api/status"))
        .await
        .unwrap();
    assert!(
        api.contains("\"repeat-offender\"") && api.contains("\"quarantined\""),
        "/api/status names the quarantined worker: {api}"
    );
    assert!(
        learner.proc.log_text().contains("quarantined a worker"),
        "the log names it"
    );

    // Stop: the final checkpoint loads, and its weights are what workers accept.
    tokio::task::block_in_place(|| {
        learner.proc.terminate();
        let s = learner.proc.wait_timeout(Duration::from_secs(30));
        assert!(
            s.is_some_and(|s| s.success()),
            "{s:?}\n{}",
            learner.proc.log_tail(30)
        );
    });
    let store = learner::CheckpointStore::new(run.join("checkpoints"), 3).unwrap();
    let (l, _) = learner::PpoLearner::load_latest(&store)
        .unwrap()
        .expect("a checkpoint");
    Policy::from_bytes(&l.weights().to_bytes()).expect("the final weights load");
    assert!(l.version() >= 20, "version {}", l.version());
}

/// A plain HTTP/1.0 GET; the body.
fn http_get(addr: std::net::SocketAddr, path: &str) -> String {
    use std::io::{Read, Write};
    let mut s = std::net::TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    write!(s, "GET {path} HTTP/1.0\r\nHost: x\r\n\r\n").unwrap();
    let mut out = String::new();
    s.read_to_string(&mut out).unwrap();
    out
}

/// Runs a fresh learner with an honest worker for `updates` updates (a checkpoint every 2).
fn train_a_while(dir: &Path, run: &Path, updates: u64) -> String {
    let cfg = tiny_config(updates, "", "");
    let mut l = start_learner(run, &cfg, None, &[]);
    let _w = start_worker(dir, &l.url(), "w", &[]);
    let s = l.proc.wait_timeout(Duration::from_secs(90));
    assert!(s.is_some_and(|s| s.success()), "{}", l.proc.log_tail(30));
    cfg
}

/// Flips bytes in the middle of a checkpoint's weights file.
fn corrupt(ckpt: &Path) {
    let p = ckpt.join("weights.safetensors");
    let mut b = std::fs::read(&p).unwrap();
    let mid = b.len() / 2;
    b[mid] ^= 0xff;
    std::fs::write(&p, b).unwrap();
}

#[test]
fn resume_skips_a_corrupt_newest_checkpoint_and_says_so() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let cfg = train_a_while(dir.path(), &run, 6);
    let store = learner::CheckpointStore::new(run.join("checkpoints"), 3).unwrap();
    let all = store.list().unwrap();
    assert!(all.len() >= 2, "{all:?}");
    corrupt(&all[0]);
    let (_, older) = learner::PpoLearner::load_checkpoint(&store, &all[1]).unwrap();
    let before = read_updates(&run).len();

    let cfg2 = cfg.replace("max_updates = 6", "max_updates = 2");
    let mut l = start_learner(&run, &cfg2, None, &["--resume"]);
    let _w = start_worker(dir.path(), &l.url(), "w2", &[]);
    let s = l.proc.wait_timeout(Duration::from_secs(90));
    assert!(s.is_some_and(|s| s.success()), "{}", l.proc.log_tail(30));
    let log = l.proc.log_text();
    let newest = all[0].display().to_string();
    assert!(
        log.contains("resuming from the newest one that does") && log.contains(&newest),
        "the fallback is said, naming the unreadable checkpoint\n{log}"
    );
    assert!(!log.contains("starting fresh"), "{log}");
    let updates = read_updates(&run);
    assert_eq!(
        updates[before]["from_version"].as_u64(),
        Some(older.policy_version),
        "continues from the previous checkpoint"
    );
}

#[test]
fn resume_with_every_checkpoint_corrupt_refuses_to_start_unless_fresh() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let cfg = train_a_while(dir.path(), &run, 4);
    let store = learner::CheckpointStore::new(run.join("checkpoints"), 3).unwrap();
    let all = store.list().unwrap();
    assert!(!all.is_empty());
    for c in &all {
        corrupt(c);
    }
    let updates_before = std::fs::read(run.join("updates.jsonl")).unwrap();
    let _ = std::fs::remove_file(run.join("learner.addr"));

    let config = run.with_extension("toml");
    let out = std::process::Command::new(bin("learner"))
        .args([
            "train",
            "--local-workers",
            "0",
            "--no-eval",
            "--no-dashboard",
        ])
        .args(["--listen", "127.0.0.1:0", "--resume"])
        .arg("--config")
        .arg(&config)
        .arg("--run-dir")
        .arg(&run)
        .env_remove("WAVEBREAK_TOKEN")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(!out.status.success(), "{stderr}");
    for c in &all {
        assert!(
            stderr.contains(&c.display().to_string()),
            "the error names {}\n{stderr}",
            c.display()
        );
    }
    assert!(
        stderr.contains("--fresh"),
        "it says how to start over\n{stderr}"
    );
    assert!(
        !stdout.contains("listening on"),
        "nothing started: {stdout}"
    );
    assert!(!run.join("learner.addr").exists(), "nothing started");
    assert_eq!(
        std::fs::read(run.join("updates.jsonl")).unwrap(),
        updates_before,
        "the run is untouched"
    );
    assert_eq!(store.list().unwrap(), all, "the checkpoints are untouched");

    // --fresh: the unreadable run is moved aside and training starts over.
    let mut l = start_learner(
        &run,
        &cfg.replace("max_updates = 4", "max_updates = 1"),
        None,
        &["--resume", "--fresh"],
    );
    let _w = start_worker(dir.path(), &l.url(), "w3", &[]);
    let s = l.proc.wait_timeout(Duration::from_secs(90));
    assert!(s.is_some_and(|s| s.success()), "{}", l.proc.log_tail(30));
    assert!(run.join("previous/checkpoints").exists(), "moved aside");
    let updates = read_updates(&run);
    assert_eq!(updates.len(), 1, "a fresh run: {updates:?}");
    assert_eq!(updates[0]["from_version"].as_u64(), Some(0));
    let _ = cfg;
}

#[test]
fn failed_updates_are_dropped_counted_and_only_a_run_of_them_stops_the_learner() {
    // A value-loss weight that overflows f32 makes every PPO update's loss non-finite: each
    // update is rolled back and its batches dropped, the same version is sent again (the sync
    // worker collects anew), and the third failure in a row stops the learner with the reason.
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let cfg = tiny_config(0, "", "max_failed_updates = 3\n")
        .replace("[ppo]\n", "[ppo]\nvf_coef = 1e300\n");
    let mut l = start_learner(&run, &cfg, None, &[]);
    let mut w = start_worker(dir.path(), &l.url(), "w", &[]);
    let s = l.proc.wait_timeout(Duration::from_secs(90));
    let log = l.proc.log_text();
    assert!(s.is_some_and(|s| !s.success()), "{s:?}\n{log}");
    assert!(
        log.contains("3 PPO updates in a row failed") && log.contains("max_failed_updates"),
        "the error says why\n{log}"
    );
    assert_eq!(
        log.matches("PPO update failed: dropped its batches")
            .count(),
        3,
        "two failures were survived\n{log}"
    );
    assert!(
        log.contains("worker 1 `w` sequence"),
        "the batches are named\n{log}"
    );
    let status = read_status(&run).expect("status.json");
    assert_eq!(rejects(&status, "update_failed"), 3, "{status}");
    assert!(read_updates(&run).is_empty(), "no update was published");
    // The honest worker got version 0 again after each failure and collected three batches.
    assert!(
        status["workers"][0]["batches"].as_u64() >= Some(3),
        "{status}\n{}",
        w.log_tail(20)
    );
    // The last good version was checkpointed, and it loads.
    let store = learner::CheckpointStore::new(run.join("checkpoints"), 3).unwrap();
    let (back, _) = learner::PpoLearner::load_latest(&store)
        .unwrap()
        .expect("a checkpoint");
    assert_eq!(back.version(), 0);
    w.kill();
}
