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
    let baseline = learner::evaluate_no_control(scenario, &seeds)?;
    let policy = Policy::from_weights(weights)?;
    // One row per env, or every AV with the shared policy (a scenario observed per AV).
    let trained = learner::evaluate_policy(scenario, &policy, &seeds)?;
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
    // The columns of Table 1's layout and the return, from the one metric vocabulary.
    let columns: Vec<learner::Metric> = crate::eval::report::TABLE_COLUMNS
        .iter()
        .copied()
        .chain([learner::Metric::Return])
        .collect();
    let width = |m: &learner::Metric| m.key().len().max(10);
    let row = |name: &str, cell: &dyn Fn(learner::Metric) -> String| {
        let mut line = format!("{name:<12}");
        for m in &columns {
            line.push_str(&format!(" {:>w$}", cell(*m), w = width(m)));
        }
        println!("{line}");
    };
    row("", &|m| m.key().to_string());
    let (a, b) = (&s.no_control, &s.trained);
    row("no control", &|m| format!("{:.4}", m.get_mean(a)));
    row("trained", &|m| format!("{:.4}", m.get_mean(b)));
    row("change", &|m| {
        let (t, n) = (m.get_mean(b), m.get_mean(a));
        if n.abs() > 1e-12 {
            format!("{:+.1}%", 100.0 * (t - n) / n.abs())
        } else {
            "-".into()
        }
    });
}
