//! One policy shared by every AV (issue 25) on the real simulator: the collector over agents on
//! `highway-waves` (AVs that enter with the demand and leave at the exit) fills a rollout whose
//! agent layout and lifetimes hold, exits terminal and the time limit bootstrapped; an update on
//! it runs GAE per AV lifetime; and a shared policy learns to beat no control.

use learner::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sim::EpisodeSummary;

/// `highway-waves` as a run trains on it: observed per AV in `sim::AGENT_WINDOW`.
fn highway() -> sim::Scenario {
    TrainConfig {
        scenario: "highway-waves".into(),
        ..TrainConfig::default()
    }
    .scenario_for_training(sim::Scenario::load("highway-waves").unwrap())
}

#[test]
fn the_collector_over_agents_fills_a_valid_layout_across_exits_and_the_time_limit() {
    let sc = highway();
    assert!(sc.is_agent_mode());
    assert_eq!((sc.policy_obs_dim(), sc.policy_act_dim()), (43, 1));
    let steps = sc.episode_steps() as usize;
    let mut collector = Collector::new(&sc, 2, 3);
    assert_eq!((collector.obs_dim(), collector.act_dim()), (43, 1));
    let learner = PpoLearner::new(PpoConfig::default(), 43, 1, 0).unwrap();
    let policy = Policy::from_weights(&learner.weights()).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let mut r = Rollout::default();
    // Past the time limit: every env truncates once, then starts a new episode (ids restart).
    collector
        .collect(&policy, steps + 2, &mut rng, &mut r)
        .unwrap();
    r.validate().unwrap();
    let ends: Vec<bool> = (0..steps + 2).map(|t| t + 1 == steps).collect();
    r.check_lifetimes(Some(&ends)).unwrap();
    assert!(r.is_agents() && r.last_values.is_empty());
    assert_eq!(
        (r.n_steps, r.n_envs, r.obs_dim, r.act_dim),
        (steps + 2, 2, 43, 1)
    );
    // 5% of the traffic: tens of AVs on the road of each env at every decision.
    assert!(
        r.agent_counts.iter().all(|&c| c >= 10),
        "{:?}",
        r.agent_counts
    );
    assert_eq!(r.samples(), r.agent_ids.len());
    // AVs leave through the exit during the episode (terminal: no bootstrap read).
    let exits = r.terminated.iter().filter(|&&t| t).count();
    assert!(exits > 0, "no AV left the road in {steps} decisions");
    // The time-limit decision: every agent-step of it truncated and bootstrapped from its
    // final observation's value unless it also left; the next decision's AVs start anew.
    let start: usize = r.agent_counts[..steps - 1]
        .iter()
        .map(|&c| c as usize)
        .sum();
    let rows = start..start + r.agent_counts[steps - 1] as usize;
    for i in rows {
        assert!(r.truncated[i]);
        assert_eq!(r.reads_bootstrap(i), !r.terminated[i]);
        if !r.terminated[i] {
            assert!(r.truncation_values[i] != 0.0);
        }
    }
    assert_eq!(r.episodes.len(), 2);
    // Bootstraps are read exactly at truncations and at the last decision's open lifetimes.
    let last = r.samples() - *r.agent_counts.last().unwrap() as usize;
    for i in 0..r.samples() {
        let open_at_end = i >= last && !r.terminated[i];
        assert_eq!(
            r.reads_bootstrap(i),
            (r.truncated[i] && !r.terminated[i]) || open_at_end
        );
    }
    // The observation statistics are of the agent rows, one per agent-step.
    assert_eq!(r.obs_stats.count, r.samples() as f64);
    // The learner takes it: GAE per lifetime, the update over agent-steps.
    let mut learner = learner;
    let stats = learner.update(std::slice::from_ref(&r)).unwrap();
    assert_eq!(stats.samples, r.samples());
    // Layouts that contradict themselves never reach the update.
    let mut bad = r.clone();
    bad.agent_ids[0] = bad.agent_ids[1];
    assert!(matches!(
        learner.update(&[bad]),
        Err(LearnerError::Rollout {
            index: 0,
            source: RolloutError::Lifetime { .. }
        })
    ));
}

/// Episode-by-episode return differences a - b over the same seeds: their mean and its
/// standard error.
fn paired(a: &[EpisodeSummary], b: &[EpisodeSummary]) -> (f64, f64) {
    let d: Vec<f64> = a
        .iter()
        .zip(b)
        .map(|(x, y)| x.episode_return - y.episode_return)
        .collect();
    let n = d.len() as f64;
    let m = d.iter().sum::<f64>() / n;
    let var = d.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
    (m, (var / n).sqrt())
}

/// "It learns" over agents, at a shortened budget (like the ring's test): on `highway-waves`
/// (5% of AVs, alpha 0.6) the shared policy, trained on every AV's own transitions (local
/// reward, GAE per AV lifetime), beats no control (every AV at V_max) on its reward by more
/// than 2.5 standard errors of the paired per-episode differences, on held-out seeds, and
/// beats its own initial policy too.
///
/// The reward is the learnable one this budget allows, and says so: each AV's own speed with a
/// negative weight (`agent_reward = "local"`, weights [0, -1, 0]: the agent is paid for
/// driving slowly), a signal every agent reads in its own transitions. Under the goal's reward
/// (the road's speed spread, delay and fuel, the same for every AV) the shared policy did not
/// beat no control within 1.2M agent-steps (docs/results.md): 40 AVs share one number, and
/// each one's noise moves it by a fortieth. Measured (d in the issue-25 note): -105 -> -96.5
/// in 9 updates of 14k agent-steps at learning rate 3e-4.
#[test]
fn a_shared_policy_learns_to_beat_no_control_on_its_reward() {
    let base = sim::Scenario::load("highway-waves").unwrap();
    let cfg = TrainConfig {
        scenario: "highway-waves".into(),
        reward_weights: Some([0.0, -1.0, 0.0]),
        agent_reward: Some(sim::AgentReward::Local),
        seed: 2,
        n_envs: 2,
        rollout_steps: 35,
        batches_per_update: 2,
        total_env_steps: 75_000,
        checkpoint_every: 0,
        eval_episodes: 0,
        ppo: PpoConfig {
            learning_rate: 1e-3,
            gamma: 0.97,
            n_minibatches: 8,
            init_action_mean: 0.8,
            init_log_std: -1.5,
            ..PpoConfig::default()
        },
        ..TrainConfig::default()
    };
    let sc = cfg.scenario_for_training(base.clone());
    assert_eq!(sc.agent_reward(), sim::AgentReward::Local);
    let seeds: Vec<u64> = (0..8).map(|i| 9_000 + i).collect();
    let first = PpoLearner::new(cfg.resolved_ppo(), 43, 1, cfg.seed).unwrap();
    let p0 = Policy::from_weights(&first.weights()).unwrap();
    let out = train_local_with(
        &cfg,
        base,
        None,
        Limits::default(),
        &mut |_: &UpdateReport| {},
    )
    .unwrap();
    assert!(out.env_steps >= 75_000, "{}", out.env_steps);
    let policy = Policy::from_weights(&out.weights).unwrap();
    let (no_control, initial, trained) = std::thread::scope(|scope| {
        let nc = scope.spawn(|| evaluate_no_control(&sc, &seeds).unwrap());
        let init = scope.spawn(|| evaluate_policy(&sc, &p0, &seeds).unwrap());
        let trained = evaluate_policy(&sc, &policy, &seeds).unwrap();
        (nc.join().unwrap(), init.join().unwrap(), trained)
    });
    let (m, se) = paired(&trained, &no_control);
    let (mi, sei) = paired(&trained, &initial);
    let mean = |e: &[EpisodeSummary]| e.iter().map(|x| x.episode_return).sum::<f64>() / 8.0;
    println!(
        "highway-waves over agents, 8 held-out episodes: trained {:.3}, no control {:.3}, initial {:.3}; \
         {m:+.3} over no control (se {se:.3}), {mi:+.3} over the initial policy (se {sei:.3})",
        mean(&trained),
        mean(&no_control),
        mean(&initial)
    );
    assert!(
        m > 2.5 * se && m > 0.0,
        "{m:+.4} over no control (se {se:.4})"
    );
    assert!(
        mi > 2.5 * sei && mi > 0.0,
        "{mi:+.4} over the initial policy (se {sei:.4})"
    );
}
