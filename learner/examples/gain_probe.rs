//! Scratch: metrics of simple open-loop AV schedules on a scenario (lead's calibration probe).
use learner::*;
fn main() {
    let name = std::env::args().nth(1).unwrap();
    let sc = sim::Scenario::load(&name).unwrap();
    let steps = sc.episode_steps() as usize;
    let seeds: Vec<u64> = (0..8).map(|i| 1_000_000 + i).collect();
    let run = |sched: &[f32]| {
        let mut k = 0usize;
        let eps = evaluate(&sc, &mut |_, a: &mut [f32]| { a.fill(sched[k % steps]); k += 1; }, &seeds).unwrap();
        let n = eps.len() as f64;
        let m = |f: &dyn Fn(&sim::EpisodeSummary) -> f64| eps.iter().map(f).sum::<f64>() / n;
        (m(&|e| e.episode_return), m(&|e| e.avg_flux), m(&|e| e.min_flux), m(&|e| e.ego_speed), m(&|e| e.avg_speed), m(&|e| e.speed_tv), m(&|e| e.speed_std))
    };
    let show = |label: String, r: (f64, f64, f64, f64, f64, f64, f64)| println!("{label:<28} ret {:8.4} flux {:.4} minflux {:.4} ego {:.4} avgspd {:.4} tv {:.4} std {:.4}", r.0, r.1, r.2, r.3, r.4, r.5, r.6);
    show("no control".into(), run(&vec![1.0; steps]));
    let mut best = (f64::MIN, String::new(), (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0));
    for &v in &[0.0f32, 0.05, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5] {
        for start in [0usize, 2, 4, 6, 8, 12] {
            for len in [4usize, 8, 12, 16, 24, 40] {
                let mut s = vec![1.0f32; steps];
                s[start.min(steps)..(start + len).min(steps)].fill(v);
                let r = run(&s);
                let label = format!("v={v} from {start} for {len}");
                if r.0 > best.0 { best = (r.0, label.clone(), r); }
                if std::env::var("VERBOSE").is_ok() && (len == 40 && start == 0 || (start == 0 && len == 12)) { show(label, r); }
            }
        }
    }
    show(format!("best: {}", best.1), best.2);
}
