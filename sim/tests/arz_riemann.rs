//! ARZ Riemann problems without relaxation (tau = infinity): the scheme converges to the exact
//! solutions, classical (a 1-shock, a 1-rarefaction, a 2-contact, vacuum) and constrained by an
//! AV (the solver of `sim::arz::bottleneck`, alpha = 0 included), under refinement
//! 200 -> 400 -> 800 cells on [0, 1] with copying ghosts and final times at which no wave reaches
//! a boundary. The invariant domain (rho in [0, rho_max], v >= 0, w in the data's range) is
//! checked after every step.

use sim::arz::bottleneck::{AvBranch, ConstrainedArzRiemann};
use sim::arz::riemann::{ArzRiemann, Wave1};
use sim::arz::scheme::{Av, Boundary, Ghost, Grid, Order, Scratch, step, to_conservative};
use sim::arz::{ArzParams, ArzSpec, Prim};

fn params() -> ArzParams {
    ArzSpec {
        tau: f64::INFINITY,
        ..ArzSpec::default()
    }
    .validate()
    .unwrap()
}

struct Case {
    left: Prim,
    right: Prim,
    x0: f64,
    t_end: f64,
    /// (alpha, V_cmd) of an AV starting at x0.
    av: Option<(f64, f64)>,
}

struct Run {
    l1: f64,
    dx: f64,
    av: Option<(f64, f64)>,
}

fn run(p: &ArzParams, c: &Case, n: usize, order: Order) -> Run {
    let dx = 1.0 / n as f64;
    let grid = Grid {
        dx,
        boundary: Boundary::Open {
            left: Ghost::Copy,
            right: Ghost::Copy,
        },
        order,
    };
    let mut rho = vec![0.0; n];
    let mut y = vec![0.0; n];
    for j in 0..n {
        let x = (j as f64 + 0.5) * dx;
        let s = if x < c.x0 { c.left } else { c.right };
        rho[j] = s.rho;
        y[j] = to_conservative(p, s.rho, s.v);
    }
    let wl = c.left.v + p.kp * c.left.rho;
    let wr = c.right.v + p.kp * c.right.rho;
    let (wlo, whi) = (wl.min(wr), wl.max(wr));
    let mut avs: Vec<Av> =
        c.av.iter()
            .map(|&(alpha, v)| Av::new(c.x0, v, alpha))
            .collect();
    let mut scr = Scratch::new(n, avs.len());
    let dt0 = p.fixed_dt(dx);
    let steps = (c.t_end / dt0).ceil() as usize;
    let dt = c.t_end / steps as f64;
    for _ in 0..steps {
        step(p, &grid, dt, &mut rho, &mut y, &mut avs, None, &mut scr);
        for j in 0..n {
            let r = rho[j];
            assert!(r >= -1e-14 && r <= p.rho_max + 1e-12, "rho {r} at {j}");
            if r > 1e-6 {
                let w = y[j] / r;
                assert!(w - p.kp * r >= -1e-9, "v < 0 at {j}: {}", w - p.kp * r);
                // Round-off in y / rho grows as rho -> 0 (near vacuum).
                let tol = 1e-9 + 1e-12 / r;
                assert!(
                    w >= wlo - tol && w <= whi + tol,
                    "w {w} outside [{wlo}, {whi}] (rho {r})"
                );
            }
        }
    }
    let mut er = vec![0.0; n];
    let mut ey = vec![0.0; n];
    let exact_av = match c.av {
        None => {
            ArzRiemann::new(p, c.left, c.right)
                .cell_averages(c.x0, c.t_end, 0.0, dx, &mut er, &mut ey);
            None
        }
        Some((alpha, v)) => {
            let r = ConstrainedArzRiemann::new(p, c.left, c.right, alpha, v);
            r.cell_averages(p, c.x0, c.t_end, 0.0, dx, &mut er, &mut ey);
            Some(c.x0 + r.av_speed * c.t_end)
        }
    };
    let l1 = rho.iter().zip(&er).map(|(a, b)| (a - b).abs()).sum::<f64>() * dx;
    Run {
        l1,
        dx,
        av: exact_av.map(|e| (avs[0].position, e)),
    }
}

fn refine(p: &ArzParams, name: &str, c: &Case, order: Order) -> Vec<f64> {
    let runs: Vec<Run> = [200, 400, 800]
        .iter()
        .map(|&n| run(p, c, n, order))
        .collect();
    let e: Vec<f64> = runs.iter().map(|r| r.l1).collect();
    for w in e.windows(2) {
        assert!(
            w[1] < w[0],
            "{name} ({order:?}): L1 errors must decrease: {e:?}"
        );
    }
    for r in &runs {
        if let Some((y, ye)) = r.av {
            assert!(
                (y - ye).abs() <= 2.0 * r.dx,
                "{name}: AV at {y}, exact {ye} (dx {})",
                r.dx
            );
        }
    }
    println!("{name} {order:?}: L1 {e:?}");
    e
}

fn classical(p: &ArzParams, name: &str, left: Prim, right: Prim, kind: Wave1) {
    assert_eq!(ArzRiemann::new(p, left, right).wave1, kind, "{name}");
    let c = Case {
        left,
        right,
        x0: 0.5,
        t_end: 0.3,
        av: None,
    };
    let e1 = refine(p, name, &c, Order::First);
    let e2 = refine(p, name, &c, Order::Second);
    assert!(e2[2] < e1[2], "{name}: second order {e2:?} vs first {e1:?}");
}

#[test]
fn one_shock() {
    let p = params();
    // w_L = 1.1, rho_M = 0.6: a 1-shock of speed -0.1, then the contact at v_R = 0.2.
    classical(
        &p,
        "1-shock",
        Prim { rho: 0.2, v: 0.8 },
        Prim { rho: 0.5, v: 0.2 },
        Wave1::Shock,
    );
}

#[test]
fn one_rarefaction() {
    let p = params();
    // w_L = 1.15, rho_M = 0.433: a fan over [-0.95, -0.15], then the contact at 0.5.
    classical(
        &p,
        "1-rarefaction",
        Prim { rho: 0.7, v: 0.1 },
        Prim { rho: 0.3, v: 0.5 },
        Wave1::Rarefaction,
    );
}

#[test]
fn two_contact() {
    let p = params();
    // Same speed 0.5 on both sides, w_L = 0.95 gives rho_M = rho_L: a pure contact.
    let (l, r) = (Prim { rho: 0.3, v: 0.5 }, Prim { rho: 0.6, v: 0.5 });
    let s = ArzRiemann::new(&p, l, r);
    assert!((s.middle.rho - 0.3).abs() < 1e-12);
    classical(&p, "2-contact", l, r, Wave1::Rarefaction);
}

#[test]
fn vacuum() {
    let p = params();
    // w_L = 0.8 < v_R = 0.9: vacuum between the fan's edge 0.8 and the contact 0.9.
    classical(
        &p,
        "vacuum",
        Prim { rho: 0.4, v: 0.2 },
        Prim { rho: 0.1, v: 0.9 },
        Wave1::Vacuum,
    );
}

fn constrained(p: &ArzParams, name: &str, c: Case, branch: AvBranch) -> Vec<f64> {
    let (alpha, v) = c.av.unwrap();
    let r = ConstrainedArzRiemann::new(p, c.left, c.right, alpha, v);
    assert_eq!(r.branch, branch, "{name}");
    refine(p, name, &c, Order::First)
}

#[test]
fn constrained_uniform_flow() {
    let p = params();
    // Uniform (0.3, 0.7) behind an AV at V = 0.3 that leaves half the road: u_hat behind it,
    // u_check ahead, both on w = 1.15.
    let u = Prim { rho: 0.3, v: 0.7 };
    let e = constrained(
        &p,
        "uniform, alpha 0.5",
        Case {
            left: u,
            right: u,
            x0: 0.3,
            t_end: 0.6,
            av: Some((0.5, 0.3)),
        },
        AvBranch::NonClassical,
    );
    assert!(e[1] < 5e-3, "{e:?}");
}

#[test]
fn constrained_moving_wall() {
    let p = params();
    // alpha = 0: nothing passes; the platoon behind drives at V = 0.3 and vacuum opens ahead.
    let u = Prim {
        rho: 0.3,
        v: p.v_eq(0.3),
    };
    let r = ConstrainedArzRiemann::new(&p, u, u, 0.0, 0.3);
    assert_eq!(r.check.rho, 0.0);
    assert!((r.hat.v - 0.3).abs() < 1e-12);
    let e = constrained(
        &p,
        "moving wall",
        Case {
            left: u,
            right: u,
            x0: 0.3,
            t_end: 0.6,
            av: Some((0.0, 0.3)),
        },
        AvBranch::NonClassical,
    );
    assert!(e[1] < 5e-3, "{e:?}");
}

#[test]
fn constrained_jam_head() {
    let p = params();
    // The AV starts where a dense slow queue meets light fast traffic (a 1-rarefaction); the
    // classical state at xi = V violates the alpha = 0.4 constraint.
    let e = constrained(
        &p,
        "jam head, alpha 0.4",
        Case {
            left: Prim { rho: 0.6, v: 0.2 },
            right: Prim { rho: 0.2, v: 0.8 },
            x0: 0.3,
            t_end: 0.5,
            av: Some((0.4, 0.35)),
        },
        AvBranch::NonClassical,
    );
    assert!(e[1] < 1e-2, "{e:?}");
}

#[test]
fn constrained_follows_slow_traffic() {
    let p = params();
    // V_cmd = 0.6 above v_R = 0.25: the AV follows the contact.
    constrained(
        &p,
        "follows",
        Case {
            left: Prim { rho: 0.3, v: 0.7 },
            right: Prim { rho: 0.6, v: 0.25 },
            x0: 0.3,
            t_end: 0.6,
            av: Some((0.5, 0.6)),
        },
        AvBranch::Follows,
    );
}
