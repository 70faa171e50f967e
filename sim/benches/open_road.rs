//! `cargo bench -p sim --bench open_road`: the cost of AVs that arrive with the traffic, printed
//! as figures (issue 24, "Speed").
//!
//! `VecEnv` on `highway-waves` (ARZ, open road of length 20, 2 000 cells, 1% noise, decisions
//! of 0.5) with `[inflow] av_share` 0, 2%, 5% and 10% (the built-in's share replaced with
//! `Scenario::with_av_share`), one core, timed round by round in turn so that a disturbance of
//! a shared machine reaches every variant alike. Per variant: env-steps/s, AV-steps/s (decisions
//! times the AVs on the road: what a per-AV policy would be asked for), the PDE cell updates/s
//! (warm-ups included) and the cost per cell update against the variant without AVs: the AV
//! bookkeeping (arrivals, cut cells, exits, labels) is the difference. Beside it `ring-stopgo`
//! (200 cells, one AV), whose cost per cell update is the reference of docs/benchmarks.md, and
//! the 0% road with ring-stopgo's 4 noise modes (the built-in has 64), and
//! `highway-waves-agents` stepped as agents (`VecEnv::step_agents`: every AV observes its own
//! window and takes its own action), whose AV-steps/s are agent-steps/s.
//!
//! One call is a whole episode of every env (with its auto-reset and warm-up), so a best round
//! cannot leave the warm-ups out. A bench binary (harness = false): it measures and prints, it
//! never passes or fails on a wall-clock number. Figures are recorded in docs/benchmarks.md.

use std::hint::black_box;
use std::time::{Duration, Instant};

use sim::{Scenario, VecEnv};

/// Runs each of `fs` for `budget` split in `rounds`, one round of each in turn, and returns the
/// best round of each as seconds per call.
fn time_interleaved(budget: Duration, rounds: u32, fs: &mut [Box<dyn FnMut() + '_>]) -> Vec<f64> {
    for f in fs.iter_mut() {
        f();
    }
    let round = budget / rounds;
    let mut best = vec![f64::INFINITY; fs.len()];
    for _ in 0..rounds {
        for (f, best) in fs.iter_mut().zip(&mut best) {
            let start = Instant::now();
            let mut calls = 0u64;
            while start.elapsed() < round || calls == 0 {
                f();
                calls += 1;
            }
            *best = best.min(start.elapsed().as_secs_f64() / calls as f64);
        }
    }
    best
}

/// One variant: its scenario, its VecEnv, and the AV-steps of its last timed call.
struct Variant {
    label: String,
    scenario: Scenario,
    env: VecEnv,
    av_steps: u64,
    /// Step every AV as an agent (`step_agents`, the per-AV observation) instead of `step`.
    agents: bool,
}

fn variant(label: &str, scenario: Scenario, n_envs: usize) -> Variant {
    let env = VecEnv::new(&scenario, n_envs, 7);
    let agents = scenario.agent_obs_dim() > 0;
    Variant {
        label: label.to_string(),
        scenario,
        env,
        av_steps: 0,
        agents,
    }
}

/// One whole episode of every env of `v`, counting the AV-steps (decisions x AVs present).
fn episode(v: &mut Variant) {
    let steps = v.scenario.episode_steps();
    let actions = vec![0.9f32; v.env.n_envs() * v.scenario.act_dim()];
    let mut av_steps = 0u64;
    let per_agent = vec![0.9f32; v.env.agent_capacity()];
    for _ in 0..steps {
        if v.agents {
            let n = v.env.agents().len();
            av_steps += n as u64;
            black_box(v.env.step_agents(&per_agent[..n]).expect("valid actions"));
            continue;
        }
        for e in 0..v.env.n_envs() {
            av_steps += v.env.av_ids(e).len() as u64;
        }
        v.env.step(&actions).expect("valid actions");
    }
    black_box(v.env.rewards());
    v.av_steps = av_steps;
}

fn main() {
    let budget = Duration::from_secs_f64(
        std::env::var("OPEN_ROAD_BENCH_SECONDS")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(60.0),
    );
    let hw = Scenario::load("highway-waves").expect("built-in");
    let n_envs = 2;
    let mut variants: Vec<Variant> = [0.0, 0.02, 0.05, 0.10]
        .iter()
        .map(|&p| {
            variant(
                &format!("highway-waves, {:.0}% AVs", 100.0 * p),
                hw.with_av_share(p),
                n_envs,
            )
        })
        .collect();
    // The same road with ring-stopgo's 4 noise modes instead of 64: how much of the cost per
    // cell update against the ring is the noise.
    let few_modes = Scenario::from_toml_str(
        &hw.with_av_share(0.0)
            .to_toml_string()
            .replace("modes = 64", "modes = 4"),
        "highway-waves, 4 noise modes",
    )
    .expect("a valid variant");
    variants.push(variant(
        "highway-waves, 0% AVs, 4 noise modes",
        few_modes,
        n_envs,
    ));
    variants.push(variant(
        "highway-waves-agents (5%, every AV an agent: step_agents)",
        Scenario::load("highway-waves-agents").expect("built-in"),
        n_envs,
    ));
    let ring = Scenario::load("ring-stopgo").expect("built-in");
    variants.push(variant("ring-stopgo, 1 AV", ring, 16));
    let secs = {
        let mut fs: Vec<Box<dyn FnMut() + '_>> = variants
            .iter_mut()
            .map(|v| Box::new(move || episode(v)) as Box<dyn FnMut() + '_>)
            .collect();
        time_interleaved(budget, 4, &mut fs)
    };
    println!(
        "| variant | envs | env-steps/s | AV-steps/s | mean AVs on the road | PDE cell updates/s (warm-ups included) | ns per cell update | against no AVs |"
    );
    println!("|---|---:|---:|---:|---:|---:|---:|---:|");
    let mut base_ns = None;
    for (v, s) in variants.iter().zip(secs) {
        let sc = &v.scenario;
        let n = v.env.n_envs() as f64;
        let steps = sc.episode_steps() as f64;
        let env_steps = n * steps / s;
        let av_steps = v.av_steps as f64 / s;
        let cell_updates =
            n * (steps * sc.substeps() as f64 + sc.warmup_steps() as f64) * sc.cells() as f64 / s;
        let ns = 1e9 / cell_updates;
        let against = match (sc.cells(), base_ns) {
            (2000, None) => {
                base_ns = Some(ns);
                "-".to_string()
            }
            (_, Some(b)) => format!("{:+.1}%", 100.0 * (ns / b - 1.0)),
            _ => "-".to_string(),
        };
        println!(
            "| {} | {} | {env_steps:.1} | {av_steps:.1} | {:.1} | {cell_updates:.3e} | {ns:.2} | {against} |",
            v.label,
            v.env.n_envs(),
            v.av_steps as f64 / (n * steps),
        );
    }
}
