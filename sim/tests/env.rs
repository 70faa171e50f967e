//! The RL environment: determinism, action handling, observation range, VecEnv auto-reset and
//! truncation semantics, run_episode.

use sim::{ActionError, Env, Scenario, VecEnv, run_episode};

fn shockwave() -> Scenario {
    Scenario::load("shockwave").unwrap()
}

#[test]
fn same_seed_bit_identical_trajectories() {
    for name in Scenario::builtin_names() {
        let sc = Scenario::load(name).unwrap();
        let run = |seed: u64| {
            let mut env = Env::new(&sc);
            env.reset(seed);
            let mut trace: Vec<u64> = Vec::new();
            for k in 0..sc.episode_steps() {
                let a = vec![((k * 7 % 11) as f32) / 10.0; sc.act_dim()];
                let out = env.step(&a).unwrap();
                trace.push(out.reward.to_bits());
                let rm = sc.rho_max();
                assert!(
                    env.density()
                        .iter()
                        .all(|&r| r >= -1e-12 * rm && r <= rm * (1.0 + 1e-12))
                );
                trace.extend(env.density().iter().map(|r| r.to_bits()));
                trace.extend(env.av_positions().iter().map(|r| r.to_bits()));
            }
            trace
        };
        assert_eq!(run(42), run(42), "{name}: same seed, different trajectory");
        if *name != "peak-hour" || sc.n_avs() > 0 {
            assert_ne!(run(42), run(43), "{name}: the seed should matter");
        }
    }
}

#[test]
fn vec_env_same_seed_bit_identical() {
    let sc = shockwave();
    let go = || {
        let mut v = VecEnv::new(&sc, 4, 7);
        let mut out = Vec::new();
        let mut a = vec![0.0f32; 4];
        for k in 0..100 {
            for (e, x) in a.iter_mut().enumerate() {
                *x = ((k + e) % 5) as f32 / 4.0;
            }
            v.step(&a).unwrap();
            out.extend(v.obs().iter().map(|x| x.to_bits()));
            out.extend(v.rewards().iter().map(|x| x.to_bits()));
        }
        out
    };
    assert_eq!(go(), go());
}

#[test]
fn env_and_vec_env_agree() {
    // Env reset with the VecEnv's episode seed gives the VecEnv's trajectory.
    let sc = shockwave();
    let mut v = VecEnv::new(&sc, 2, 11);
    let mut env = Env::new(&sc);
    let o = env.reset(sim::episode_seed(11, 1, 0)).to_vec();
    assert_eq!(&v.obs()[sc.obs_dim()..], &o[..]);
    for _ in 0..5 {
        v.step(&[0.3, 0.6]).unwrap();
        let out = env.step(&[0.6]).unwrap();
        assert_eq!(&v.obs()[sc.obs_dim()..], &out.obs[..]);
        assert_eq!(v.rewards()[1], out.reward as f32);
    }
}

#[test]
fn observation_layout_and_range() {
    let sc = shockwave();
    assert_eq!(sc.obs_dim(), 52);
    let mut env = Env::new(&sc);
    let o = env.reset(5).to_vec();
    assert_eq!(o.len(), 52);
    // Sensor bins are means of rho / rho_max over 4 cells each.
    let d = env.density();
    assert!((o[0] as f64 - (d[0] + d[1] + d[2] + d[3]) / 4.0).abs() < 1e-6);
    // AV position / L and speed / V_max.
    assert!((o[50] as f64 - env.av_positions()[0]).abs() < 1e-6);
    for k in 0..sc.episode_steps() {
        let out = env.step(&[(k % 3) as f32 * 0.5]).unwrap();
        assert!(
            out.obs.iter().all(|x| (0.0..=1.0).contains(x)),
            "{:?}",
            out.obs
        );
        assert!(!out.terminated);
        assert_eq!(out.truncated, k + 1 == sc.episode_steps());
        // The scenario's deviation term is the default, the std of speed across vehicles.
        let w = sc.reward_weights();
        assert_eq!(sc.reward().deviation, sim::Deviation::Std);
        let m = out.metrics;
        assert!(
            (out.reward - (w[0] * m.min_flux + w[1] * m.ego_speed - w[2] * m.speed_std)).abs()
                < 1e-12
        );
    }
    assert_eq!(env.step(&[0.5]).unwrap_err(), ActionError::EpisodeOver);
}

#[test]
fn actions_nan_rejected_and_out_of_range_clamped() {
    let sc = shockwave();
    let mut v = VecEnv::new(&sc, 3, 0);
    let before = v.obs().to_vec();
    let e = v.step(&[0.5, f32::NAN, 0.5]).unwrap_err();
    assert!(
        matches!(e, ActionError::NotFinite { env: 1, av: 0, value } if value.is_nan()),
        "{e}"
    );
    assert!(matches!(
        v.step(&[0.5, 0.5, f32::INFINITY]),
        Err(ActionError::NotFinite { env: 2, av: 0, .. })
    ));
    assert!(matches!(
        v.step(&[0.5]),
        Err(ActionError::WrongLength {
            expected: 3,
            got: 1
        })
    ));
    assert_eq!(
        v.obs(),
        &before[..],
        "a rejected action must not move anything"
    );
    // Clamping: -3 acts like 0 and 7 like 1.
    let mut a = VecEnv::new(&sc, 2, 9);
    let mut b = VecEnv::new(&sc, 2, 9);
    for _ in 0..10 {
        a.step(&[-3.0, 7.0]).unwrap();
        b.step(&[0.0, 1.0]).unwrap();
    }
    assert_eq!(a.obs(), b.obs());
}

#[test]
fn vec_env_auto_reset_and_truncation() {
    let sc = shockwave();
    let n = 3;
    let mut v = VecEnv::new(&sc, n, 1);
    let steps = sc.episode_steps();
    let od = sc.obs_dim();
    let a = vec![0.7f32; n];
    for k in 1..=(2 * steps) {
        v.step(&a).unwrap();
        assert!(v.terminated().iter().all(|&t| !t), "no terminal states");
        let last = k % steps == 0;
        assert!(
            v.truncated().iter().all(|&t| t == last),
            "step {k}: {:?}",
            v.truncated()
        );
        if last {
            assert_eq!(v.finished().len(), n);
            for (i, (e, s)) in v.finished().iter().enumerate() {
                assert_eq!(*e, i);
                assert_eq!(s.length, steps);
                assert!(s.avg_speed > 0.0 && s.avg_flux > 0.0);
                // After auto-reset obs is the new episode's first observation, final_obs the old last.
                assert_ne!(
                    &v.obs()[e * od..(e + 1) * od],
                    &v.final_obs()[e * od..(e + 1) * od]
                );
                assert_eq!(v.episode_steps_taken(*e), 0);
            }
            // The new episode starts from the next seed of each env.
            let mut env = Env::new(&sc);
            let first = env
                .reset(sim::episode_seed(1, 2, k as u64 / steps as u64))
                .to_vec();
            assert_eq!(&v.obs()[2 * od..3 * od], &first[..]);
        } else {
            assert!(v.finished().is_empty());
        }
    }
}

#[test]
fn final_obs_is_the_last_observation() {
    let sc = shockwave();
    let mut v = VecEnv::new(&sc, 1, 3);
    let mut env = Env::new(&sc);
    env.reset(sim::episode_seed(3, 0, 0));
    let mut last = Vec::new();
    for _ in 0..sc.episode_steps() {
        v.step(&[0.4]).unwrap();
        last = env.step(&[0.4]).unwrap().obs;
    }
    assert!(v.truncated()[0]);
    assert_eq!(v.final_obs(), &last[..]);
    assert_eq!(v.finished()[0].1, env.summary());
}

#[test]
fn run_episode_records_saved_times() {
    let sc = shockwave();
    let mut calls = 0;
    let rec = run_episode(&sc, 0, &mut |obs, act| {
        calls += 1;
        assert_eq!(obs.len(), 52);
        assert_eq!(
            act,
            &[1.0],
            "actions are pre-filled with the scenario speeds"
        );
        act[0] = 0.5;
    })
    .unwrap();
    assert_eq!(calls, sc.episode_steps());
    assert_eq!(rec.times.len(), sc.episode_steps() as usize + 1);
    assert_eq!(rec.times[0], 0.0);
    assert!((rec.times.last().unwrap() - sc.horizon()).abs() < 1e-9);
    assert_eq!(rec.density.len(), rec.times.len());
    assert_eq!(rec.density[0].len(), 200);
    assert_eq!(rec.cell_centers.len(), 200);
    assert_eq!(rec.avs.len(), rec.times.len());
    assert_eq!(rec.summary.length, sc.episode_steps());
    // The AV moves forward at most at the desired speed 0.5.
    for w in rec.avs.windows(2) {
        assert!(w[1].position >= w[0].position);
        assert!(w[1].speed <= 0.5 + 1e-12);
    }
    let bad = run_episode(&sc, 0, &mut |_, act| act[0] = f32::NAN);
    assert!(matches!(bad, Err(ActionError::NotFinite { .. })));
    // No AV: no samples, ego speed is the average speed.
    let rec = run_episode(&sc.without_avs(), 0, &mut |_, _| {}).unwrap();
    assert!(rec.avs.is_empty());
    assert_eq!(rec.summary.ego_speed, rec.summary.avg_speed);
}

#[test]
fn av_at_v_max_does_not_change_traffic() {
    // An AV commanded at V_max drives at the speed of the traffic just ahead of it: a vehicle
    // of the flow, through which the exact solution passes nothing. The scheme cuts its cell at
    // the AV and reads each side as uniform with its neighbour (sim::avcell), which smooths the
    // state next to the AV a little: measured L1 at most 1.5e-4 and one cell off by 1.4e-2
    // while the AV crosses the shock (a jump of 0.54), 3e-5 and 2e-3 otherwise.
    let sc = shockwave();
    let a = run_episode(&sc, 4, &mut |_, _| {}).unwrap();
    let b = run_episode(&sc.without_avs(), 4, &mut |_, _| {}).unwrap();
    let dx = 1.0 / sc.cells() as f64;
    for (k, (ra, rb)) in a.density.iter().zip(&b.density).enumerate() {
        let l1: f64 = ra.iter().zip(rb).map(|(x, y)| (x - y).abs()).sum::<f64>() * dx;
        let max = ra
            .iter()
            .zip(rb)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max);
        assert!(l1 < 5e-4 && max < 5e-2, "save {k}: L1 {l1:e}, max {max:e}");
    }
}

#[test]
fn slowing_the_av_changes_traffic() {
    let sc = shockwave();
    let a = run_episode(&sc, 4, &mut |_, act| act[0] = 0.2).unwrap();
    let b = run_episode(&sc.without_avs(), 4, &mut |_, _| {}).unwrap();
    assert_ne!(a.density, b.density);
    assert!(a.summary.ego_speed <= 0.2 + 1e-12);
}

#[test]
fn vec_env_reset_after_new_keeps_episode_zero() {
    let sc = shockwave();
    let mut v = VecEnv::new(&sc, 2, 5);
    let first = v.obs().to_vec();
    assert_eq!(v.reset(), &first[..]);
    v.step(&[0.5, 0.5]).unwrap();
    let mut env = Env::new(&sc);
    let next = env.reset(sim::episode_seed(5, 0, 1)).to_vec();
    v.reset();
    assert_eq!(&v.obs()[..sc.obs_dim()], &next[..]);
    assert_eq!(v.episode_steps_taken(0), 0);
}

#[test]
fn avs_never_overtake_on_an_open_road() {
    // The rear AV wants V_max, the front one crawls: the rear one queues behind it.
    let text = r#"
name = "two-avs"
[road]
length = 1.0
cells = 100
[initial]
segments = [ { from = 0.0, to = 1.0, rho = 0.2 } ]
[[av]]
position = 0.1
alpha = 0.6
speed = 1.0
[[av]]
position = 0.15
alpha = 0.6
speed = 0.1
[time]
horizon = 1.0
cfl = 0.9
"#;
    let sc = Scenario::from_toml_str(text, "two-avs").unwrap();
    let rec = run_episode(&sc, 0, &mut |_, _| {}).unwrap();
    let mut caught_up = false;
    for pair in rec.avs.chunks(2) {
        assert!(pair[0].position <= pair[1].position + 1e-12, "{pair:?}");
        caught_up |= pair[1].position - pair[0].position < 0.01;
    }
    assert!(caught_up, "the rear AV should reach the front one");
}

#[test]
fn vec_env_reset_with_seed_equals_a_new_vec_env_in_place() {
    let sc = shockwave();
    let mut v = VecEnv::new(&sc, 3, 5);
    let ptr = v.obs().as_ptr();
    for _ in 0..7 {
        v.step(&[0.4; 3]).unwrap();
    }
    v.reset_with_seed(21);
    let mut fresh = VecEnv::new(&sc, 3, 21);
    assert_eq!(v.obs(), fresh.obs());
    assert_eq!(v.obs().as_ptr(), ptr, "no buffer was reallocated");
    for _ in 0..45 {
        v.step(&[0.6; 3]).unwrap();
        fresh.step(&[0.6; 3]).unwrap();
        assert_eq!(v.obs(), fresh.obs());
        assert_eq!(v.rewards(), fresh.rewards());
        assert_eq!(v.truncated(), fresh.truncated());
    }
}

#[test]
fn rewards_stay_within_the_scenarios_reward_range() {
    // Every built-in scenario, under weights that reward and punish each term, with actions
    // that stop, crawl and race: the learner refuses rewards outside this range.
    for name in Scenario::builtin_names() {
        for w in [[1.0, 0.0, 0.0], [0.2, 0.3, 0.5], [-1.0, -2.0, -0.5]] {
            let sc = Scenario::load(name).unwrap().with_reward_weights(w);
            let (lo, hi) = sc.reward_range();
            assert!(lo <= hi, "{name} {w:?}: [{lo}, {hi}]");
            let mut env = Env::new(&sc);
            env.reset(3);
            for k in 0..sc.episode_steps().min(150) {
                let a = vec![[0.0, 0.2, 1.0][k as usize % 3]; sc.act_dim()];
                let r = env.step(&a).unwrap().reward;
                assert!(
                    (lo..=hi).contains(&r),
                    "{name} {w:?}: reward {r} outside [{lo}, {hi}]"
                );
                assert!(
                    env.obs()
                        .iter()
                        .all(|x| (sim::OBS_RANGE.0..=sim::OBS_RANGE.1).contains(x)),
                    "{name}: observation outside OBS_RANGE"
                );
            }
        }
    }
    // The delay and fuel terms are bounded too (the entrance queue and the acceleration).
    for name in Scenario::builtin_names() {
        let base = Scenario::load(name).unwrap();
        let spec = sim::RewardSpec {
            delay: 2.0,
            fuel: 0.5,
            ..base.reward()
        };
        let sc = base.with_reward(&spec);
        let (lo, hi) = sc.reward_range();
        let mut env = Env::new(&sc);
        env.reset(4);
        for k in 0..sc.episode_steps().min(150) {
            let a = vec![[0.0, 0.2, 1.0][k as usize % 3]; sc.act_dim()];
            let r = env.step(&a).unwrap().reward;
            assert!(
                (lo..=hi).contains(&r),
                "{name} {spec}: reward {r} outside [{lo}, {hi}]"
            );
        }
    }
    // The range itself: w1 Phi + w2 V - w3 TV with Phi, V in [0, 1], TV in [0, cells].
    assert_eq!(
        sim::StepMetrics::reward_range(&[1.0, 0.0, 0.0], 10),
        (0.0, 1.0)
    );
    assert_eq!(
        sim::StepMetrics::reward_range(&[0.5, 2.0, 0.1], 10),
        (-1.0, 2.5)
    );
}
