//! `cargo bench -p sim --bench vehicles`: what the per-vehicle metrics (`sim::vehicles`) cost
//! per control step, against the control step itself, on `ring-stopgo` (200 cells, 167 PDE
//! steps per decision of 0.5, 60 vehicle labels) and, for comparison, with 600 labels and on
//! `highway-stopgo` (an open road with an entrance queue).
//!
//! Timed, per control step, on one core:
//! - `Env::step`: the whole control step as training runs it (the PDE steps, the labels, the
//!   metrics, the observation), episodes reset outside the timing;
//! - the PDE steps alone: `Simulation::substep` as many times as a control step has;
//! - the labels alone: what `Env::step` adds for them, driven over a `Simulation` through the
//!   public `Vehicles::on_simulation` API on the state after a reset (the three samples of N(x, t)
//!   and the label positions, a call after every PDE step, the speeds, spread and fuel at the
//!   end).
//!
//! The three are timed round by round in turn, so that a disturbance of a shared machine reaches
//! them alike. A bench binary (harness = false): it measures and prints, it never passes or
//! fails on a wall-clock number. Figures are recorded in docs/benchmarks.md.

use std::hint::black_box;
use std::time::{Duration, Instant};

use sim::{Env, Scenario, Simulation, Vehicles};

/// Runs each of `fs` for `budget` split in 10 rounds, one round of each in turn, and returns the
/// best round of each as seconds per call.
fn time_interleaved(budget: Duration, fs: &mut [Box<dyn FnMut() + '_>]) -> Vec<f64> {
    for f in fs.iter_mut() {
        for _ in 0..3 {
            f();
        }
    }
    let round = budget / 10;
    let mut best = vec![f64::INFINITY; fs.len()];
    for _ in 0..10 {
        for (f, best) in fs.iter_mut().zip(&mut best) {
            let start = Instant::now();
            let mut calls = 0u64;
            while start.elapsed() < round {
                f();
                calls += 1;
            }
            *best = best.min(start.elapsed().as_secs_f64() / calls as f64);
        }
    }
    best
}

fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|m| m.trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".to_string())
}

fn main() {
    let budget = Duration::from_millis(
        std::env::var("SIM_BENCH_MS")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(1500),
    );
    println!(
        "per-vehicle metrics benchmark ({}, one core, best of 10 rounds in {} ms per figure)",
        cpu_model(),
        budget.as_millis()
    );
    println!();
    println!(
        "| scenario | labels | PDE steps per control step | Env::step | PDE steps alone | labels alone | labels / Env::step |"
    );
    println!("|---|---|---|---|---|---|---|");
    // Long episodes, so that a reset (and its warm-up, 40 control steps' worth of PDE steps on
    // ring-stopgo) falls in almost no timed round.
    let long = |name: &str, horizon: &str, extra: &str| {
        let text = Scenario::load(name).expect("built-in").to_toml_string();
        let text = text.replace(horizon, "horizon = 1000.0");
        Scenario::from_toml_str(&format!("{text}\n{extra}"), "bench").expect("valid")
    };
    let ring = long("ring-stopgo", "horizon = 20.0", "");
    let ring600 = long("ring-stopgo", "horizon = 20.0", "[vehicles]\ncount = 600\n");
    let highway = long("highway-stopgo", "horizon = 10.0", "");
    for (sc, action) in [(&ring, 0.57f32), (&ring600, 0.57), (&highway, 0.75)] {
        let steps = sc.substeps();
        let actions = vec![action; sc.act_dim()];
        let mut env = Env::new(sc);
        env.reset(1);
        let mut seed = 1;
        let mut sim = Simulation::new(sc, 1);
        sim.set_desired_speeds(&vec![action as f64; sc.n_avs()])
            .expect("finite");
        let pde = sim.clone();
        let mut labels = Vehicles::on_simulation(&sim);
        let mut fs: [Box<dyn FnMut() + '_>; 3] = [
            Box::new(|| {
                if env.steps() == sc.episode_steps() {
                    // A reset is not a control step; the long episodes keep it out of the best
                    // round.
                    seed += 1;
                    env.reset(seed);
                }
                black_box(env.step(&actions).expect("valid"));
            }),
            Box::new(|| {
                for _ in 0..steps {
                    sim.substep();
                }
            }),
            Box::new(|| {
                labels.begin_control_step(&pde);
                for i in 1..=steps {
                    labels.after_substep(&pde, i);
                }
                black_box(labels.end_control_step(&pde));
            }),
        ];
        let t = time_interleaved(budget, &mut fs);
        let n_labels = Vehicles::on_simulation(&pde).positions().len();
        println!(
            "| {} | {} | {} | {:.1} us | {:.1} us | {:.2} us | {:.2}% |",
            sc.name(),
            n_labels,
            steps,
            t[0] * 1e6,
            t[1] * 1e6,
            t[2] * 1e6,
            100.0 * t[2] / t[0]
        );
    }
}
