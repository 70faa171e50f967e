//! [`step`](fn@step): one time step of the scheme (module docs of [`super`]).

use super::cut::{init_ahead, plan_avs, relax_cut_cells, write_avs};
use super::faces::{boundary_flux, fluxes, primitive, primitives};
use super::layout::{Av, BoundaryFlux, Grid, Order, Scratch};
use super::relax::{relax, relaxed};
use crate::arz::params::ArzParams;
use crate::arz::riemann::VACUUM;

crate::simd::multiversion! {
    /// Advances (rho, y) by dt: hyperbolic part with the AVs' constraints, relaxation (towards
    /// V_eq (1 + forcing) when a forcing field is given), AV motion. Returns the boundary fluxes.
    /// Allocates nothing. Needs at least 3 cells. Compiled for baseline x86-64, AVX2 and AVX-512
    /// and run with the widest the CPU has ([`crate::simd`]), with bit-identical results.
    pub fn step(
        p: &ArzParams,
        grid: &Grid,
        dt: f64,
        rho: &mut [f64],
        y: &mut [f64],
        avs: &mut [Av],
        forcing: Option<&[f64]>,
        scr: &mut Scratch,
    ) -> BoundaryFlux => step_body;
}

/// [`step`](fn@step)'s body, inlined into each of its instruction-set versions.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(super) fn step_body(
    p: &ArzParams,
    grid: &Grid,
    dt: f64,
    rho: &mut [f64],
    y: &mut [f64],
    avs: &mut [Av],
    forcing: Option<&[f64]>,
    scr: &mut Scratch,
) -> BoundaryFlux {
    debug_assert!(rho.len() >= 3 && y.len() == rho.len());
    let n = rho.len();
    let lam = dt / grid.dx;
    let relaxing = p.tau.is_finite();
    let Scratch {
        work: wk,
        rho1,
        y1,
        veq: cache,
        cells,
        av_in,
        relaxed_y,
        leave_at_exit,
    } = scr;
    let exit_cell = *leave_at_exit;
    let has_avs = !avs.is_empty();
    if has_avs {
        init_ahead(grid, rho, y, avs);
    }
    let kp = p.kp;
    let wmax = p.w_max();
    match grid.order {
        Order::First => {
            primitives(p, rho, y, wk);
            if has_avs {
                plan_avs(p, grid, exit_cell, dt, rho, y, avs, av_in, cells);
            }
            fluxes(p, grid, rho, y, &cells.overrides, has_avs, wk, false);
            let (q, fy) = (&wk.q[..n + 1], &wk.fy[..n + 1]);
            for j in 0..n {
                rho[j] -= lam * (q[j + 1] - q[j]);
                y[j] -= lam * (fy[j + 1] - fy[j]);
            }
            if relaxing {
                relax(p, p.relax_factor(dt), rho, y, forcing);
            }
            if has_avs {
                let e = p.relax_factor(dt);
                write_avs(p, grid, e, relaxing, forcing, rho, y, avs, cells, None);
            }
            boundary_flux(dt, q, fy)
        }
        Order::Second => {
            let (rho1, y1) = (&mut rho1[..n], &mut y1[..n]);
            let (vac, v_max) = (VACUUM * p.rho_max, p.v_max);
            // Both half relaxations use e = exp(-dt / (2 tau)).
            let e = p.relax_factor(0.5 * dt);
            if relaxing {
                // The AV cells relax part by part (each part of a cut cell with its own
                // density): computed before the fused pass, written after it.
                // Without AVs there is no cut cell: the list of the last step that had AVs
                // must not be written again (it held the y of cells that have moved on since:
                // w up to 2.5 > w_max = 1.5 once the last AV had left a road, or after a reset).
                if has_avs {
                    relax_cut_cells(p, grid, e, forcing, rho, y, avs, relaxed_y);
                } else {
                    relaxed_y.clear();
                }
                // The leading half relaxation, fused with the primitives of its result U0;
                // V_eq(rho) comes from the cache when the previous step's trailing half
                // relaxation left it there (relaxation does not change rho).
                let veq = cache.get(p, rho);
                let (inv, w, v) = (&mut wk.inv[..n], &mut wk.w[..n], &mut wk.v[..n]);
                each_cell!(n, forcing, |j, eta| {
                    let r = rho[j];
                    let yy = relaxed(e, kp, wmax, r, y[j], veq[j], eta);
                    y[j] = yy;
                    (inv[j], w[j], v[j]) = primitive(kp, vac, v_max, r, yy);
                });
                for &(j, yy) in relaxed_y.iter() {
                    y[j] = yy;
                    (inv[j], w[j], v[j]) = primitive(kp, vac, v_max, rho[j], yy);
                }
            } else {
                primitives(p, rho, y, wk);
            }
            if has_avs {
                plan_avs(p, grid, exit_cell, dt, rho, y, avs, av_in, cells);
            }
            fluxes(p, grid, rho, y, &cells.overrides, has_avs, wk, true);
            // U1 = U0 + dt L(U0), fused with the primitives of U1.
            {
                let (q, fy) = (&wk.q[..n + 1], &wk.fy[..n + 1]);
                let (inv, w, v) = (&mut wk.inv[..n], &mut wk.w[..n], &mut wk.v[..n]);
                for j in 0..n {
                    let r1 = rho[j] - lam * (q[j + 1] - q[j]);
                    let yy1 = y[j] - lam * (fy[j + 1] - fy[j]);
                    rho1[j] = r1;
                    y1[j] = yy1;
                    (inv[j], w[j], v[j]) = primitive(kp, vac, v_max, r1, yy1);
                }
                // The AV cells of U1 are their planned (forward Euler) state.
                for &(j, u) in cells.writes.iter() {
                    (rho1[j], y1[j]) = (u[0], u[1]);
                    (inv[j], w[j], v[j]) = primitive(kp, vac, v_max, u[0], u[1]);
                }
            }
            let f1 = boundary_flux(dt, &wk.q[..n + 1], &wk.fy[..n + 1]);
            // Heun: U = (U0 + U1 + dt L(U1)) / 2, the average fused into the second stage.
            fluxes(p, grid, rho1, y1, &cells.overrides, has_avs, wk, true);
            let (q, fy) = (&wk.q[..n + 1], &wk.fy[..n + 1]);
            if relaxing {
                // The average fused with the trailing half relaxation; V_eq(rho) is kept for
                // the next step's leading half relaxation.
                let (c_rho, c_v) = cache.slots(p, n);
                each_cell!(n, forcing, |j, eta| {
                    let r = 0.5 * (rho[j] + rho1[j] - lam * (q[j + 1] - q[j]));
                    let yy = 0.5 * (y[j] + y1[j] - lam * (fy[j + 1] - fy[j]));
                    let ve = p.v_eq(r);
                    (c_rho[j], c_v[j]) = (r, ve);
                    rho[j] = r;
                    y[j] = relaxed(e, kp, wmax, r, yy, ve, eta);
                });
            } else {
                for j in 0..n {
                    rho[j] = 0.5 * (rho[j] + rho1[j] - lam * (q[j + 1] - q[j]));
                    y[j] = 0.5 * (y[j] + y1[j] - lam * (fy[j + 1] - fy[j]));
                }
            }
            if has_avs {
                let cache = if relaxing { Some(&mut *cache) } else { None };
                write_avs(p, grid, e, relaxing, forcing, rho, y, avs, cells, cache);
            }
            let f2 = boundary_flux(dt, q, fy);
            BoundaryFlux {
                rho_in: 0.5 * (f1.rho_in + f2.rho_in),
                rho_out: 0.5 * (f1.rho_out + f2.rho_out),
                y_in: 0.5 * (f1.y_in + f2.y_in),
                y_out: 0.5 * (f1.y_out + f2.y_out),
            }
        }
    }
}
