//! Learner-level tests on synthetic data: a one-step bandit whose best action is known, exact
//! checkpoint round trips and resumes, corrupt checkpoints, inference vs training forward.

use candle_core::{DType, Device, Tensor};
use learner::model::ActorCritic;
use learner::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const OBS: usize = 6;
const ACT: usize = 2;

fn small_cfg() -> PpoConfig {
    PpoConfig {
        actor_hidden: vec![16, 16],
        critic_hidden: vec![16],
        update_epochs: 4,
        n_minibatches: 4,
        learning_rate: 3e-3,
        anneal_env_steps: 20_000,
        ..PpoConfig::default()
    }
}

/// A one-step bandit: every step terminates; reward = -sum_j (clip(a_j) - target_j(obs))^2 with
/// target_0 = 0.3 and target_1 = obs[0] (so the second AV must read its observation).
fn bandit_rollout(policy: &Policy, rng: &mut ChaCha8Rng, n_steps: usize, n_envs: usize) -> Rollout {
    let n = n_steps * n_envs;
    let raw: Vec<f32> = (0..n * OBS).map(|_| rng.random::<f32>()).collect();
    let mut out = ActBatch::new();
    policy
        .act(&raw, ActMode::Stochastic, rng, &mut out)
        .unwrap();
    let rewards: Vec<f32> = (0..n)
        .map(|i| {
            let a = &out.env_actions[i * ACT..(i + 1) * ACT];
            -((a[0] - 0.3).powi(2) + (a[1] - raw[i * OBS]).powi(2))
        })
        .collect();
    let mut stats = RunningMeanStd::new(OBS);
    stats.update(&raw);
    Rollout {
        policy_version: policy.version(),
        n_steps,
        n_envs,
        obs_dim: OBS,
        act_dim: ACT,
        obs: out.obs_scaled.clone(),
        actions: out.actions.clone(),
        logprobs: out.logprobs.clone(),
        values: out.values.clone(),
        rewards,
        terminated: vec![true; n],
        truncated: vec![false; n],
        truncation_values: vec![0.0; n],
        last_values: vec![0.0; n_envs],
        agent_counts: vec![],
        agent_envs: vec![],
        agent_ids: vec![],
        episodes: vec![],
        obs_stats: stats,
    }
}

fn deterministic_error(policy: &Policy, rng: &mut ChaCha8Rng) -> f64 {
    let raw: Vec<f32> = (0..256 * OBS).map(|_| rng.random::<f32>()).collect();
    let mut out = ActBatch::new();
    policy
        .act(&raw, ActMode::Deterministic, rng, &mut out)
        .unwrap();
    (0..256)
        .map(|i| {
            ((out.env_actions[i * ACT] - 0.3).powi(2)
                + (out.env_actions[i * ACT + 1] - raw[i * OBS]).powi(2)) as f64
        })
        .sum::<f64>()
        / 256.0
}

/// Runs `updates` updates, each on a fresh bandit batch drawn from `data_seed + version`.
fn run(learner: &mut PpoLearner, updates: usize, data_seed: u64) -> Vec<UpdateStats> {
    (0..updates)
        .map(|_| {
            let policy = Policy::from_weights(&learner.weights()).unwrap();
            let mut rng = ChaCha8Rng::seed_from_u64(data_seed + learner.version());
            let batches = [
                bandit_rollout(&policy, &mut rng, 32, 8),
                bandit_rollout(&policy, &mut rng, 16, 8),
            ];
            learner.update(&batches).unwrap()
        })
        .collect()
}

#[test]
fn ppo_solves_a_contextual_bandit() {
    let mut learner = PpoLearner::new(small_cfg(), OBS, ACT, 3).unwrap();
    let mut eval_rng = ChaCha8Rng::seed_from_u64(99);
    let before = deterministic_error(
        &Policy::from_weights(&learner.weights()).unwrap(),
        &mut eval_rng,
    );
    let stats = run(&mut learner, 40, 1000);
    let after = deterministic_error(
        &Policy::from_weights(&learner.weights()).unwrap(),
        &mut eval_rng,
    );
    assert!(
        after < 0.25 * before,
        "squared error {before:.4} -> {after:.4}"
    );
    assert_eq!(learner.version(), 40);
    let s = stats.last().unwrap();
    for x in [
        s.policy_loss,
        s.value_loss,
        s.entropy,
        s.approx_kl,
        s.clip_frac,
        s.explained_variance,
        s.grad_norm,
    ] {
        assert!(x.is_finite(), "{s:?}");
    }
    assert_eq!(s.samples, 384);
    assert!(
        s.learning_rate < stats[0].learning_rate,
        "learning rate anneals"
    );
    assert!((stats[0].learning_rate - 3e-3).abs() < 1e-12);
}

#[test]
fn target_kl_stops_epochs_early() {
    let cfg = PpoConfig {
        target_kl: Some(1e-9),
        ..small_cfg()
    };
    let mut learner = PpoLearner::new(cfg, OBS, ACT, 3).unwrap();
    let s = run(&mut learner, 2, 5);
    assert!(s.iter().all(|s| s.epochs_run == 1), "{s:?}");
}

#[test]
fn inference_matches_the_training_forward() {
    let mut learner = PpoLearner::new(small_cfg(), OBS, ACT, 11).unwrap();
    run(&mut learner, 3, 7); // non-trivial weights and normaliser
    let w = learner.weights();
    let policy = Policy::from_weights(&w).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let raw: Vec<f32> = (0..10 * OBS).map(|_| rng.random::<f32>() * 2.0).collect();
    let mut out = ActBatch::new();
    policy
        .act(&raw, ActMode::Stochastic, &mut rng, &mut out)
        .unwrap();
    let model = ActorCritic::new(&w.arch, &w.params, DType::F32, &Device::Cpu).unwrap();
    let obs = Tensor::from_slice(&out.obs_norm, (10, OBS), &Device::Cpu).unwrap();
    let fwd = model.forward(&obs).unwrap();
    let acts = Tensor::from_slice(&out.actions, (10, ACT), &Device::Cpu).unwrap();
    let lp = learner::model::gaussian_log_prob(&acts, &fwd.mean, &fwd.log_std)
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    let v = fwd.value.to_vec1::<f32>().unwrap();
    for i in 0..10 {
        assert!(
            (lp[i] - out.logprobs[i]).abs() < 1e-4,
            "{} vs {}",
            lp[i],
            out.logprobs[i]
        );
        assert!((v[i] - out.values[i]).abs() < 1e-4);
    }
    // Normalisation used the weights' statistics.
    let mut want = vec![0.0; raw.len()];
    w.obs_rms.normalize_into(&raw, 10.0, &mut want);
    for (a, b) in want.iter().zip(&out.obs_norm) {
        assert!((a - b).abs() < 1e-5);
    }
    // Deterministic mode returns the mean, clipped into [0, 1] for the env.
    policy
        .act(&raw, ActMode::Deterministic, &mut rng, &mut out)
        .unwrap();
    let mean = fwd.mean.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    for (a, m) in out.actions.iter().zip(&mean) {
        assert!((a - m).abs() < 1e-5);
    }
    assert!(out.env_actions.iter().all(|a| (0.0..=1.0).contains(a)));
}

#[test]
fn initial_policy_drives_near_the_configured_mean_speed() {
    let learner = PpoLearner::new(PpoConfig::default(), 52, 3, 0).unwrap();
    let policy = Policy::from_weights(&learner.weights()).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let raw: Vec<f32> = (0..64 * 52).map(|_| rng.random::<f32>()).collect();
    let mut out = ActBatch::new();
    policy
        .act(&raw, ActMode::Deterministic, &mut rng, &mut out)
        .unwrap();
    assert!(
        out.actions.iter().all(|a| (a - 0.75).abs() < 0.1),
        "{:?}",
        &out.actions[..6]
    );
}

fn assert_same_learner(a: &PpoLearner, b: &PpoLearner) {
    assert_eq!(a.weights(), b.weights());
    assert_eq!(a.version(), b.version());
    assert_eq!(a.env_steps(), b.env_steps());
    assert_eq!(a.learning_rate(), b.learning_rate());
    assert_eq!(a.reward_scale(), b.reward_scale());
}

#[test]
fn checkpoint_round_trip_is_exact_and_resume_equals_uninterrupted_run() {
    let dir = tempfile::tempdir().unwrap();
    let store = CheckpointStore::new(dir.path(), 3).unwrap();
    let mut uninterrupted = PpoLearner::new(small_cfg(), OBS, ACT, 21).unwrap();
    let mut first_half = PpoLearner::new(small_cfg(), OBS, ACT, 21).unwrap();
    run(&mut uninterrupted, 6, 500);
    run(&mut first_half, 3, 500);
    let meta = CheckpointMeta::new(
        first_half.env_steps(),
        vec![21],
        1.5,
        Some(-3.0),
        Some("seed = 21\n".into()),
    );
    let path = first_half.save_checkpoint(&store, &meta).unwrap();
    assert!(path.ends_with("ckpt-000000000003"));

    let (mut resumed, meta_back) = PpoLearner::load_latest(&store).unwrap().unwrap();
    assert_same_learner(&resumed, &first_half);
    assert_eq!(meta_back.policy_version, 3);
    assert_eq!(meta_back.seeds, vec![21]);
    assert_eq!(meta_back.eval_return, Some(-3.0));
    assert_eq!(meta_back.train_config.as_deref(), Some("seed = 21\n"));
    assert_eq!(resumed.config(), first_half.config());

    run(&mut resumed, 3, 500);
    run(&mut first_half, 3, 500);
    assert_same_learner(&resumed, &uninterrupted);
    assert_same_learner(&first_half, &uninterrupted);
}

#[test]
fn corrupt_or_truncated_checkpoints_are_refused_and_load_latest_falls_back() {
    let dir = tempfile::tempdir().unwrap();
    let store = CheckpointStore::new(dir.path(), 5).unwrap();
    let mut learner = PpoLearner::new(small_cfg(), OBS, ACT, 2).unwrap();
    let mut saved = Vec::new();
    for _ in 0..3 {
        run(&mut learner, 1, 9);
        let meta = CheckpointMeta::new(learner.env_steps(), vec![2], 0.0, None, None);
        saved.push((
            learner.save_checkpoint(&store, &meta).unwrap(),
            learner.weights(),
        ));
    }
    // Truncate the newest checkpoint's weights, flip a byte in the middle one's optimizer state.
    let w3 = saved[2].0.join("weights.safetensors");
    let bytes = std::fs::read(&w3).unwrap();
    std::fs::write(&w3, &bytes[..bytes.len() / 2]).unwrap();
    let o2 = saved[1].0.join("optimizer.safetensors");
    let mut bytes = std::fs::read(&o2).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x40;
    std::fs::write(&o2, &bytes).unwrap();

    let e = PpoLearner::load_checkpoint(&store, &saved[2].0)
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("weights.safetensors") && e.contains("truncated"),
        "{e}"
    );
    let e = PpoLearner::load_checkpoint(&store, &saved[1].0)
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("optimizer.safetensors") && e.contains("digest"),
        "{e}"
    );

    let (back, meta) = PpoLearner::load_latest(&store).unwrap().unwrap();
    assert_eq!(meta.policy_version, 1);
    assert_eq!(back.weights(), saved[0].1);

    // A garbage meta.json is refused too; with nothing loadable left, load_latest says None.
    std::fs::write(saved[0].0.join("meta.json"), b"{ not json").unwrap();
    assert!(PpoLearner::load_checkpoint(&store, &saved[0].0).is_err());
    assert!(PpoLearner::load_latest(&store).unwrap().is_none());
}

#[test]
fn store_keeps_the_last_k_and_the_best() {
    let dir = tempfile::tempdir().unwrap();
    let store = CheckpointStore::new(dir.path(), 2).unwrap();
    let mut learner = PpoLearner::new(small_cfg(), OBS, ACT, 2).unwrap();
    let returns = [-5.0, 10.0, -1.0, -2.0, -3.0];
    for r in returns {
        run(&mut learner, 1, 4);
        let meta = CheckpointMeta::new(learner.env_steps(), vec![2], 0.0, Some(r), None);
        learner.save_checkpoint(&store, &meta).unwrap();
    }
    let names: Vec<String> = store
        .list()
        .unwrap()
        .iter()
        .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    assert_eq!(
        names,
        vec![
            "ckpt-000000000005",
            "ckpt-000000000004",
            "ckpt-000000000002"
        ]
    );
    assert!(
        store
            .best()
            .unwrap()
            .unwrap()
            .ends_with("ckpt-000000000002")
    );
    // No temporary directories are left behind.
    assert!(
        std::fs::read_dir(dir.path()).unwrap().all(|e| !e
            .unwrap()
            .file_name()
            .to_string_lossy()
            .starts_with('.'))
    );
}

#[test]
fn malformed_rollouts_are_rejected() {
    let mut learner = PpoLearner::new(small_cfg(), OBS, ACT, 2).unwrap();
    let policy = Policy::from_weights(&learner.weights()).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut bad = bandit_rollout(&policy, &mut rng, 8, 4);
    bad.obs.pop();
    assert!(matches!(
        learner.update(&[bad]),
        Err(LearnerError::Rollout { index: 0, .. })
    ));
    let mut bad = bandit_rollout(&policy, &mut rng, 8, 4);
    bad.rewards[3] = f32::INFINITY;
    assert!(learner.update(&[bad]).is_err());
    assert!(matches!(
        learner.update(&[]),
        Err(LearnerError::TooFewSamples { .. })
    ));
    assert_eq!(learner.version(), 0);
}

#[test]
fn a_diverging_update_fails_and_leaves_the_learner_unchanged() {
    let cfg = PpoConfig {
        normalize_rewards: false,
        ..small_cfg()
    };
    let mut a = PpoLearner::new(cfg.clone(), OBS, ACT, 5).unwrap();
    let mut b = PpoLearner::new(cfg, OBS, ACT, 5).unwrap();
    run(&mut a, 2, 900);
    run(&mut b, 2, 900);
    // Finite but absurd rewards: the value loss overflows f32 to infinity.
    let policy = Policy::from_weights(&a.weights()).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut bad = bandit_rollout(&policy, &mut rng, 32, 8);
    bad.rewards.iter_mut().for_each(|r| *r = 1e30);
    let err = a.update(&[bad]).unwrap_err();
    assert!(
        matches!(err, LearnerError::NonFinite { .. }),
        "expected NonFinite, got {err}"
    );
    // Parameters, Adam moments, version and the shuffling RNG are as before the failed call:
    // the next updates equal those of a learner that never saw the bad batch.
    assert_same_learner(&a, &b);
    run(&mut a, 2, 900);
    run(&mut b, 2, 900);
    assert_same_learner(&a, &b);
}

#[test]
fn forged_observation_statistics_fail_the_update_and_leave_the_learner_unchanged() {
    let mut a = PpoLearner::new(small_cfg(), OBS, ACT, 5).unwrap();
    let mut b = PpoLearner::new(small_cfg(), OBS, ACT, 5).unwrap();
    run(&mut a, 2, 901);
    run(&mut b, 2, 901);
    let policy = Policy::from_weights(&a.weights()).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    // Finite but impossible for observations in [0, 1]: the merge would overflow the variance.
    let mut bad = bandit_rollout(&policy, &mut rng, 32, 8);
    bad.obs_stats.mean[2] = 1e200;
    bad.obs_stats.var[2] = 0.0;
    let err = a.update(&[bad]).unwrap_err();
    assert!(
        matches!(err, LearnerError::ObsStats(ref m) if m.contains("[2]")),
        "expected ObsStats, got {err}"
    );
    // The normaliser, parameters, version, env steps: all as before the failed call.
    assert_eq!(a.weights(), b.weights());
    assert_eq!(a.env_steps(), b.env_steps());
    assert_same_learner(&a, &b);
    run(&mut a, 1, 901);
    run(&mut b, 1, 901);
    assert_same_learner(&a, &b);
    // What a worker does with the published bytes.
    Policy::from_bytes(&a.weights().to_bytes()).unwrap();
}

#[test]
fn resume_falls_back_past_unreadable_checkpoints_and_refuses_when_none_loads() {
    let dir = tempfile::tempdir().unwrap();
    let store = CheckpointStore::new(dir.path(), 5).unwrap();
    assert!(
        PpoLearner::load_resumable(&store).unwrap().is_none(),
        "empty store"
    );
    let mut learner = PpoLearner::new(small_cfg(), OBS, ACT, 2).unwrap();
    let mut saved = Vec::new();
    for _ in 0..2 {
        run(&mut learner, 1, 9);
        let meta = CheckpointMeta::new(learner.env_steps(), vec![2], 0.0, None, None);
        saved.push(learner.save_checkpoint(&store, &meta).unwrap());
    }
    // Nothing of the temporary directory the load-back check read is left behind.
    assert!(std::fs::read_dir(dir.path()).unwrap().all(|e| {
        !e.unwrap()
            .file_name()
            .to_string_lossy()
            .starts_with(".tmp-")
    }));
    std::fs::write(saved[1].join("meta.json"), b"{ not json").unwrap();
    let r = PpoLearner::load_resumable(&store).unwrap().unwrap();
    assert_eq!(r.path, saved[0]);
    assert_eq!(r.learner.version(), 1);
    assert_eq!(r.skipped.len(), 1);
    assert_eq!(r.skipped[0].0, saved[1]);
    std::fs::write(saved[0].join("weights.safetensors"), b"junk").unwrap();
    let e = PpoLearner::load_resumable(&store)
        .err()
        .expect("none loads");
    let text = e.to_string();
    for p in &saved {
        assert!(text.contains(&p.display().to_string()), "{text}");
    }
    assert!(text.contains("--fresh"), "{text}");
    assert!(matches!(e, CheckpointError::NoneReadable { ref failures, .. } if failures.len() == 2));
}

/// A safetensors file as a sorted map: metadata, then every tensor's dtype, shape and bytes (the
/// header's key order is a `HashMap`'s, so the files' bytes may differ where their contents
/// do not).
fn safetensors_contents(bytes: &[u8]) -> Vec<(String, String)> {
    let (_, header) = safetensors::SafeTensors::read_metadata(bytes).unwrap();
    let mut out: Vec<(String, String)> = header
        .metadata()
        .iter()
        .flatten()
        .map(|(k, v)| (format!("meta {k}"), v.clone()))
        .collect();
    let st = safetensors::SafeTensors::deserialize(bytes).unwrap();
    for (name, t) in st.tensors() {
        let data: Vec<String> = t.data().iter().map(|b| format!("{b:02x}")).collect();
        out.push((
            name,
            format!("{:?} {:?} {}", t.dtype(), t.shape(), data.concat()),
        ));
    }
    out.sort();
    out
}

/// The update's minibatch step runs the actor's half and the critic's half on the pool's
/// threads: with 1 thread, 2 or 3 the same seed and batches give the same numbers, bit for bit
/// (weights, Adam moments, step and RNG state, statistics), whatever the threads' timing.
#[test]
fn thread_count_does_not_change_the_update_bit_for_bit() {
    let with = |threads| PpoConfig {
        threads,
        ..small_cfg()
    };
    let mut learners: Vec<PpoLearner> = [1, 2, 2, 3]
        .iter()
        .map(|&t| PpoLearner::new(with(t), OBS, ACT, 13).unwrap())
        .collect();
    let stats: Vec<Vec<UpdateStats>> = learners.iter_mut().map(|l| run(l, 4, 800)).collect();
    let dir = tempfile::tempdir().unwrap();
    let saved: Vec<(Vec<u8>, Vec<(String, String)>)> = learners
        .iter()
        .enumerate()
        .map(|(i, l)| {
            let store = CheckpointStore::new(dir.path().join(i.to_string()), 1).unwrap();
            let meta = CheckpointMeta::new(l.env_steps(), vec![13], 0.0, None, None);
            let path = l.save_checkpoint(&store, &meta).unwrap();
            let read = |f: &str| std::fs::read(path.join(f)).unwrap();
            let optimizer = safetensors_contents(&read("optimizer.safetensors"));
            (read("weights.safetensors"), optimizer)
        })
        .collect();
    assert!(
        saved[0]
            .1
            .iter()
            .any(|(k, _)| k.starts_with("adam.v.critic"))
    );
    for i in 1..learners.len() {
        let t = learners[i].config().threads;
        assert_eq!(stats[i], stats[0], "{t} threads: statistics");
        assert!(saved[i].0 == saved[0].0, "{t} threads: weights bytes");
        assert!(
            saved[i].1 == saved[0].1,
            "{t} threads: Adam moments, step and RNG"
        );
    }
    assert!(
        stats[0]
            .iter()
            .all(|s| s.grad_norm > 0.0 && s.approx_kl > 0.0)
    );
}
