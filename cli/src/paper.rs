//! `learner paper`: the reproduction of the paper's Table 1 and figures, end to end.
//!
//! 1. Trains PPO (single-process [`learner::train_local`], `--jobs` runs at a time) for each of
//!    Table 1's reward weights on the benchmark (`--seeds` training seeds each, seeds 1..=N), and
//!    one policy (seed 1, the scenario's own weights) on each of the other scenarios.
//! 2. Evaluates every final policy deterministically on the held-out seeds of [`crate::eval`],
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
//! standard error: bars on a terminal, plain lines otherwise ([`crate::progress`]).

use std::fmt::Write as _;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::Instant;

use anyhow::Context as _;
use learner::{ActMode, Policy, PolicyWeights, TrainConfig, UpdateReport};
use sim::{EpisodeRecord, Scenario};

use crate::UsageError;
use run::eval::report::{self, TableEntry};
use crate::eval::BaselineArgs;
use run::eval::{self, ControllerEval, Metric};
use run::plot::{self, Line};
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

/// The other scenarios of the paper trained by default.
pub const OTHER_SCENARIOS: [&str; 4] = ["bottleneck", "peak-hour", "incident", "variable-demand"];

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
struct RunSpec {
    /// Directory name under `runs/`.
    id: String,
    /// What it is trained on, with its reward weights.
    scenario: Scenario,
    /// Reward weights.
    weights: [f64; 3],
    /// Training seed.
    seed: u64,
    /// Table 1 row (index into TABLE1_WEIGHTS), or None for another scenario.
    table_row: Option<usize>,
}

/// What one finished run gives back.
#[derive(Clone, Debug)]
struct RunResult {
    weights: PolicyWeights,
    wall_time_s: f64,
    env_steps: u64,
    /// (env steps, mean training return) after every update, including before a resume.
    curve: Vec<(f64, f64)>,
    /// True when this invocation applied no update (the run was already finished).
    resumed_finished: bool,
}

fn table1_name(w: &[f64; 3]) -> String {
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

/// Runs `learner paper`.
pub fn run(args: &PaperArgs) -> anyhow::Result<()> {
    let started = Instant::now();
    if args.seeds == 0 {
        return Err(UsageError("--seeds 0: expected at least 1 training seed".into()).into());
    }
    if args.episodes == 0 {
        return Err(UsageError("--episodes 0: expected at least 1 episode".into()).into());
    }
    if args.jobs == 0 {
        return Err(UsageError("--jobs 0: expected at least 1 parallel run".into()).into());
    }
    let list = args.baselines.baselines()?;
    // Every input is checked before any training starts.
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
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating the report folder {}", args.out.display()))?;
    let out = std::path::absolute(&args.out)
        .with_context(|| format!("resolving {}", args.out.display()))?;
    let figures = out.join("figures");
    std::fs::create_dir_all(&figures).with_context(|| format!("creating {}", figures.display()))?;

    // 1. Training.
    let batch = (base.n_envs * base.rollout_steps) as u64;
    let per_run = base.total_env_steps.div_ceil(batch) * batch;
    let progress = Progress::new("paper training", per_run * specs.len() as u64, "env steps");
    progress.println(&format!(
        "learner paper: {} training runs of {} env steps, {} at a time, into {}",
        specs.len(),
        per_run,
        args.jobs,
        out.display()
    ));
    let results = train_all(&specs, &base, &out, args.jobs, &progress)?;
    let train_wall = started.elapsed().as_secs_f64();
    progress.finish();

    // 2. Evaluation on the held-out seeds.
    let eval_started = Instant::now();
    let seeds = eval::held_out_seeds(eval::HELD_OUT_SEED_BASE, args.episodes);
    // Episodes: the baselines on the benchmark; per Table 1 row no control under its weights and
    // each training seed's policy; per other scenario its baselines and its policy.
    let n_list = list.len() as u64;
    let eval_units = seeds.len() as u64
        * (n_list
            + TABLE1_WEIGHTS.len() as u64 * (1 + args.seeds)
            + others.len() as u64 * (n_list + 1));
    let eval_progress = Progress::new("paper evaluation", eval_units, "episodes");
    eval_progress.println(&format!("evaluating on {} held-out seeds", seeds.len()));
    let mut entries: Vec<TableEntry> =
        eval::evaluate_baselines_with_progress(&benchmark, &list, &seeds, &eval_progress)?
            .into_iter()
            .map(|e| TableEntry {
                name: e.name.clone(),
                weights: None,
                deviation: None,
                per_seed: vec![e],
            })
            .collect();
    let mut per_seed_rows: Vec<(String, Option<u64>, ControllerEval)> = entries
        .iter()
        .map(|e| (e.name.clone(), None, e.per_seed[0].clone()))
        .collect();
    let mut returns_md = String::from(
        "## Episode return against no control, under each configuration's own weights\n\n\
         Did PPO beat \"drive at V_max\" on the reward it was trained for? Mean over held-out \
         episodes; per training seed. Each configuration's reward is stated in full (weights, the \
         deviation term w3 multiplies).\n\n| configuration | no control | PPO (per seed) | best seed - no control |\n|---|---:|---|---:|\n",
    );
    for (row, w) in TABLE1_WEIGHTS.iter().enumerate() {
        let scenario = benchmark.with_reward_weights(*w);
        let nc_w = eval::evaluate_baselines_with_progress(
            &scenario,
            &[run::eval::baselines::Baseline::NoControl],
            &seeds,
            &eval_progress,
        )?
        .remove(0)
        .mean(Metric::Return);
        let mut per_seed = Vec::new();
        for (spec, res) in specs
            .iter()
            .zip(&results)
            .filter(|(s, _)| s.table_row == Some(row))
        {
            let policy = Policy::from_weights(&res.weights)?;
            let name = table1_name(w);
            let desc = format!(
                "PPO, weights {}, training seed {}",
                report::weights_label(w),
                spec.seed
            );
            let ev = eval::evaluate_controller_with_progress(
                &scenario,
                &name,
                &desc,
                Some(*w),
                &mut learner::deterministic_controller(&policy),
                &seeds,
                &eval_progress,
            )?;
            per_seed_rows.push((name, Some(spec.seed), ev.clone()));
            per_seed.push(ev);
        }
        let rets: Vec<f64> = per_seed.iter().map(|e| e.mean(Metric::Return)).collect();
        let best = rets.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let _ = writeln!(
            returns_md,
            "| {} | {nc_w:.4} | {} | {:+.4} |",
            scenario.reward(),
            rets.iter()
                .map(|r| format!("{r:.4}"))
                .collect::<Vec<_>>()
                .join(", "),
            best - nc_w
        );
        entries.push(TableEntry {
            name: table1_name(w),
            weights: Some(*w),
            deviation: Some(scenario.reward().deviation),
            per_seed,
        });
    }
    report::write(&out.join("table.csv"), &report::table_csv(&entries))?;
    let mut table_md = report::table_md(&entries, seeds.len(), args.seeds as usize);
    table_md.push('\n');
    table_md.push_str(&returns_md);
    report::write(&out.join("table.md"), &table_md)?;
    report::write(
        &out.join("evaluations.csv"),
        &evaluations_csv(&per_seed_rows),
    )?;

    // Other scenarios: baselines and the policy, with relative changes.
    let mut other_md = String::new();
    let mut other_csv = String::new();
    let _ = write!(other_csv, "scenario,controller,reward");
    for m in eval::METRICS {
        let _ = write!(other_csv, ",{}", m.key());
    }
    other_csv.push('\n');
    for (spec, res) in specs
        .iter()
        .zip(&results)
        .filter(|(s, _)| s.table_row.is_none())
    {
        let sc = &spec.scenario;
        let mut rows = eval::evaluate_baselines_with_progress(sc, &list, &seeds, &eval_progress)?;
        let policy = Policy::from_weights(&res.weights)?;
        let desc = format!(
            "PPO, weights {}, training seed {}",
            report::weights_label(&spec.weights),
            spec.seed
        );
        rows.push(eval::evaluate_controller_with_progress(
            sc,
            "ppo",
            &desc,
            Some(spec.weights),
            &mut learner::deterministic_controller(&policy),
            &seeds,
            &eval_progress,
        )?);
        for r in &rows {
            let _ = write!(other_csv, "{},{},{}", sc.name(), r.name, sc.reward());
            for m in eval::METRICS {
                let _ = write!(other_csv, ",{}", r.mean(m));
            }
            other_csv.push('\n');
        }
        other_md.push_str(&other_scenario_md(sc, &rows));
    }
    if !other_md.is_empty() {
        report::write(&out.join("other_scenarios.md"), &other_md)?;
        report::write(&out.join("other_scenarios.csv"), &other_csv)?;
    }
    eval_progress.finish();
    let eval_wall = eval_started.elapsed().as_secs_f64();

    // 3. Figures.
    let fig_started = Instant::now();
    let mut figure_notes = Vec::new();
    let first_seed = seeds[0];
    let nc = run::eval::baselines::Baseline::NoControl;
    diagram(
        &out,
        &benchmark,
        "no-control",
        first_seed,
        &mut nc.controller(&benchmark),
    )?;
    if let Some(rule) = list
        .iter()
        .find(|b| matches!(b, run::eval::baselines::Baseline::Rule(_)))
    {
        diagram(
            &out,
            &benchmark,
            "rule",
            first_seed,
            &mut rule.controller(&benchmark),
        )?;
    }
    for (spec, res) in specs
        .iter()
        .zip(&results)
        .filter(|(s, _)| s.table_row.is_some() && s.seed == 1)
    {
        let policy = Policy::from_weights(&res.weights)?;
        diagram(
            &out,
            &spec.scenario,
            &table1_name(&spec.weights),
            first_seed,
            &mut learner::deterministic_controller(&policy),
        )?;
    }
    for (spec, res) in specs
        .iter()
        .zip(&results)
        .filter(|(s, _)| s.table_row.is_none())
    {
        let sc = &spec.scenario;
        diagram(
            &out,
            sc,
            &format!("{}-no-control", sc.name()),
            first_seed,
            &mut nc.controller(sc),
        )?;
        let policy = Policy::from_weights(&res.weights)?;
        diagram(
            &out,
            sc,
            &format!("{}-ppo", sc.name()),
            first_seed,
            &mut learner::deterministic_controller(&policy),
        )?;
    }
    learning_curves(&figures.join("learning_curves.png"), &specs, &results, true)?;
    if specs.iter().any(|s| s.table_row.is_none()) {
        learning_curves(
            &figures.join("learning_curves_other.png"),
            &specs,
            &results,
            false,
        )?;
    }
    // Stochastic against deterministic: the headline configuration's first seed on the
    // benchmark, and the bottleneck policy (the paper's figure) when it was trained.
    let headline = specs
        .iter()
        .zip(&results)
        .find(|(s, _)| s.table_row.is_some() && s.weights == HEADLINE_WEIGHTS && s.seed == 1)
        .or_else(|| {
            specs
                .iter()
                .zip(&results)
                .find(|(s, _)| s.table_row.is_some())
        });
    if let Some((spec, res)) = headline {
        figure_notes.push(stochastic_vs_deterministic(
            &out,
            &spec.scenario,
            "benchmark",
            &res.weights,
            first_seed,
        )?);
        // A converged policy often saturates at V_max, where sampled and mean actions clip to
        // the same value; the oldest kept checkpoint still explores and shows what sampling does.
        let store_dir = out.join("runs").join(&spec.id).join("checkpoints");
        let oldest = learner::CheckpointStore::new(&store_dir, 1)
            .and_then(|store| store.list().map(|l| (store, l)))
            .ok()
            .and_then(|(store, list)| {
                let ckpt = list.last()?.clone();
                learner::PpoLearner::load_checkpoint(&store, &ckpt).ok()
            });
        if let Some((early, meta)) = oldest.filter(|(l, _)| l.version() < res.weights.version) {
            let note = stochastic_vs_deterministic(
                &out,
                &spec.scenario,
                "benchmark-early",
                &early.weights(),
                first_seed,
            )?;
            figure_notes.push(format!(
                "early checkpoint (policy v{}, {} env steps) of the same run, {note}",
                meta.policy_version, meta.env_steps
            ));
        }
    }
    if let Some((spec, res)) = specs
        .iter()
        .zip(&results)
        .find(|(s, _)| s.table_row.is_none() && s.scenario.name() == "bottleneck")
    {
        figure_notes.push(stochastic_vs_deterministic(
            &out,
            &spec.scenario,
            "bottleneck",
            &res.weights,
            first_seed,
        )?);
    }
    let fig_wall = fig_started.elapsed().as_secs_f64();

    let readme = readme(&ReadmeInputs {
        args,
        base: &base,
        specs: &specs,
        results: &results,
        seeds: &seeds,
        baselines: &list,
        table_md: &table_md,
        other_md: &other_md,
        notes: &figure_notes,
        walls: [
            train_wall,
            eval_wall,
            fig_wall,
            started.elapsed().as_secs_f64(),
        ],
    });
    report::write(&out.join("README.md"), &readme)?;
    print!("{table_md}");
    println!(
        "wrote {} in {:.0} s",
        out.display(),
        started.elapsed().as_secs_f64()
    );
    Ok(())
}

/// Trains every spec, `jobs` at a time, in the order given; results in the same order.
fn train_all(
    specs: &[RunSpec],
    base: &TrainConfig,
    out: &Path,
    jobs: usize,
    progress: &Progress,
) -> anyhow::Result<Vec<RunResult>> {
    let next = AtomicUsize::new(0);
    let failed = AtomicBool::new(false);
    let slots: Mutex<Vec<Option<anyhow::Result<RunResult>>>> =
        Mutex::new((0..specs.len()).map(|_| None).collect());
    let finished = AtomicUsize::new(0);
    std::thread::scope(|scope| {
        for _ in 0..jobs.min(specs.len()) {
            scope.spawn(|| {
                loop {
                    if failed.load(Ordering::Relaxed) {
                        break;
                    }
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(spec) = specs.get(i) else { break };
                    let res = train_one(spec, base, out, progress);
                    if res.is_err() {
                        failed.store(true, Ordering::Relaxed);
                    }
                    if let Ok(r) = &res {
                        let k = finished.fetch_add(1, Ordering::Relaxed) + 1;
                        progress.println(&format!(
                            "[{k}/{}] {} trained: {} env steps in {:.0} s",
                            specs.len(),
                            spec.id,
                            r.env_steps,
                            r.wall_time_s
                        ));
                    }
                    slots.lock().unwrap_or_else(|e| e.into_inner())[i] = Some(res);
                }
            });
        }
    });
    let slots = slots.into_inner().unwrap_or_else(|e| e.into_inner());
    let mut results = Vec::with_capacity(specs.len());
    for (spec, slot) in specs.iter().zip(slots) {
        match slot {
            Some(Ok(r)) => results.push(r),
            Some(Err(e)) => return Err(e.context(format!("training run {}", spec.id))),
            None => anyhow::bail!(
                "training run {} did not run (an earlier run failed)",
                spec.id
            ),
        }
    }
    Ok(results)
}

/// Trains one run in `<out>/runs/<id>` (resuming from its checkpoints if any).
fn train_one(
    spec: &RunSpec,
    base: &TrainConfig,
    out: &Path,
    progress: &Progress,
) -> anyhow::Result<RunResult> {
    let dir = out.join("runs").join(&spec.id);
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let scenario_path = dir.join("scenario.toml");
    let text = spec.scenario.to_toml_string();
    // Resuming a run against a changed scenario would mix two problems in one policy.
    if let Ok(old) = std::fs::read_to_string(&scenario_path)
        && old != text
    {
        return Err(UsageError(format!(
            "{} differs from the scenario this invocation would train on: the run was started on \
             another scenario (or build); use a fresh --out",
            scenario_path.display()
        ))
        .into());
    }
    report::write(&scenario_path, &text)?;
    let cfg = TrainConfig {
        scenario: scenario_path.display().to_string(),
        seed: spec.seed,
        // The run's weights are in its scenario file (Table 1's row or the scenario's own).
        reward_weights: None,
        ..base.clone()
    };
    report::write(&dir.join("train.toml"), &cfg.to_toml_string())?;
    let curve_path = dir.join("curve.csv");
    let fresh = !curve_path.exists();
    let mut curve_file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&curve_path)
        .with_context(|| format!("opening {}", curve_path.display()))?;
    if fresh {
        writeln!(
            curve_file,
            "version,env_steps,mean_episode_return,eval_return,approx_kl,action_std,wall_time_s"
        )
        .with_context(|| format!("writing {}", curve_path.display()))?;
    }
    let batch = (cfg.n_envs * cfg.rollout_steps) as u64;
    let expected = cfg.total_env_steps.div_ceil(batch) * batch;
    let mut counted = 0u64;
    let mut last_steps: Option<u64> = None;
    let mut write_error = None;
    let mut on_update = |r: &UpdateReport| {
        let delta = match last_steps {
            Some(prev) => r.env_steps.saturating_sub(prev),
            None => r.stats.samples as u64,
        };
        last_steps = Some(r.env_steps);
        let delta = delta.min(expected.saturating_sub(counted));
        counted += delta;
        progress.inc(delta);
        let opt = |x: Option<f64>| x.map(|v| v.to_string()).unwrap_or_default();
        if let Err(e) = writeln!(
            curve_file,
            "{},{},{},{},{},{},{}",
            r.version,
            r.env_steps,
            opt(r.mean_episode_return),
            opt(r.eval_return),
            r.stats.approx_kl,
            r.stats.action_std,
            r.wall_time_s
        ) {
            write_error.get_or_insert(e);
        }
    };
    let scenario = run::scenario::load(&cfg.scenario)?;
    let outcome = learner::train_local_with(
        &cfg,
        scenario,
        Some(&dir),
        learner::Limits::default(),
        &mut on_update,
    )
    .with_context(|| format!("training {}", dir.display()))?;
    progress.inc(expected.saturating_sub(counted));
    if let Some(e) = write_error {
        return Err(anyhow::Error::new(e).context(format!("writing {}", curve_path.display())));
    }
    drop(curve_file);
    Ok(RunResult {
        weights: outcome.weights,
        wall_time_s: outcome.wall_time_s,
        env_steps: outcome.env_steps,
        curve: read_curve(&curve_path)?,
        resumed_finished: counted == 0,
    })
}

/// (env steps, mean training return) from a run's curve.csv.
fn read_curve(path: &Path) -> anyhow::Result<Vec<(f64, f64)>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    Ok(text
        .lines()
        .skip(1)
        .filter_map(|l| {
            let mut f = l.split(',');
            let _version = f.next()?;
            let steps: f64 = f.next()?.parse().ok()?;
            let ret: f64 = f.next()?.parse().ok()?;
            Some((steps, ret))
        })
        .collect())
}

fn evaluations_csv(rows: &[(String, Option<u64>, ControllerEval)]) -> String {
    let mut s = String::from("controller,training_seed,episodes");
    for m in eval::METRICS {
        let _ = write!(s, ",{}", m.key());
    }
    s.push('\n');
    for (name, seed, ev) in rows {
        let _ = write!(
            s,
            "{name},{},{}",
            seed.map(|x| x.to_string()).unwrap_or_default(),
            ev.episodes.len()
        );
        for m in eval::METRICS {
            let _ = write!(s, ",{}", ev.mean(m));
        }
        s.push('\n');
    }
    s
}

fn other_scenario_md(sc: &Scenario, rows: &[ControllerEval]) -> String {
    let mut s = format!("### {}\n\nReturns under {}.\n\n", sc.name(), sc.reward());
    s.push_str("| controller | Avg. flux | Min flux | Ego speed | Avg. speed | Avg. deviation (std) | Speed TV | Throughput | Travel time | Delay | Fuel [L] | Return |\n");
    s.push_str("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n");
    let base = rows.iter().find(|r| r.name == "no-control");
    let metrics = [
        Metric::AvgFlux,
        Metric::MinFlux,
        Metric::EgoSpeed,
        Metric::AvgSpeed,
        Metric::SpeedStd,
        Metric::SpeedTv,
        Metric::Throughput,
        Metric::TravelTime,
        Metric::Delay,
        Metric::Fuel,
        Metric::Return,
    ];
    for r in rows {
        let _ = write!(s, "| {} |", r.name);
        for m in metrics {
            let v = r.mean(m);
            match base.filter(|b| b.name != r.name && m != Metric::Return) {
                Some(b) => {
                    let b = b.mean(m);
                    let _ = write!(s, " {v:.4} ({:+.1}%) |", 100.0 * (v - b) / b);
                }
                None => {
                    let _ = write!(s, " {v:.4} |");
                }
            }
        }
        s.push('\n');
    }
    s.push_str("\nIn parentheses: change against no control.\n\n");
    s
}

/// Records one episode and writes `diagrams/<name>/` and `figures/time_space_<name>.png`.
fn diagram(
    out: &Path,
    scenario: &Scenario,
    name: &str,
    seed: u64,
    controller: &mut dyn FnMut(&[f32], &mut [f32]),
) -> anyhow::Result<EpisodeRecord> {
    let record = sim::run_episode(scenario, seed, controller)
        .with_context(|| format!("simulating {name}"))?;
    let dir = out.join("diagrams").join(name);
    run::render::write_outputs(&dir, scenario, &record, seed, name)?;
    let png = out.join("figures").join(format!("time_space_{name}.png"));
    std::fs::copy(dir.join("time_space.png"), &png)
        .with_context(|| format!("copying to {}", png.display()))?;
    Ok(record)
}

/// Learning curves: mean training return against env steps per configuration (Table 1's when
/// `table1`, else the other scenarios), with the min-max band over training seeds.
fn learning_curves(
    path: &Path,
    specs: &[RunSpec],
    results: &[RunResult],
    table1: bool,
) -> anyhow::Result<()> {
    let mut groups: Vec<(String, Vec<&RunResult>)> = Vec::new();
    for (spec, res) in specs.iter().zip(results) {
        if spec.table_row.is_some() != table1 {
            continue;
        }
        let label = if table1 {
            report::weights_label(&spec.weights)
        } else {
            spec.scenario.name().to_string()
        };
        match groups.iter_mut().find(|(l, _)| *l == label) {
            Some((_, v)) => v.push(res),
            None => groups.push((label, vec![res])),
        }
    }
    // (label, mean curve, min-max band) per configuration.
    type Curve = (String, Vec<(f64, f64)>, Vec<(f64, f64, f64)>);
    let mut data: Vec<Curve> = Vec::new();
    for (label, runs) in &groups {
        let n = runs.iter().map(|r| r.curve.len()).min().unwrap_or(0);
        let mut mean = Vec::with_capacity(n);
        let mut band = Vec::with_capacity(n);
        for i in 0..n {
            let x = runs[0].curve[i].0;
            let ys: Vec<f64> = runs.iter().map(|r| r.curve[i].1).collect();
            let m = ys.iter().sum::<f64>() / ys.len() as f64;
            let lo = ys.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = ys.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            mean.push((x, m));
            band.push((x, lo, hi));
        }
        let label = if runs.len() > 1 {
            format!("{label} (mean, min-max over {} seeds)", runs.len())
        } else {
            label.clone()
        };
        data.push((label, mean, band));
    }
    if data.iter().all(|(_, m, _)| m.is_empty()) {
        return Ok(());
    }
    let lines: Vec<Line<'_>> = data
        .iter()
        .map(|(l, m, b)| Line {
            label: l.clone(),
            points: m,
            band: Some(b),
        })
        .collect();
    let title = if table1 {
        "Learning curves, benchmark (training episodes, stochastic policy)"
    } else {
        "Learning curves, other scenarios"
    };
    plot::line_chart_png(
        path,
        title,
        ("env steps", "mean episode return (last 32 episodes)"),
        &lines,
        (900, 520),
    )?;
    Ok(())
}

/// Total variation in time of a sequence (how much a speed profile oscillates).
fn time_tv(xs: &[f64]) -> f64 {
    xs.windows(2).map(|w| (w[1] - w[0]).abs()).sum()
}

/// Runs the stochastic and the deterministic policy on one episode, writes both diagrams and the
/// AV speed profiles; returns a sentence for the README.
fn stochastic_vs_deterministic(
    out: &Path,
    scenario: &Scenario,
    tag: &str,
    weights: &PolicyWeights,
    seed: u64,
) -> anyhow::Result<String> {
    let policy = Policy::from_weights(weights)?;
    let stoch = diagram(
        out,
        scenario,
        &format!("{tag}-stochastic"),
        seed,
        &mut eval::policy_controller(&policy, ActMode::Stochastic, seed),
    )?;
    let det = diagram(
        out,
        scenario,
        &format!("{tag}-deterministic"),
        seed,
        &mut eval::policy_controller(&policy, ActMode::Deterministic, seed),
    )?;
    let speed = |r: &EpisodeRecord| -> Vec<(f64, f64)> {
        r.avs
            .iter()
            .filter(|s| s.av == 0)
            .map(|s| (s.t, s.speed / r.v_max))
            .collect()
    };
    let (ps, pd) = (speed(&stoch), speed(&det));
    let lines = [
        Line {
            label: "stochastic (sampled actions)".into(),
            points: &ps,
            band: None,
        },
        Line {
            label: "deterministic (mean action)".into(),
            points: &pd,
            band: None,
        },
    ];
    let png = out
        .join("figures")
        .join(format!("{tag}_stochastic_vs_deterministic_speed.png"));
    let title = format!("AV 0 speed, {} (seed {seed})", scenario.name());
    plot::line_chart_png(
        &png,
        &title,
        ("time", "AV speed / V_max"),
        &lines,
        (900, 420),
    )?;
    let tv = |p: &[(f64, f64)]| time_tv(&p.iter().map(|x| x.1).collect::<Vec<_>>());
    Ok(format!(
        "{} (`{tag}`): AV speed total variation in time {:.3} (stochastic) vs {:.3} (deterministic); episode return {:.3} vs {:.3}.",
        scenario.name(),
        tv(&ps),
        tv(&pd),
        stoch.summary.episode_return,
        det.summary.episode_return
    ))
}

struct ReadmeInputs<'a> {
    args: &'a PaperArgs,
    base: &'a TrainConfig,
    specs: &'a [RunSpec],
    results: &'a [RunResult],
    seeds: &'a [u64],
    baselines: &'a [run::eval::baselines::Baseline],
    table_md: &'a str,
    other_md: &'a str,
    notes: &'a [String],
    /// Seconds: training, evaluation, figures, total.
    walls: [f64; 4],
}

/// `YYYY-MM-DD HH:MM:SS UTC` of a Unix time (Howard Hinnant's civil-from-days).
fn utc(secs: u64) -> String {
    let days = (secs / 86_400) as i64;
    let rem = secs % 86_400;
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}-{m:02}-{d:02} {:02}:{:02}:{:02} UTC",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

fn rustc_version() -> String {
    std::process::Command::new("rustc")
        .arg("--version")
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .unwrap_or_else(|| "unknown (rustc not on PATH at run time)".into())
}

fn readme(r: &ReadmeInputs<'_>) -> String {
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    let command: Vec<String> = std::env::args().collect();
    let mut s = String::from("# Reproduction of the paper's Table 1 and figures\n\n");
    let _ = writeln!(s, "Produced by `{}` on {}.\n", command.join(" "), utc(now));
    let _ = writeln!(
        s,
        "- wavebreak {} (`learner` binary), {}; {} CPU thread(s) available, {} training job(s) at a time.",
        env!("CARGO_PKG_VERSION"),
        rustc_version(),
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1),
        r.args.jobs
    );
    let [train, ev, fig, total] = r.walls;
    let _ = writeln!(
        s,
        "- Wall time: {total:.0} s in all (training {train:.0} s, evaluation {ev:.0} s, figures {fig:.0} s)."
    );
    let _ = writeln!(
        s,
        "- Training: {} runs, single-process `learner::train_local`, {} env steps each ({} envs x {} steps per batch), final policy evaluated (not the best checkpoint). Seeds 1..={} per Table 1 configuration; one seed for each other scenario.",
        r.specs.len(),
        r.base.total_env_steps,
        r.base.n_envs,
        r.base.rollout_steps,
        r.args.seeds
    );
    let _ = writeln!(
        s,
        "- Evaluation: deterministic policy (the Gaussian's mean), {} held-out episodes, seeds {}..={} (disjoint from training, see `run/src/eval/mod.rs`).",
        r.seeds.len(),
        r.seeds[0],
        r.seeds[r.seeds.len() - 1]
    );
    s.push_str("- Baselines:\n");
    for b in r.baselines {
        let _ = writeln!(s, "  - `{}`: {}", b.name(), b.describe());
    }
    let reused = r.results.iter().filter(|x| x.resumed_finished).count();
    if reused > 0 {
        let _ = writeln!(
            s,
            "- {reused} of the {} training runs were already finished in this folder and were not retrained by this invocation: the wall time above excludes their training; their own training wall times (from their checkpoints) are in the table below.",
            r.results.len()
        );
    }
    s.push_str("\n## Training runs\n\n| run | env steps | wall time (s) | final mean training return |\n|---|---:|---:|---:|\n");
    for (spec, res) in r.specs.iter().zip(r.results) {
        let last = res
            .curve
            .last()
            .map(|c| format!("{:.3}", c.1))
            .unwrap_or_else(|| "–".into());
        let _ = writeln!(
            s,
            "| {} | {} | {:.0} | {last} |",
            spec.id, res.env_steps, res.wall_time_s
        );
    }
    s.push('\n');
    s.push_str(r.table_md);
    if !r.other_md.is_empty() {
        s.push_str("\n## Other scenarios (one training seed, default weights)\n\n");
        s.push_str(r.other_md);
    }
    s.push_str("\n## Figures\n\n");
    s.push_str("- `figures/time_space_no-control.png`, `figures/time_space_rule.png`, `figures/time_space_ppo-*.png`: density with the AV trajectory, first held-out seed, training seed 1.\n");
    s.push_str("- `figures/learning_curves.png` (and `learning_curves_other.png`): mean return of the last 32 training episodes against env steps.\n");
    s.push_str("- `figures/<tag>_stochastic_vs_deterministic_speed.png` with `figures/time_space_*-stochastic.png` / `*-deterministic.png`: the same policy sampling its actions or taking the mean.\n");
    for n in r.notes {
        let _ = writeln!(s, "  - {n}");
    }
    s.push_str("\n## Training configuration (base; scenario, seed set per run)\n\n```toml\n");
    s.push_str(&r.base.to_toml_string());
    s.push_str("```\n");
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn utc_formats_known_dates() {
        assert_eq!(utc(0), "1970-01-01 00:00:00 UTC");
        assert_eq!(utc(1_700_000_000), "2023-11-14 22:13:20 UTC");
    }

    #[test]
    fn scenario_lists_parse() {
        assert!(parse_scenarios("none").is_empty());
        assert_eq!(
            parse_scenarios("bottleneck, incident"),
            vec!["bottleneck", "incident"]
        );
    }
}
