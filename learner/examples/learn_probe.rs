//! Trains PPO on a scenario with given reward weights for a few seeds and prints the trained
//! (deterministic) return against no control and a random policy on 16 held-out seeds.
//! The learning test in `learner/tests/train.rs` was sized with it.
//!
//! `cargo run --release -p learner --example learn_probe -- [scenario] [w1,w2,w3] [env_steps] [n_seeds] [init_mean] [first_seed]`
use learner::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::time::Instant;

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let name = args.first().map(String::as_str).unwrap_or("shockwave");
    let w: Vec<f64> = args
        .get(1)
        .map(|s| s.split(',').map(|x| x.parse().expect("weight")).collect())
        .unwrap_or(vec![1.0, 0.0, 0.0]);
    let steps: u64 = args.get(2).map(|s| s.parse().unwrap()).unwrap_or(81_920);
    let n_seeds: u64 = args.get(3).map(|s| s.parse().unwrap()).unwrap_or(3);
    let init_mean: f32 = args.get(4).map(|s| s.parse().unwrap()).unwrap_or(0.75);
    let first_seed: u64 = args.get(5).map(|s| s.parse().unwrap()).unwrap_or(1);
    let sc = sim::Scenario::load(name)
        .unwrap()
        .with_reward_weights([w[0], w[1], w[2]]);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("scenario.toml");
    std::fs::write(&path, sc.to_toml_string()).unwrap();
    let eval_seeds: Vec<u64> = (0..16).map(|i| 5_000 + i).collect();
    let nc_eps = evaluate(&sc, &mut |_, a: &mut [f32]| a.fill(1.0), &eval_seeds).unwrap();
    let nc = mean_return(&nc_eps);
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let rnd = mean_return(
        &evaluate(
            &sc,
            &mut |_, a: &mut [f32]| a.iter_mut().for_each(|x| *x = rng.random()),
            &eval_seeds,
        )
        .unwrap(),
    );
    println!("{name} w={w:?}: no control {nc:.4}, random {rnd:.4}");
    for seed in first_seed..first_seed + n_seeds {
        let t0 = Instant::now();
        // PPO="gamma = 0.999" (TOML) overrides PpoConfig fields; TRAIN="n_envs = 32" TrainConfig's.
        let mut ppo: PpoConfig = toml::from_str(&std::env::var("PPO").unwrap_or_default())
            .expect("PPO is a PpoConfig TOML fragment");
        if std::env::var("PPO")
            .map(|s| !s.contains("init_action_mean"))
            .unwrap_or(true)
        {
            ppo.init_action_mean = init_mean;
        }
        let mut cfg: TrainConfig = toml::from_str(&std::env::var("TRAIN").unwrap_or_default())
            .expect("TRAIN is a TrainConfig TOML fragment");
        cfg.scenario = path.display().to_string();
        cfg.seed = seed;
        cfg.total_env_steps = steps;
        cfg.eval_episodes = 0;
        cfg.ppo = ppo;
        let scenario = sim::Scenario::load(&cfg.scenario).unwrap();
        let out = train_local_with(
            &cfg,
            scenario,
            None,
            Limits::default(),
            &mut |_: &UpdateReport| {},
        )
        .unwrap();
        let policy = Policy::from_weights(&out.weights).unwrap();
        let ep = evaluate(&sc, &mut deterministic_controller(&policy), &eval_seeds).unwrap();
        let t = mean_return(&ep);
        let d: Vec<f64> = ep
            .iter()
            .zip(&nc_eps)
            .map(|(a, b)| a.episode_return - b.episode_return)
            .collect();
        let m = d.iter().sum::<f64>() / d.len() as f64;
        let sd = (d.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (d.len() as f64 - 1.0)).sqrt();
        let mf = ep.iter().map(|e| e.min_flux).sum::<f64>() / ep.len() as f64;
        let mf0 = nc_eps.iter().map(|e| e.min_flux).sum::<f64>() / ep.len() as f64;
        println!(
            "seed {seed}: trained {t:.4} (vs no control {m:+.4}, paired sd {sd:.4}, {} of {} better; min flux {mf:.4} vs {mf0:.4}), {:.1} s",
            d.iter().filter(|x| **x > 0.0).count(),
            d.len(),
            t0.elapsed().as_secs_f64()
        );
    }
}
