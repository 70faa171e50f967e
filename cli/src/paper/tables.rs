//! The evaluation of the reproduction on the held-out seeds and its tables: Table 1's layout
//! (`table.md`, `table.csv`, `evaluations.csv`) and the other scenarios against their baselines
//! (`other_scenarios.md`, `.csv`).

use std::fmt::Write as _;
use std::path::Path;

use learner::Policy;
use run::eval::report::{self, TableEntry};
use run::eval::{self, ControllerEval, Metric, baselines::Baseline};
use run::progress::Progress;
use sim::Scenario;

use super::{Plan, RunResult, TABLE1_WEIGHTS, table1_name};

/// The tables' Markdown, for the README.
pub(super) struct Tables {
    /// Table 1's layout, relative changes and the returns against no control.
    pub(super) table_md: String,
    /// The other scenarios' tables (empty when none was trained).
    pub(super) other_md: String,
}

/// Evaluates every controller on `seeds` and writes the tables into `out`.
pub(super) fn evaluate(
    plan: &Plan,
    results: &[RunResult],
    seeds: &[u64],
    training_seeds: u64,
    out: &Path,
) -> anyhow::Result<Tables> {
    // Episodes: the baselines on the benchmark; per Table 1 row no control under its weights and
    // each training seed's policy; per other scenario its baselines and its policy.
    let n_list = plan.baselines.len() as u64;
    let others = plan.specs.iter().filter(|s| s.table_row.is_none()).count() as u64;
    let eval_units = seeds.len() as u64
        * (n_list + TABLE1_WEIGHTS.len() as u64 * (1 + training_seeds) + others * (n_list + 1));
    let progress = Progress::new("paper evaluation", eval_units, "episodes");
    progress.println(&format!("evaluating on {} held-out seeds", seeds.len()));
    let table_md = table1(plan, results, seeds, training_seeds, out, &progress)?;
    let other_md = other_scenarios(plan, results, seeds, out, &progress)?;
    progress.finish();
    Ok(Tables { table_md, other_md })
}

/// Table 1: the baselines and every training seed's policy per row of weights; writes
/// `table.csv`, `table.md` and `evaluations.csv` and returns `table.md`'s text.
fn table1(
    plan: &Plan,
    results: &[RunResult],
    seeds: &[u64],
    training_seeds: u64,
    out: &Path,
    progress: &Progress,
) -> anyhow::Result<String> {
    let mut entries: Vec<TableEntry> =
        eval::evaluate_baselines_with_progress(&plan.benchmark, &plan.baselines, seeds, progress)?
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
        let scenario = plan.benchmark.with_reward_weights(*w);
        let nc_w = eval::evaluate_baselines_with_progress(
            &scenario,
            &[Baseline::NoControl],
            seeds,
            progress,
        )?
        .remove(0)
        .mean(Metric::Return);
        let mut per_seed = Vec::new();
        for (spec, res) in plan
            .specs
            .iter()
            .zip(results)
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
                seeds,
                progress,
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
    let mut table_md = report::table_md(&entries, seeds.len(), training_seeds as usize);
    table_md.push('\n');
    table_md.push_str(&returns_md);
    report::write(&out.join("table.md"), &table_md)?;
    report::write(
        &out.join("evaluations.csv"),
        &evaluations_csv(&per_seed_rows),
    )?;
    Ok(table_md)
}

/// The other scenarios: each one's baselines and its policy, with relative changes; writes
/// `other_scenarios.md` and `.csv` when there are any and returns the Markdown.
fn other_scenarios(
    plan: &Plan,
    results: &[RunResult],
    seeds: &[u64],
    out: &Path,
    progress: &Progress,
) -> anyhow::Result<String> {
    let mut other_md = String::new();
    let mut other_csv = String::new();
    let _ = write!(other_csv, "scenario,controller,reward");
    for m in eval::METRICS {
        let _ = write!(other_csv, ",{}", m.key());
    }
    other_csv.push('\n');
    for (spec, res) in plan
        .specs
        .iter()
        .zip(results)
        .filter(|(s, _)| s.table_row.is_none())
    {
        let sc = &spec.scenario;
        let mut rows =
            eval::evaluate_baselines_with_progress(sc, &plan.baselines, seeds, progress)?;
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
            seeds,
            progress,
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
    Ok(other_md)
}

/// `evaluations.csv`: every (controller, training seed) row behind the table, every metric.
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

/// One other scenario's table: every controller, its change against no control.
fn other_scenario_md(sc: &Scenario, rows: &[ControllerEval]) -> String {
    let mut s = format!("### {}\n\nReturns under {}.\n\n", sc.name(), sc.reward());
    let metrics = report::TABLE_COLUMNS
        .iter()
        .copied()
        .chain([Metric::Return]);
    s.push_str("| controller |");
    for m in metrics.clone() {
        let _ = write!(s, " {} |", m.label());
    }
    s.push_str("\n|---|");
    for _ in metrics.clone() {
        s.push_str("---:|");
    }
    s.push('\n');
    let base = rows.iter().find(|r| r.name == "no-control");
    for r in rows {
        let _ = write!(s, "| {} |", r.name);
        for m in metrics.clone() {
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
