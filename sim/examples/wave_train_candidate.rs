//! The only shockwave redesign on which a simple controller beat no control by more than noise
//! (docs/scenarios.md, "Can control help? (open question)"): a stop-and-go wave train fed by a
//! periodically dipping downstream supply, alpha 0.4, horizon 3.6. The gain is real but tiny.
//!
//! `cargo run --release -p sim --example wave_train_candidate -- [first_seed] [n_seeds] [--print]`
//! compares no control with the rule "command 0.1 while the mean sensed density on the 0.05
//! ahead of the AV exceeds 0.8"; `--print` writes the scenario TOML to stdout instead.

use sim::{EpisodeSummary, Scenario, run_episode};

fn scenario_text() -> String {
    let mut segs = vec!["  { from = 0.0, to = 0.2, rho_range = [0.37, 0.43] },".to_string()];
    let (mut x, mut stop) = (0.2f64, true);
    while x < 0.999 {
        let to = (x + if stop { 0.05 } else { 0.1 }).min(1.0);
        let rho = if stop { 0.9 } else { 0.3 };
        segs.push(format!("  {{ from = {x:.2}, to = {to:.2}, rho = {rho} }},"));
        x = to;
        stop = !stop;
    }
    // Supply 0.25 (capacity), dipping to 0.05 for 0.08 every 0.2 (ramps of 0.01).
    let mut pts = vec!["{ t = 0.0, flux = 0.25 }".to_string()];
    let mut t = 0.0f64;
    while t < 3.7 {
        for (dt, f) in [(0.01, 0.05), (0.08, 0.05), (0.09, 0.25)] {
            pts.push(format!("{{ t = {:.2}, flux = {f} }}", t + dt));
        }
        pts.push(format!("{{ t = {:.2}, flux = 0.25 }}", t + 0.2));
        t += 0.2;
    }
    format!(
        "name = \"wave-train-candidate\"\n\
         [road]\nlength = 1.0\ncells = 200\nboundary = \"open\"\n\
         [initial]\nsegments = [\n{}\n]\n\
         [[av]]\nposition_range = [0.05, 0.15]\nalpha = 0.4\nspeed = 1.0\n\
         [time]\nhorizon = 3.6\ncfl = 0.9\n\
         [control]\ninterval = 0.045\nsensors = 50\nreward_weights = [0.2, 0.3, 0.5]\n\
         [inflow]\npoints = [ {{ t = 0.0, flux = 0.24 }} ]\n\
         [outflow]\npoints = [ {} ]\n",
        segs.join("\n"),
        pts.join(", ")
    )
}

fn mean(x: &[f64]) -> f64 {
    x.iter().sum::<f64>() / x.len() as f64
}

fn sd(x: &[f64]) -> f64 {
    let m = mean(x);
    (x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (x.len() as f64 - 1.0).max(1.0)).sqrt()
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let text = scenario_text();
    if args.iter().any(|a| a == "--print") {
        print!("{text}");
        return;
    }
    let first: u64 = args.first().and_then(|s| s.parse().ok()).unwrap_or(0);
    let n: u64 = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(16);
    let sc = Scenario::from_toml_str(&text, "wave-train-candidate").unwrap();
    let b = sc.sensors();
    let seeds: Vec<u64> = (first..first + n).collect();
    let nc: Vec<EpisodeSummary> = seeds
        .iter()
        .map(|&s| {
            run_episode(&sc, s, &mut |_, a| a.fill(1.0))
                .unwrap()
                .summary
        })
        .collect();
    let rule: Vec<EpisodeSummary> = seeds
        .iter()
        .map(|&s| {
            let mut c = |obs: &[f32], a: &mut [f32]| {
                let pos = obs[b] as f64;
                let lo = ((pos * b as f64) as usize + 1).min(b);
                let hi = (((pos + 0.05) * b as f64).ceil() as usize).clamp(lo, b);
                let dense = hi > lo && obs[lo..hi].iter().sum::<f32>() / ((hi - lo) as f32) > 0.8;
                a.fill(if dense { 0.1 } else { 1.0 });
            };
            run_episode(&sc, s, &mut c).unwrap().summary
        })
        .collect();
    for (label, eps) in [("no control", &nc), ("rule", &rule)] {
        let m = |f: fn(&EpisodeSummary) -> f64| mean(&eps.iter().map(f).collect::<Vec<_>>());
        let ret: Vec<f64> = eps.iter().map(|e| e.episode_return).collect();
        println!(
            "{label:<10} return {:.4} (sd {:.4}) avg flux {:.4} min flux {:.4} ego {:.4} avg speed {:.4} speed TV {:.4}",
            mean(&ret),
            sd(&ret),
            m(|e| e.avg_flux),
            m(|e| e.min_flux),
            m(|e| e.ego_speed),
            m(|e| e.avg_speed),
            m(|e| e.speed_tv),
        );
    }
    let d: Vec<f64> = rule
        .iter()
        .zip(&nc)
        .map(|(r, c)| r.episode_return - c.episode_return)
        .collect();
    println!(
        "rule - no control: {:+.4} (paired sd {:.4}, {} of {} seeds better)",
        mean(&d),
        sd(&d),
        d.iter().filter(|&&x| x > 0.0).count(),
        d.len()
    );
}
