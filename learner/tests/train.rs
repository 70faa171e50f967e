//! End-to-end tests on the real simulator: the collector's rollouts, train_local's checkpoints and
//! resume, and "it learns" on the shockwave scenario.

use learner::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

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
fn train_local_checkpoints_and_resumes() {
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
    let out = train_local(&cfg, Some(dir.path()), &mut |r| {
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
    let out2 = train_local(&cfg, Some(dir.path()), &mut |r| {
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

/// It learns: PPO trained for a few seconds per seed on the shockwave scenario against no control
/// (action 1.0, drive at V_max) and a uniformly random policy, all evaluated on the same 16 fixed
/// episode seeds; the trained policy is evaluated deterministically.
///
/// On the current shockwave scenario with its default reward weights, no control is already the
/// best open-loop behaviour we could find (a search over speed schedules finds nothing above it:
/// a desired speed above the ambient traffic speed changes nothing, and every slow-down lowers
/// the ego speed and adds speed variation). The default initial policy (mean 0.75) therefore
/// starts *at* that optimum, so this test starts from a poor policy (mean 0.3, ~as bad as random)
/// and requires training to reach no control's return and to beat random by far.
#[test]
fn it_learns_on_the_shockwave_scenario() {
    let sc = sim::Scenario::load("shockwave").unwrap();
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

    let mut trained = Vec::new();
    let mut initial = Vec::new();
    for seed in [1u64, 2, 3] {
        let cfg = TrainConfig {
            seed,
            total_env_steps: 81_920,
            eval_episodes: 0,
            ppo: PpoConfig {
                init_action_mean: 0.3,
                ..PpoConfig::default()
            },
            ..TrainConfig::default()
        };
        let first = PpoLearner::new(cfg.resolved_ppo(), sc.obs_dim(), sc.act_dim(), seed).unwrap();
        let p0 = Policy::from_weights(&first.weights()).unwrap();
        initial.push(mean_return(
            &evaluate(&sc, &mut deterministic_controller(&p0), &eval_seeds).unwrap(),
        ));
        let out = train_local(&cfg, None, &mut |_| {}).unwrap();
        let policy = Policy::from_weights(&out.weights).unwrap();
        trained.push(mean_return(
            &evaluate(&sc, &mut deterministic_controller(&policy), &eval_seeds).unwrap(),
        ));
    }
    let per_episode_nc: Vec<f64> = no_control.iter().map(|e| e.episode_return).collect();
    println!(
        "shockwave, 16 eval episodes: trained {trained:?} (mean {:.4}, sd over seeds {:.4}); initial {initial:?}; \
         no control {nc:.4} (sd over episodes {:.4}); random {random:?} (mean {rnd:.4}, sd over seeds {:.4})",
        trained.iter().sum::<f64>() / 3.0,
        std_dev(&trained),
        std_dev(&per_episode_nc),
        std_dev(&random),
    );
    let spread = std_dev(&trained) + std_dev(&random);
    for (&t, &i) in trained.iter().zip(&initial) {
        assert!(
            t > rnd + 5.0 * spread.max(0.05),
            "trained {t:.4} vs random {rnd:.4} (spread {spread:.4})"
        );
        assert!(t > i + 1.0, "training improved {i:.4} -> {t:.4}");
        // Reaches no control (the optimum here, see above) up to 1% of its return.
        assert!(
            t >= nc - 0.01 * nc.abs(),
            "trained {t:.4} vs no control {nc:.4}"
        );
    }
}
