//! The report's README.md: how it was produced (command, versions, wall times, settings), the
//! training runs, the tables and the figures.

use std::fmt::Write as _;

use learner::TrainConfig;

use super::{PaperArgs, RunResult, RunSpec};

/// What the README reports.
pub(super) struct ReadmeInputs<'a> {
    pub(super) args: &'a PaperArgs,
    pub(super) base: &'a TrainConfig,
    pub(super) specs: &'a [RunSpec],
    pub(super) results: &'a [RunResult],
    pub(super) seeds: &'a [u64],
    pub(super) baselines: &'a [run::eval::baselines::Baseline],
    pub(super) table_md: &'a str,
    pub(super) other_md: &'a str,
    pub(super) notes: &'a [String],
    /// Seconds: training, evaluation, figures, total.
    pub(super) walls: [f64; 4],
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

/// The README's text.
pub(super) fn readme(r: &ReadmeInputs<'_>) -> String {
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
        "- Training: {} runs, single-process `learner::train_local_with`, {} env steps each ({} envs x {} steps per batch), final policy evaluated (not the best checkpoint). Seeds 1..={} per Table 1 configuration; one seed for each other scenario.",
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
}
