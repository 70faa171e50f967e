//! The report's figures: time-space diagrams (with the data behind them), learning curves, and
//! the same policy sampling its actions or taking the mean.

use std::path::Path;

use anyhow::Context as _;
use learner::{ActMode, Policy, PolicyWeights};
use run::eval::{self, baselines::Baseline, report};
use run::plot::{self, Line};
use sim::{EpisodeRecord, Scenario};

use super::{HEADLINE_WEIGHTS, Plan, RunResult, RunSpec, table1_name};

/// Draws every figure of the report on the first held-out seed; returns the notes of the
/// stochastic-against-deterministic figures for the README.
pub(super) fn draw(
    plan: &Plan,
    results: &[RunResult],
    first_seed: u64,
    out: &Path,
) -> anyhow::Result<Vec<String>> {
    diagrams(plan, results, first_seed, out)?;
    let figures = out.join("figures");
    learning_curves(
        &figures.join("learning_curves.png"),
        &plan.specs,
        results,
        true,
    )?;
    if plan.specs.iter().any(|s| s.table_row.is_none()) {
        learning_curves(
            &figures.join("learning_curves_other.png"),
            &plan.specs,
            results,
            false,
        )?;
    }
    stochastic_notes(plan, results, first_seed, out)
}

/// The time-space diagrams: the benchmark's baselines, Table 1's policies (training seed 1),
/// and every other scenario without control and under its policy.
fn diagrams(plan: &Plan, results: &[RunResult], first_seed: u64, out: &Path) -> anyhow::Result<()> {
    let benchmark = &plan.benchmark;
    let nc = Baseline::NoControl;
    diagram(
        out,
        benchmark,
        "no-control",
        first_seed,
        &mut nc.controller(benchmark),
    )?;
    if let Some(rule) = plan
        .baselines
        .iter()
        .find(|b| matches!(b, Baseline::Rule(_)))
    {
        diagram(
            out,
            benchmark,
            "rule",
            first_seed,
            &mut rule.controller(benchmark),
        )?;
    }
    for (spec, res) in plan
        .specs
        .iter()
        .zip(results)
        .filter(|(s, _)| s.table_row.is_some() && s.seed == 1)
    {
        let policy = Policy::from_weights(&res.weights)?;
        diagram(
            out,
            &spec.scenario,
            &table1_name(&spec.weights),
            first_seed,
            &mut learner::deterministic_controller(&policy),
        )?;
    }
    for (spec, res) in plan
        .specs
        .iter()
        .zip(results)
        .filter(|(s, _)| s.table_row.is_none())
    {
        let sc = &spec.scenario;
        diagram(
            out,
            sc,
            &format!("{}-no-control", sc.name()),
            first_seed,
            &mut nc.controller(sc),
        )?;
        let policy = Policy::from_weights(&res.weights)?;
        diagram(
            out,
            sc,
            &format!("{}-ppo", sc.name()),
            first_seed,
            &mut learner::deterministic_controller(&policy),
        )?;
    }
    Ok(())
}

/// Stochastic against deterministic: the headline configuration's first seed on the benchmark
/// (and its oldest kept checkpoint), and the bottleneck policy (the paper's figure) when it was
/// trained.
fn stochastic_notes(
    plan: &Plan,
    results: &[RunResult],
    first_seed: u64,
    out: &Path,
) -> anyhow::Result<Vec<String>> {
    let mut notes = Vec::new();
    let runs = || plan.specs.iter().zip(results);
    let headline = runs()
        .find(|(s, _)| s.table_row.is_some() && s.weights == HEADLINE_WEIGHTS && s.seed == 1)
        .or_else(|| runs().find(|(s, _)| s.table_row.is_some()));
    if let Some((spec, res)) = headline {
        notes.push(stochastic_vs_deterministic(
            out,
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
                out,
                &spec.scenario,
                "benchmark-early",
                &early.weights(),
                first_seed,
            )?;
            notes.push(format!(
                "early checkpoint (policy v{}, {} env steps) of the same run, {note}",
                meta.policy_version, meta.env_steps
            ));
        }
    }
    if let Some((spec, res)) =
        runs().find(|(s, _)| s.table_row.is_none() && s.scenario.name() == "bottleneck")
    {
        notes.push(stochastic_vs_deterministic(
            out,
            &spec.scenario,
            "bottleneck",
            &res.weights,
            first_seed,
        )?);
    }
    Ok(notes)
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
