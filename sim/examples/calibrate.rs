//! Prints the episode averages of a scenario over evaluation seeds 0..N.
//!
//! `cargo run -p sim --example calibrate -- [scenario] [n_seeds] [av_speed]`: the AVs drive at
//! their configured `speed` (V_max in `shockwave`, i.e. they just follow traffic: no control),
//! or at the constant fraction `av_speed` of V_max. This is the command behind the calibration
//! figures of docs/scenarios.md.

fn main() {
    let mut args = std::env::args().skip(1);
    let name = args.next().unwrap_or_else(|| "shockwave".to_string());
    let n: u64 = args.next().and_then(|s| s.parse().ok()).unwrap_or(16);
    let speed: Option<f32> = args.next().and_then(|s| s.parse().ok());
    let scenario = match sim::Scenario::load(&name) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(2);
        }
    };
    let label = match speed {
        Some(v) => format!("with AV at {v} V_max"),
        None => "with AV (no control)".to_string(),
    };
    for (label, sc) in [
        (label.as_str(), scenario.clone()),
        ("without AV", scenario.without_avs()),
    ] {
        let mut acc = [0.0f64; 8];
        for seed in 0..n {
            let mut controller = |_: &[f32], a: &mut [f32]| {
                if let Some(v) = speed {
                    a.fill(v);
                }
            };
            let rec = sim::run_episode(&sc, seed, &mut controller).expect("finite speeds");
            let s = rec.summary;
            let values = [
                s.avg_flux,
                s.min_flux,
                s.ego_speed,
                s.avg_speed,
                s.speed_tv,
                s.spatial_speed_std,
                s.throughput,
                s.episode_return,
            ];
            for (a, v) in acc.iter_mut().zip(values) {
                *a += v / n as f64;
            }
        }
        println!(
            "{} {label}, {n} seeds, {} steps: avg_flux {:.4} min_flux {:.4} ego_speed {:.4} avg_speed {:.4} \
             speed_tv {:.4} spatial_speed_std {:.4} throughput {:.4} return {:.3}",
            sc.name(),
            sc.episode_steps(),
            acc[0],
            acc[1],
            acc[2],
            acc[3],
            acc[4],
            acc[5],
            acc[6],
            acc[7]
        );
    }
}
