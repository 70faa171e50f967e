//! The finite volume scheme for ARZ with relaxation and moving bottlenecks.
//!
//! State: struct-of-arrays `rho`, `y = rho w` over the cells of one road (ring or open with
//! ghost states). One call of [`step`] advances it by dt and allocates nothing (all buffers live
//! in [`Scratch`]).
//!
//! - Hyperbolic part: Godunov with the exact ARZ Riemann solver
//!   ([`super::riemann::godunov_q`]): F = (q, w_upwind q). First order: forward Euler with cell
//!   averages. Second order: MUSCL on (rho, w) (MC limiter on rho, minmod on w, w split
//!   mass-weighted so that each cell average is the mean of its two face states; zero slopes
//!   next to vacuum, in the edge cells of an open road and where a face state would have v < 0)
//!   and SSP-RK2 (Heun).
//! - AV cells: the conservative reconstruction of [`super::bottleneck`] replaces the fluxes of
//!   the AV cell's faces, computed from the cell averages in every Runge-Kutta stage, with the AV
//!   at its position at the start of the step. The AV then moves by dt min(V_cmd, v_{m+1}) with
//!   v_{m+1} of the start of the step (v_max on vacuum), never beyond the AV ahead.
//! - Relaxation y_t = rho (V_eq(rho) (1 + eta) - v) / tau, integrated exactly per cell: rho
//!   is fixed, so v(t) = V + (v - V) e^{-t/tau}, i.e. y <- e y + (1 - e) rho (V + p(rho)),
//!   e = exp(-dt / tau). The target V = V_eq (1 + eta) is clamped to [0, p(rho_max) - p(rho)]
//!   so that w stays <= w_max (eta is the optional persistent noise field). Splitting: Lie
//!   (hyperbolic then relaxation) at first order, Strang (half relaxation, hyperbolic, half
//!   relaxation) at second order.
//! - Time step: the caller chooses dt; [`super::ArzParams::check_dt`] refuses one above the CFL
//!   bound and [`max_char_speed`] gives max |lambda_k| of a state for an adaptive dt.
//! - Invariant domain (tested): rho >= 0, v >= 0, w <= w_max = p(rho_max) (so rho <= rho_max),
//!   and w within the range of the data and the relaxation targets.
//!
//! Conservation: every face has one flux, so sum rho dx and sum y dx change only by the
//! boundary fluxes (returned in [`BoundaryFlux`]) and, for y, by the relaxation source.

use super::bottleneck::{AvCell, av_faces};
use super::params::ArzParams;
use super::riemann::{Prim, VACUUM, marker, speed};

/// Spatial order of the scheme.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Order {
    /// Godunov, forward Euler, Lie splitting.
    First,
    /// MUSCL (MC limiter) on (rho, w), SSP-RK2, Strang splitting.
    Second,
}

/// The state beyond one end of an open road.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Ghost {
    /// The ghost copies the edge cell (free inflow / outflow).
    Copy,
    /// A given state (e.g. arriving traffic; set it anew before each step if it varies).
    State(Prim),
}

/// Boundary conditions.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Boundary {
    /// Periodic.
    Ring,
    /// Open road with ghost states upstream (`left`) and downstream (`right`).
    Open {
        /// Upstream ghost.
        left: Ghost,
        /// Downstream ghost.
        right: Ghost,
    },
}

/// The grid and the scheme's choices.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Grid {
    /// Cell width dx (road length / cells).
    pub dx: f64,
    /// Boundary conditions.
    pub boundary: Boundary,
    /// Spatial order.
    pub order: Order,
}

/// One AV (moving bottleneck).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Av {
    /// Position (unwrapped on a ring: it only grows; on an open road >= length means exited).
    pub position: f64,
    /// Commanded speed V_cmd in [0, v_max].
    pub command: f64,
    /// Lane fraction left open, in [0, 1) (0: cannot be passed).
    pub alpha: f64,
    /// Speed during the last step (output).
    pub speed: f64,
}

/// Time-integrated fluxes through the road's two ends during one step (on a ring both are the
/// flux through x = 0 = L).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct BoundaryFlux {
    /// Mass that entered upstream.
    pub rho_in: f64,
    /// Mass that left downstream.
    pub rho_out: f64,
    /// y that entered upstream.
    pub y_in: f64,
    /// y that left downstream.
    pub y_out: f64,
}

/// Reusable buffers of [`step`].
#[derive(Clone, Debug)]
pub struct Scratch {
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
    overrides: Vec<(usize, f64, f64)>,
    av_vr: Vec<f64>,
}

impl Scratch {
    /// Buffers for `cells` cells and up to `avs` AVs.
    pub fn new(cells: usize, avs: usize) -> Scratch {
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
            overrides: Vec::with_capacity(2 * avs + 2),
            av_vr: vec![0.0; avs],
        }
    }
}

/// max_j max(|v_j|, |v_j - rho_j p'|): the largest characteristic speed of a state.
pub fn max_char_speed(p: &ArzParams, rho: &[f64], y: &[f64]) -> f64 {
    let mut m: f64 = 0.0;
    for (&r, &yy) in rho.iter().zip(y) {
        if r > VACUUM * p.rho_max {
            let v = yy / r - p.kp * r;
            m = m.max(v.abs()).max((v - p.kp * r).abs());
        }
    }
    m
}

/// Writes the conservative state of primitive data: y = rho (v + p(rho)).
pub fn to_conservative(p: &ArzParams, rho: f64, v: f64) -> f64 {
    rho * (v + p.kp * rho)
}

/// The cell of position `x` (wrapped on a ring, clamped on an open road).
#[inline]
pub fn cell_of(grid: &Grid, n: usize, x: f64) -> usize {
    let k = (x / grid.dx).floor();
    match grid.boundary {
        Boundary::Ring => (k as i64).rem_euclid(n as i64) as usize,
        Boundary::Open { .. } => k.clamp(0.0, (n - 1) as f64) as usize,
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
pub fn step(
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
    let flux = match grid.order {
        Order::First => {
            let f = euler(p, grid, dt, rho, y, avs, scr, false, true);
            relax(p, dt, rho, y, forcing);
            f
        }
        Order::Second => {
            relax(p, 0.5 * dt, rho, y, forcing);
            scr.rho0.copy_from_slice(rho);
            scr.y0.copy_from_slice(y);
            let f1 = euler(p, grid, dt, rho, y, avs, scr, true, true);
            // Heun: U = (U0 + U1 + dt L(U1)) / 2, the average fused into the second stage.
            let f2 = euler(p, grid, dt, rho, y, avs, scr, true, false);
            relax(p, 0.5 * dt, rho, y, forcing);
            BoundaryFlux {
                rho_in: 0.5 * (f1.rho_in + f2.rho_in),
                rho_out: 0.5 * (f1.rho_out + f2.rho_out),
                y_in: 0.5 * (f1.y_in + f2.y_in),
                y_out: 0.5 * (f1.y_out + f2.y_out),
            }
        }
    };
    move_avs(grid, rho.len(), dt, avs, scr);
    flux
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

/// One forward Euler step of the hyperbolic part with the AV faces. `record_av` stores the
/// downstream speed each AV sees (the first stage of a step).
#[allow(clippy::too_many_arguments)]
fn euler(
    p: &ArzParams,
    grid: &Grid,
    dt: f64,
    rho: &mut [f64],
    y: &mut [f64],
    avs: &[Av],
    scr: &mut Scratch,
    second: bool,
    record_av: bool,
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

    // AV faces (from the cell averages).
    scr.overrides.clear();
    let na = avs.len();
    let length = grid.dx * n as f64;
    for i in 0..na {
        let av = &avs[i];
        let m = cell_of(grid, n, av.position);
        let (rr, vr) = if m + 1 < n {
            (rho[m + 1], v[m + 1])
        } else {
            (gr.0, gr.2)
        };
        if record_av {
            scr.av_vr[i] = if rr > vac { vr } else { p.v_max };
        }
        if !ring && (av.position >= length || av.position < 0.0) {
            continue;
        }
        // Two AVs in one cell: the downstream one's constraint governs the cell.
        if i + 1 < na
            && cell_of(grid, n, avs[i + 1].position) == m
            && (ring || avs[i + 1].position < length)
        {
            continue;
        }
        let (rl, wl) = if m > 0 {
            (rho[m - 1], w[m - 1])
        } else {
            (gl.0, gl.1)
        };
        let cell = AvCell {
            rho_l: rl,
            w_l: wl,
            rho_m: rho[m],
            w_m: w[m],
            v_m: v[m],
            rho_r: rr,
            v_r: if rr > vac { vr } else { p.v_max },
            room: {
                let f = av.position / grid.dx;
                ((1.0 - (f - f.floor())) * grid.dx).clamp(0.0, grid.dx)
            },
        };
        if let Some(f) = av_faces(p, &cell, av.alpha, av.command, dt) {
            if let Some(ql) = f.left {
                push_override(&mut scr.overrides, m, ql, wl * ql);
            }
            if !f.right_is_cap || f.right < q[m + 1] {
                push_override(&mut scr.overrides, m + 1, f.right, w[m] * f.right);
            }
        }
    }
    for &(k, qq, ff) in scr.overrides.iter() {
        q[k] = qq;
        fy[k] = ff;
        if ring && (k == 0 || k == n) {
            q[n - k] = qq;
            fy[n - k] = ff;
        }
    }

    if second && !record_av {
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

/// Records a face override; two AVs touching one face keep the smaller flux.
#[inline]
fn push_override(ov: &mut Vec<(usize, f64, f64)>, k: usize, q: f64, fy: f64) {
    for o in ov.iter_mut() {
        if o.0 == k {
            if q < o.1 {
                o.1 = q;
                o.2 = fy;
            }
            return;
        }
    }
    ov.push((k, q, fy));
}

/// dy/dt = min(V_cmd, v_{m+1}) from the front AV backwards, never beyond the AV ahead.
fn move_avs(grid: &Grid, n: usize, dt: f64, avs: &mut [Av], scr: &Scratch) {
    let na = avs.len();
    let ring = matches!(grid.boundary, Boundary::Ring);
    let length = grid.dx * n as f64;
    for i in (0..na).rev() {
        let y0 = avs[i].position;
        let mut y1 = y0 + dt * avs[i].command.min(scr.av_vr[i]).max(0.0);
        if i + 1 < na {
            y1 = y1.min(avs[i + 1].position);
        } else if ring && na > 1 {
            y1 = y1.min(avs[0].position + length);
        }
        avs[i].position = y1.max(y0);
        avs[i].speed = (avs[i].position - y0) / dt;
    }
}

#[cfg(test)]
mod tmp_bits {
    use super::*;
    use crate::arz::ArzSpec;
    use crate::arz::noise::{NoiseSpec, PersistentNoise};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn mix(h: &mut u64, x: f64) {
        *h ^= x.to_bits();
        *h = h.wrapping_mul(0x100000001b3).rotate_left(17);
    }

    #[test]
    fn tmp_fingerprint() {
        let relaxed = ArzParams::default();
        let free = ArzSpec { tau: f64::INFINITY, ..ArzSpec::default() }.validate().unwrap();
        let stiff = ArzSpec { tau: 0.01, beta: 2.0, ..ArzSpec::default() }.validate().unwrap();
        let mut out = String::new();
        for (pi, p) in [relaxed, free, stiff].iter().enumerate() {
            for order in [Order::First, Order::Second] {
                for bi in 0..4 {
                    for navs in [0usize, 1, 2] {
                        for noisy in [false, true] {
                            for &n in &[200usize, 37] {
                                let boundary = match bi {
                                    0 => Boundary::Ring,
                                    1 => Boundary::Open { left: Ghost::Copy, right: Ghost::Copy },
                                    2 => Boundary::Open {
                                        left: Ghost::State(Prim { rho: 0.3, v: 0.5 }),
                                        right: Ghost::Copy,
                                    },
                                    _ => Boundary::Open {
                                        left: Ghost::State(Prim { rho: 0.0, v: 1.0 }),
                                        right: Ghost::State(Prim { rho: 0.9, v: 0.0 }),
                                    },
                                };
                                let dx = 1.0 / n as f64;
                                let grid = Grid { dx, boundary, order };
                                let mut rho: Vec<f64> = (0..n)
                                    .map(|j| {
                                        if j % 23 < 2 { 0.0 } else {
                                            0.45 * (1.0 + 0.3 * (6.28 * (j as f64 + 0.5) * dx).sin())
                                        }
                                    })
                                    .collect();
                                let mut y: Vec<f64> = rho
                                    .iter()
                                    .enumerate()
                                    .map(|(j, &r)| to_conservative(p, r, p.v_eq(r) * (0.8 + 0.01 * (j % 7) as f64)))
                                    .collect();
                                let mut avs: Vec<Av> = [(0.2, 0.3, 0.0), (0.6, 0.5, 0.5)]
                                    .iter()
                                    .take(navs)
                                    .map(|&(position, command, alpha)| Av { position, command, alpha, speed: 0.0 })
                                    .collect();
                                let mut scr = Scratch::new(n, navs);
                                let mut rng = ChaCha8Rng::seed_from_u64(3);
                                let spec = NoiseSpec { amplitude: 0.05, modes: 4, corr_time: 1.0 };
                                let mut noise = PersistentNoise::new(spec, n, 1.0, &mut rng);
                                let dt = p.fixed_dt(dx);
                                let mut h = 0xcbf29ce484222325u64;
                                for k in 0..600 {
                                    if k == 300 {
                                        // The caller changes the state between steps.
                                        rho[5] *= 0.5;
                                        y[5] *= 0.5;
                                    }
                                    let forcing = if noisy {
                                        noise.advance(dt, &mut rng);
                                        Some(noise.field())
                                    } else { None };
                                    let f = step(p, &grid, dt, &mut rho, &mut y, &mut avs, forcing, &mut scr);
                                    mix(&mut h, f.rho_in); mix(&mut h, f.rho_out); mix(&mut h, f.y_in); mix(&mut h, f.y_out);
                                    for a in &avs { mix(&mut h, a.position); mix(&mut h, a.speed); }
                                }
                                for &r in &rho { mix(&mut h, r); }
                                for &r in &y { mix(&mut h, r); }
                                out += &format!("{pi} {order:?} {bi} {navs} {noisy} {n} {h:016x}\n");
                            }
                        }
                    }
                }
            }
        }
        // Two roads (and two parameter sets) sharing one scratch, as the VecEnv does.
        {
            let n = 200;
            let dx = 1.0 / n as f64;
            let grid = Grid { dx, boundary: Boundary::Ring, order: Order::Second };
            let mut roads: Vec<(Vec<f64>, Vec<f64>)> = (0..3)
                .map(|e| {
                    let rho: Vec<f64> = (0..n).map(|j| 0.3 + 0.1 * e as f64 + 0.05 * ((j * (e + 1)) as f64 * dx * 6.28).sin()).collect();
                    let y = rho.iter().map(|&r| to_conservative(&relaxed, r, relaxed.v_eq(r))).collect();
                    (rho, y)
                })
                .collect();
            let mut scr = Scratch::new(n, 0);
            let mut h = 0u64;
            for k in 0..300 {
                for (e, (rho, y)) in roads.iter_mut().enumerate() {
                    let p = if e == 2 { &stiff } else { &relaxed };
                    for _ in 0..(1 + (k + e) % 3) {
                        step(p, &grid, p.fixed_dt(dx), rho, y, &mut [], None, &mut scr);
                    }
                }
            }
            for (rho, y) in &roads { for &r in rho.iter().chain(y.iter()) { mix(&mut h, r); } }
            out += &format!("shared {h:016x}\n");
        }
        std::fs::write(std::env::var("BITS_OUT").unwrap(), out).unwrap();
    }
}
