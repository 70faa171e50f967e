//! Tables of the evaluation and the paper reproduction: CSV and Markdown text, the paper's
//! Table 1, and relative changes against no control.
//!
//! Everything here turns numbers into text; nothing runs a simulation.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::Context as _;

use super::metrics::{ControllerEval, METRICS, Metric, mean_std};

/// The metric columns of Table 1's layout, in order: `table.csv`, `table.md` and the other
/// scenarios' tables of the paper pipeline all show these (from the one metric vocabulary,
/// [`learner::Metric`]).
pub const TABLE_COLUMNS: [Metric; 11] = [
    Metric::AvgFlux,
    Metric::MinFlux,
    Metric::EgoSpeed,
    Metric::AvgSpeed,
    Metric::SpeedStd,
    Metric::SpeedTv,
    Metric::Throughput,
    Metric::TravelTime,
    Metric::Delay,
    Metric::VehiclesServed,
    Metric::Fuel,
];

/// Header of `table.csv`: the controller, the weights and the deviation it was trained on, then
/// the [`TABLE_COLUMNS`] by their CSV keys.
pub fn table_csv_header() -> String {
    let mut s = String::from("controller,w1,w2,w3,deviation");
    for m in TABLE_COLUMNS {
        let _ = write!(s, ",{}", m.key());
    }
    s
}

/// One row of the paper's Table 1 (normalized units).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PaperRow {
    /// Reward weights, None for "No control".
    pub weights: Option<[f64; 3]>,
    /// Avg. flux.
    pub avg_flux: f64,
    /// Ego speed.
    pub ego_speed: f64,
    /// Avg. speed.
    pub avg_speed: f64,
    /// Avg. deviation: the paper calls it the deviation of speed; we compare it with the
    /// standard deviation of speed across vehicles (`speed_std`).
    pub deviation: f64,
}

/// The paper's Table 1 (Wang, Nick Zinat Matin & Delle Monache), as printed there.
pub const PAPER_TABLE1: [PaperRow; 5] = [
    PaperRow {
        weights: None,
        avg_flux: 0.2055,
        ego_speed: 0.3318,
        avg_speed: 0.3318,
        deviation: 0.1220,
    },
    PaperRow {
        weights: Some([0.2, 0.5, 0.3]),
        avg_flux: 0.2381,
        ego_speed: 0.2440,
        avg_speed: 0.3912,
        deviation: 0.0429,
    },
    PaperRow {
        weights: Some([0.2, 0.3, 0.5]),
        avg_flux: 0.2433,
        ego_speed: 0.2679,
        avg_speed: 0.4183,
        deviation: 0.0582,
    },
    PaperRow {
        weights: Some([0.1, 0.0, 0.9]),
        avg_flux: 0.2346,
        ego_speed: 0.2105,
        avg_speed: 0.3714,
        deviation: 0.0317,
    },
    PaperRow {
        weights: Some([0.9, 0.0, 0.1]),
        avg_flux: 0.1855,
        ego_speed: 0.2982,
        avg_speed: 0.2461,
        deviation: 0.0952,
    },
];

/// The paper's headline claims against no control, as fractions: min flux, avg speed, deviation.
pub const PAPER_CLAIMS: [(Metric, f64); 3] = [
    (Metric::MinFlux, 0.15),
    (Metric::AvgSpeed, 0.17),
    (Metric::SpeedStd, -0.35),
];

/// The paper's row for these weights, if Table 1 has one.
pub fn paper_row(weights: Option<[f64; 3]>) -> Option<&'static PaperRow> {
    PAPER_TABLE1.iter().find(|r| match (r.weights, weights) {
        (None, None) => true,
        (Some(a), Some(b)) => a.iter().zip(&b).all(|(x, y)| (x - y).abs() < 1e-9),
        _ => false,
    })
}

/// The paper's value of `m` in `row`, for the metrics Table 1 has a column for.
pub fn paper_value(row: &PaperRow, m: Metric) -> Option<f64> {
    match m {
        Metric::AvgFlux => Some(row.avg_flux),
        Metric::EgoSpeed => Some(row.ego_speed),
        Metric::AvgSpeed => Some(row.avg_speed),
        Metric::SpeedStd => Some(row.deviation),
        _ => None,
    }
}

/// Writes a text file, naming it in the error.
pub fn write(path: &Path, text: &str) -> anyhow::Result<()> {
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

/// Formats weights as `[0.2, 0.3, 0.5]`.
pub fn weights_label(w: &[f64; 3]) -> String {
    format!("[{}, {}, {}]", w[0], w[1], w[2])
}

/// `metrics.csv`: `controller,episodes,<metric>_mean,<metric>_std,...`, one row per controller.
pub fn metrics_csv(rows: &[ControllerEval]) -> String {
    let mut s = String::from("controller,episodes");
    for m in METRICS {
        let _ = write!(s, ",{k}_mean,{k}_std", k = m.key());
    }
    s.push('\n');
    for r in rows {
        let _ = write!(s, "{},{}", r.name, r.episodes.len());
        for m in METRICS {
            let (mean, std) = r.stats(m);
            let _ = write!(s, ",{mean},{std}");
        }
        s.push('\n');
    }
    s
}

/// `metrics.md`: a title line and a table of mean ± std per metric, one row per controller.
pub fn metrics_md(title: &str, rows: &[ControllerEval]) -> String {
    let mut s = format!(
        "# {title}\n\nMean ± standard deviation over episodes. Fluxes and speeds normalized; travel time and delay \
         in vehicles x time, served and queue in vehicles (the scenario's units); fuel in litres.\n\n| controller |"
    );
    for m in METRICS {
        let _ = write!(s, " {} |", m.label());
    }
    s.push_str("\n|---|");
    for _ in METRICS {
        s.push_str("---:|");
    }
    s.push('\n');
    for r in rows {
        let _ = write!(s, "| {} |", r.name);
        for m in METRICS {
            let (mean, std) = r.stats(m);
            let _ = write!(s, " {mean:.4} ± {std:.4} |");
        }
        s.push('\n');
    }
    s.push('\n');
    for r in rows {
        let _ = writeln!(s, "- `{}`: {}", r.name, r.description);
    }
    if let Some(base) = rows.iter().find(|r| r.name == "no-control") {
        s.push_str(&paired_md(base, rows));
    }
    s
}

/// Mean and standard error of the per-episode differences `m(a) - m(b)` over the episodes both
/// ran (the same seeds, in order), and how many of them `a` has the larger.
pub fn paired(a: &ControllerEval, b: &ControllerEval, m: Metric) -> (f64, f64, usize) {
    let d: Vec<f64> = a
        .episodes
        .iter()
        .zip(&b.episodes)
        .map(|(x, y)| m.get(x) - m.get(y))
        .collect();
    let n = d.len();
    if n == 0 {
        return (f64::NAN, f64::NAN, 0);
    }
    let (mean, std) = mean_std(&d);
    let se = if n > 1 {
        std / (n as f64).sqrt()
    } else {
        f64::NAN
    };
    (mean, se, d.iter().filter(|&&x| x > 0.0).count())
}

/// The metrics an operator reads first, in the paired comparison of `metrics.md`.
const OPERATOR_COLUMNS: [Metric; 5] = [
    Metric::SpeedStd,
    Metric::EgoSpeed,
    Metric::Throughput,
    Metric::TravelTime,
    Metric::Fuel,
];

/// The section of `metrics.md` that compares every controller with `base` episode by episode
/// (the same seeds): the return's paired difference and its standard error, the episodes won,
/// and the relative change of the metrics an operator reads.
fn paired_md(base: &ControllerEval, rows: &[ControllerEval]) -> String {
    let mut s = format!(
        "\n## Against `{}`, episode by episode (the same seeds)\n\nReturn: mean paired difference ± its \
         standard error, and the episodes with a higher return. The other columns: change of the mean.\n\n\
         | controller | Return diff | Better on |",
        base.name
    );
    for m in OPERATOR_COLUMNS {
        let _ = write!(s, " {} |", m.label());
    }
    s.push_str("\n|---|---:|---:|");
    for _ in OPERATOR_COLUMNS {
        s.push_str("---:|");
    }
    s.push('\n');
    for r in rows.iter().filter(|r| r.name != base.name) {
        let (d, se, better) = paired(r, base, Metric::Return);
        let _ = write!(
            s,
            "| {} | {d:+.4} ± {se:.4} | {better} of {} |",
            r.name,
            r.episodes.len().min(base.episodes.len())
        );
        for m in OPERATOR_COLUMNS {
            let b = base.mean(m);
            let _ = if b != 0.0 {
                write!(s, " {:+.1}% |", 100.0 * (r.mean(m) / b - 1.0))
            } else {
                write!(s, " - |")
            };
        }
        s.push('\n');
    }
    s
}

/// One controller of the reproduction: its evaluations, one per training seed (one for a
/// baseline, which has no training seed).
#[derive(Clone, Debug)]
pub struct TableEntry {
    /// Row name (`no-control`, `ppo-0.2-0.3-0.5`, ...).
    pub name: String,
    /// Reward weights (None for baselines).
    pub weights: Option<[f64; 3]>,
    /// The deviation term the weights' w3 multiplied in training (None for baselines).
    pub deviation: Option<sim::Deviation>,
    /// One evaluation per training seed.
    pub per_seed: Vec<ControllerEval>,
}

impl TableEntry {
    /// Mean over training seeds of the per-seed episode means.
    pub fn mean(&self, m: Metric) -> f64 {
        let xs: Vec<f64> = self.per_seed.iter().map(|e| e.mean(m)).collect();
        mean_std(&xs).0
    }

    /// Mean, min and max over training seeds of the relative change of `m` against `base`.
    pub fn relative_change(&self, m: Metric, base: f64) -> Spread {
        let xs: Vec<f64> = self
            .per_seed
            .iter()
            .map(|e| (e.mean(m) - base) / base)
            .collect();
        Spread::of(&xs)
    }
}

/// Mean, sample standard deviation, min and max of a few values.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Spread {
    /// Mean.
    pub mean: f64,
    /// Sample standard deviation (0 for one value).
    pub std: f64,
    /// Smallest value.
    pub min: f64,
    /// Largest value.
    pub max: f64,
}

impl Spread {
    /// The spread of `xs` (NaNs everywhere when empty).
    pub fn of(xs: &[f64]) -> Spread {
        let (mean, std) = mean_std(xs);
        let min = xs.iter().copied().fold(f64::INFINITY, f64::min);
        let max = xs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        if xs.is_empty() {
            return Spread {
                mean: f64::NAN,
                std: f64::NAN,
                min: f64::NAN,
                max: f64::NAN,
            };
        }
        Spread {
            mean,
            std,
            min,
            max,
        }
    }
}

/// `table.csv`: [`table_csv_header`], one row per controller, means over episodes and training
/// seeds; the weights are empty for baselines.
pub fn table_csv(entries: &[TableEntry]) -> String {
    let mut s = table_csv_header();
    s.push('\n');
    for e in entries {
        let w = match (e.weights, e.deviation) {
            (Some(w), Some(d)) => format!("{},{},{},{d}", w[0], w[1], w[2]),
            (Some(w), None) => format!("{},{},{},", w[0], w[1], w[2]),
            (None, _) => ",,,".to_string(),
        };
        let _ = write!(s, "{},{w}", e.name);
        for m in TABLE_COLUMNS {
            let _ = write!(s, ",{}", e.mean(m));
        }
        s.push('\n');
    }
    s
}

fn pct(x: f64) -> String {
    if x.is_finite() {
        format!("{:+.1}%", 100.0 * x)
    } else {
        "n/a".to_string()
    }
}

/// `table.md`: Table 1's layout, ours beside the paper's, then the relative changes against no
/// control with their spread over training seeds and the paper's claims.
pub fn table_md(entries: &[TableEntry], episodes: usize, seeds: usize) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "## Table 1: ours vs the paper\n\nOurs: mean over {episodes} held-out episodes and {seeds} training seed(s) \
         (deterministic policy); paper: Table 1. Normalized units, except travel time and delay \
         (vehicles x time) and fuel (litres). Avg. deviation: ours is the standard deviation of \
         speed across vehicles (`speed_std`, per vehicle); the total variation beside it.\n"
    );
    s.push_str("| controller | [w1, w2, w3] |");
    for m in TABLE_COLUMNS {
        match m {
            Metric::SpeedStd => s.push_str(" Avg. deviation, std (ours / paper) |"),
            _ if paper_value(&PAPER_TABLE1[0], m).is_some() => {
                let _ = write!(s, " {} (ours / paper) |", m.label());
            }
            _ => {
                let _ = write!(s, " {} |", m.label());
            }
        }
    }
    s.push_str("\n|---|---|");
    for _ in TABLE_COLUMNS {
        s.push_str("---:|");
    }
    s.push('\n');
    for e in entries {
        let paper = if e.name == "no-control" || e.weights.is_some() {
            paper_row(e.weights)
        } else {
            None
        };
        let w = match (e.weights, e.deviation) {
            (Some(w), Some(d)) => format!("{} {d}", weights_label(&w)),
            (Some(w), None) => weights_label(&w),
            (None, _) => "–".into(),
        };
        let _ = write!(s, "| {} | {w} |", e.name);
        for m in TABLE_COLUMNS {
            let ours = e.mean(m);
            let digits = if m == Metric::Fuel { 3 } else { 4 };
            if paper_value(&PAPER_TABLE1[0], m).is_some() {
                match paper.and_then(|p| paper_value(p, m)) {
                    Some(t) => {
                        let _ = write!(s, " {ours:.digits$} / {t:.4} |");
                    }
                    None => {
                        let _ = write!(s, " {ours:.digits$} / – |");
                    }
                }
            } else {
                let _ = write!(s, " {ours:.digits$} |");
            }
        }
        s.push('\n');
    }
    s.push('\n');
    s.push_str(&relative_md(entries));
    s
}

/// The columns of the relative changes: the paper's claims ([`PAPER_CLAIMS`]), then Table 1's
/// other columns ([`paper_value`]).
const RELATIVE_COLUMNS: [Metric; 5] = [
    PAPER_CLAIMS[0].0,
    PAPER_CLAIMS[1].0,
    PAPER_CLAIMS[2].0,
    Metric::AvgFlux,
    Metric::EgoSpeed,
];

/// The relative changes against the `no-control` entry, with spread over seeds, and the claims.
pub fn relative_md(entries: &[TableEntry]) -> String {
    let mut s = String::new();
    let Some(base) = entries.iter().find(|e| e.name == "no-control") else {
        return "(no no-control row: relative changes not computed)\n".into();
    };
    s.push_str(
        "## Relative change against no control\n\nMean over training seeds [min, max]. The paper's \
         headline claims against no control are min flux +15%, avg speed +17%, deviation -35% (checked \
         on every row; the reproduction target is [0.2, 0.3, 0.5]). In parentheses: the change the \
         paper's Table 1 implies for the same weights (Table 1 has no min flux column).\n\n",
    );
    s.push_str("| controller |");
    for m in RELATIVE_COLUMNS {
        let _ = write!(s, " {} |", m.label());
    }
    s.push_str(" meets the claims? |\n|---|");
    for _ in RELATIVE_COLUMNS {
        s.push_str("---:|");
    }
    s.push_str("---|\n");
    let nc_paper = paper_row(None);
    for e in entries.iter().filter(|e| e.name != "no-control") {
        let mut cells = Vec::new();
        let mut verdict = Vec::new();
        for m in RELATIVE_COLUMNS {
            let r = e.relative_change(m, base.mean(m));
            let mut c = if e.per_seed.len() > 1 {
                format!("{} [{}, {}]", pct(r.mean), pct(r.min), pct(r.max))
            } else {
                pct(r.mean)
            };
            let implied = match (
                paper_row(e.weights).filter(|_| e.weights.is_some()),
                nc_paper,
            ) {
                (Some(p), Some(nc)) => paper_value(p, m)
                    .zip(paper_value(nc, m))
                    .map(|(p, nc)| (p - nc) / nc),
                _ => None,
            };
            if let Some(i) = implied {
                let _ = write!(c, " ({})", pct(i));
            }
            cells.push(c);
            if let Some(&(_, claim)) = PAPER_CLAIMS.iter().find(|(cm, _)| *cm == m) {
                let gap = r.mean - claim;
                let met = if claim > 0.0 {
                    r.mean >= claim
                } else {
                    r.mean <= claim
                };
                verdict.push(format!(
                    "{} {} ({:.1} pts {})",
                    m.key(),
                    if met { "yes" } else { "no" },
                    (100.0 * gap).abs(),
                    if (gap >= 0.0) == (claim > 0.0) {
                        "better"
                    } else {
                        "short"
                    }
                ));
            }
        }
        let _ = writeln!(
            s,
            "| {} | {} | {} |",
            e.name,
            cells.join(" | "),
            verdict.join("; ")
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use sim::EpisodeSummary;

    fn entry(name: &str, weights: Option<[f64; 3]>, speeds: &[f64]) -> TableEntry {
        TableEntry {
            name: name.into(),
            weights,
            deviation: weights.map(|_| sim::Deviation::Std),
            per_seed: speeds
                .iter()
                .map(|&v| ControllerEval {
                    name: name.into(),
                    weights,
                    description: String::new(),
                    episodes: vec![EpisodeSummary {
                        avg_speed: v,
                        min_flux: v,
                        speed_tv: 1.0 - v,
                        speed_std: 0.5 * (1.0 - v),
                        travel_time: 2.0 * v,
                        fuel: 3.0 * v,
                        avg_flux: v,
                        ego_speed: v,
                        ..Default::default()
                    }],
                })
                .collect(),
        }
    }

    #[test]
    fn table_csv_has_the_exact_header_and_empty_weights_for_baselines() {
        let rows = [
            entry("no-control", None, &[0.5]),
            entry("ppo-0.2-0.3-0.5", Some([0.2, 0.3, 0.5]), &[0.6, 0.7]),
        ];
        let csv = table_csv(&rows);
        let mut lines = csv.lines();
        let header = table_csv_header();
        assert_eq!(lines.next(), Some(header.as_str()));
        assert_eq!(
            header,
            "controller,w1,w2,w3,deviation,avg_flux,min_flux,ego_speed,avg_speed,speed_std,speed_tv,throughput,travel_time,delay,vehicles_served,fuel"
        );
        assert!(lines.next().unwrap().starts_with("no-control,,,,,0.5,"));
        let ppo = lines.next().unwrap();
        assert!(
            ppo.starts_with("ppo-0.2-0.3-0.5,0.2,0.3,0.5,std,0.6499999"),
            "{ppo}"
        );
        // Every column of the header has a value, and the operator metrics are there.
        let cols: Vec<&str> = ppo.split(',').collect();
        assert_eq!(cols.len(), header.split(',').count(), "{ppo}");
        for key in ["speed_std", "throughput", "travel_time", "delay", "fuel"] {
            assert!(header.split(',').any(|c| c == key), "{key}");
        }
        let k = |key: &str| header.split(',').position(|c| c == key).unwrap();
        let num = |i: usize| cols[i].parse::<f64>().unwrap();
        assert!((num(k("travel_time")) - 1.3).abs() < 1e-9, "{ppo}");
        assert!((num(k("fuel")) - 1.95).abs() < 1e-9, "{ppo}");
        assert!((num(k("speed_std")) - 0.175).abs() < 1e-9, "{ppo}");
        let md = table_md(&rows, 1, 2);
        assert!(md.contains("0.2055"), "{md}");
        assert!(md.contains("+30.0% [+20.0%, +40.0%]"), "{md}");
        assert!(
            md.contains("Avg. deviation, std")
                && md.contains("Travel time")
                && md.contains("Fuel [L]"),
            "{md}"
        );
        assert!(md.contains("[0.2, 0.3, 0.5] std"), "{md}");
    }

    #[test]
    fn paper_rows_are_found_by_weights() {
        assert_eq!(paper_row(Some([0.1, 0.0, 0.9])).unwrap().deviation, 0.0317);
        assert!(paper_row(Some([0.3, 0.3, 0.4])).is_none());
        assert_eq!(paper_row(None).unwrap().avg_flux, 0.2055);
    }

    fn returns(name: &str, r: &[f64]) -> ControllerEval {
        ControllerEval {
            name: name.into(),
            weights: None,
            description: String::new(),
            episodes: r
                .iter()
                .map(|&x| EpisodeSummary {
                    episode_return: x,
                    speed_std: x,
                    ..Default::default()
                })
                .collect(),
        }
    }

    /// The paired comparison is over the same seeds: the differences 1, 1, -1, 3 have mean 1,
    /// sample std 1.633, standard error 0.8165, and three of four are wins; metrics.md carries it
    /// for every controller but no control.
    #[test]
    fn paired_differences_and_their_standard_error() {
        let base = returns("no-control", &[1.0, 2.0, 3.0, 4.0]);
        let ppo = returns("ppo", &[2.0, 3.0, 2.0, 7.0]);
        let (m, se, better) = paired(&ppo, &base, Metric::Return);
        assert!((m - 1.0).abs() < 1e-12, "{m}");
        assert!((se - (8.0f64 / 3.0).sqrt() / 2.0).abs() < 1e-12, "{se}");
        assert_eq!(better, 3);
        let md = metrics_md("t", &[base, ppo]);
        let row = md
            .lines()
            .find(|l| l.starts_with("| ppo | +1.0000 ± 0.8165"))
            .expect(&md);
        assert!(
            row.contains("| 3 of 4 |") && row.contains("+40.0%"),
            "{row}"
        );
        assert!(
            !md.lines().any(|l| l.starts_with("| no-control | +")),
            "{md}"
        );
    }
}
