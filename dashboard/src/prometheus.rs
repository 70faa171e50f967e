//! `/metrics`: the status in the Prometheus text exposition format (version 0.0.4).

use std::fmt::Write;

use crate::status::Status;

/// Content type of [`prometheus_text`]'s output.
pub const CONTENT_TYPE: &str = "text/plain; version=0.0.4; charset=utf-8";

/// Renders `status` as Prometheus text: every family has `# HELP` and `# TYPE`, counters end in
/// `_total`, and the PPO gauges (losses, KL, ...) carry the newest update's values (no sample
/// before the first update).
pub fn prometheus_text(status: &Status) -> String {
    let mut out = String::with_capacity(4096);
    let mut m = Metrics { out: &mut out };

    run_families(&mut m, status);
    worker_families(&mut m, status);
    lag_families(&mut m, status);
    update_families(&mut m, status);
    out
}

/// The run: its identity, the counters of steps, batches, rejects and updates, the policy
/// version and the throughput.
fn run_families(m: &mut Metrics<'_>, status: &Status) {
    m.family(
        "wavebreak_run_info",
        "gauge",
        "Constant 1, labelled with the run's name and training mode.",
    );
    m.sample(
        "wavebreak_run_info",
        &[("run", &status.run_name), ("mode", &status.mode)],
        1.0,
    );
    m.simple(
        "wavebreak_start_time_seconds",
        "gauge",
        "When the run started, seconds since the Unix epoch.",
        status.started_unix,
    );
    m.simple(
        "wavebreak_env_steps_total",
        "counter",
        "Environment steps consumed by the learner.",
        status.env_steps as f64,
    );
    m.simple(
        "wavebreak_batches_total",
        "counter",
        "Rollout batches accepted.",
        status.batches_accepted as f64,
    );
    m.family(
        "wavebreak_rejected_batches_total",
        "counter",
        "Rollout batches rejected, by reason.",
    );
    for (reason, n) in &status.rejects {
        m.sample(
            "wavebreak_rejected_batches_total",
            &[("reason", reason)],
            *n as f64,
        );
    }
    m.simple(
        "wavebreak_quarantined_workers",
        "gauge",
        "Worker names in quarantine (their batches were rejected repeatedly).",
        status.quarantined.len() as f64,
    );
    m.simple(
        "wavebreak_updates_total",
        "counter",
        "PPO updates recorded (the newest update's policy version).",
        status.last_update().map_or(0.0, |u| u.version as f64),
    );
    m.simple(
        "wavebreak_policy_version",
        "gauge",
        "Version of the newest policy published to the workers.",
        status.policy_version as f64,
    );
    m.simple(
        "wavebreak_env_steps_per_second",
        "gauge",
        "Environment-step throughput over all workers.",
        status.env_steps_per_sec,
    );
}

/// The workers: how many, by state, and each one's throughput and batches.
fn worker_families(m: &mut Metrics<'_>, status: &Status) {
    m.simple(
        "wavebreak_workers",
        "gauge",
        "Workers known to the registry.",
        status.workers.len() as f64,
    );
    m.family(
        "wavebreak_workers_by_state",
        "gauge",
        "Workers known to the registry, by state.",
    );
    let mut states = std::collections::BTreeMap::<&str, u64>::new();
    for w in &status.workers {
        *states.entry(w.state.as_str()).or_default() += 1;
    }
    for (state, n) in states {
        m.sample("wavebreak_workers_by_state", &[("state", state)], n as f64);
    }
    m.family(
        "wavebreak_worker_steps_per_second",
        "gauge",
        "Environment-step throughput of each worker.",
    );
    for w in &status.workers {
        let id = w.id.to_string();
        m.sample(
            "wavebreak_worker_steps_per_second",
            &[("worker", &w.name), ("id", &id)],
            w.steps_per_sec,
        );
    }
    m.family(
        "wavebreak_worker_batches_total",
        "counter",
        "Rollout batches accepted from each worker.",
    );
    for w in &status.workers {
        let id = w.id.to_string();
        m.sample(
            "wavebreak_worker_batches_total",
            &[("worker", &w.name), ("id", &id)],
            w.batches as f64,
        );
    }
}

/// The policy-version lag of the batches.
fn lag_families(m: &mut Metrics<'_>, status: &Status) {
    m.simple(
        "wavebreak_batch_lag_last",
        "gauge",
        "Policy-version lag of the newest batch.",
        status.batch_lag.last as f64,
    );
    m.simple(
        "wavebreak_batch_lag_mean",
        "gauge",
        "Mean policy-version lag of recent batches.",
        status.batch_lag.mean,
    );
    m.simple(
        "wavebreak_batch_lag_max",
        "gauge",
        "Largest policy-version lag of recent batches.",
        status.batch_lag.max as f64,
    );
}

/// The newest update's PPO gauges and the newest evaluation.
fn update_families(m: &mut Metrics<'_>, status: &Status) {
    let last = status.last_update();
    for (field, help) in [
        ("mean_return", "Mean episode return of the newest update."),
        ("min_flux", "Mean min_flux of the newest update's episodes."),
        (
            "avg_speed",
            "Mean average speed of the newest update's episodes.",
        ),
        (
            "speed_tv",
            "Mean speed total variation of the newest update's episodes.",
        ),
        ("policy_loss", "Policy loss of the newest update."),
        ("value_loss", "Value loss of the newest update."),
        ("entropy", "Policy entropy of the newest update."),
        ("approx_kl", "Approximate KL of the newest update."),
        ("clip_frac", "Clip fraction of the newest update."),
        (
            "explained_variance",
            "Explained variance of the newest update.",
        ),
        (
            "grad_norm",
            "Gradient norm (before clipping) of the newest update.",
        ),
        ("learning_rate", "Learning rate of the newest update."),
    ] {
        let name = format!("wavebreak_{field}");
        m.family(&name, "gauge", help);
        if let Some(v) = last.and_then(|u| u.scalars().into_iter().find(|(f, _)| *f == field)) {
            m.sample(&name, &[], v.1);
        }
    }
    if let Some(e) = &status.latest_eval {
        m.simple(
            "wavebreak_eval_policy_version",
            "gauge",
            "Policy version of the newest evaluation.",
            e.version as f64,
        );
        m.simple(
            "wavebreak_eval_mean_return",
            "gauge",
            "Mean episode return of the newest evaluation.",
            e.mean_return,
        );
    }
}

struct Metrics<'a> {
    out: &'a mut String,
}

impl Metrics<'_> {
    fn family(&mut self, name: &str, kind: &str, help: &str) {
        let _ = writeln!(self.out, "# HELP {name} {}", escape_help(help));
        let _ = writeln!(self.out, "# TYPE {name} {kind}");
    }

    fn sample(&mut self, name: &str, labels: &[(&str, &str)], value: f64) {
        self.out.push_str(name);
        if !labels.is_empty() {
            self.out.push('{');
            for (i, (k, v)) in labels.iter().enumerate() {
                if i > 0 {
                    self.out.push(',');
                }
                let _ = write!(self.out, "{k}=\"{}\"", escape_label(v));
            }
            self.out.push('}');
        }
        let _ = writeln!(self.out, " {}", format_value(value));
    }

    fn simple(&mut self, name: &str, kind: &str, help: &str, value: f64) {
        self.family(name, kind, help);
        self.sample(name, &[], value);
    }
}

/// A sample value as Prometheus writes it (`NaN`, `+Inf`, `-Inf` for the non-finite).
fn format_value(v: f64) -> String {
    if v.is_nan() {
        "NaN".into()
    } else if v == f64::INFINITY {
        "+Inf".into()
    } else if v == f64::NEG_INFINITY {
        "-Inf".into()
    } else {
        format!("{v}")
    }
}

fn escape_label(v: &str) -> String {
    let mut s = String::with_capacity(v.len());
    for c in v.chars() {
        match c {
            '\\' => s.push_str("\\\\"),
            '"' => s.push_str("\\\""),
            '\n' => s.push_str("\\n"),
            c => s.push(c),
        }
    }
    s
}

fn escape_help(v: &str) -> String {
    v.replace('\\', "\\\\").replace('\n', "\\n")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::status::{UpdateRow, WorkerRow};

    #[test]
    fn labels_are_escaped_and_values_formatted() {
        let mut st = Status::default();
        st.rejects.insert("bad \"shape\"\n\\".into(), 2);
        st.workers.push(WorkerRow {
            name: "w\"1".into(),
            state: "active".into(),
            steps_per_sec: f64::NAN,
            ..Default::default()
        });
        st.push_update(UpdateRow {
            version: 3,
            approx_kl: f64::INFINITY,
            ..Default::default()
        });
        let t = prometheus_text(&st);
        assert!(
            t.contains(r#"wavebreak_rejected_batches_total{reason="bad \"shape\"\n\\"} 2"#),
            "{t}"
        );
        assert!(t.contains(r#"worker="w\"1""#));
        assert!(t.contains("wavebreak_approx_kl +Inf"));
        assert!(t.contains("} NaN\n"));
        assert!(t.contains("wavebreak_updates_total 3\n"));
    }
}
