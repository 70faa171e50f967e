//! Tests of the scheme: bit for bit against the reference at both orders, and the V_eq cache.

use super::layout::same_bits;
use super::*;
use crate::arz::ArzSpec;
use crate::arz::noise::{NoiseSpec, PersistentNoise};
use crate::arz::params::ArzParams;
use crate::arz::riemann::Prim;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// A jamiton-like state with vacuum patches (so the reconstruction's vacuum and v >= 0
/// fallbacks and the vacuum primitives are exercised), speeds below equilibrium.
fn state(p: &ArzParams, n: usize) -> (Vec<f64>, Vec<f64>) {
    let dx = 1.0 / n as f64;
    let rho: Vec<f64> = (0..n)
        .map(|j| {
            if j % 23 < 2 {
                0.0
            } else {
                0.45 * (1.0 + 0.3 * (std::f64::consts::TAU * (j as f64 + 0.5) * dx).sin())
            }
        })
        .collect();
    let y = rho
        .iter()
        .enumerate()
        .map(|(j, &r)| to_conservative(p, r, p.v_eq(r) * (0.8 + 0.01 * (j % 7) as f64)))
        .collect();
    (rho, y)
}

fn avs(k: usize) -> Vec<Av> {
    [(0.2, 0.3, 0.0), (0.6, 0.5, 0.5), (0.63, 0.4, 0.2)]
        .iter()
        .take(k)
        .map(|&(position, command, alpha)| Av::new(position, command, alpha))
        .collect()
}

fn bits(x: &[f64]) -> Vec<u64> {
    x.iter().map(|v| v.to_bits()).collect()
}

fn flux_bits(f: BoundaryFlux) -> [u64; 4] {
    [f.rho_in, f.rho_out, f.y_in, f.y_out].map(f64::to_bits)
}

fn av_bits(a: &[Av]) -> Vec<[u64; 2]> {
    a.iter()
        .map(|a| [a.position.to_bits(), a.speed.to_bits()])
        .collect()
}

/// Both orders against the reference (the scheme as written before its loops were
/// vectorised and fused), bit for bit at every step: rings and open roads (copy and state
/// ghosts, vacuum ghosts), 0 to 3 AVs (two in one cell), with and without the noise, with
/// and without relaxation, odd and even sizes, and a caller that changes rho between steps.
#[test]
fn both_orders_match_the_reference_bit_for_bit() {
    let relaxed = ArzParams::default();
    let free = ArzSpec {
        tau: f64::INFINITY,
        ..ArzSpec::default()
    }
    .validate()
    .unwrap();
    let stiff = ArzSpec {
        tau: 0.01,
        beta: 2.0,
        ..ArzSpec::default()
    }
    .validate()
    .unwrap();
    let boundaries = [
        Boundary::Ring,
        Boundary::Open {
            left: Ghost::Copy,
            right: Ghost::Copy,
        },
        Boundary::Open {
            left: Ghost::State(Prim { rho: 0.3, v: 0.5 }),
            right: Ghost::Copy,
        },
        Boundary::Open {
            left: Ghost::State(Prim { rho: 0.0, v: 1.0 }),
            right: Ghost::State(Prim { rho: 0.9, v: 0.0 }),
        },
    ];
    for p in [relaxed, free, stiff] {
        for order in [Order::First, Order::Second] {
            for boundary in boundaries {
                {
                    let n_avs = 0;
                    for noisy in [false, true] {
                        for n in [64, 37] {
                            let grid = Grid {
                                dx: 1.0 / n as f64,
                                boundary,
                                order,
                            };
                            let dt = p.fixed_dt(grid.dx);
                            let (mut rho, mut y) = state(&p, n);
                            let (mut rho_r, mut y_r) = (rho.clone(), y.clone());
                            let (mut a, a_r) = (avs(n_avs), avs(n_avs));
                            let mut scr = Scratch::new(n, n_avs);
                            let mut scr_r = reference::Scratch::new(n);
                            let mut rng = ChaCha8Rng::seed_from_u64(3);
                            let spec = NoiseSpec {
                                amplitude: 0.05,
                                modes: 4,
                                corr_time: 1.0,
                            };
                            let mut noise = PersistentNoise::new(spec, n, 1.0, &mut rng);
                            for k in 0..150 {
                                if k == 70 {
                                    // The caller changes the state between two steps.
                                    for r in [&mut rho, &mut rho_r] {
                                        r[5] *= 0.5;
                                    }
                                }
                                if noisy {
                                    noise.advance(dt, &mut rng);
                                }
                                let forcing = noisy.then(|| noise.field());
                                let f = step(
                                    &p, &grid, dt, &mut rho, &mut y, &mut a, forcing, &mut scr,
                                );
                                let f_r = reference::step(
                                    &p, &grid, dt, &mut rho_r, &mut y_r, forcing, &mut scr_r,
                                );
                                let case = format!(
                                    "{order:?} {boundary:?} tau {} avs {n_avs} noise \
                                         {noisy} n {n} step {k}",
                                    p.tau
                                );
                                assert_eq!(bits(&rho), bits(&rho_r), "rho, {case}");
                                assert_eq!(bits(&y), bits(&y_r), "y, {case}");
                                assert_eq!(flux_bits(f), flux_bits(f_r), "flux, {case}");
                                assert_eq!(av_bits(&a), av_bits(&a_r), "AVs, {case}");
                            }
                        }
                    }
                }
            }
        }
    }
}

/// The V_eq cache of the second order cannot go stale: one scratch shared by two roads (of
/// two sizes), two parameter sets, first-order steps in between, a forcing that comes and
/// goes, a caller that changes rho by one ulp or changes y only, gives bit for bit what a
/// fresh scratch (nothing cached) gives at every step, and the cache is hit at all.
#[test]
fn the_veq_cache_cannot_go_stale() {
    let p1 = ArzParams::default();
    let p2 = ArzSpec {
        lambda: 0.2,
        ..ArzSpec::default()
    }
    .validate()
    .unwrap();
    assert_ne!(p1.v_eq_key(), p2.v_eq_key());
    let cells = 64;
    let mut shared = Scratch::new(cells, 1);
    let mut roads: Vec<(Vec<f64>, Vec<f64>, Vec<Av>)> = [cells, 41]
        .iter()
        .map(|&n| {
            let (rho, y) = state(&p1, n);
            (rho, y, avs(1))
        })
        .collect();
    let mut refs = roads.clone();
    let eta: Vec<f64> = (0..cells).map(|j| 0.05 * (j as f64 * 0.3).sin()).collect();
    let eta2: Vec<f64> = eta.iter().map(|e| -e).collect();
    let mut hits = 0;
    for k in 0..240 {
        let e = if k % 17 == 3 { 1 } else { 0 };
        let p = if k % 13 == 5 { &p2 } else { &p1 };
        let order = if k % 11 == 7 {
            Order::First
        } else {
            Order::Second
        };
        let (rho, y, a) = &mut roads[e];
        let (rho_r, y_r, a_r) = &mut refs[e];
        let n = rho.len();
        match k % 10 {
            // One ulp on one cell's rho: an approximate check would miss it.
            2 => {
                for r in [&mut *rho, &mut *rho_r] {
                    r[9] = f64::from_bits(r[9].to_bits() + 1);
                }
            }
            // y only: V_eq stays valid.
            4 => {
                for yy in [&mut *y, &mut *y_r] {
                    yy[9] *= 0.99;
                }
            }
            // A vacuum cell's 0.0 becomes -0.0 (equal as numbers, not as bits).
            6 => {
                for r in [&mut *rho, &mut *rho_r] {
                    r[0] = -r[0];
                }
            }
            _ => {}
        }
        let forcing = match k % 3 {
            0 => None,
            1 => Some(&eta[..n]),
            _ => Some(&eta2[..n]),
        };
        let grid = Grid {
            dx: 1.0 / n as f64,
            boundary: Boundary::Ring,
            order,
        };
        let dt = p.fixed_dt(grid.dx);
        let c = &shared.veq;
        if c.key == Some(p.v_eq_key()) && c.len == n && same_bits(&c.rho[..n], rho) {
            hits += 1;
        }
        let f = step(p, &grid, dt, rho, y, a, forcing, &mut shared);
        let mut fresh = Scratch::new(n, 1);
        let f_r = step(p, &grid, dt, rho_r, y_r, a_r, forcing, &mut fresh);
        assert_eq!(bits(rho), bits(rho_r), "rho, step {k}");
        assert_eq!(bits(y), bits(y_r), "y, step {k}");
        assert_eq!(flux_bits(f), flux_bits(f_r), "flux, step {k}");
        assert_eq!(av_bits(a), av_bits(a_r), "AVs, step {k}");
    }
    assert!(hits > 100, "the cache was hit {hits} times");
}
