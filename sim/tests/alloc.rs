//! VecEnv::step allocates nothing, including on the steps where envs auto-reset; nor does
//! VecEnv::step_agents (agents arriving, leaving and auto-resets) or Env::step_agents.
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
    step_agents_allocates_nothing();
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

/// `step_agents` on a short open ARZ road where AVs arrive (20%, regular) and leave, a fixed
/// AV drives off the exit, and the envs auto-reset: no allocation once the buffers exist.
fn step_agents_allocates_nothing() {
    let text = r#"
name = "agents-alloc"
[road]
length = 1.0
cells = 100
boundary = "open"
[model]
kind = "arz"
order = 1
[model.noise]
amplitude = 0.01
[initial]
segments = [ { from = 0.0, to = 1.0, rho = 0.2 } ]
[inflow]
points = [ { t = 0.0, flux = 0.25 } ]
av_share = 0.2
av_mode = "regular"
[[av]]
position = 0.5
alpha = 0.6
speed = 0.9
[time]
horizon = 2.0
warmup = 0.5
cfl = 0.9
[control]
interval = 0.1
observation = "agent"
behind = 0.2
[vehicles]
count = 100
"#;
    let sc = sim::Scenario::from_toml_str(text, "agents-alloc").unwrap();
    let n_envs = 4;
    let mut v = sim::VecEnv::new(&sc, n_envs, 0);
    let mut env = sim::Env::new(&sc);
    let mut actions = vec![0.5f32; v.agent_capacity()];
    let steps = 2 * sc.episode_steps() as usize + 3; // crosses two auto-resets
    let n = v.agents().len();
    v.step_agents(&actions[..n]).unwrap(); // warm up
    let n = env.agents().len();
    env.step_agents(&actions[..n]).unwrap();
    let region = Region::new(GLOBAL);
    let (mut finished, mut left, mut rows) = (0, 0, 0);
    for k in 0..steps {
        let n = v.agents().len();
        for (i, a) in actions[..n].iter_mut().enumerate() {
            *a = ((k + i) % 7) as f32 / 6.0;
        }
        let out = v.step_agents(&actions[..n]).unwrap();
        left += out.terminated().iter().filter(|&&t| t).count();
        rows += out.len();
        finished += v.finished().len();
        if env.steps() < sc.episode_steps() {
            let n = env.agents().len();
            env.step_agents(&actions[..n]).unwrap();
        }
    }
    let stats = region.change();
    assert!(finished >= 2 * n_envs, "the test must cross auto-resets");
    assert!(
        left > 0 && rows > 0,
        "AVs must leave ({left} of {rows} rows)"
    );
    assert_eq!(stats.allocations, 0, "step_agents allocated: {stats:?}");
    assert_eq!(stats.reallocations, 0, "step_agents reallocated: {stats:?}");
}
