//! The ARZ step as it was written before its passes were vectorised and fused (one pass per
//! operation with branches, the MUSCL reconstruction of a cell in a closure, V_eq computed anew
//! in every relaxation, U0 copied for Heun): the test oracle that [`super::step`] must match
//! bit for bit, at both orders, on every finite state (`super::tests`). Test code only. Keep it
//! as it is: it is the reference, not a second implementation to keep in step, unless the
//! scheme itself (its formulas) changes. It is the oracle of the road without AVs: the AV
//! cells are one routine shared by both schemes ([`crate::avcell`]), tested on their own
//! (sim/tests/no_leak.rs, arz_riemann.rs).

#![allow(clippy::needless_range_loop)]

use super::{Boundary, BoundaryFlux, Ghost, Grid, Order};
use crate::arz::params::ArzParams;
use crate::arz::riemann::{VACUUM, marker, speed};

/// Reusable buffers of [`step`].
#[derive(Clone, Debug)]
pub(super) struct Scratch {
    w: Vec<f64>,
    v: Vec<f64>,
    inv: Vec<f64>,
    rp: Vec<f64>,
    wp: Vec<f64>,
    rmn: Vec<f64>,
    vmn: Vec<f64>,
    q: Vec<f64>,
    fy: Vec<f64>,
    rho0: Vec<f64>,
    y0: Vec<f64>,
}

impl Scratch {
    /// Buffers for `cells` cells.
    pub(super) fn new(cells: usize) -> Scratch {
        Scratch {
            w: vec![0.0; cells],
            v: vec![0.0; cells],
            inv: vec![0.0; cells],
            rp: vec![0.0; cells],
            wp: vec![0.0; cells],
            rmn: vec![0.0; cells],
            vmn: vec![0.0; cells],
            q: vec![0.0; cells + 1],
            fy: vec![0.0; cells + 1],
            rho0: vec![0.0; cells],
            y0: vec![0.0; cells],
        }
    }
}

/// MC limiter: minmod(2a, 2b, (a + b) / 2), branch-free: the sign factor
/// (sign a + sign b) / 2 is 0 when the signs differ.
#[inline]
fn mc(a: f64, b: f64) -> f64 {
    let s = 0.5f64.copysign(a) + 0.5f64.copysign(b);
    s * (2.0 * a.abs()).min(2.0 * b.abs()).min(0.5 * (a + b).abs())
}

/// minmod(a, b), branch-free.
#[inline]
fn minmod(a: f64, b: f64) -> f64 {
    let s = 0.5f64.copysign(a) + 0.5f64.copysign(b);
    s * a.abs().min(b.abs())
}

/// Advances (rho, y) by dt: hyperbolic part with the AVs' constraints, relaxation (towards
/// V_eq (1 + forcing) when a forcing field is given), AV motion. Returns the boundary fluxes.
/// Allocates nothing. Needs at least 3 cells.
#[allow(clippy::too_many_arguments)]
pub(super) fn step(
    p: &ArzParams,
    grid: &Grid,
    dt: f64,
    rho: &mut [f64],
    y: &mut [f64],
    forcing: Option<&[f64]>,
    scr: &mut Scratch,
) -> BoundaryFlux {
    debug_assert!(rho.len() >= 3 && y.len() == rho.len());
    match grid.order {
        Order::First => {
            let f = euler(p, grid, dt, rho, y, scr, false, true);
            relax(p, dt, rho, y, forcing);
            f
        }
        Order::Second => {
            relax(p, 0.5 * dt, rho, y, forcing);
            scr.rho0.copy_from_slice(rho);
            scr.y0.copy_from_slice(y);
            let f1 = euler(p, grid, dt, rho, y, scr, true, true);
            // Heun: U = (U0 + U1 + dt L(U1)) / 2, the average fused into the second stage.
            let f2 = euler(p, grid, dt, rho, y, scr, true, false);
            relax(p, 0.5 * dt, rho, y, forcing);
            BoundaryFlux {
                rho_in: 0.5 * (f1.rho_in + f2.rho_in),
                rho_out: 0.5 * (f1.rho_out + f2.rho_out),
                y_in: 0.5 * (f1.y_in + f2.y_in),
                y_out: 0.5 * (f1.y_out + f2.y_out),
            }
        }
    }
}

/// The exact relaxation over `dt` (module docs).
fn relax(p: &ArzParams, dt: f64, rho: &[f64], y: &mut [f64], forcing: Option<&[f64]>) {
    if !p.tau.is_finite() {
        return;
    }
    let e = p.relax_factor(dt);
    let kp = p.kp;
    let wmax = p.w_max();
    match forcing {
        None => {
            for (yy, &r) in y.iter_mut().zip(rho) {
                let target = p.v_eq(r) + kp * r;
                *yy = e * *yy + (1.0 - e) * r * target;
            }
        }
        Some(eta) => {
            for ((yy, &r), &n) in y.iter_mut().zip(rho).zip(eta) {
                let pr = kp * r;
                let v = (p.v_eq(r) * (1.0 + n)).clamp(0.0, (wmax - pr).max(0.0));
                *yy = e * *yy + (1.0 - e) * r * (v + pr);
            }
        }
    }
}

/// The ghost beyond an open end, as (rho, w, v).
#[inline]
fn ghost(p: &ArzParams, g: Ghost, rho: f64, y: f64) -> (f64, f64, f64) {
    match g {
        Ghost::Copy => (rho, marker(p, rho, y), speed(p, rho, y)),
        Ghost::State(s) => (s.rho, s.v + p.kp * s.rho, s.v),
    }
}

/// One forward Euler step of the hyperbolic part (`first_stage`: the first of a step).
#[allow(clippy::too_many_arguments)]
fn euler(
    p: &ArzParams,
    grid: &Grid,
    dt: f64,
    rho: &mut [f64],
    y: &mut [f64],
    scr: &mut Scratch,
    second: bool,
    first_stage: bool,
) -> BoundaryFlux {
    let n = rho.len();
    let kp = p.kp;
    let inv_kp = 1.0 / kp;
    let vac = VACUUM * p.rho_max;
    let lam = dt / grid.dx;
    let (w, v) = (&mut scr.w[..n], &mut scr.v[..n]);
    let inv = &mut scr.inv[..n];
    for j in 0..n {
        let r = rho[j];
        let ir = if r > vac { 1.0 / r } else { 0.0 };
        let wj = if r > vac { y[j] * ir } else { p.v_max };
        inv[j] = ir;
        w[j] = wj;
        v[j] = if r > vac { wj - kp * r } else { p.v_max };
    }
    let ring = matches!(grid.boundary, Boundary::Ring);
    let (gl, gr) = match grid.boundary {
        Boundary::Ring => ((rho[n - 1], w[n - 1], v[n - 1]), (rho[0], w[0], v[0])),
        Boundary::Open { left, right } => (
            ghost(p, left, rho[0], y[0]),
            ghost(p, right, rho[n - 1], y[n - 1]),
        ),
    };
    let (q, fy) = (&mut scr.q[..n + 1], &mut scr.fy[..n + 1]);
    // The flux of one face from its left state (rho, w) and right state (rho, v).
    let face = |rl: f64, wl: f64, rr: f64, vr: f64| -> (f64, f64) {
        let rc = 0.5 * wl * inv_kp;
        let rm = if rr > vac {
            let m = (wl - vr) * inv_kp;
            if m > 0.0 { m } else { 0.0 }
        } else {
            0.0
        };
        let rd = if rl < rc { rl } else { rc };
        let rs = if rm > rc { rm } else { rc };
        let d = rd * (wl - kp * rd);
        let s = rs * (wl - kp * rs);
        let qq = if d < s { d } else { s };
        let qq = if qq > 0.0 { qq } else { 0.0 };
        (qq, wl * qq)
    };
    if !second {
        for k in 1..n {
            let (a, b) = face(rho[k - 1], w[k - 1], rho[k], v[k]);
            q[k] = a;
            fy[k] = b;
        }
    } else {
        // Per cell: the face values (rho, w) on its right ("+") and left ("-") sides. rho is
        // limited with MC, w with minmod, and w is split mass-weighted,
        // w+ = w + (s_w / 2) rho- / rho, w- = w - (s_w / 2) rho+ / rho, so that
        // (rho+ w+ + rho- w-) / 2 = y: the cell average is the mean of its two face states in
        // conservative variables (the convex-combination form of the scheme that keeps the
        // invariant domain). A cell whose face states would have v < 0 falls back to first order.
        let (rp, wp) = (&mut scr.rp[..n], &mut scr.wp[..n]);
        let (rmn, vmn) = (&mut scr.rmn[..n], &mut scr.vmn[..n]);
        let mut cell = |j: usize, jm: usize, jp: usize, edge: bool| {
            let r = rho[j];
            let flat = edge | (rho[jm] <= vac) | (r <= vac) | (rho[jp] <= vac);
            let sr = mc(r - rho[jm], rho[jp] - r);
            let sw = minmod(w[j] - w[jm], w[jp] - w[j]);
            let (ra, rb) = (r + 0.5 * sr, r - 0.5 * sr);
            let h = 0.5 * sw * inv[j];
            let (wa, wb) = (w[j] + h * rb, w[j] - h * ra);
            let (va, vb) = (wa - kp * ra, wb - kp * rb);
            // Selects rather than branches: the test is data dependent.
            let ok = !flat & (va >= 0.0) & (vb >= 0.0);
            rp[j] = if ok { ra } else { r };
            wp[j] = if ok { wa } else { w[j] };
            rmn[j] = if ok { rb } else { r };
            vmn[j] = if ok { vb } else { v[j] };
        };
        for j in 1..n - 1 {
            cell(j, j - 1, j + 1, false);
        }
        if ring {
            cell(0, n - 1, 1, false);
            cell(n - 1, n - 2, 0, false);
        } else {
            cell(0, 0, 0, true);
            cell(n - 1, n - 1, n - 1, true);
        }
        let (rp, wp) = (&scr.rp[..n], &scr.wp[..n]);
        let (rmn, vmn) = (&scr.rmn[..n], &scr.vmn[..n]);
        for k in 1..n {
            let (a, b) = face(rp[k - 1], wp[k - 1], rmn[k], vmn[k]);
            q[k] = a;
            fy[k] = b;
        }
        if ring {
            let (a, b) = face(rp[n - 1], wp[n - 1], rmn[0], vmn[0]);
            q[0] = a;
            fy[0] = b;
            q[n] = a;
            fy[n] = b;
        }
    }
    if !(ring && second) {
        let (a, b) = face(gl.0, gl.1, rho[0], v[0]);
        q[0] = a;
        fy[0] = b;
        let (a, b) = face(rho[n - 1], w[n - 1], gr.0, gr.2);
        q[n] = a;
        fy[n] = b;
    }

    if second && !first_stage {
        // The second Heun stage: average with the state at the start of the step.
        let (r0, y0) = (&scr.rho0[..n], &scr.y0[..n]);
        for j in 0..n {
            rho[j] = 0.5 * (r0[j] + rho[j] - lam * (q[j + 1] - q[j]));
            y[j] = 0.5 * (y0[j] + y[j] - lam * (fy[j + 1] - fy[j]));
        }
    } else {
        for j in 0..n {
            rho[j] -= lam * (q[j + 1] - q[j]);
            y[j] -= lam * (fy[j + 1] - fy[j]);
        }
    }
    BoundaryFlux {
        rho_in: dt * q[0],
        rho_out: dt * q[n],
        y_in: dt * fy[0],
        y_out: dt * fy[n],
    }
}
