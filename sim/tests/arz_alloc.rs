//! `sim::arz::step` allocates nothing: first and second order, with AVs, with the persistent
//! noise advanced every step, on a ring and on an open road.
//!
//! Like `alloc.rs`, this binary installs a counting global allocator (stats_alloc) and runs
//! without the libtest harness; `main` speaks the part of libtest's command line that cargo test
//! and cargo-nextest use.

use std::alloc::System;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sim::arz::ArzParams;
use sim::arz::noise::{NoiseSpec, PersistentNoise};
use sim::arz::scheme::{Av, Boundary, Ghost, Grid, Order, Scratch, step, to_conservative};
use stats_alloc::{INSTRUMENTED_SYSTEM, Region, StatsAlloc};

#[global_allocator]
static GLOBAL: &StatsAlloc<System> = &INSTRUMENTED_SYSTEM;

const NAME: &str = "arz_step_allocates_nothing";

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let flag = |f: &str| args.iter().any(|a| a == f);
    let mut filters = Vec::new();
    let mut it = args.iter();
    while let Some(a) = it.next() {
        if a == "--format" || a == "--test-threads" || a == "--color" || a == "--skip" {
            it.next();
        } else if !a.starts_with('-') {
            filters.push(a.as_str());
        }
    }
    let selected = !flag("--ignored")
        && (filters.is_empty()
            || filters.iter().any(|f| {
                if flag("--exact") {
                    *f == NAME
                } else {
                    NAME.contains(f)
                }
            }));
    if flag("--list") {
        if selected {
            println!("{NAME}: test");
        }
        return;
    }
    if !selected {
        println!("\nrunning 0 tests\n\ntest result: ok. 0 passed; 0 failed; 0 ignored\n");
        return;
    }
    println!("\nrunning 1 test");
    arz_step_allocates_nothing();
    println!("test {NAME} ... ok\n\ntest result: ok. 1 passed; 0 failed; 0 ignored\n");
}

fn arz_step_allocates_nothing() {
    let p = ArzParams::default();
    let n = 200;
    let dx = 1.0 / n as f64;
    let boundaries = [
        Boundary::Ring,
        Boundary::Open {
            left: Ghost::State(sim::arz::Prim { rho: 0.3, v: 0.8 }),
            right: Ghost::Copy,
        },
    ];
    for boundary in boundaries {
        for order in [Order::First, Order::Second] {
            let grid = Grid {
                dx,
                boundary,
                order,
            };
            let mut rho: Vec<f64> = (0..n)
                .map(|j| 0.45 + 0.2 * (j as f64 * 0.1).sin())
                .collect();
            let mut y: Vec<f64> = rho
                .iter()
                .map(|&r| to_conservative(&p, r, p.v_eq(r)))
                .collect();
            let mut avs = vec![Av::new(0.3, 0.3, 0.0), Av::new(0.7, 0.4, 0.5)];
            let mut scr = Scratch::new(n, avs.len());
            let mut rng = ChaCha8Rng::seed_from_u64(5);
            let spec = NoiseSpec {
                amplitude: 0.01,
                modes: 4,
                corr_time: 5.0,
            };
            let mut noise = PersistentNoise::new(spec, n, 1.0, &mut rng);
            let dt = p.fixed_dt(dx);
            // Warm up once (nothing is lazily allocated, but be fair to the allocator).
            step(&p, &grid, dt, &mut rho, &mut y, &mut avs, None, &mut scr);
            let region = Region::new(GLOBAL);
            for _ in 0..500 {
                noise.advance(dt, &mut rng);
                step(
                    &p,
                    &grid,
                    dt,
                    &mut rho,
                    &mut y,
                    &mut avs,
                    Some(noise.field()),
                    &mut scr,
                );
            }
            let stats = region.change();
            assert_eq!(
                (stats.allocations, stats.reallocations),
                (0, 0),
                "{boundary:?} {order:?}: {stats:?}"
            );
        }
    }
}
