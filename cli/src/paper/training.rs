//! The training runs of the reproduction, `--jobs` at a time, each in `<out>/runs/<id>/`.

use std::io::Write as _;
use std::path::Path;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use anyhow::Context as _;
use learner::{TrainConfig, UpdateReport};
use run::eval::report;
use run::progress::Progress;

use super::{RunResult, RunSpec};
use crate::UsageError;

/// Trains every spec, `jobs` at a time, in the order given; results in the same order.
pub(crate) fn train_all(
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
