//! ARZ with relaxation on a ring: conservation, the relaxation limit (LWR with flux Q), linear
//! stability against the dispersion relation, and jamitons that do not depend on the grid.

use std::f64::consts::PI;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sim::arz::scheme::{Av, Boundary, Grid, Order, Scratch, step, to_conservative};
use sim::arz::{ArzParams, ArzSpec, lwr};

fn ring(dx: f64, order: Order) -> Grid {
    Grid {
        dx,
        boundary: Boundary::Ring,
        order,
    }
}

/// Runs `steps` steps of `dt`, calling `each` after every step.
#[allow(clippy::too_many_arguments)]
fn run(
    p: &ArzParams,
    grid: &Grid,
    dt: f64,
    steps: usize,
    rho: &mut [f64],
    y: &mut [f64],
    avs: &mut [Av],
    mut each: impl FnMut(usize, &[f64], &[f64], &[Av]),
) {
    let mut scr = Scratch::new(rho.len(), avs.len());
    for k in 0..steps {
        step(p, grid, dt, rho, y, avs, None, &mut scr);
        each(k, rho, y, avs);
    }
}

#[test]
fn ring_conserves_mass_and_y_to_round_off_and_keeps_the_invariant_domain() {
    let free = ArzSpec {
        tau: f64::INFINITY,
        ..ArzSpec::default()
    }
    .validate()
    .unwrap();
    let relaxed = ArzParams::default();
    for (p, y_conserved) in [(free, true), (relaxed, false)] {
        for order in [Order::First, Order::Second] {
            let n = 200;
            let dx = 1.0 / n as f64;
            let mut rng = ChaCha8Rng::seed_from_u64(11);
            let mut rho = vec![0.0; n];
            let mut y = vec![0.0; n];
            for j in 0..n {
                // Random states in the invariant domain, including vacuum patches.
                let r: f64 = if j % 37 < 3 {
                    0.0
                } else {
                    rng.random_range(0.0..0.95)
                };
                let vmax = (p.w_max() - p.kp * r).min(1.0);
                let v = rng.random_range(0.0..vmax);
                rho[j] = r;
                y[j] = to_conservative(&p, r, v);
            }
            let mut avs = vec![Av::new(0.2, 0.3, 0.0), Av::new(0.6, 0.5, 0.5)];
            let m0: f64 = rho.iter().sum::<f64>() * dx;
            let y0: f64 = y.iter().sum::<f64>() * dx;
            let dt = p.fixed_dt(dx);
            run(
                &p,
                &ring(dx, order),
                dt,
                2000,
                &mut rho,
                &mut y,
                &mut avs,
                |k, r, yy, a| {
                    let m: f64 = r.iter().sum::<f64>() * dx;
                    assert!(
                        (m - m0).abs() < 1e-12,
                        "{order:?} step {k}: mass {m} vs {m0}"
                    );
                    if y_conserved {
                        let yt: f64 = yy.iter().sum::<f64>() * dx;
                        assert!(
                            (yt - y0).abs() < 1e-12,
                            "{order:?} step {k}: y {yt} vs {y0}"
                        );
                    }
                    for j in 0..n {
                        assert!(
                            r[j] >= -1e-13 && r[j] <= p.rho_max + 1e-12,
                            "rho {} at {j}",
                            r[j]
                        );
                        if r[j] > 1e-6 {
                            let w = yy[j] / r[j];
                            assert!(
                                w - p.kp * r[j] >= -1e-9,
                                "{order:?} v = {} < 0 at {j} (step {k}), rho {}",
                                w - p.kp * r[j],
                                r[j]
                            );
                            assert!(w <= p.w_max() + 1e-9, "w {w} > w_max at {j}");
                        }
                    }
                    assert!(a[0].position <= a[1].position, "no overtaking");
                },
            );
        }
    }
}

#[test]
fn small_tau_approaches_lwr_with_flux_q() {
    // Smooth stable data (densities 0.6..0.9, outside the unstable band) at equilibrium; the
    // ARZ solution at T approaches the LWR solution with flux Q as tau -> 0 (the difference is
    // O(tau) plus the discretization errors).
    let n = 400;
    let fine = 4 * n;
    let t_end = 0.5;
    let rho0 = |x: f64| 0.75 + 0.15 * (2.0 * PI * x).sin();
    let base = ArzParams::default();
    // LWR reference on a 4x finer grid, averaged back to n cells.
    let mut lw: Vec<f64> = (0..fine)
        .map(|j| rho0((j as f64 + 0.5) / fine as f64))
        .collect();
    let mut faces = vec![0.0; fine + 1];
    let dxf = 1.0 / fine as f64;
    let dtf0 = 0.9 * dxf / 1.0;
    let sf = (t_end / dtf0).ceil() as usize;
    for _ in 0..sf {
        lwr::step(&base, &mut lw, t_end / sf as f64, dxf, true, &mut faces);
    }
    let reference: Vec<f64> = (0..n)
        .map(|j| lw[4 * j..4 * j + 4].iter().sum::<f64>() / 4.0)
        .collect();
    let mut errs = Vec::new();
    for tau in [0.04, 0.01, 0.0025] {
        let p = ArzSpec {
            tau,
            ..ArzSpec::default()
        }
        .validate()
        .unwrap();
        let dx = 1.0 / n as f64;
        let mut rho: Vec<f64> = (0..n).map(|j| rho0((j as f64 + 0.5) * dx)).collect();
        let mut y: Vec<f64> = rho
            .iter()
            .map(|&r| to_conservative(&p, r, p.v_eq(r)))
            .collect();
        let dt0 = p.fixed_dt(dx);
        let steps = (t_end / dt0).ceil() as usize;
        run(
            &p,
            &ring(dx, Order::Second),
            t_end / steps as f64,
            steps,
            &mut rho,
            &mut y,
            &mut [],
            |_, _, _, _| {},
        );
        let e: f64 = rho
            .iter()
            .zip(&reference)
            .map(|(a, b)| (a - b).abs())
            .sum::<f64>()
            * dx;
        errs.push(e);
    }
    println!("relaxation limit: L1 distance to LWR at tau = 0.04, 0.01, 0.0025: {errs:?}");
    assert!(errs[1] < errs[0] && errs[2] < errs[1], "{errs:?}");
    assert!(errs[2] < 2e-3, "{errs:?}");
}

/// The complex amplitude of Fourier mode 1 of rho - mean on a ring.
fn mode1(rho: &[f64]) -> (f64, f64) {
    let n = rho.len();
    let mean = rho.iter().sum::<f64>() / n as f64;
    let (mut re, mut im) = (0.0, 0.0);
    for (j, &r) in rho.iter().enumerate() {
        let ph = 2.0 * PI * (j as f64 + 0.5) / n as f64;
        re += (r - mean) * ph.cos();
        im -= (r - mean) * ph.sin();
    }
    (2.0 * re / n as f64, 2.0 * im / n as f64)
}

/// Least-squares slope of (t, ln a).
fn slope(ts: &[f64], ys: &[f64]) -> f64 {
    let n = ts.len() as f64;
    let (mt, my) = (ts.iter().sum::<f64>() / n, ys.iter().sum::<f64>() / n);
    let num: f64 = ts.iter().zip(ys).map(|(t, y)| (t - mt) * (y - my)).sum();
    let den: f64 = ts.iter().map(|t| (t - mt) * (t - mt)).sum();
    num / den
}

/// Measured growth rate of the linear eigenmode of wavelength `length` about uniform flow at
/// `rho_bar` (second order, `n` cells, over `t_end`).
fn measured_rate(p: &ArzParams, rho_bar: f64, length: f64, n: usize, t_end: f64) -> f64 {
    let k = 2.0 * PI / length;
    let (sr, si) = p.growth_root(rho_bar, k);
    // Eigenvector: r = eps cos(kx), u = (eps / (k rho)) (-Im s cos kx - Re s sin kx).
    let eps = 1e-4;
    let dx = length / n as f64;
    let v_bar = p.v_eq(rho_bar);
    let mut rho = vec![0.0; n];
    let mut y = vec![0.0; n];
    for j in 0..n {
        let x = (j as f64 + 0.5) * dx;
        let r = rho_bar + eps * (k * x).cos();
        let u = eps / (k * rho_bar) * (-si * (k * x).cos() - sr * (k * x).sin());
        rho[j] = r;
        y[j] = to_conservative(p, r, v_bar + u);
    }
    let dt0 = p.fixed_dt(dx);
    let steps = (t_end / dt0).ceil() as usize;
    let dt = t_end / steps as f64;
    let (mut ts, mut ls) = (Vec::new(), Vec::new());
    run(
        p,
        &ring(dx, Order::Second),
        dt,
        steps,
        &mut rho,
        &mut y,
        &mut [],
        |s, r, _, _| {
            if s % 20 == 0 {
                let (a, b) = mode1(r);
                ts.push((s + 1) as f64 * dt);
                ls.push((a * a + b * b).sqrt().ln());
            }
        },
    );
    slope(&ts, &ls)
}

#[test]
fn linear_growth_matches_the_dispersion_relation() {
    let p = ArzParams::default();
    let band = p.unstable_band().unwrap();
    let length = 1.0;
    let k = 2.0 * PI / length;
    for rho_bar in [0.4, 0.45, 0.5] {
        assert!(rho_bar > band.lo && rho_bar < band.hi);
        let theory = p.growth_rate(rho_bar, k);
        // Short waves grow faster than mode 1 (the rate increases with k), and the second-order
        // scheme resolves them: seeded by round-off they overtake mode 1 after t ~ 4 at rho 0.4,
        // so the rate is measured over t in [0, 3], where mode 1 grows by e^1.9 and stays linear.
        let measured = measured_rate(&p, rho_bar, length, 400, 3.0);
        println!("rho {rho_bar}: growth rate theory {theory:.4}, measured {measured:.4}");
        assert!(theory > 0.0);
        assert!(
            (measured - theory).abs() <= 0.1 * theory,
            "rho {rho_bar}: measured {measured}, theory {theory}"
        );
    }
    for rho_bar in [0.25, 0.7] {
        assert!(rho_bar < band.lo || rho_bar > band.hi);
        let theory = p.growth_rate(rho_bar, k);
        let measured = measured_rate(&p, rho_bar, length, 400, 3.0);
        println!("rho {rho_bar}: decay rate theory {theory:.4}, measured {measured:.4}");
        assert!(
            theory < 0.0 && measured < 0.0,
            "rho {rho_bar}: {measured} vs {theory}"
        );
    }
}

/// A jamiton run: ring of length `length`, mean density 0.45 with a 1% sinusoidal perturbation
/// at equilibrium speed, `n` cells, to `t_end`. Returns (wave speed, max - min of rho, mode-1
/// amplitude) measured over the last `window` time units.
fn jamiton(n: usize, length: f64, t_end: f64, window: f64, order: Order) -> (f64, f64, f64) {
    let p = ArzParams::default();
    let dx = length / n as f64;
    let k = 2.0 * PI / length;
    let mut rho: Vec<f64> = (0..n)
        .map(|j| 0.45 * (1.0 + 0.01 * (k * (j as f64 + 0.5) * dx).sin()))
        .collect();
    let mut y: Vec<f64> = rho
        .iter()
        .map(|&r| to_conservative(&p, r, p.v_eq(r)))
        .collect();
    let dt0 = p.fixed_dt(dx);
    let steps = (t_end / dt0).ceil() as usize;
    let dt = t_end / steps as f64;
    let start = ((t_end - window) / dt) as usize;
    let (mut ts, mut phases) = (Vec::new(), Vec::new());
    let mut last = 0.0;
    let mut unwrap = 0.0;
    let mut amp = 0.0;
    run(
        &p,
        &ring(dx, order),
        dt,
        steps,
        &mut rho,
        &mut y,
        &mut [],
        |s, r, _, _| {
            if s >= start && s % 10 == 0 {
                let (a, b) = mode1(r);
                let ph = b.atan2(a);
                if !ts.is_empty() {
                    let mut d = ph - last;
                    while d > PI {
                        d -= 2.0 * PI;
                    }
                    while d < -PI {
                        d += 2.0 * PI;
                    }
                    unwrap += d;
                }
                last = ph;
                ts.push((s + 1) as f64 * dt);
                phases.push(unwrap);
                amp = (a * a + b * b).sqrt();
            }
        },
    );
    // mode1 uses e^{-ikx}: a wave f(x - c t) has phase -k c t.
    let c = -slope(&ts, &phases) / k;
    let hi = rho.iter().cloned().fold(f64::MIN, f64::max);
    let lo = rho.iter().cloned().fold(f64::MAX, f64::min);
    (c, hi - lo, amp)
}

#[test]
fn jamitons_do_not_depend_on_the_grid() {
    // Ring of length 1 (one jamiton per ring: mode 1 has growth rate 0.61 at rho 0.45, so the 1%
    // perturbation saturates by t ~ 10), measured over t in [30, 40].
    let (length, t_end, window) = (1.0, 40.0, 10.0);
    let a = jamiton(400, length, t_end, window, Order::Second);
    let b = jamiton(800, length, t_end, window, Order::Second);
    println!(
        "jamiton 400 cells: speed {:.5}, max-min {:.5}, mode-1 amp {:.5}",
        a.0, a.1, a.2
    );
    println!(
        "jamiton 800 cells: speed {:.5}, max-min {:.5}, mode-1 amp {:.5}",
        b.0, b.1, b.2
    );
    assert!(a.1 > 0.1, "a jamiton formed: amplitude {}", a.1);
    let rel = |x: f64, y: f64| (x - y).abs() / y.abs();
    assert!(rel(a.0, b.0) < 0.03, "speed {} vs {}", a.0, b.0);
    assert!(rel(a.1, b.1) < 0.03, "amplitude {} vs {}", a.1, b.1);
    assert!(rel(a.2, b.2) < 0.03, "mode-1 amplitude {} vs {}", a.2, b.2);
}

#[test]
fn open_road_mass_balance_and_noise_keeps_the_domain() {
    // An open road fed by a given upstream state, with relaxation, optionally an AV and 1%
    // persistent noise: mass changes exactly by the boundary fluxes and the invariant domain
    // holds; a uniform stable state stays uniform without noise and is perturbed with it.
    use sim::arz::Prim;
    use sim::arz::noise::{NoiseSpec, PersistentNoise};
    use sim::arz::scheme::Ghost;
    let p = ArzParams::default();
    let n = 200;
    let dx = 1.0 / n as f64;
    let inflow = Prim {
        rho: 0.25,
        v: p.v_eq(0.25),
    };
    let run = |order: Order, with_av: bool, noisy: bool| -> f64 {
        let grid = Grid {
            dx,
            boundary: Boundary::Open {
                left: Ghost::State(inflow),
                right: Ghost::Copy,
            },
            order,
        };
        let mut rho = vec![0.25; n];
        let mut y: Vec<f64> = rho
            .iter()
            .map(|&r| to_conservative(&p, r, p.v_eq(r)))
            .collect();
        let mut avs: Vec<Av> = if with_av {
            vec![Av::new(0.3, 0.4, 0.5)]
        } else {
            Vec::new()
        };
        let mut scr = Scratch::new(n, avs.len());
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let spec = NoiseSpec {
            amplitude: 0.01,
            modes: 4,
            corr_time: 2.0,
        };
        let mut noise = PersistentNoise::new(spec, n, 1.0, &mut rng);
        let dt = p.fixed_dt(dx);
        let m0: f64 = rho.iter().sum::<f64>() * dx;
        let mut net = 0.0;
        for _ in 0..3000 {
            noise.advance(dt, &mut rng);
            let forcing = if noisy { Some(noise.field()) } else { None };
            let f = step(&p, &grid, dt, &mut rho, &mut y, &mut avs, forcing, &mut scr);
            net += f.rho_in - f.rho_out;
            for j in 0..n {
                assert!(rho[j] >= -1e-13 && rho[j] <= p.rho_max + 1e-12);
                if rho[j] > 1e-6 {
                    let w = y[j] / rho[j];
                    assert!(w - p.kp * rho[j] >= -1e-9 && w <= p.w_max() + 1e-9);
                }
            }
        }
        let m: f64 = rho.iter().sum::<f64>() * dx;
        assert!(
            (m - m0 - net).abs() < 1e-12,
            "{order:?}: {m} - {m0} vs net {net}"
        );
        if with_av {
            assert!(avs[0].position >= 1.0, "the AV left: {}", avs[0].position);
        }
        rho.iter().cloned().fold(f64::MIN, f64::max) - rho.iter().cloned().fold(f64::MAX, f64::min)
    };
    for order in [Order::First, Order::Second] {
        run(order, true, true);
        let calm = run(order, false, false);
        let noisy = run(order, false, true);
        assert!(
            calm < 1e-12,
            "{order:?}: uniform flow stays uniform ({calm})"
        );
        assert!(noisy > 1e-4, "{order:?}: the noise perturbs it ({noisy})");
    }
}
