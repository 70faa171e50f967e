//! summary.json: the final policy against no control on the held-out seeds, written at the end
//! of a finished run (both paths) and printed as a table.

use std::path::Path;

use anyhow::Context as _;
use learner::{Policy, PolicyWeights};
use serde::Serialize;

/// summary.json.
#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    /// Scenario name.
    pub scenario: String,
    /// Evaluation seeds: the held-out window of `learner eval` (7 000 000 000 + i, i < 32).
    pub seeds: Vec<u64>,
    /// The reward weights [w1, w2, w3] the policy was trained for (`episode_return` uses them).
    pub reward_weights: [f64; 3],
    /// The whole reward the policy was trained for and `episode_return` uses: the weights, the
    /// deviation term and the delay/fuel weights.
    pub reward: sim::RewardSpec,
    /// Final policy version.
    pub policy_version: u64,
    /// Env steps trained.
    pub env_steps: u64,
    /// Every AV at V_max (action 1.0): the means over the evaluation episodes.
    pub no_control: learner::EpisodeMeans,
    /// The trained policy, deterministic: the means over the evaluation episodes.
    pub trained: learner::EpisodeMeans,
}

/// Compares, prints and writes `<run_dir>/summary.json`.
pub fn write_summary(
    scenario: &sim::Scenario,
    run_dir: &Path,
    weights: &PolicyWeights,
    env_steps: u64,
) -> anyhow::Result<Summary> {
    let summary = compare(scenario, weights, env_steps)?;
    print_summary(&summary);
    let path = run_dir.join("summary.json");
    std::fs::create_dir_all(&run_dir).with_context(|| run_dir.display().to_string())?;
    std::fs::write(&path, serde_json::to_vec_pretty(&summary)?)
        .with_context(|| path.display().to_string())?;
    println!("wrote {}", path.display());
    Ok(summary)
}

/// Episodes of the final comparison in summary.json (held-out seeds 7 000 000 000 + i).
pub const SUMMARY_EPISODES: usize = 32;

/// Evaluates no control and the trained policy on the same fixed held-out seeds.
pub fn compare(
    scenario: &sim::Scenario,
    weights: &PolicyWeights,
    env_steps: u64,
) -> anyhow::Result<Summary> {
    // Held-out seeds, disjoint from training episodes and checkpoint evaluations (eval.rs).
    let seeds = crate::eval::held_out_seeds(crate::eval::HELD_OUT_SEED_BASE, SUMMARY_EPISODES);
    let mut full_speed = |_: &[f32], actions: &mut [f32]| actions.fill(1.0);
    let baseline = learner::evaluate(scenario, &mut full_speed, &seeds)?;
    let policy = Policy::from_weights(weights)?;
    let mut controller = learner::deterministic_controller(&policy);
    let trained = learner::evaluate(scenario, &mut controller, &seeds)?;
    Ok(Summary {
        scenario: scenario.name().to_string(),
        seeds,
        reward_weights: scenario.reward_weights(),
        reward: scenario.reward(),
        policy_version: weights.version,
        env_steps,
        no_control: learner::EpisodeMeans::of(&baseline),
        trained: learner::EpisodeMeans::of(&trained),
    })
}

fn print_summary(s: &Summary) {
    println!();
    println!(
        "evaluation on {} seeds ({}), {} after {} env steps:",
        s.seeds.len(),
        s.scenario,
        s.policy_version,
        s.env_steps
    );
    println!(
        "(deterministic policy, mean over episodes; return under {})",
        s.reward
    );
    println!(
        "{:<12} {:>10} {:>10} {:>10} {:>10} {:>10} {:>10} {:>10} {:>10} {:>10} {:>10} {:>10}",
        "",
        "avg_flux",
        "min_flux",
        "ego_speed",
        "avg_speed",
        "speed_std",
        "speed_tv",
        "throughput",
        "travel_t",
        "delay",
        "fuel_L",
        "return"
    );
    let (a, b) = (&s.no_control, &s.trained);
    for (name, m) in [("no control", a), ("trained", b)] {
        println!(
            "{:<12} {:>10.4} {:>10.4} {:>10.4} {:>10.4} {:>10.4} {:>10.4} {:>10.4} {:>10.4} {:>10.4} {:>10.3} {:>10.4}",
            name,
            m.avg_flux,
            m.min_flux,
            m.ego_speed,
            m.avg_speed,
            m.speed_std,
            m.speed_tv,
            m.throughput,
            m.travel_time,
            m.delay,
            m.fuel,
            m.episode_return
        );
    }
    let pct = |t: f64, n: f64| {
        if n.abs() > 1e-12 {
            format!("{:+.1}%", 100.0 * (t - n) / n.abs())
        } else {
            "-".into()
        }
    };
    println!(
        "{:<12} {:>10} {:>10} {:>10} {:>10} {:>10} {:>10} {:>10} {:>10} {:>10} {:>10} {:>10}",
        "change",
        pct(b.avg_flux, a.avg_flux),
        pct(b.min_flux, a.min_flux),
        pct(b.ego_speed, a.ego_speed),
        pct(b.avg_speed, a.avg_speed),
        pct(b.speed_std, a.speed_std),
        pct(b.speed_tv, a.speed_tv),
        pct(b.throughput, a.throughput),
        pct(b.travel_time, a.travel_time),
        pct(b.delay, a.delay),
        pct(b.fuel, a.fuel),
        pct(b.episode_return, a.episode_return)
    );
}
