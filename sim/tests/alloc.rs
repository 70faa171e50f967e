//! VecEnv::step allocates nothing, including on the steps where envs auto-reset.
//!
//! This test binary installs a counting global allocator (stats_alloc) and runs without the
//! libtest harness (`harness = false`): the count covers the whole process, and the harness's
//! own threads allocate while a test runs. `main` speaks the small part of libtest's command line
//! that cargo test and cargo-nextest use (`--list --format terse`, `--ignored`, a name filter,
//! `--exact`), so both runners list and run it like any other test.

use std::alloc::System;

use stats_alloc::{INSTRUMENTED_SYSTEM, Region, StatsAlloc};

#[global_allocator]
static GLOBAL: &StatsAlloc<System> = &INSTRUMENTED_SYSTEM;

const NAME: &str = "vec_env_step_allocates_nothing";

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let flag = |f: &str| args.iter().any(|a| a == f);
    let ignored_only = flag("--ignored");
    // Positional arguments are name filters; option values (`--format terse`) are skipped.
    let mut filters = Vec::new();
    let mut it = args.iter();
    while let Some(a) = it.next() {
        if a == "--format" || a == "--test-threads" || a == "--color" || a == "--skip" {
            it.next();
        } else if !a.starts_with('-') {
            filters.push(a.as_str());
        }
    }
    let selected = !ignored_only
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
    vec_env_step_allocates_nothing();
    println!("test {NAME} ... ok\n\ntest result: ok. 1 passed; 0 failed; 0 ignored\n");
}

fn vec_env_step_allocates_nothing() {
    for name in sim::Scenario::builtin_names() {
        let sc = sim::Scenario::load(name).unwrap();
        // Two envs on the long roads (highway-waves: 2 000 cells, AVs arriving and leaving),
        // whose episodes and warm-ups cost 10x the others'.
        let n_envs = if sc.cells() > 1000 { 2 } else { 8 };
        let mut v = sim::VecEnv::new(&sc, n_envs, 0);
        let mut actions = vec![0.5f32; n_envs * sc.act_dim()];
        let steps = 2 * sc.episode_steps() as usize + 3; // crosses two auto-resets
        v.step(&actions).unwrap(); // warm up
        let region = Region::new(GLOBAL);
        let mut finished = 0;
        for k in 0..steps {
            for (i, a) in actions.iter_mut().enumerate() {
                *a = ((k + i) % 7) as f32 / 6.0;
            }
            v.step(&actions).unwrap();
            finished += v.finished().len();
        }
        let stats = region.change();
        assert!(
            finished >= 2 * n_envs,
            "{name}: the test must cross auto-resets"
        );
        assert_eq!(
            stats.allocations, 0,
            "{name}: VecEnv::step allocated: {stats:?}"
        );
        assert_eq!(
            stats.reallocations, 0,
            "{name}: VecEnv::step reallocated: {stats:?}"
        );
    }
}
