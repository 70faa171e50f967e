//! `cargo bench -p sim --bench arz`: throughput of the ARZ step, printed as figures.
//!
//! Cell updates/s of one ARZ step (`sim::arz::step`) on a ring at mean density 0.45 with
//! relaxation (defaults: beta 1.5, tau 0.1), developed jamitons, first and second order, plain,
//! with one AV (alpha = 0) and with the persistent noise, at 200 and 1 000 cells; beside a raw
//! step loop: a plain streaming update of two arrays of the same length (one read and one write
//! per cell and variable, the floor an ARZ step cannot beat).
//!
//! Then `VecEnv` env-steps/s on `ring-stopgo` (200 cells, one AV, noise on; its decisions of 0.5
//! and, for comparison, of 0.1), first and second order: auto-resets included, so every 40
//! decisions (200 at 0.1) an episode's warm-up of 20 time units is simulated too.
//!
//! The variants compared in one table (the six step variants of one road size; the two orders
//! of one VecEnv decision) are timed round by round in turn, so that a disturbance of a shared
//! machine reaches them alike and their ratios hold even when the absolute rates do not.
//!
//! Every table is printed for each instruction set this CPU has (`sim::simd`: baseline
//! x86-64, AVX2, AVX-512; the same results bit for bit), the variants of one row timed in turn.
//!
//! `ARZ_BENCH_PROFILE=first|second[,cells]` times only that order's plain step (200 cells by
//! default) and prints its rate: a target for a profiler (`perf record`), with the instruction
//! set `WAVEBREAK_SIMD` chooses (the widest by default).
//!
//! A bench binary (harness = false): it measures and prints, it never passes or fails on a
//! wall-clock number. Figures are recorded in docs/benchmarks.md.

use std::hint::black_box;
use std::time::{Duration, Instant};

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sim::arz::ArzParams;
use sim::arz::noise::{NoiseSpec, PersistentNoise};
use sim::arz::scheme::{Av, Boundary, Grid, Order, Scratch, step, to_conservative};
use sim::simd::{Isa, with_isa};
use sim::{Scenario, VecEnv};

/// Runs `f` for `budget` split in 10 rounds and returns the best round as (calls, seconds).
fn time_for(budget: Duration, f: impl FnMut()) -> (u64, f64) {
    let mut fs: [Box<dyn FnMut() + '_>; 1] = [Box::new(f)];
    time_interleaved(budget, &mut fs)[0]
}

/// Runs each of `fs` for `budget` split in 10 rounds, one round of each in turn (so that a
/// disturbance of the shared machine reaches all of them alike), and returns the best round of
/// each as (calls, seconds).
fn time_interleaved(budget: Duration, fs: &mut [Box<dyn FnMut() + '_>]) -> Vec<(u64, f64)> {
    for f in fs.iter_mut() {
        for _ in 0..3 {
            f();
        }
    }
    let round = budget / 10;
    let mut best = vec![(0u64, f64::INFINITY); fs.len()];
    for _ in 0..10 {
        for (f, best) in fs.iter_mut().zip(&mut best) {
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
                *best = (calls, secs);
            }
        }
    }
    best
}

struct Road {
    rho: Vec<f64>,
    y: Vec<f64>,
    avs: Vec<Av>,
    scr: Scratch,
    grid: Grid,
    dt: f64,
}

fn road(p: &ArzParams, cells: usize, order: Order, av: bool) -> Road {
    let length = 1.0;
    let dx = length / cells as f64;
    let k = 2.0 * std::f64::consts::PI / length;
    let rho: Vec<f64> = (0..cells)
        .map(|j| 0.45 * (1.0 + 0.01 * (k * (j as f64 + 0.5) * dx).sin()))
        .collect();
    let y = rho
        .iter()
        .map(|&r| to_conservative(p, r, p.v_eq(r)))
        .collect();
    let avs = if av {
        vec![Av::new(0.5, 0.3, 0.0)]
    } else {
        Vec::new()
    };
    let mut r = Road {
        rho,
        y,
        scr: Scratch::new(cells, avs.len()),
        avs,
        grid: Grid {
            dx,
            boundary: Boundary::Ring,
            order,
        },
        dt: p.fixed_dt(dx),
    };
    // Develop the jamiton first (t = 20), so the figures are for stop-and-go traffic.
    let steps = (20.0 / r.dt) as usize;
    for _ in 0..steps {
        step(
            p, &r.grid, r.dt, &mut r.rho, &mut r.y, &mut r.avs, None, &mut r.scr,
        );
    }
    r
}

/// `ARZ_BENCH_PROFILE=first|second[,cells]`: only that order's step (ring, no AV, no noise)
/// for the budget, for a profiler (`perf record`); prints its rate.
fn profile_one(p: &ArzParams, which: &str, budget: Duration) {
    let mut parts = which.split(',');
    let order = match parts.next() {
        Some("first") => Order::First,
        _ => Order::Second,
    };
    let cells: usize = parts.next().and_then(|c| c.parse().ok()).unwrap_or(200);
    let mut r = road(p, cells, order, false);
    let inner = (200_000 / cells).max(1);
    let (calls, secs) = time_for(budget, || {
        for _ in 0..inner {
            step(
                p, &r.grid, r.dt, &mut r.rho, &mut r.y, &mut r.avs, None, &mut r.scr,
            );
        }
        black_box(&r.rho);
    });
    let rate = (calls * inner as u64 * cells as u64) as f64 / secs;
    println!("{order:?} order, {cells} cells: {rate:.3e} cell updates/s");
}

fn main() {
    let budget = Duration::from_millis(
        std::env::var("SIM_BENCH_MS")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(1500),
    );
    let p = ArzParams::default();
    if let Ok(which) = std::env::var("ARZ_BENCH_PROFILE") {
        profile_one(&p, &which, budget);
        return;
    }
    scheme_table(&p, budget);
    vec_env_table(budget);
}

/// The first table: the scheme's step per order, with an AV and with noise, per instruction
/// set and road size, beside the bench's raw step loop.
fn scheme_table(p: &ArzParams, budget: Duration) {
    println!(
        "ARZ step benchmark (one core, best of 10 rounds in {} ms per figure; cell updates/s)",
        budget.as_millis()
    );
    println!();
    println!(
        "| cells | instruction set | 1st order | 2nd order | 2nd / 1st cost | 1st, 1 AV | 2nd, 1 AV | 2nd / 1st, 1 AV | 1st, noise | 2nd, noise | 2nd / 1st, noise | raw step loop |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|");
    for cells in [200usize, 1_000] {
        let inner = (200_000 / cells).max(1);
        // The raw step loop: one read-modify-write of rho and y per cell (the bench's own loop,
        // baseline code: measured once per road size, printed in each row).
        let mut a = vec![0.45f64; cells];
        let mut b = vec![0.9f64; cells];
        let (calls, secs) = time_for(budget, || {
            for _ in 0..inner {
                for (x, z) in a.iter_mut().zip(b.iter_mut()) {
                    *x = *x * 0.999_999 + 1e-7;
                    *z = *z * 0.999_999 + 1e-7;
                }
                black_box(&mut a);
                black_box(&mut b);
            }
        });
        let raw = (calls * inner as u64 * cells as u64) as f64 / secs;
        for isa in Isa::available() {
            // The six step variants (order, AV, noise), timed round by round in turn.
            let variants = [
                (Order::First, false, false),
                (Order::Second, false, false),
                (Order::First, true, false),
                (Order::Second, true, false),
                (Order::First, false, true),
                (Order::Second, false, true),
            ];
            let mut roads: Vec<(Road, ChaCha8Rng, PersistentNoise, bool)> = variants
                .iter()
                .map(|&(order, av, noisy)| {
                    let mut rng = ChaCha8Rng::seed_from_u64(1);
                    let spec = NoiseSpec {
                        amplitude: 0.01,
                        modes: 4,
                        corr_time: 5.0,
                    };
                    let noise = PersistentNoise::new(spec, cells, 1.0, &mut rng);
                    (road(p, cells, order, av), rng, noise, noisy)
                })
                .collect();
            let mut fs: Vec<Box<dyn FnMut() + '_>> = roads
                .iter_mut()
                .map(|(r, rng, noise, noisy)| {
                    let noisy = *noisy;
                    Box::new(move || {
                        with_isa(isa, || {
                            for _ in 0..inner {
                                let forcing = if noisy {
                                    noise.advance(r.dt, rng);
                                    Some(noise.field())
                                } else {
                                    None
                                };
                                step(
                                    p, &r.grid, r.dt, &mut r.rho, &mut r.y, &mut r.avs, forcing,
                                    &mut r.scr,
                                );
                            }
                        })
                        .expect("an available instruction set");
                        black_box(&r.rho);
                    }) as Box<dyn FnMut() + '_>
                })
                .collect();
            let rates: Vec<f64> = time_interleaved(budget, &mut fs)
                .into_iter()
                .map(|(calls, secs)| (calls * inner as u64 * cells as u64) as f64 / secs)
                .collect();
            drop(fs);
            let [
                first,
                second,
                first_av,
                second_av,
                first_noise,
                second_noise,
            ] = rates[..]
            else {
                unreachable!("six variants")
            };
            println!(
                "| {cells} | {isa} | {first:.3e} | {second:.3e} | {:.2}x | {first_av:.3e} | {second_av:.3e} | {:.2}x | {first_noise:.3e} | {second_noise:.3e} | {:.2}x | {raw:.3e} |",
                first / second,
                first_av / second_av,
                first_noise / second_noise,
            );
        }
    }
}

/// The second table: `VecEnv` on ring-stopgo, both orders, per decision interval and
/// instruction set.
fn vec_env_table(budget: Duration) {
    println!();
    println!(
        "| VecEnv, ring-stopgo (200 cells, 1 AV, noise), 16 envs, one core | instruction set | decision | substeps | env-steps/s | PDE cell updates/s (warm-ups included) |"
    );
    println!("|---|---|---|---|---|---|");
    let text = Scenario::load("ring-stopgo")
        .expect("built-in")
        .to_toml_string();
    for interval in ["0.5", "0.1"] {
        for isa in Isa::available() {
            // Both orders, timed round by round in turn.
            let n_envs = 16;
            let scenarios: Vec<Scenario> = [1, 2]
                .iter()
                .map(|order| {
                    let t = text
                        .replace("order = 1", &format!("order = {order}"))
                        .replace("interval = 0.5", &format!("interval = {interval}"));
                    Scenario::from_toml_str(&t, "ring-stopgo variant").expect("valid variant")
                })
                .collect();
            let mut envs: Vec<VecEnv> = scenarios
                .iter()
                .map(|sc| VecEnv::new(sc, n_envs, 0))
                .collect();
            let actions = vec![0.57f32; n_envs * scenarios[0].act_dim()];
            // One call is a whole episode of every env, so each call holds exactly one auto-reset
            // (with its warm-up) per env and the best round cannot leave the warm-ups out.
            let steps = scenarios[0].episode_steps() as u64;
            let mut fs: Vec<Box<dyn FnMut() + '_>> = envs
                .iter_mut()
                .map(|v| {
                    let actions = &actions;
                    Box::new(move || {
                        with_isa(isa, || {
                            for _ in 0..steps {
                                v.step(actions).expect("valid actions");
                            }
                        })
                        .expect("an available instruction set");
                        black_box(v.rewards());
                    }) as Box<dyn FnMut() + '_>
                })
                .collect();
            let timed = time_interleaved(budget, &mut fs);
            drop(fs);
            for (k, (sc, (calls, secs))) in scenarios.iter().zip(timed).enumerate() {
                let env_steps = (calls * steps * n_envs as u64) as f64 / secs;
                // Per decision: its substeps, plus a share of the episode's warm-up.
                let warm = sc.warmup_steps() as f64 / sc.episode_steps() as f64;
                let cell_rate = env_steps * (sc.substeps() as f64 + warm) * sc.cells() as f64;
                println!(
                    "| order {} | {isa} | {interval} | {} (+{warm:.0} of warm-up) | {env_steps:.3e} | {cell_rate:.3e} |",
                    k + 1,
                    sc.substeps()
                );
            }
        }
    }
}
