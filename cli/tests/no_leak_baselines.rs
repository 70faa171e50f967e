//! The hand-made controllers of `learner eval` (FollowerStopper, PI with saturation; Stern et
//! al. 2018) drive an AV that cannot be passed on `ring-stopgo`, with one and with two AVs, and
//! no vehicle crosses it: counted with Newell's cumulative curves N from the scheme's face
//! fluxes (the same two counts as sim/tests/no_leak.rs: the face-only bracket at every face the
//! AV crosses, and the AV's exact label N(right face of its cell) + its ahead mass).

use run::eval::baselines::{Baseline, PiParams};
use sim::{Scenario, Simulation};

fn count_at_face(sim: &Simulation, k: i64) -> f64 {
    let sc = sim.scenario();
    let n = sc.cells() as i64;
    let dx = sc.length() / n as f64;
    let rho = sim.density();
    let total: f64 = rho.iter().sum::<f64>() * dx;
    let (laps, j) = (k.div_euclid(n), k.rem_euclid(n));
    let upstream: f64 = rho[..j as usize].iter().sum::<f64>() * dx;
    sim.mass_in() - upstream - laps as f64 * total
}

fn label(sim: &Simulation, i: usize) -> f64 {
    let dx = sim.scenario().length() / sim.scenario().cells() as f64;
    let y = sim.av_positions();
    let k = (y[i] / dx).floor() as i64;
    let ahead: f64 = (i..y.len())
        .take_while(|&j| (y[j] / dx).floor() as i64 == k)
        .map(|j| sim.av_ahead()[j])
        .sum();
    count_at_face(sim, k + 1) + ahead
}

/// (face-only lower bound of the vehicles that crossed, largest label change), in vehicles,
/// worst over the AVs, for one episode under `baseline`.
fn episode(sc: &Scenario, seed: u64, baseline: &Baseline) -> (f64, f64) {
    let ph = sc.physical();
    let veh = ph.rho_max * ph.length / (sc.rho_max() * sc.length());
    let dx = sc.length() / sc.cells() as f64;
    let na = sc.n_avs();
    let mut sim = Simulation::new(sc, seed);
    let mut controller = baseline.controller(sc);
    let first: Vec<f64> = (0..na).map(|i| label(&sim, i)).collect();
    let (mut lower, mut upper) = (vec![f64::NEG_INFINITY; na], vec![f64::INFINITY; na]);
    let mut moved: f64 = 0.0;
    let mut act = vec![0f32; na];
    for _ in 0..sc.episode_steps() {
        controller(&sim.observation(), &mut act);
        let cmds: Vec<f64> = act.iter().map(|&a| a as f64).collect();
        sim.set_desired_speeds(&cmds).unwrap();
        for _ in 0..sc.substeps() {
            let before: Vec<(i64, f64)> = (0..na)
                .map(|i| {
                    let k = (sim.av_positions()[i] / dx).floor() as i64;
                    (k, count_at_face(&sim, k + 1))
                })
                .collect();
            sim.substep();
            for i in 0..na {
                let k = (sim.av_positions()[i] / dx).floor() as i64;
                if k != before[i].0 {
                    lower[i] = lower[i].max(before[i].1);
                    upper[i] = upper[i].min(count_at_face(&sim, k));
                }
                moved = moved.max((label(&sim, i) - first[i]).abs());
            }
        }
    }
    let faces = (0..na)
        .map(|i| (lower[i] - upper[i]).max(0.0))
        .fold(0.0, f64::max);
    (faces * veh, moved * veh)
}

#[test]
fn follower_stopper_and_pi_drive_an_av_that_no_vehicle_crosses() {
    let one = Scenario::load("ring-stopgo").unwrap();
    let text = one.to_toml_string();
    let (head, rest) = text.split_once("[[av]]").unwrap();
    let tail = &rest[rest.find("\n[").unwrap()..];
    let two = Scenario::from_toml_str(
        &format!(
            "{head}[[av]]\nposition_range = [0.0, 0.4]\nalpha = 0.0\nspeed = 1.0\n\n\
             [[av]]\nposition_range = [0.5, 0.9]\nalpha = 0.0\nspeed = 1.0\n{tail}"
        ),
        "ring-stopgo-two-avs",
    )
    .unwrap();
    let mut failures = Vec::new();
    for (name, sc) in [("one AV", &one), ("two AVs", &two)] {
        for baseline in [Baseline::FollowerStopper, Baseline::Pi(PiParams::default())] {
            for seed in 1..=8 {
                let (faces, moved) = episode(sc, seed, &baseline);
                if faces >= 1e-6 || moved >= 1e-6 {
                    failures.push(format!(
                        "{name}, {}, seed {seed}: at least {faces:.3e} vehicles crossed (faces), \
                         label moved {moved:.3e}",
                        baseline.name()
                    ));
                }
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
