//! VecEnv::step allocates nothing, including on the steps where envs auto-reset.
//!
//! This test binary installs a counting global allocator (stats_alloc) and runs without the
//! libtest harness (`harness = false`): the count covers the whole process, and the harness's
//! own threads allocate while a test runs.

use std::alloc::System;

use stats_alloc::{INSTRUMENTED_SYSTEM, Region, StatsAlloc};

#[global_allocator]
static GLOBAL: &StatsAlloc<System> = &INSTRUMENTED_SYSTEM;

fn main() {
    vec_env_step_allocates_nothing();
    println!(
        "alloc: VecEnv::step allocated nothing in any built-in scenario (including auto-resets)"
    );
}

fn vec_env_step_allocates_nothing() {
    for name in sim::Scenario::builtin_names() {
        let sc = sim::Scenario::load(name).unwrap();
        let n_envs = 8;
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
