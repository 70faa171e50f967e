//! End-to-end tests on the real simulator: the collector's rollouts, the local loop's
//! (`train_local_with`'s) checkpoints and resume, and "it learns" on the shockwave scenario (LWR) and on the ARZ ring.

use learner::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sim::EpisodeSummary;
use std::path::Path;

/// The loop over a [`LocalSource`] on `cfg.scenario` (loaded here, as a caller of
/// [`train_local_with`] does), with default limits and `on_update` as the observer.
fn train(
    cfg: &TrainConfig,
    run_dir: Option<&Path>,
    on_update: &mut dyn FnMut(&UpdateReport),
) -> Result<TrainOutcome, TrainError> {
    let scenario =
        sim::Scenario::load(&cfg.scenario).map_err(|e| TrainError::Sim(e.to_string()))?;
    train_local_with(
        cfg,
        scenario,
        run_dir,
        Limits::default(),
        &mut |r: &UpdateReport| on_update(r),
    )
}

#[test]
fn collector_fills_a_valid_rollout_with_truncations_bootstrapped() {
    let sc = sim::Scenario::load("shockwave").unwrap();
    let steps = sc.episode_steps() as usize;
    let mut collector = Collector::new(&sc, 4, 7);
    let learner = PpoLearner::new(PpoConfig::default(), sc.obs_dim(), sc.act_dim(), 0).unwrap();
    let policy = Policy::from_weights(&learner.weights()).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let mut r = Rollout::default();
    collector
        .collect(&policy, steps + 3, &mut rng, &mut r)
        .unwrap();
    r.validate().unwrap();
    assert_eq!(
        (r.n_steps, r.n_envs, r.obs_dim, r.act_dim),
        (steps + 3, 4, sc.obs_dim(), sc.act_dim())
    );
    // Every env hits its time limit once, on the same step (they started together).
    let t = steps - 1;
    for e in 0..4 {
        assert!(r.truncated[t * 4 + e] && !r.terminated[t * 4 + e]);
        assert!(r.truncation_values[t * 4 + e] != 0.0);
        assert_eq!(
            r.truncated
                .iter()
                .skip(e)
                .step_by(4)
                .filter(|&&x| x)
                .count(),
            1
        );
    }
    assert_eq!(r.episodes.len(), 4);
    assert_eq!(r.episodes[0].length as usize, steps);
    assert_eq!(r.obs_stats.count as usize, (steps + 3) * 4);
    // The batch's statistics equal those of the raw observations, which are in [0, 1].
    assert!(r.obs_stats.mean.iter().all(|m| (0.0..=1.0).contains(m)));
    // A second batch continues the episodes and reuses the buffers.
    let cap = r.obs.capacity();
    collector
        .collect(&policy, steps + 3, &mut rng, &mut r)
        .unwrap();
    assert_eq!(r.obs.capacity(), cap);
    r.validate().unwrap();
}

#[test]
fn local_training_checkpoints_and_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = TrainConfig {
        n_envs: 4,
        rollout_steps: 64,
        total_env_steps: 512,
        checkpoint_every: 1,
        keep_checkpoints: 2,
        eval_episodes: 2,
        ..TrainConfig::default()
    };
    let mut versions = Vec::new();
    let out = train(&cfg, Some(dir.path()), &mut |r| {
        versions.push((r.version, r.eval_return.is_some()))
    })
    .unwrap();
    assert_eq!(versions, vec![(1, true), (2, true)]);
    assert_eq!(out.updates, 2);
    assert_eq!(out.final_eval.len(), 2);
    let store = CheckpointStore::new(dir.path().join("checkpoints"), 2).unwrap();
    assert_eq!(store.list().unwrap().len(), 2);

    // Resume: continues from version 2 with the same learner state.
    cfg.total_env_steps = 1024;
    let mut first = None;
    let out2 = train(&cfg, Some(dir.path()), &mut |r| {
        first.get_or_insert(r.version);
    })
    .unwrap();
    assert_eq!(first, Some(3));
    assert_eq!(out2.updates, 4);
    assert_eq!(out2.env_steps, 1024);
}

fn std_dev(x: &[f64]) -> f64 {
    let m = x.iter().sum::<f64>() / x.len() as f64;
    (x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (x.len() as f64 - 1.0).max(1.0)).sqrt()
}

/// Episode-by-episode return differences a - b over the same seeds: their mean, its standard
/// error, and how many episodes `a` won.
fn paired(a: &[EpisodeSummary], b: &[EpisodeSummary]) -> (f64, f64, usize) {
    let d: Vec<f64> = a
        .iter()
        .zip(b)
        .map(|(x, y)| x.episode_return - y.episode_return)
        .collect();
    let m = d.iter().sum::<f64>() / d.len() as f64;
    let se = std_dev(&d) / (d.len() as f64).sqrt();
    (m, se, d.iter().filter(|&&x| x > 0.0).count())
}

/// The PPO settings the learning test and the default `learner train` run use on shockwave:
/// CleanRL's defaults with a larger learning rate (1e-3) and a wider initial action noise
/// (log-std -0.5), 32 environments x 128 steps per batch. Sized with
/// `cargo run -p learner --example learn_probe` (docs/scenarios.md, "Can control help?").
fn tuned(seed: u64, scenario: &std::path::Path, env_steps: u64) -> TrainConfig {
    TrainConfig {
        scenario: scenario.display().to_string(),
        seed,
        n_envs: 32,
        rollout_steps: 128,
        total_env_steps: env_steps,
        eval_episodes: 0,
        ppo: PpoConfig {
            learning_rate: 1e-3,
            init_log_std: -0.5,
            ..PpoConfig::default()
        },
        ..TrainConfig::default()
    }
}

/// It learns: PPO trained for 1.02M env steps per seed (three seeds, in parallel) on the
/// shockwave scenario, evaluated deterministically on 16 held-out episode seeds, against no
/// control (action 1.0: drive at V_max, i.e. follow traffic), a uniformly random policy and the
/// untrained initial policy, all on the same seeds.
///
/// The objective is the paper's headline metric alone, the minimum flux (reward weights
/// [1, 0, 0]). With the paper's default weights [0.2, 0.3, 0.5] no controller we could find
/// (open-loop schedules, density rules, PPO; on ~850 redesigns of the scenario and with a
/// capacity drop) beats no control at all, so a test on them could not tell learning from not
/// learning; under [1, 0, 0] an AV that holds back the arriving traffic drains the jam sooner
/// and a simple rule gains +0.56 (docs/scenarios.md, "Can control help?").
///
/// Measured with these seeds (learn_probe) at 614k steps on the earlier transparent-boundary
/// shockwave: +0.39, +0.41, +0.18 over no control; with the demand boundary and its entrance
/// queue seed 3 stayed in its local optimum at 614k (+0.0008), so the budget is 1.02M. Asserted: every
/// seed beats no control and its own initial policy by more than 2.5 standard errors of the
/// paired per-episode differences, and no control on at least 11 of the 16 episodes; the mean
/// over seeds beats no control by more than twice the spread (sd) of the trained returns over
/// seeds, and random by more than twice that spread plus random's own.
#[test]
fn it_learns_on_the_shockwave_scenario() {
    let sc = sim::Scenario::load("shockwave")
        .unwrap()
        .with_reward_weights([1.0, 0.0, 0.0]);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("shockwave-min-flux.toml");
    std::fs::write(&path, sc.to_toml_string()).unwrap();
    let eval_seeds: Vec<u64> = (0..16).map(|i| 5_000 + i).collect();
    let no_control = evaluate(&sc, &mut |_, a: &mut [f32]| a.fill(1.0), &eval_seeds).unwrap();
    let nc = mean_return(&no_control);
    let random: Vec<f64> = (0..3)
        .map(|s| {
            let mut rng = ChaCha8Rng::seed_from_u64(s);
            mean_return(
                &evaluate(
                    &sc,
                    &mut |_, a: &mut [f32]| a.iter_mut().for_each(|x| *x = rng.random()),
                    &eval_seeds,
                )
                .unwrap(),
            )
        })
        .collect();
    let rnd = random.iter().sum::<f64>() / 3.0;
    // (initial policy's episodes, trained policy's episodes) per training seed.
    let runs: Vec<(Vec<EpisodeSummary>, Vec<EpisodeSummary>)> = std::thread::scope(|scope| {
        let handles: Vec<_> = [1u64, 2, 3]
            .into_iter()
            .map(|seed| {
                let (sc, path, eval_seeds) = (&sc, &path, &eval_seeds);
                scope.spawn(move || {
                    let cfg = tuned(seed, path, 1_024_000);
                    let first =
                        PpoLearner::new(cfg.resolved_ppo(), sc.obs_dim(), sc.act_dim(), seed)
                            .unwrap();
                    let p0 = Policy::from_weights(&first.weights()).unwrap();
                    let initial =
                        evaluate(sc, &mut deterministic_controller(&p0), eval_seeds).unwrap();
                    let out = train(&cfg, None, &mut |_| {}).unwrap();
                    let policy = Policy::from_weights(&out.weights).unwrap();
                    let trained =
                        evaluate(sc, &mut deterministic_controller(&policy), eval_seeds).unwrap();
                    (initial, trained)
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    let trained: Vec<f64> = runs.iter().map(|r| mean_return(&r.1)).collect();
    let mean_trained = trained.iter().sum::<f64>() / trained.len() as f64;
    let spread = std_dev(&trained);
    println!(
        "shockwave, w = [1, 0, 0], 16 held-out episodes: trained {trained:?} (mean {mean_trained:.4}, \
         sd over seeds {spread:.4}); no control {nc:.4}; random {random:?} (mean {rnd:.4}, sd \
         over seeds {:.4})",
        std_dev(&random),
    );
    for ((initial, run), &t) in runs.iter().zip(&trained) {
        let (m, se, better) = paired(run, &no_control);
        let (mi, sei, _) = paired(run, initial);
        println!(
            "  trained {t:.4}: {m:+.4} over no control (se {se:.4}, better on {better} of 16), \
             {mi:+.4} over its initial policy (se {sei:.4})"
        );
        assert!(
            m > 2.5 * se && m > 0.0,
            "trained {t:.4} vs no control {nc:.4}: {m:+.4} (se {se:.4})"
        );
        assert!(
            better >= 11,
            "better than no control on only {better} of 16 episodes"
        );
        assert!(
            mi > 2.5 * sei && mi > 0.0,
            "training gained {mi:+.4} (se {sei:.4}) over the initial policy"
        );
    }
    assert!(
        mean_trained - nc > 2.0 * spread,
        "mean trained {mean_trained:.4} vs no control {nc:.4}: not outside twice the spread {spread:.4}"
    );
    let spread_r = spread + std_dev(&random);
    assert!(
        mean_trained - rnd > 2.0 * spread_r,
        "mean trained {mean_trained:.4} vs random {rnd:.4}: not outside twice the spread {spread_r:.4}"
    );
}

/// The PPO settings of the ARZ ring runs (server/default-run.toml): 32 environments x 64 steps
/// per batch (a batch spans 1.6 episodes of 40 decisions), 16 minibatches, gamma 0.95 (a
/// horizon of about 20 decisions, 10 time units, six laps of the ring), initial command 0.57
/// V_max with a narrow noise (log-std -2): at the ring's density the AV then starts near the
/// traffic's mean speed instead of following it.
fn ring_tuned(seed: u64, env_steps: u64) -> TrainConfig {
    TrainConfig {
        scenario: "ring-stopgo".to_string(),
        reward_weights: Some(RING_WEIGHTS),
        seed,
        n_envs: 32,
        rollout_steps: 64,
        total_env_steps: env_steps,
        checkpoint_every: 0,
        eval_episodes: 0,
        ppo: PpoConfig {
            init_action_mean: 0.57,
            init_log_std: -2.0,
            gamma: 0.95,
            n_minibatches: 16,
            ..PpoConfig::default()
        },
        ..TrainConfig::default()
    }
}

/// Speed and smoothness, equally weighted: the default run's objective on `ring-stopgo`. The
/// paper's minimum-flux term is left out because the low-density zone an AV that cannot be
/// passed opens ahead of itself, the very mechanism that dissolves the waves, zeroes it.
const RING_WEIGHTS: [f64; 3] = [0.0, 0.5, 0.5];

/// It learns on the second-order model, where control truly helps: PPO on the ARZ ring with
/// self-sustained stop-and-go (`ring-stopgo`, one AV that cannot be passed), two seeds trained
/// in parallel for 163 840 env steps each, evaluated deterministically on 16 held-out seeds
/// against no control (the AV follows traffic). Asserted per seed: the return beats no control
/// by more than 2.5 paired standard errors and on at least 14 of the 16 episodes; the
/// speed spread across vehicles falls by at least a quarter; the AV's mean speed stays within
/// 5% of no control's.
#[test]
fn it_learns_to_dissolve_stop_and_go_on_the_arz_ring() {
    let sc = sim::Scenario::load("ring-stopgo")
        .unwrap()
        .with_reward_weights(RING_WEIGHTS);
    let eval_seeds: Vec<u64> = (0..16).map(|i| 9_000 + i).collect();
    let no_control = evaluate(&sc, &mut |_, a: &mut [f32]| a.fill(1.0), &eval_seeds).unwrap();
    let mean = |e: &[EpisodeSummary], f: fn(&EpisodeSummary) -> f64| {
        e.iter().map(f).sum::<f64>() / e.len() as f64
    };
    let nc_std = mean(&no_control, |e| e.speed_std);
    let nc_speed = mean(&no_control, |e| e.ego_speed);
    let trained: Vec<Vec<EpisodeSummary>> = std::thread::scope(|scope| {
        let handles: Vec<_> = [1u64, 2]
            .into_iter()
            .map(|seed| {
                let (sc, eval_seeds) = (&sc, &eval_seeds);
                scope.spawn(move || {
                    let out = train(&ring_tuned(seed, 163_840), None, &mut |_| {}).unwrap();
                    let policy = Policy::from_weights(&out.weights).unwrap();
                    evaluate(sc, &mut deterministic_controller(&policy), eval_seeds).unwrap()
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    for run in &trained {
        let (m, se, better) = paired(run, &no_control);
        let std = mean(run, |e| e.speed_std);
        let speed = mean(run, |e| e.ego_speed);
        println!(
            "ring-stopgo, w = {RING_WEIGHTS:?}: return {:+.4} over no control (se {se:.4}, better \
             on {better} of 16); speed std {std:.4} vs {nc_std:.4} ({:+.1}%); AV speed {speed:.4} \
             vs {nc_speed:.4} ({:+.1}%)",
            m,
            100.0 * (std / nc_std - 1.0),
            100.0 * (speed / nc_speed - 1.0),
        );
        assert!(m > 2.5 * se && m > 0.0, "return {m:+.4} (se {se:.4})");
        assert!(
            better >= 14,
            "better than no control on only {better} of 16"
        );
        assert!(
            std < 0.75 * nc_std,
            "speed std {std:.4} vs no control {nc_std:.4}"
        );
        assert!(
            (speed / nc_speed - 1.0).abs() < 0.05,
            "AV speed {speed:.4} vs no control {nc_speed:.4}"
        );
    }
}
