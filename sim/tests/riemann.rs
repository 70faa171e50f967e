//! Convergence of the scheme to exact Riemann solutions (Lax-Oleinik,
//! and Delle Monache & Goatin 2014 with an AV), without and with an AV.
//!
//! L1 errors are measured against exact cell averages at 200, 400 and 800 cells on [0, 1], with
//! transparent boundaries and final times chosen so no wave reaches a boundary.

mod common;

use common::{Riemann, Run, orders};

fn refine(c: &Riemann) -> Vec<Run> {
    [200, 400, 800].iter().map(|&n| c.run(n)).collect()
}

fn l1s(runs: &[Run]) -> Vec<f64> {
    runs.iter().map(|r| r.l1).collect()
}

fn assert_decreasing(name: &str, e: &[f64]) {
    for w in e.windows(2) {
        assert!(
            w[1] < w[0],
            "{name}: L1 errors must decrease under refinement: {e:?}"
        );
    }
}

#[test]
fn classical_shock_first_order() {
    // 0.2 -> 0.6: a shock of speed 0.2.
    let c = Riemann {
        rl: 0.2,
        rr: 0.6,
        x0: 0.4,
        t_end: 0.5,
        av: None,
    };
    let e = l1s(&refine(&c));
    assert_decreasing("shock", &e);
    let p = orders(&e);
    assert!(
        p.iter().all(|&p| p >= 0.9),
        "shock: observed orders {p:?} (errors {e:?})"
    );
}

#[test]
fn classical_rarefaction() {
    // 0.9 -> 0.6: a rarefaction between -0.8 and -0.2.
    let c = Riemann {
        rl: 0.9,
        rr: 0.6,
        x0: 0.6,
        t_end: 0.5,
        av: None,
    };
    let e = l1s(&refine(&c));
    assert_decreasing("rarefaction", &e);
    let p = orders(&e);
    assert!(
        p.iter().all(|&p| p >= 0.6),
        "rarefaction: observed orders {p:?} (errors {e:?})"
    );
}

#[test]
fn classical_transonic_rarefaction() {
    // 0.8 -> 0.1: the fan [-0.6, 0.8] contains the sonic point rho_c (xi = 0).
    let c = Riemann {
        rl: 0.8,
        rr: 0.1,
        x0: 0.5,
        t_end: 0.5,
        av: None,
    };
    let e = l1s(&refine(&c));
    assert_decreasing("transonic", &e);
    let p = orders(&e);
    assert!(
        p.iter().all(|&p| p >= 0.6),
        "transonic: observed orders {p:?} (errors {e:?})"
    );
}

fn check_av_case(name: &str, c: &Riemann) -> Vec<f64> {
    let runs = refine(c);
    let e = l1s(&runs);
    assert_decreasing(name, &e);
    for r in &runs {
        let (y, ye) = (r.av_position.unwrap(), r.exact_av_position.unwrap());
        assert!(
            (y - ye).abs() <= 2.0 * r.dx,
            "{name}: AV at {y}, exact {ye} (dx {})",
            r.dx
        );
    }
    e
}

#[test]
fn non_classical_design_worked_case() {
    // Worked by hand (Delle Monache & Goatin 2014): uniform 0.35, V = 0.3, alpha = 0.6. The
    // exact solution holds rho_hat behind the AV and rho_check ahead; the scheme must switch free
    // flow to the congested branch.
    let c = Riemann {
        rl: 0.35,
        rr: 0.35,
        x0: 0.3,
        t_end: 0.8,
        av: Some((0.6, 0.3)),
    };
    let e = check_av_case("worked case", &c);
    // For scale: the conservative reconstruction is near 1e-3 at 400 cells; capping the face
    // with the cell average would be ten times worse.
    assert!(e[1] < 1.5e-3, "worked case: L1 at 400 cells = {}", e[1]);
}

#[test]
fn non_classical_inside_rarefaction() {
    // 0.4 -> 0.2 sampled at V = 0.3 gives 0.35 in (rho_check, rho_hat).
    let c = Riemann {
        rl: 0.4,
        rr: 0.2,
        x0: 0.2,
        t_end: 0.8,
        av: Some((0.6, 0.3)),
    };
    let e = check_av_case("rarefaction data", &c);
    assert!(e[1] < 1.5e-3, "{e:?}");
}

#[test]
fn non_classical_behind_fast_shock() {
    // 0.2 -> 0.25 (shock speed 0.55 > V = 0.5): r* = 0.2 violates the alpha = 0.5 constraint.
    let c = Riemann {
        rl: 0.2,
        rr: 0.25,
        x0: 0.2,
        t_end: 0.8,
        av: Some((0.5, 0.5)),
    };
    let e = check_av_case("shock data", &c);
    assert!(e[1] < 2e-3, "{e:?}");
}

#[test]
fn non_classical_at_jam_head() {
    // 0.8 -> 0.1: the AV starts in a dissolving jam head; the cell is above rho_hat at first.
    let c = Riemann {
        rl: 0.8,
        rr: 0.1,
        x0: 0.3,
        t_end: 0.6,
        av: Some((0.6, 0.3)),
    };
    let e = check_av_case("jam head", &c);
    assert!(e[1] < 2e-3, "{e:?}");
}

#[test]
fn an_av_that_cannot_be_passed_is_a_moving_wall() {
    // alpha = 0: F_0 = 0, rho_check = 0, rho_hat = 1 - V. Uniform 0.35 and V = 0.3: the platoon
    // behind drives at V at rho_hat = 0.7 (a shock upstream), and ahead of the AV a vacuum opens
    // up to the tail of the traffic, which leaves at v(0.35) = 0.65.
    let c = Riemann {
        rl: 0.35,
        rr: 0.35,
        x0: 0.3,
        t_end: 0.8,
        av: Some((0.0, 0.3)),
    };
    let e = check_av_case("alpha = 0", &c);
    assert!(e[1] < 2e-3, "{e:?}");
    // Nothing passes: between the AV's cell and the traffic's tail the road stays empty, up to
    // the exponentially small remnant (~1e-9 vehicles at 200 cells) that the upwind scheme
    // leaves of the initial data there as it drains; a leak through the AV would carry flux.
    for n in [200usize, 400] {
        let r = c.run(n);
        let y = r.av_position.unwrap();
        let tail = c.x0 + 0.65 * c.t_end;
        let dx = 1.0 / n as f64;
        let (lo, hi) = (
            ((y / dx) as usize) + 2,
            ((tail / dx) as usize).saturating_sub(4),
        );
        assert!(lo < hi, "no vacuum zone to check at {n} cells");
        let leaked: f64 = r.rho[lo..hi].iter().sum::<f64>() * dx;
        assert!(
            leaked < 1e-6,
            "{n} cells: {leaked} vehicles passed an alpha = 0 AV"
        );
    }
}

#[test]
fn an_av_that_cannot_be_passed_in_a_dissolving_jam() {
    // alpha = 0 in the jam head 0.8 -> 0.1 (the AV's cell above rho_hat = 0.7 at first).
    let c = Riemann {
        rl: 0.8,
        rr: 0.1,
        x0: 0.3,
        t_end: 0.6,
        av: Some((0.0, 0.3)),
    };
    let e = check_av_case("alpha = 0, jam head", &c);
    assert!(e[1] < 3e-3, "{e:?}");
}

#[test]
fn av_slowed_by_congestion() {
    // 0.9 -> 0.6 with V = 0.7 > v(0.6) = 0.4: the AV just follows traffic at 0.4.
    let c = Riemann {
        rl: 0.9,
        rr: 0.6,
        x0: 0.5,
        t_end: 0.8,
        av: Some((0.6, 0.7)),
    };
    check_av_case("slowed", &c);
}

#[test]
fn physical_units_match_normalized() {
    // The worked case in km, h, veh/km: L = 2 km, V_max = 120 km/h, rho_max = 150 veh/km.
    // Scaling x by 2, t by 2/120 and rho by 150 must give the normalized solution.
    let norm = Riemann {
        rl: 0.35,
        rr: 0.35,
        x0: 0.3,
        t_end: 0.8,
        av: Some((0.6, 0.3)),
    };
    let sc_n = norm.scenario(200);
    let text = format!(
        "name = \"physical\"\n[road]\nlength = 2.0\ncells = 200\nv_max = 120.0\nrho_max = 150.0\n\
         [initial]\nsegments = [ {{ from = 0.0, to = 2.0, rho = {} }} ]\n\
         [[av]]\nposition = 0.6\nalpha = 0.6\nspeed = 36.0\n[time]\nhorizon = {}\ncfl = 0.9\n",
        0.35 * 150.0,
        0.8 * 2.0 / 120.0
    );
    let sc_p = sim::Scenario::from_toml_str(&text, "physical").unwrap();
    assert_eq!(
        sc_p.substeps() * sc_p.episode_steps() as usize,
        sc_n.substeps() * sc_n.episode_steps() as usize
    );
    let mut a = sim::Simulation::new(&sc_n, 0);
    let mut b = sim::Simulation::new(&sc_p, 0);
    for _ in 0..sc_n.substeps() * sc_n.episode_steps() as usize {
        a.substep();
        b.substep();
    }
    // Round-off differs between the two unit systems; the scheme is continuous in the data, so
    // the two agree far below any unit error (which would be of order 1).
    for (x, y) in a.density().iter().zip(b.density()) {
        assert!((x - y / 150.0).abs() < 1e-9, "{x} vs {}", y / 150.0);
    }
    assert!((a.av_positions()[0] - b.av_positions()[0] / 2.0).abs() < 1e-9);
}

#[test]
fn no_spike_above_rho_hat_behind_the_av() {
    // On the worked case the exact solution never exceeds rho_hat; a full AV cell that
    // round-off puts just above rho_hat must not keep filling (the fluxes are continuous there).
    for (cells, x0) in [(200, 0.3), (400, 0.3), (800, 0.3), (400, 0.30071)] {
        let c = Riemann {
            rl: 0.35,
            rr: 0.35,
            x0,
            t_end: 0.8,
            av: Some((0.6, 0.3)),
        };
        let sc = c.scenario(cells);
        let mut sim = sim::Simulation::new(&sc, 0);
        let hat =
            sim::flux::Constraint::new(&sim::flux::Greenshields::NORMALIZED, 0.6, 0.3).rho_hat;
        for k in 0..sc.substeps() * sc.episode_steps() as usize {
            sim.substep();
            let max = sim.density().iter().cloned().fold(0.0, f64::max);
            assert!(
                max <= hat + 1e-3,
                "{cells} cells, step {k}: max density {max} > rho_hat {hat}"
            );
        }
    }
}

#[test]
fn two_avs_superpose_while_their_waves_are_apart() {
    // Uniform 0.35 with two AVs (V = 0.3, alpha = 0.6) at 0.15 and 0.55: until t = 0.5 their
    // fans [x0 + 0.0786 t, x0 + 0.5214 t] do not meet, so the exact solution is the worked case
    // twice.
    use sim::flux::Greenshields;
    use sim::riemann::ConstrainedRiemann;
    let exact = ConstrainedRiemann::new(Greenshields::NORMALIZED, 0.6, 0.35, 0.35, 0.3);
    let t = 0.5;
    let mut errors = Vec::new();
    for cells in [200usize, 400, 800] {
        let text = format!(
            "name = \"two\"\n[road]\ncells = {cells}\n[initial]\nsegments = [ {{ from = 0.0, to = 1.0, rho = 0.35 }} ]\n\
             [[av]]\nposition = 0.15\nalpha = 0.6\nspeed = 0.3\n[[av]]\nposition = 0.55\nalpha = 0.6\nspeed = 0.3\n\
             [time]\nhorizon = {t}\ncfl = 0.9\n"
        );
        let sc = sim::Scenario::from_toml_str(&text, "two").unwrap();
        let mut sim = sim::Simulation::new(&sc, 0);
        for _ in 0..sc.substeps() * sc.episode_steps() as usize {
            sim.substep();
        }
        let dx = 1.0 / cells as f64;
        let mut l1 = 0.0;
        for (j, r) in sim.density().iter().enumerate() {
            // Exact cell average: 64-point midpoint rule on the superposed solution.
            let mut acc = 0.0;
            for k in 0..64 {
                let x = (j as f64 + (k as f64 + 0.5) / 64.0) * dx;
                let x0 = if x < 0.5 { 0.15 } else { 0.55 };
                acc += exact.sample((x - x0) / t);
            }
            l1 += (r - acc / 64.0).abs() * dx;
        }
        errors.push(l1);
        for (y, x0) in sim.av_positions().iter().zip([0.15, 0.55]) {
            assert!((y - (x0 + 0.3 * t)).abs() <= 2.0 * dx, "AV at {y}");
        }
    }
    assert!(errors[1] < errors[0] && errors[2] < errors[1], "{errors:?}");
    assert!(errors[1] < 2.0e-3, "{errors:?}");
}
