//! `cargo bench -p sim --bench highway_waves -- warmup|baselines`: the measurements behind
//! docs/arz.md's `highway-waves` section, printed as figures (a bench binary, harness = false:
//! it measures and prints, it passes or fails on nothing).
//!
//! - `warmup`: the speed spread, throughput and queue of one long run without warm-up, in
//!   windows (HW_SCENARIO, HW_SHARE to vary);
//! - `baselines`: the constant-command baseline at 0/2/5/10% AVs, paired by seed (HW_SCENARIO,
//!   HW_SEEDS, HW_SPEED, HW_ALPHA to vary).

use sim::{Env, Scenario};

/// The standard deviation of v / V_max across the vehicles on the road (the labels of
/// `sim::vehicles` on the road, without the queue).
fn road_speed_std(env: &Env) -> f64 {
    let v = env.vehicles().speeds();
    if v.is_empty() {
        return 0.0;
    }
    let n = v.len() as f64;
    let vm = env.scenario().v_max();
    let mean = v.iter().sum::<f64>() / n / vm;
    (v.iter().map(|x| (x / vm - mean).powi(2)).sum::<f64>() / n).sqrt()
}

fn text_of(name: &str) -> String {
    Scenario::load(name).unwrap().to_toml_string()
}

/// The speed spread, throughput and queue of one long run without warm-up, in windows.
fn measure_warmup() {
    let base = std::env::var("HW_SCENARIO").unwrap_or("highway-waves".into());
    let text = text_of(&base)
        .replace("warmup = 50.0", "warmup = 0.0")
        .replace("horizon = 70.0", "horizon = 300.0");
    let share: f64 = std::env::var("HW_SHARE").map_or(0.05, |s| s.parse().unwrap());
    let text = text.replace("av_share = 0.05", &format!("av_share = {share}"));
    let sc = Scenario::from_toml_str(&text, "measure").unwrap();
    let seeds: Vec<u64> =
        (1..=std::env::var("HW_SEEDS").map_or(3, |s| s.parse().unwrap())).collect();
    let window = 20usize; // control steps (10 time units)
    for seed in seeds {
        let mut env = Env::new(&sc);
        env.reset(seed);
        let (mut std, mut thr, mut fuel, mut road) = (0.0, 0.0, 0.0, 0.0);
        for k in 0..sc.episode_steps() as usize {
            let m = env.step(&vec![0.9; sc.act_dim()]).unwrap().metrics;
            std += m.speed_std;
            thr += m.throughput;
            fuel += m.fuel;
            road += road_speed_std(&env);
            if (k + 1) % window == 0 {
                let w = window as f64;
                eprintln!(
                    "seed {seed} t {:6.1}: speed std {:.4} (road {:.4}) throughput {:.4} fuel {:.4} queue {:.3} AVs {}",
                    env.time(),
                    std / w,
                    road / w,
                    thr / w,
                    fuel / w,
                    env.queue(),
                    env.av_positions().len()
                );
                if std::env::var("HW_AVS").is_ok() {
                    let y: Vec<String> = env
                        .av_positions()
                        .iter()
                        .map(|y| format!("{y:.2}"))
                        .collect();
                    eprintln!("  AVs at {}", y.join(" "));
                }
                (std, thr, fuel, road) = (0.0, 0.0, 0.0, 0.0);
            }
        }
    }
}

/// One episode's figures: (throughput, per-vehicle speed std, on-road speed std, fuel L/100 km,
/// queue at the end (mass units), mean AVs on the road).
fn episode(sc: &Scenario, seed: u64) -> [f64; 6] {
    let mut env = Env::new(sc);
    env.reset(seed);
    let (mut road, mut avs) = (0.0, 0.0);
    let n = sc.episode_steps() as usize;
    for _ in 0..n {
        env.step(&vec![0.9; sc.act_dim()]).unwrap();
        road += road_speed_std(&env);
        avs += env.av_positions().len() as f64;
    }
    let s = env.summary();
    [
        s.throughput,
        s.speed_std,
        road / n as f64,
        s.fuel_per_100km,
        env.queue(),
        avs / n as f64,
    ]
}

/// The constant-command baseline (every arriving AV at `av_speed`) at 0/2/5/10% AVs, paired by
/// seed (the road's draws do not depend on the AVs), for docs/arz.md:
/// `cargo bench -p sim --bench highway_waves -- baselines`
/// (HW_SCENARIO, HW_SEEDS, HW_SPEED, HW_ALPHA to vary).
fn measure_baselines() {
    let base = std::env::var("HW_SCENARIO").unwrap_or("highway-waves".into());
    let seeds: u64 = std::env::var("HW_SEEDS").map_or(8, |s| s.parse().unwrap());
    let speed = std::env::var("HW_SPEED").unwrap_or("0.9".into());
    let alpha = std::env::var("HW_ALPHA").unwrap_or("0.6".into());
    let text = text_of(&base)
        .replace("av_speed = 0.9", &format!("av_speed = {speed}"))
        .replace("av_alpha = 0.6", &format!("av_alpha = {alpha}"))
        .replace("av_alpha = 0.0", &format!("av_alpha = {alpha}"));
    let sc = Scenario::from_toml_str(&text, "measure").unwrap();
    let t0 = std::time::Instant::now();
    let mut rows = Vec::new();
    for share in [0.0, 0.02, 0.05, 0.10] {
        let s = sc.with_av_share(share);
        assert_eq!(s.av_share(), share);
        let t = std::time::Instant::now();
        let runs: Vec<[f64; 6]> = (1..=seeds).map(|seed| episode(&s, seed)).collect();
        eprintln!(
            "{:.0}% AVs: {:.2} s per episode (warm-up included)",
            share * 100.0,
            t.elapsed().as_secs_f64() / seeds as f64
        );
        let mean = |k: usize| runs.iter().map(|r| r[k]).sum::<f64>() / runs.len() as f64;
        let sd = |k: usize| {
            let m = mean(k);
            (runs.iter().map(|r| (r[k] - m).powi(2)).sum::<f64>() / (runs.len() as f64 - 1.0))
                .sqrt()
                / (runs.len() as f64).sqrt()
        };
        rows.push((
            share,
            runs.clone(),
            (0..6).map(|k| (mean(k), sd(k))).collect::<Vec<_>>(),
        ));
    }
    let base_row = rows[0].2.clone();
    eprintln!(
        "{base}, av_speed {speed}, alpha {alpha}, {seeds} seeds ({:.0} s)",
        t0.elapsed().as_secs_f64()
    );
    eprintln!(
        "| AVs | throughput | speed std (all, queue at 0) | speed std (on the road) | fuel L/100 km | queue at end (vehicles) | AVs on the road |"
    );
    eprintln!("|---|---|---|---|---|---|---|");
    for (share, runs, m) in &rows {
        // The paired change of each seed against the same seed without AVs.
        let cut = |k: usize| {
            let c: Vec<f64> = runs
                .iter()
                .zip(&rows[0].1)
                .map(|(r, b)| 1.0 - r[k] / b[k])
                .collect();
            c.iter().sum::<f64>() / c.len() as f64
        };
        eprintln!(
            "| {:.0}% | {:.4} ± {:.4} | {:.4} ± {:.4} ({:+.0}%) | {:.4} ± {:.4} ({:+.0}%) | {:.2} ± {:.2} | {:.0} ± {:.0} | {:.0} |",
            share * 100.0,
            m[0].0,
            m[0].1,
            m[1].0,
            m[1].1,
            -100.0 * cut(1),
            m[2].0,
            m[2].1,
            -100.0 * cut(2),
            m[3].0,
            m[3].1,
            m[4].0 * 400.0 / 3.0,
            m[4].1 * 400.0 / 3.0,
            m[5].0
        );
    }
    let _ = base_row;
}

fn main() {
    // `cargo bench` passes `--bench`; the first other argument names the measurement.
    let which: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with("--"))
        .collect();
    match which.first().map(String::as_str) {
        Some("warmup") => measure_warmup(),
        Some("baselines") | None => measure_baselines(),
        Some(other) => {
            eprintln!(
                "highway_waves bench: unknown measurement {other:?} (expected warmup or baselines)"
            );
            std::process::exit(2);
        }
    }
}
