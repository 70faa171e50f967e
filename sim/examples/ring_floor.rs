//! `cargo run --release -p sim --example ring_floor [n_seeds]`: how much of the speed spread on
//! `ring-stopgo` an AV that holds a gap can remove, as a function of the persistent noise.
//!
//! For each noise amplitude (0 to 2% of V_eq; `[model.noise] amplitude`, the scenario's is 1%)
//! it runs no control (the AV at V_max) and constant commands near the traffic's mean speed on
//! the same held-out seeds (7 000 000 000 + i, as `learner eval`) and prints the episode mean of
//! the standard deviation of speed across vehicles (`speed_std`), its change against no control, and the AV's
//! mean speed. A constant command opens the same kind of gap as the trained policy
//! (docs/arz.md), so its spread is the floor of gap holding at that speed: what the noise leaves
//! inside the platoon behind the AV.

use sim::{Env, Scenario};

fn episode(sc: &Scenario, action: f32, seed: u64) -> (f64, f64) {
    let (std, speed, _) = episode_profile(sc, action, seed);
    (std, speed)
}

/// The episode means and the spread of each quarter of the episode.
fn episode_profile(sc: &Scenario, action: f32, seed: u64) -> (f64, f64, [f64; 4]) {
    let mut env = Env::new(sc);
    env.reset(seed);
    let a = vec![action; env.act_dim()];
    let steps = sc.episode_steps() as usize;
    let mut quarters = [0.0; 4];
    for k in 0..steps {
        let out = env.step(&a).expect("valid action");
        quarters[(4 * k / steps).min(3)] += out.metrics.speed_std / (steps / 4) as f64;
    }
    let s = env.summary();
    (s.speed_std, s.ego_speed, quarters)
}

fn main() {
    let n: u64 = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(16);
    let seeds: Vec<u64> = (0..n).map(|i| 7_000_000_000 + i).collect();
    let base = Scenario::load("ring-stopgo")
        .expect("built-in")
        .to_toml_string();
    assert!(
        base.contains("amplitude = 0.01"),
        "ring-stopgo's noise changed"
    );
    println!("ring-stopgo, {n} held-out seeds: speed std across vehicles (episode mean)");
    println!();
    println!(
        "| noise amplitude | no control | AV speed | best constant | std | change | AV speed |"
    );
    println!("|---|---|---|---|---|---|---|");
    for amp in [0.0, 0.0025, 0.005, 0.01, 0.02] {
        let text = base.replace("amplitude = 0.01", &format!("amplitude = {amp:?}"));
        let sc = Scenario::from_toml_str(&text, "ring-stopgo, other noise").expect("valid");
        let run = |a: f32| {
            let r: Vec<(f64, f64)> = seeds.iter().map(|&s| episode(&sc, a, s)).collect();
            let k = r.len() as f64;
            (
                r.iter().map(|x| x.0).sum::<f64>() / k,
                r.iter().map(|x| x.1).sum::<f64>() / k,
            )
        };
        let (nc_std, nc_speed) = run(1.0);
        let mut best = (f32::NAN, f64::INFINITY, 0.0);
        for c in [0.54f32, 0.55, 0.56, 0.57, 0.58, 0.59] {
            let (std, speed) = run(c);
            // Within 5% of no control's AV speed (the bound), the lowest spread.
            if speed >= 0.95 * nc_speed && std < best.1 {
                best = (c, std, speed);
            }
        }
        println!(
            "| {amp} | {nc_std:.4} | {nc_speed:.4} | {} | {:.4} | {:+.1}% | {:.4} |",
            best.0,
            best.1,
            100.0 * (best.1 / nc_std - 1.0),
            best.2
        );
    }
    println!();
    println!(
        "The spread by quarter of the episode (time units 0-5, 5-10, 10-15, 15-20 of control):"
    );
    println!();
    println!("| noise amplitude | command | 1st quarter | 2nd | 3rd | 4th |");
    println!("|---|---|---|---|---|---|");
    for amp in [0.0, 0.01] {
        let text = base.replace("amplitude = 0.01", &format!("amplitude = {amp:?}"));
        let sc = Scenario::from_toml_str(&text, "ring-stopgo, other noise").expect("valid");
        for c in [1.0f32, 0.57, 0.55] {
            let mut q = [0.0; 4];
            for &s in &seeds {
                let (_, _, qs) = episode_profile(&sc, c, s);
                for i in 0..4 {
                    q[i] += qs[i] / seeds.len() as f64;
                }
            }
            let label = if c == 1.0 {
                "no control".to_string()
            } else {
                c.to_string()
            };
            println!(
                "| {amp} | {label} | {:.4} | {:.4} | {:.4} | {:.4} |",
                q[0], q[1], q[2], q[3]
            );
        }
    }
}
