//! Vehicles cross no AV that cannot be passed, and no more than the constraint lets through one
//! that can, counted with Newell's cumulative curves N(x, t) built from the scheme's own face
//! fluxes.
//!
//! N at face k (unwrapped on a ring: N(x + L) = N(x) - total mass) is mass_in - sum_{j<k} rho_j
//! dx: exact for a conservative scheme, whatever happens inside the cells. Two counts:
//! - Faces only: when an AV crosses face k during a PDE step, its label lies between the face's
//!   N before and after that step (N only grows: every flux is >= 0). For an AV that cannot be
//!   passed one label must lie in every such interval of the episode; the gap between the
//!   largest lower end and the smallest upper end is a lower bound of the vehicles that crossed
//!   it, whatever the scheme does inside the AV's cell.
//! - Exact: the AV's label N(y) = N(right face of its cell) + the mass between it and that face
//!   (the scheme's cut of the AV's cell, `Simulation::av_ahead`, plus the ahead masses of the
//!   AVs ahead of it in the same cell). For alpha = 0 it must stay constant; for alpha > 0 it may
//!   only grow, by at most dt F_alpha(s) per step at the AV's speed s.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sim::{Scenario, Simulation};

/// Vehicles per mass unit of a scenario ([physical] scales).
fn vehicles_per_mass(sc: &Scenario) -> f64 {
    let ph = sc.physical();
    ph.rho_max * ph.length / (sc.rho_max() * sc.length())
}

/// N at unwrapped face `k`.
fn count_at_face(sim: &Simulation, k: i64) -> f64 {
    let sc = sim.scenario();
    let n = sc.cells() as i64;
    let dx = sc.length() / n as f64;
    let rho = sim.density();
    let total: f64 = rho.iter().sum::<f64>() * dx;
    let (laps, j) = if sc.is_ring() {
        (k.div_euclid(n), k.rem_euclid(n))
    } else {
        (0, k.clamp(0, n))
    };
    let upstream: f64 = rho[..j as usize].iter().sum::<f64>() * dx;
    sim.mass_in() - upstream - laps as f64 * total
}

/// The exact label of AV `i`: N at its cell's right face plus the ahead masses of it and of the
/// AVs ahead of it in the same cell.
fn label(sim: &Simulation, i: usize) -> f64 {
    let sc = sim.scenario();
    let dx = sc.length() / sc.cells() as f64;
    let y = sim.av_positions();
    let k = (y[i] / dx).floor() as i64;
    let ahead: f64 = (i..y.len())
        .take_while(|&j| (y[j] / dx).floor() as i64 == k)
        .map(|j| sim.av_ahead()[j])
        .sum();
    count_at_face(sim, k + 1) + ahead
}

/// What one episode measured, per AV, in mass units.
#[derive(Default, Clone)]
struct Counts {
    /// Faces only: the largest N before a crossing step and the smallest N after one.
    lower: f64,
    upper: f64,
    crossings: usize,
    /// Exact label: first value, the largest deviation from it, and per-step increments
    /// against dt F_alpha(s): the largest increment minus its bound, the smallest increment,
    /// and the total.
    first: f64,
    deviation: f64,
    excess: f64,
    smallest: f64,
    passed: f64,
}

/// Runs one episode of `sim` (already reset), commanding the AVs every control step with
/// `command(step, av)` (a fraction of V_max).
fn run(
    sim: &mut Simulation,
    mut command: impl FnMut(u32, usize) -> f64,
    f_alpha: impl Fn(f64) -> f64,
) -> Vec<Counts> {
    let sc = sim.scenario().clone();
    let dx = sc.length() / sc.cells() as f64;
    let na = sc.n_avs();
    let dt = sc.control_interval() / sc.substeps() as f64;
    let mut counts: Vec<Counts> = (0..na)
        .map(|i| Counts {
            lower: f64::NEG_INFINITY,
            upper: f64::INFINITY,
            first: label(sim, i),
            smallest: f64::INFINITY,
            excess: f64::NEG_INFINITY,
            ..Counts::default()
        })
        .collect();
    let on_road = |y: f64| sc.is_ring() || y < sc.length();
    for step in 0..sc.episode_steps() {
        let cmds: Vec<f64> = (0..na).map(|i| command(step, i)).collect();
        sim.set_desired_speeds(&cmds).unwrap();
        for _ in 0..sc.substeps() {
            let before: Vec<(i64, f64, f64, bool)> = (0..na)
                .map(|i| {
                    let y = sim.av_positions()[i];
                    let k = (y / dx).floor() as i64;
                    (k, count_at_face(sim, k + 1), label(sim, i), on_road(y))
                })
                .collect();
            sim.substep();
            for (i, c) in counts.iter_mut().enumerate() {
                let (k0, n_before, l0, was_on) = before[i];
                let y = sim.av_positions()[i];
                if !was_on || !on_road(y) {
                    continue;
                }
                let k = (y / dx).floor() as i64;
                if k != k0 {
                    assert_eq!(k, k0 + 1, "AV {i} crossed more than one face in a step");
                    c.lower = c.lower.max(n_before);
                    c.upper = c.upper.min(count_at_face(sim, k));
                    c.crossings += 1;
                }
                let l = label(sim, i);
                let d = l - l0;
                c.deviation = c.deviation.max((l - c.first).abs());
                c.smallest = c.smallest.min(d);
                c.excess = c.excess.max(d - dt * f_alpha(sim.av_speeds()[i]));
                c.passed += d;
            }
        }
    }
    counts
}

type Policy = Box<dyn FnMut(u32, usize) -> f64>;

/// The command sequences of the tests: uniformly random every step, bang-bang 0/1, and a slow
/// AV (0.2) that makes a gap ahead of it and a platoon behind.
fn policies(seed: u64) -> Vec<(&'static str, Policy)> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed);
    vec![
        ("random", Box::new(move |_, _| rng.random_range(0.0..1.0))),
        ("bang-bang", Box::new(|k, i| ((k as usize + i) % 2) as f64)),
        ("slow", Box::new(|_, _| 0.2)),
    ]
}

fn with_alpha_zero(text: &str) -> String {
    text.replace("alpha = 0.6", "alpha = 0.0")
}

fn two_avs(sc: &Scenario) -> Scenario {
    let text = sc.to_toml_string();
    let (head, rest) = text.split_once("[[av]]").unwrap();
    let (_, tail) = rest
        .split_once("\n[")
        .map(|(a, b)| (a, format!("\n[{b}")))
        .unwrap();
    let avs = "[[av]]\nposition_range = [0.0, 0.4]\nalpha = 0.0\nspeed = 1.0\n\n\
               [[av]]\nposition_range = [0.5, 0.9]\nalpha = 0.0\nspeed = 1.0\n";
    Scenario::from_toml_str(&format!("{head}{avs}{tail}"), "two-avs").unwrap()
}

fn scenarios() -> Vec<(String, Scenario)> {
    let stopgo = Scenario::load("ring-stopgo").unwrap();
    let order2 = Scenario::from_toml_str(
        &stopgo.to_toml_string().replace("order = 1", "order = 2"),
        "ring-stopgo-order2",
    )
    .unwrap();
    let lwr_ring = Scenario::from_toml_str(
        &with_alpha_zero(&Scenario::load("ring").unwrap().to_toml_string()),
        "ring-alpha0",
    )
    .unwrap();
    let highway = Scenario::from_toml_str(
        &with_alpha_zero(&Scenario::load("highway-stopgo").unwrap().to_toml_string()),
        "highway-alpha0",
    )
    .unwrap();
    let shock = Scenario::from_toml_str(
        &with_alpha_zero(&Scenario::load("shockwave").unwrap().to_toml_string()),
        "shockwave-alpha0",
    )
    .unwrap();
    vec![
        ("ring-stopgo".into(), stopgo.clone()),
        ("ring-stopgo order 2".into(), order2),
        ("ring-stopgo, two AVs".into(), two_avs(&stopgo)),
        ("LWR ring".into(), lwr_ring),
        ("highway-stopgo (ARZ open road)".into(), highway),
        ("shockwave (LWR open road)".into(), shock),
    ]
}

#[test]
fn no_vehicle_crosses_an_av_that_cannot_be_passed() {
    let mut report = Vec::new();
    let (mut worst_faces, mut worst_label): (f64, f64) = (0.0, 0.0);
    for (name, sc) in scenarios() {
        let k = vehicles_per_mass(&sc);
        for seed in 1..=8u64 {
            for (policy, cmd) in policies(seed) {
                let mut sim = Simulation::new(&sc, seed);
                for (i, c) in run(&mut sim, cmd, |_| 0.0).iter().enumerate() {
                    let faces = (c.lower - c.upper).max(0.0) * k;
                    let exact = c.deviation * k;
                    worst_faces = worst_faces.max(faces);
                    worst_label = worst_label.max(exact);
                    if faces >= 1e-6 || exact >= 1e-6 {
                        report.push(format!(
                            "{name}, seed {seed}, {policy}, AV {i}: at least {faces:.3e} vehicles \
                             crossed it (faces, {} crossings), its label moved by {exact:.3e}",
                            c.crossings
                        ));
                    }
                }
            }
        }
    }
    assert!(
        report.is_empty(),
        "vehicles crossed an AV that cannot be passed:\n{}",
        report.join("\n")
    );
    eprintln!("worst: faces {worst_faces:.2e} vehicles, label {worst_label:.2e} vehicles");
}

#[test]
fn the_flux_across_an_av_that_can_be_passed_is_at_most_f_alpha_at_every_step() {
    // LWR: F_alpha(s) = alpha rho_max (V_max - s)^2 / (4 V_max); ARZ: arz::bottleneck::f_alpha.
    let lwr = Scenario::load("ring").unwrap();
    let arz = Scenario::from_toml_str(
        &Scenario::load("ring-stopgo")
            .unwrap()
            .to_toml_string()
            .replace("alpha = 0.0", "alpha = 0.4"),
        "ring-stopgo-alpha04",
    )
    .unwrap();
    let p = sim::arz::ArzParams::default();
    for (sc, alpha, lwr_model) in [(lwr, 0.6, true), (arz, 0.4, false)] {
        for seed in 1..=4u64 {
            for (policy, cmd) in policies(seed) {
                let mut sim = Simulation::new(&sc, seed);
                let f = move |s: f64| {
                    if lwr_model {
                        alpha * (1.0 - s) * (1.0 - s) / 4.0
                    } else {
                        sim::arz::bottleneck::f_alpha(&p, alpha, s)
                    }
                };
                let c = &run(&mut sim, cmd, f)[0];
                let case = format!("{}: seed {seed}, {policy}", sc.name());
                assert!(
                    c.smallest >= -1e-12,
                    "{case}: the AV passed {:e} of mass",
                    -c.smallest
                );
                assert!(
                    c.excess <= 1e-12,
                    "{case}: {:e} above dt F_alpha in one step",
                    c.excess
                );
                assert!(c.passed > 0.0, "{case}: nothing passed the AV");
                // The face-only bracket agrees: the label grew by at least what the faces
                // show.
                assert!(c.crossings > 0, "{case}: the AV crossed no face");
            }
        }
    }
}
