//! Can an AV beat no control on a scenario? Evaluates no control (action 1.0) and three families
//! of simple controllers on the same evaluation seeds and prints, for the best of each family, the
//! mean episode return and the paired difference to no control (mean and standard deviation over
//! seeds), with the paper's metrics:
//!
//! - `const V`: the AV's desired speed is V for the whole episode;
//! - `block V a..b`: V on control steps a..b, V_max elsewhere (an open-loop slow-down);
//! - `rule`: a state-dependent jam-absorption rule: slow to `vs` while the mean sensed density on
//!   the `d` (fraction of L) ahead of the AV exceeds `thr`, V_max otherwise;
//! - `prop`: drive at k times the bulk speed of the `d` ahead, V = k (1 - mean sensed density).
//!
//! `cargo run --release -p sim --example control_probe -- <scenario or path> [n_seeds] [first_seed]`
//! (defaults 16 seeds from 0, the calibration seeds). `QUIET=1` prints one summary line.

use sim::{EpisodeSummary, Scenario, run_episode};

#[derive(Clone, Copy)]
enum Ctl {
    Const(f32),
    Block(f32, usize, usize),
    Rule { vs: f32, d: f64, thr: f32 },
    Prop { k: f32, d: f64 },
}

impl Ctl {
    fn label(&self) -> String {
        match *self {
            Ctl::Const(v) => format!("const {v}"),
            Ctl::Block(v, a, b) => format!("block {v} steps {a}..{b}"),
            Ctl::Rule { vs, d, thr } => format!("rule vs={vs} d={d} thr={thr}"),
            Ctl::Prop { k, d } => format!("prop k={k} d={d}"),
        }
    }
}

/// Mean sensed density over the `d` (fraction of L) downstream of AV 0, if any bin is there.
fn ahead(obs: &[f32], b: usize, d: f64) -> Option<f32> {
    let pos = obs[b] as f64;
    let first = ((pos * b as f64) as usize + 1).min(b);
    let last = (((pos + d) * b as f64).ceil() as usize).clamp(first, b);
    (last > first).then(|| obs[first..last].iter().sum::<f32>() / (last - first) as f32)
}

fn run(sc: &Scenario, ctl: Ctl, seeds: &[u64]) -> Vec<EpisodeSummary> {
    let b = sc.sensors();
    seeds
        .iter()
        .map(|&s| {
            let mut k = 0usize;
            let mut c = |obs: &[f32], a: &mut [f32]| {
                let v = match ctl {
                    Ctl::Const(v) => v,
                    Ctl::Block(v, lo, hi) => {
                        if (lo..hi).contains(&k) {
                            v
                        } else {
                            1.0
                        }
                    }
                    Ctl::Rule { vs, d, thr } => match ahead(obs, b, d) {
                        Some(m) if m > thr => vs,
                        _ => 1.0,
                    },
                    Ctl::Prop { k, d } => ahead(obs, b, d).map_or(1.0, |m| k * (1.0 - m)),
                };
                k += 1;
                a.fill(v);
            };
            run_episode(sc, s, &mut c).unwrap().summary
        })
        .collect()
}

fn mean(x: &[f64]) -> f64 {
    x.iter().sum::<f64>() / x.len() as f64
}
fn sd(x: &[f64]) -> f64 {
    let m = mean(x);
    (x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (x.len() as f64 - 1.0).max(1.0)).sqrt()
}

struct Row {
    label: String,
    ret: Vec<f64>,
    eps: Vec<EpisodeSummary>,
}

fn row(label: String, eps: Vec<EpisodeSummary>) -> Row {
    Row {
        label,
        ret: eps.iter().map(|e| e.episode_return).collect(),
        eps,
    }
}

fn show(r: &Row, nc: &Row) {
    let d: Vec<f64> = r.ret.iter().zip(&nc.ret).map(|(a, b)| a - b).collect();
    let m = |f: &dyn Fn(&EpisodeSummary) -> f64| mean(&r.eps.iter().map(f).collect::<Vec<_>>());
    let mn = |f: &dyn Fn(&EpisodeSummary) -> f64| mean(&nc.eps.iter().map(f).collect::<Vec<_>>());
    let pct = |f: &dyn Fn(&EpisodeSummary) -> f64| 100.0 * (m(f) / mn(f) - 1.0);
    println!(
        "{:<34} ret {:8.4} (sd {:.4}) diff {:+.4} (sd {:.4}) | flux {:.4} min {:.4} ({:+.0}%) ego {:.4} avgspd {:.4} ({:+.0}%) tv {:.4} ({:+.0}%) thr {:.4}",
        r.label,
        mean(&r.ret),
        sd(&r.ret),
        mean(&d),
        sd(&d),
        m(&|e| e.avg_flux),
        m(&|e| e.min_flux),
        pct(&|e| e.min_flux),
        m(&|e| e.ego_speed),
        m(&|e| e.avg_speed),
        pct(&|e| e.avg_speed),
        m(&|e| e.speed_tv),
        pct(&|e| e.speed_tv),
        m(&|e| e.throughput),
    );
}

fn main() {
    let mut args = std::env::args().skip(1);
    let name = args.next().unwrap_or_else(|| "shockwave".into());
    let n: u64 = args.next().and_then(|s| s.parse().ok()).unwrap_or(16);
    let first: u64 = args.next().and_then(|s| s.parse().ok()).unwrap_or(0);
    let sc = match Scenario::load(&name) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(2);
        }
    };
    let quiet = std::env::var("QUIET").is_ok();
    let seeds: Vec<u64> = (first..first + n).collect();
    let steps = sc.episode_steps() as usize;
    let nc = row("no control".into(), run(&sc, Ctl::Const(1.0), &seeds));
    let speeds = [
        0.0f32, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5, 0.6, 0.7, 0.8,
    ];
    let mut families: Vec<(&str, Vec<Ctl>)> = vec![
        ("const", speeds.iter().map(|&v| Ctl::Const(v)).collect()),
        ("block", Vec::new()),
        ("rule", Vec::new()),
        ("prop", Vec::new()),
    ];
    for k in [0.3f32, 0.5, 0.7, 0.8, 0.9, 0.95] {
        for d in [0.05, 0.1, 0.2, 0.4] {
            families[3].1.push(Ctl::Prop { k, d });
        }
    }
    for &v in &speeds {
        for a in (0..steps).step_by((steps / 10).max(1)) {
            for len in [2usize, 4, 6, 8, 12, 16, 24, 32] {
                if a + len <= steps {
                    families[1].1.push(Ctl::Block(v, a, a + len));
                }
            }
        }
        for d in [0.05, 0.1, 0.2, 0.3, 0.5, 1.0] {
            for thr in [0.3f32, 0.4, 0.5, 0.6, 0.7, 0.8] {
                families[2].1.push(Ctl::Rule { vs: v, d, thr });
            }
        }
    }
    if !quiet {
        show(&nc, &nc);
    }
    let mut summary = format!(
        "nc ret {:.4} sd {:.4} flux {:.4} avgspd {:.4} ego {:.4}",
        mean(&nc.ret),
        sd(&nc.ret),
        mean(&nc.eps.iter().map(|e| e.avg_flux).collect::<Vec<_>>()),
        mean(&nc.eps.iter().map(|e| e.avg_speed).collect::<Vec<_>>()),
        mean(&nc.eps.iter().map(|e| e.ego_speed).collect::<Vec<_>>()),
    );
    for (fam, ctls) in &families {
        let mut best: Option<Row> = None;
        for &c in ctls {
            let r = row(c.label(), run(&sc, c, &seeds));
            if best.as_ref().is_none_or(|b| mean(&r.ret) > mean(&b.ret)) {
                best = Some(r);
            }
            if std::env::var("VERBOSE").is_ok() && matches!(c, Ctl::Const(_)) {
                show(&row(c.label(), run(&sc, c, &seeds)), &nc);
            }
        }
        let best = best.unwrap();
        let d: Vec<f64> = best.ret.iter().zip(&nc.ret).map(|(a, b)| a - b).collect();
        summary += &format!(
            " | {fam}: {:+.4} (sd {:.4}) [{}]",
            mean(&d),
            sd(&d),
            best.label
        );
        if !quiet {
            show(&best, &nc);
        }
    }
    if quiet {
        println!("{summary}");
    }
}
