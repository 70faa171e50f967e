//! `cargo bench -p sim`: throughput and memory of the simulator, printed as figures.
//!
//! - cell updates/s of one PDE step for 200, 1 000 and 10 000 cells on one core (shockwave data,
//!   with and without the AV), beside a plain streaming loop over an array of the same length
//!   (one read and one write per cell: the floor a PDE step cannot beat);
//! - VecEnv env-steps/s at the default shockwave settings (64 envs, 200 cells, 10 substeps per
//!   control step), with and without the AV;
//! - heap bytes of a VecEnv of 1 024 default envs.
//!
//! This is a bench binary (harness = false): it measures and prints, it never passes or fails on
//! a wall-clock number. Figures are recorded in docs/benchmarks.md.

use std::hint::black_box;
use std::time::{Duration, Instant};

use sim::{Scenario, Simulation, VecEnv};

/// Runs `f` for `budget` split in 10 rounds and returns the best round as (calls, seconds):
/// the machine is shared, and the fastest round is the one least disturbed by other work.
fn time_for(budget: Duration, mut f: impl FnMut()) -> (u64, f64) {
    for _ in 0..3 {
        f(); // warm-up
    }
    let round = budget / 10;
    let mut best = (0u64, f64::INFINITY);
    for _ in 0..10 {
        let start = Instant::now();
        let mut calls = 0u64;
        while start.elapsed() < round {
            for _ in 0..8 {
                f();
            }
            calls += 8;
        }
        let secs = start.elapsed().as_secs_f64();
        if calls as f64 / secs > best.0 as f64 / best.1 {
            best = (calls, secs);
        }
    }
    best
}

fn shockwave_with_cells(cells: usize) -> Scenario {
    let base = Scenario::load("shockwave").expect("built-in");
    let text = base
        .to_toml_string()
        .replace("cells = 200", &format!("cells = {cells}"));
    Scenario::from_toml_str(&text, "bench").expect("valid")
}

fn main() {
    let budget = Duration::from_millis(
        std::env::var("SIM_BENCH_MS")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(1500),
    );
    println!(
        "sim benchmark (one core, best of 10 rounds in {} ms per figure)",
        budget.as_millis()
    );
    println!();
    println!(
        "| cells | PDE step, no AV | PDE step, 1 AV at 0.3 V_max | streaming loop | linear upwind stencil \
         | cost vs streaming | cost vs stencil |"
    );
    println!("|---|---|---|---|---|---|---|");
    for cells in [200usize, 1_000, 10_000] {
        let sc = shockwave_with_cells(cells);
        let inner = (200_000 / cells).max(1);
        let mut rates = [0.0f64; 2];
        for (k, scn) in [sc.without_avs(), sc.clone()].iter().enumerate() {
            let mut s = Simulation::new(scn, 0);
            // An AV slower than traffic, so its constraint (the reconstruction) is active.
            let speeds = vec![0.3; scn.n_avs()];
            s.set_desired_speeds(&speeds).expect("finite");
            let mut steps = 0u64;
            let (calls, secs) = time_for(budget, || {
                for _ in 0..inner {
                    s.substep();
                }
                steps += inner as u64;
                // Keep the road busy: restart the episode before the wave leaves.
                if steps > 4_000 {
                    s.reset(steps);
                    s.set_desired_speeds(&speeds).expect("finite");
                    steps = 0;
                }
            });
            rates[k] = (calls * inner as u64 * cells as u64) as f64 / secs;
            black_box(s.density());
        }
        // Floor 1: one read and one write of every cell of an array of the same length.
        let mut x = vec![0.5f64; cells];
        let (calls, secs) = time_for(budget, || {
            for _ in 0..inner {
                for v in x.iter_mut() {
                    *v = *v * 0.999_999 + 1e-7;
                }
                black_box(&mut x);
            }
        });
        let stream = (calls * inner as u64 * cells as u64) as f64 / secs;
        // Floor 2: the cheapest conservative stencil on the same array (linear upwind advection,
        // rho_j -= c (rho_j - rho_{j-1})): a PDE step with a one-multiply flux.
        let (calls, secs) = time_for(budget, || {
            for _ in 0..inner {
                let mut prev = x[0];
                for v in x[1..].iter_mut() {
                    let cur = *v;
                    *v = cur - 1e-3 * (cur - prev);
                    prev = cur;
                }
                black_box(&mut x);
            }
        });
        let stencil = (calls * inner as u64 * cells as u64) as f64 / secs;
        println!(
            "| {cells} | {:.3e} | {:.3e} | {stream:.3e} | {stencil:.3e} | {:.2}x | {:.2}x |",
            rates[0],
            rates[1],
            stream / rates[0],
            stencil / rates[0]
        );
    }
    println!(
        "(cell updates/s; cost = time per cell of the PDE step without AV / time per cell of the floor)"
    );

    println!();
    println!(
        "| VecEnv, shockwave defaults (200 cells, 10 substeps) | envs | env-steps/s | PDE cell updates/s |"
    );
    println!("|---|---|---|---|");
    let sc = Scenario::load("shockwave").expect("built-in");
    for (label, scn) in [
        ("with AV (action 0.3)", sc.clone()),
        ("without AV", sc.without_avs()),
    ] {
        let n_envs = 64;
        let mut v = VecEnv::new(&scn, n_envs, 0);
        let actions = vec![0.3f32; n_envs * scn.act_dim()];
        let (calls, secs) = time_for(budget, || {
            v.step(&actions).expect("valid actions");
            black_box(v.rewards());
        });
        let env_steps = (calls * n_envs as u64) as f64 / secs;
        let cell_rate = env_steps * (scn.substeps() * scn.cells()) as f64;
        println!("| {label} | {n_envs} | {env_steps:.3e} | {cell_rate:.3e} |");
    }

    let big = VecEnv::new(&sc, 1_024, 0);
    let bytes = big.heap_bytes();
    println!();
    println!(
        "VecEnv of 1024 shockwave envs: {} heap bytes ({:.2} MiB; {} B per env)",
        bytes,
        bytes as f64 / (1024.0 * 1024.0),
        bytes / 1_024
    );
}
