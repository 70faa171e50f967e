//! Conservation and invariant-domain tests: mass to round-off, 0 <= rho <= (reduced) rho_max.

use sim::{Scenario, Simulation};

fn ring_with_avs() -> Scenario {
    let text = r#"
name = "ring-mass"
[road]
length = 1.0
cells = 200
boundary = "ring"
[initial]
segments = [
  { from = 0.0, to = 0.3, rho_range = [0.1, 0.5] },
  { from = 0.3, to = 0.6, rho_range = [0.5, 0.95] },
  { from = 0.6, to = 1.0, rho_range = [0.2, 0.7] },
]
shift_range = [0.0, 1.0]
noise = 0.05
[[av]]
position_range = [0.0, 0.3]
alpha = 0.5
speed = 0.3
[[av]]
position_range = [0.4, 0.6]
alpha = 0.7
speed = 0.6
[[av]]
position_range = [0.7, 0.95]
alpha = 0.6
speed = 0.2
[time]
horizon = 1.0
cfl = 0.9
"#;
    Scenario::from_toml_str(text, "ring-mass").unwrap()
}

#[test]
fn ring_with_avs_conserves_mass_over_10000_steps() {
    let sc = ring_with_avs();
    for seed in 0..3 {
        let mut sim = Simulation::new(&sc, seed);
        let m0 = sim.mass();
        let mut rng_speed = 0.1;
        for k in 0..10_000 {
            if k % 97 == 0 {
                // Vary the desired speeds so that constraints switch on and off.
                rng_speed = (rng_speed * 7.3 + 0.31) % 1.0;
                sim.set_desired_speeds(&[rng_speed, 1.0 - rng_speed, 0.5 * rng_speed])
                    .unwrap();
            }
            sim.substep();
            if k % 500 == 0 {
                for &r in sim.density() {
                    assert!((-1e-12..=1.0 + 1e-12).contains(&r), "rho = {r} at step {k}");
                }
                let y = sim.av_positions();
                assert!(
                    y[0] <= y[1] && y[1] <= y[2] && y[2] <= y[0] + 1.0,
                    "AVs overtook: {y:?}"
                );
            }
        }
        let rel = (sim.mass() - m0).abs() / m0;
        assert!(rel < 1e-12, "seed {seed}: relative mass change {rel:e}");
    }
}

#[test]
fn open_road_mass_changes_by_boundary_fluxes() {
    for name in [
        "shockwave",
        "bottleneck",
        "incident",
        "variable-demand",
        "peak-hour",
    ] {
        let sc = Scenario::load(name).unwrap();
        let mut sim = Simulation::new(&sc, 3);
        let m0 = sim.mass();
        let n = sc.substeps() * sc.episode_steps() as usize;
        for k in 0..n {
            if k % 37 == 0 {
                sim.set_desired_speeds(&vec![(k % 5) as f64 / 4.0; sc.n_avs()])
                    .unwrap();
            }
            sim.substep();
        }
        let expected = m0 + sim.mass_in() - sim.mass_out();
        let scale = m0.max(sim.mass_in()).max(1e-300);
        let err = (sim.mass() - expected).abs() / scale;
        assert!(err < 1e-12, "{name}: mass balance error {err:e}");
        assert!(
            sim.mass_in() > 0.0 && sim.mass_out() > 0.0,
            "{name}: no boundary flux?"
        );
    }
}

#[test]
fn density_stays_within_reduced_capacity() {
    // A lane drop active from t = 0 with initial data below the reduced jam density: the zone's
    // density never exceeds factor * rho_max, and the road never leaves [0, rho_max].
    let text = r#"
name = "drop"
[road]
length = 1.0
cells = 150
boundary = "open"
[initial]
segments = [ { from = 0.0, to = 0.5, rho = 0.7 }, { from = 0.5, to = 1.0, rho = 0.3 } ]
[[av]]
position = 0.2
alpha = 0.5
speed = 0.2
[time]
horizon = 2.0
cfl = 0.95
[inflow]
points = [ { t = 0.0, flux = 0.25 }, { t = 1.0, flux = 0.1 } ]
[outflow]
points = [ { t = 0.0, flux = 0.05 }, { t = 1.5, flux = 0.25 } ]
[capacity]
zones = [ { from = 0.4, to = 0.6, factor = 0.5 }, { from = 0.8, to = 0.9, factor = 0.3, start = 0.5, end = 1.0 } ]
"#;
    let sc = Scenario::from_toml_str(text, "drop").unwrap();
    let mut sim = Simulation::new(&sc, 0);
    let n = sc.substeps() * sc.episode_steps() as usize;
    let mut zone_was_full = false;
    for k in 0..n {
        sim.substep();
        let t = sim.time();
        for (j, &r) in sim.density().iter().enumerate() {
            assert!(
                (-1e-12..=1.0 + 1e-12).contains(&r),
                "rho = {r} in cell {j} at step {k}"
            );
            let x = (j as f64 + 0.5) / 150.0;
            // The permanent zone started at t = 0 below its reduced max: it stays below.
            if (0.4..0.6).contains(&x) {
                assert!(
                    r <= 0.5 + 1e-12,
                    "rho = {r} above the reduced max 0.5 in cell {j} at t = {t}"
                );
                zone_was_full |= r > 0.45;
            }
        }
    }
    assert!(zone_was_full, "the test should congest the lane drop");
}
