//! Scratch probe: scenario facts, baselines, and a short local training (not a test).
use learner::*;
use rand::{Rng, SeedableRng};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let cells: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(200);
    let steps: u64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(50_000);
    let text = sim::Scenario::builtin_text("shockwave").unwrap().replace("cells = 200", &format!("cells = {cells}"));
    let path = std::env::temp_dir().join(format!("shock{cells}.toml"));
    std::fs::write(&path, &text).unwrap();
    let sc = sim::Scenario::load(path.to_str().unwrap()).unwrap();
    println!("obs_dim {} act_dim {} episode_steps {} substeps {} cells {}", sc.obs_dim(), sc.act_dim(), sc.episode_steps(), sc.substeps(), sc.cells());
    let seeds: Vec<u64> = (0..8).map(|i| 1_000_000 + i).collect();
    let t = std::time::Instant::now();
    let nc = evaluate(&sc, &mut |_, a: &mut [f32]| a.fill(1.0), &seeds).unwrap();
    println!("eval 8 eps {:?}", t.elapsed());
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let rnd = evaluate(&sc, &mut |_, a: &mut [f32]| a.iter_mut().for_each(|x| *x = rng.random()), &seeds).unwrap();
    for (name, v) in [("no control", &nc), ("random", &rnd)] {
        let r: Vec<f64> = v.iter().map(|e| e.episode_return).collect();
        println!("{name}: mean {:.4} {:?}", mean_return(v), r);
    }
    for c in [0.0f32, 0.2, 0.4, 0.5, 0.6, 0.8] {
        let v = evaluate(&sc, &mut |_, a: &mut [f32]| a.fill(c), &seeds).unwrap();
        println!("const {c}: mean {:.4}", mean_return(&v));
    }
    let mut cfg = TrainConfig { scenario: path.to_str().unwrap().to_string(), total_env_steps: steps, eval_episodes: 8, ..TrainConfig::default() };
    if let Some(n) = args.get(3).and_then(|s| s.parse().ok()) { cfg.n_envs = n; }
    if let Some(n) = args.get(4).and_then(|s| s.parse().ok()) { cfg.rollout_steps = n; }
    if let Some(x) = args.get(5).and_then(|s| s.parse().ok()) { cfg.ppo.learning_rate = x; }
    let t = std::time::Instant::now();
    let out = train_local(&cfg, None, &mut |r| {
        if r.version % 5 == 0 {
            println!("v{} steps {} ret {:?} pl {:.4} vl {:.4} ent {:.3} kl {:.4} cf {:.3} ev {:.3} gn {:.3} lr {:.2e} std {:.3} sps {:.0}", r.version, r.env_steps, r.mean_episode_return.map(|x| (x * 1000.0).round() / 1000.0), r.stats.policy_loss, r.stats.value_loss, r.stats.entropy, r.stats.approx_kl, r.stats.clip_frac, r.stats.explained_variance, r.stats.grad_norm, r.stats.learning_rate, r.stats.action_std, r.env_steps_per_s);
        }
    })
    .unwrap();
    println!("trained in {:?}: eval mean {:.4} {:?}", t.elapsed(), mean_return(&out.final_eval), out.final_eval.iter().map(|e| e.episode_return).collect::<Vec<_>>());
}
