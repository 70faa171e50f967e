//! `learner paper`: the reproduction of the paper's Table 1 and figures, end to end.
//!
//! 1. Trains PPO (single-process [`learner::train_local_with`], `--jobs` runs at a time) for each of
//!    Table 1's reward weights on the benchmark (`--seeds` training seeds each, seeds 1..=N), and
//!    one policy (seed 1, the scenario's own weights) on each of the other scenarios.
//! 2. Evaluates every final policy deterministically on the held-out seeds of [`run::eval`],
//!    beside the baselines of [`run::eval::baselines`].
//! 3. Writes the report folder:
//!
//! ```text
//! <out>/README.md              how it was produced: command, versions, wall times, settings
//! <out>/table.md, table.csv    Table 1's layout, ours beside the paper's; relative changes
//! <out>/evaluations.csv        every (controller, training seed) row behind the table
//! <out>/other_scenarios.md/.csv the other scenarios against their baselines
//! <out>/figures/*.png          time-space diagrams, learning curves, stochastic vs deterministic
//! <out>/diagrams/<name>/       density.csv, av.csv, metrics.json behind each diagram
//! <out>/runs/<run>/            scenario.toml, train.toml, curve.csv, checkpoints/ of each run
//! ```
//!
//! Re-running with the same `--out` resumes: each run continues from its newest checkpoint
//! (a finished run is not retrained) and its learning curve is appended to, not restarted.
//!
//! Progress of the training (env steps over all runs) and of the evaluation (episodes) goes to
//! standard error: bars on a terminal, plain lines otherwise ([`run::progress`]).

//!
//! # Layout
//! - this module: the flags, the run plan, and [`run`], the four phases in order;
//! - `training`: the training runs, `--jobs` at a time, each resumable in `runs/<id>/`;
//! - `tables`: the evaluation on the held-out seeds and the tables (Table 1, the other scenarios);
//! - `figures`: time-space diagrams, learning curves, stochastic against deterministic;
//! - `readme`: the report's README.md.

mod figures;
mod readme;
mod tables;
mod training;

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context as _;
use learner::{PolicyWeights, TrainConfig};
use sim::Scenario;

use crate::UsageError;
use crate::eval::BaselineArgs;
use run::eval::{self, baselines::Baseline};
use run::progress::Progress;

/// Table 1's reward weights [w1, w2, w3], in the paper's order.
pub const TABLE1_WEIGHTS: [[f64; 3]; 4] = [
    [0.2, 0.5, 0.3],
    [0.2, 0.3, 0.5],
    [0.1, 0.0, 0.9],
    [0.9, 0.0, 0.1],
];

/// The weights the paper's headline claims are checked on.
pub const HEADLINE_WEIGHTS: [f64; 3] = [0.2, 0.3, 0.5];

/// Default training budget per run (env steps): the documented reproduction (docs/results.md).
pub const DEFAULT_TOTAL_ENV_STEPS: u64 = 600_000;

/// Flags of `learner paper`.
#[derive(clap::Args, Debug, Clone)]
pub struct PaperArgs {
    /// Report folder (created; an existing one is resumed).
    #[arg(long, default_value = "paper-report")]
    pub out: PathBuf,
    /// Training seeds per weight configuration (seeds 1..=N).
    #[arg(long, default_value_t = 3)]
    pub seeds: u64,
    /// Env steps per training run [default: 600000 (about 26 min on 2 cores), or the --train-config file's].
    #[arg(long)]
    pub total_env_steps: Option<u64>,
    /// Held-out evaluation episodes per controller.
    #[arg(long, default_value_t = eval::DEFAULT_EPISODES)]
    pub episodes: usize,
    /// Training runs in parallel (each single-threaded).
    #[arg(long, default_value_t = 2)]
    pub jobs: usize,
    /// The benchmark scenario of Table 1 (built-in name or TOML path).
    #[arg(long, default_value = "shockwave")]
    pub benchmark: String,
    /// Other scenarios to train one policy on (comma separated), or `none`.
    #[arg(long, default_value = "bottleneck,peak-hour,incident,variable-demand")]
    pub scenarios: String,
    /// Base training configuration (TOML, `learner::TrainConfig`); scenario, seed and budget are
    /// set per run. Default: `TrainConfig::default()`.
    #[arg(long)]
    pub train_config: Option<PathBuf>,
    /// Baseline parameters.
    #[command(flatten)]
    pub baselines: BaselineArgs,
}

/// One training run of the reproduction.
#[derive(Clone, Debug)]
pub(crate) struct RunSpec {
    /// Directory name under `runs/`.
    pub(crate) id: String,
    /// What it is trained on, with its reward weights.
    pub(crate) scenario: Scenario,
    /// Reward weights.
    pub(crate) weights: [f64; 3],
    /// Training seed.
    pub(crate) seed: u64,
    /// Table 1 row (index into TABLE1_WEIGHTS), or None for another scenario.
    pub(crate) table_row: Option<usize>,
}

/// What one finished run gives back.
#[derive(Clone, Debug)]
pub(crate) struct RunResult {
    /// The final policy.
    pub(crate) weights: PolicyWeights,
    /// Training wall time (seconds, from the checkpoints on a resume).
    pub(crate) wall_time_s: f64,
    pub(crate) env_steps: u64,
    /// (env steps, mean training return) after every update, including before a resume.
    pub(crate) curve: Vec<(f64, f64)>,
    /// True when this invocation applied no update (the run was already finished).
    pub(crate) resumed_finished: bool,
}

pub(crate) fn table1_name(w: &[f64; 3]) -> String {
    format!("ppo-{}-{}-{}", w[0], w[1], w[2])
}

fn parse_scenarios(list: &str) -> Vec<String> {
    if list.trim() == "none" || list.trim().is_empty() {
        return Vec::new();
    }
    list.split(',')
        .map(|s| s.trim().to_string())
        .filter(|s| !s.is_empty())
        .collect()
}

/// What one invocation does, checked before any training starts.
struct Plan {
    /// The baselines every scenario is evaluated against.
    baselines: Vec<Baseline>,
    /// Table 1's scenario.
    benchmark: Scenario,
    /// The base training configuration (budget set).
    base: TrainConfig,
    /// Every training run, Table 1's rows first.
    specs: Vec<RunSpec>,
}

/// Checks the flags and every input, and lists the runs.
fn plan(args: &PaperArgs) -> anyhow::Result<Plan> {
    if args.seeds == 0 {
        return Err(UsageError("--seeds 0: expected at least 1 training seed".into()).into());
    }
    if args.episodes == 0 {
        return Err(UsageError("--episodes 0: expected at least 1 episode".into()).into());
    }
    if args.jobs == 0 {
        return Err(UsageError("--jobs 0: expected at least 1 parallel run".into()).into());
    }
    let baselines = args.baselines.baselines()?;
    let benchmark = run::scenario::load(&args.benchmark)?;
    let others: Vec<Scenario> = parse_scenarios(&args.scenarios)
        .iter()
        .map(|s| run::scenario::load(s))
        .collect::<Result<_, _>>()?;
    let mut base = match &args.train_config {
        Some(p) => TrainConfig::load(p)?,
        None => TrainConfig::default(),
    };
    if let Some(n) = args.total_env_steps {
        base.total_env_steps = n;
    } else if args.train_config.is_none() {
        base.total_env_steps = DEFAULT_TOTAL_ENV_STEPS;
    }
    base.validate()?;
    let mut specs = Vec::new();
    for (row, w) in TABLE1_WEIGHTS.iter().enumerate() {
        for seed in 1..=args.seeds {
            specs.push(RunSpec {
                id: format!("w{}-{}-{}-seed{seed}", w[0], w[1], w[2]),
                scenario: benchmark.with_reward_weights(*w),
                weights: *w,
                seed,
                table_row: Some(row),
            });
        }
    }
    for sc in &others {
        specs.push(RunSpec {
            id: format!("{}-seed1", sc.name()),
            scenario: sc.clone(),
            weights: sc.reward_weights(),
            seed: 1,
            table_row: None,
        });
    }
    Ok(Plan {
        baselines,
        benchmark,
        base,
        specs,
    })
}

/// Runs `learner paper`: plan, train, evaluate, draw, write the README.
pub fn run(args: &PaperArgs) -> anyhow::Result<()> {
    let started = Instant::now();
    // Every input is checked before any training starts.
    let plan = plan(args)?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating the report folder {}", args.out.display()))?;
    let out = std::path::absolute(&args.out)
        .with_context(|| format!("resolving {}", args.out.display()))?;
    let figures_dir = out.join("figures");
    std::fs::create_dir_all(&figures_dir)
        .with_context(|| format!("creating {}", figures_dir.display()))?;

    // 1. Training.
    let batch = (plan.base.n_envs * plan.base.rollout_steps) as u64;
    let per_run = plan.base.total_env_steps.div_ceil(batch) * batch;
    let progress = Progress::new(
        "paper training",
        per_run * plan.specs.len() as u64,
        "env steps",
    );
    progress.println(&format!(
        "learner paper: {} training runs of {} env steps, {} at a time, into {}",
        plan.specs.len(),
        per_run,
        args.jobs,
        out.display()
    ));
    let results = training::train_all(&plan.specs, &plan.base, &out, args.jobs, &progress)?;
    let train_wall = started.elapsed().as_secs_f64();
    progress.finish();

    // 2. Evaluation on the held-out seeds.
    let eval_started = Instant::now();
    let seeds = eval::held_out_seeds(eval::HELD_OUT_SEED_BASE, args.episodes);
    let tables = tables::evaluate(&plan, &results, &seeds, args.seeds, &out)?;
    let eval_wall = eval_started.elapsed().as_secs_f64();

    // 3. Figures.
    let fig_started = Instant::now();
    let notes = figures::draw(&plan, &results, seeds[0], &out)?;
    let fig_wall = fig_started.elapsed().as_secs_f64();

    let readme = readme::readme(&readme::ReadmeInputs {
        args,
        base: &plan.base,
        specs: &plan.specs,
        results: &results,
        seeds: &seeds,
        baselines: &plan.baselines,
        table_md: &tables.table_md,
        other_md: &tables.other_md,
        notes: &notes,
        walls: [
            train_wall,
            eval_wall,
            fig_wall,
            started.elapsed().as_secs_f64(),
        ],
    });
    run::eval::report::write(&out.join("README.md"), &readme)?;
    print!("{}", tables.table_md);
    println!(
        "wrote {} in {:.0} s",
        out.display(),
        started.elapsed().as_secs_f64()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scenario_lists_parse() {
        assert!(parse_scenarios("none").is_empty());
        assert_eq!(
            parse_scenarios("bottleneck, incident"),
            vec!["bottleneck", "incident"]
        );
    }
}
