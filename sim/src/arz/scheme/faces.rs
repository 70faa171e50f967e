//! The hyperbolic part's pieces: the limiters, the primitives of a state, the ghosts, the
//! Godunov flux of one face, the MUSCL reconstruction and the face fluxes of one stage, and the
//! boundary fluxes of a stage.

use super::layout::{Boundary, BoundaryFlux, Ghost, Grid, Work};
use crate::arz::params::ArzParams;
use crate::arz::riemann::{VACUUM, marker, speed};
use crate::avcell::U;

/// MC limiter: minmod(2a, 2b, (a + b) / 2), branch-free: the sign factor
/// (sign a + sign b) / 2 is 0 when the signs differ, and min(2 |a|, 2 |b|) = 2 min(|a|, |b|)
/// exactly.
#[inline(always)]
pub(super) fn mc(a: f64, b: f64) -> f64 {
    let s = 0.5f64.copysign(a) + 0.5f64.copysign(b);
    s * min_num(2.0 * min_num(a.abs(), b.abs()), 0.5 * (a + b).abs())
}

/// minmod(a, b), branch-free.
#[inline(always)]
pub(super) fn minmod(a: f64, b: f64) -> f64 {
    let s = 0.5f64.copysign(a) + 0.5f64.copysign(b);
    s * min_num(a.abs(), b.abs())
}

/// min(a, b) as a compare and a select (one `minpd` per two lanes). For numbers that are not
/// NaN it is `f64::min` bit for bit (the limiters take it of absolute values, never -0.0), but
/// without the NaN handling `f64::min` promises, four more vector instructions per call in the
/// reconstruction's hot loop. The limiters' arguments are differences of a finite state, so
/// only a state that already holds a NaN or an infinity sees a difference (where its NaN
/// spreads to).
#[inline(always)]
pub(super) fn min_num(a: f64, b: f64) -> f64 {
    if a < b { a } else { b }
}

/// `if c { a } else { b }`, computed on the bits: the same value, but LLVM's cost model
/// vectorizes a loop of these on SSE2 (two f64 lanes), which it refuses for the branch or the
/// float select (it counts a float blend as expensive there).
#[inline(always)]
pub(super) fn select(c: bool, a: f64, b: f64) -> f64 {
    let m = (c as u64).wrapping_neg();
    f64::from_bits((a.to_bits() & m) | (b.to_bits() & !m))
}

/// The fluxes through the road's ends over dt of one stage.
#[inline(always)]
pub(super) fn boundary_flux(dt: f64, q: &[f64], fy: &[f64]) -> BoundaryFlux {
    let n = q.len() - 1;
    BoundaryFlux {
        rho_in: dt * q[0],
        rho_out: dt * q[n],
        y_in: dt * fy[0],
        y_out: dt * fy[n],
    }
}

/// The primitives (1 / rho, w = y / rho, v = w - p(rho)) of one cell; (0, v_max, v_max) on
/// vacuum. The division is computed on vacuum too and selected away, so a loop of these has no
/// branch.
#[inline(always)]
pub(super) fn primitive(kp: f64, vac: f64, v_max: f64, r: f64, y: f64) -> (f64, f64, f64) {
    let live = r > vac;
    let d = 1.0 / r;
    let w = select(live, y * d, v_max);
    (select(live, d, 0.0), w, select(live, w - kp * r, v_max))
}

/// The primitives of every cell into `wk.inv`, `wk.w`, `wk.v`.
#[inline(always)]
pub(super) fn primitives(p: &ArzParams, rho: &[f64], y: &[f64], wk: &mut Work) {
    let n = rho.len();
    let (kp, vac, v_max) = (p.kp, VACUUM * p.rho_max, p.v_max);
    let (inv, w, v, y) = (&mut wk.inv[..n], &mut wk.w[..n], &mut wk.v[..n], &y[..n]);
    for j in 0..n {
        (inv[j], w[j], v[j]) = primitive(kp, vac, v_max, rho[j], y[j]);
    }
}

/// The ghost beyond an open end, as (rho, w, v).
#[inline]
pub(super) fn ghost(p: &ArzParams, g: Ghost, rho: f64, y: f64) -> (f64, f64, f64) {
    match g {
        Ghost::Copy => (rho, marker(p, rho, y), speed(p, rho, y)),
        Ghost::State(s) => (s.rho, s.v + p.kp * s.rho, s.v),
    }
}

/// The Godunov flux (q, w_l q) of one face from its left state (rho, w) and right state
/// (rho, v) ([`crate::arz::riemann::godunov_q`], with 1 / kp precomputed), branch-free.
#[inline(always)]
pub(super) fn face(
    kp: f64,
    inv_kp: f64,
    vac: f64,
    rl: f64,
    wl: f64,
    rr: f64,
    vr: f64,
) -> (f64, f64) {
    let rc = 0.5 * wl * inv_kp;
    let m = (wl - vr) * inv_kp;
    let rm = select((rr > vac) & (m > 0.0), m, 0.0);
    let rd = if rl < rc { rl } else { rc };
    let rs = if rm > rc { rm } else { rc };
    let d = rd * (wl - kp * rd);
    let s = rs * (wl - kp * rs);
    let qq = if d < s { d } else { s };
    let qq = if qq > 0.0 { qq } else { 0.0 };
    (qq, wl * qq)
}

/// The MUSCL face states of one cell from its own and its neighbours' (rho, w): returns
/// (rho+, w+, rho-, v-), the states on its right and left sides. rho is limited with MC, w
/// with minmod, and w is split mass-weighted, w+ = w + (s_w / 2) rho- / rho,
/// w- = w - (s_w / 2) rho+ / rho, so that (rho+ w+ + rho- w-) / 2 = y: the cell average is the
/// mean of its two face states in conservative variables (the convex-combination form of the
/// scheme that keeps the invariant domain). A cell next to vacuum, or whose face states would
/// have v < 0, falls back to first order (its average on both sides).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(super) fn reconstruct(
    kp: f64,
    vac: f64,
    (rm, r, rp): (f64, f64, f64),
    (wm, w, wp): (f64, f64, f64),
    inv: f64,
    v: f64,
) -> (f64, f64, f64, f64) {
    let flat = (rm <= vac) | (r <= vac) | (rp <= vac);
    let sr = mc(r - rm, rp - r);
    let sw = minmod(w - wm, wp - w);
    let (ra, rb) = (r + 0.5 * sr, r - 0.5 * sr);
    let h = 0.5 * sw * inv;
    let (wa, wb) = (w + h * rb, w - h * ra);
    let (va, vb) = (wa - kp * ra, wb - kp * rb);
    // Selects rather than branches: the test is data dependent.
    let ok = !flat & (va >= 0.0) & (vb >= 0.0);
    (
        select(ok, ra, r),
        select(ok, wa, w),
        select(ok, rb, r),
        select(ok, vb, v),
    )
}

/// The face fluxes of one forward Euler stage of the hyperbolic part from the state (rho, y)
/// and its primitives (in `wk`, [`primitives`]), into `wk.q`, `wk.fy` (face k between cells
/// k - 1 and k), with the AV faces. `second`: from the MUSCL face states, else from the cell
/// averages. `record_av` stores the downstream speed each AV sees (the first stage of a step).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(super) fn fluxes(
    p: &ArzParams,
    grid: &Grid,
    rho: &[f64],
    y: &[f64],
    overrides: &[(usize, U)],
    has_avs: bool,
    wk: &mut Work,
    second: bool,
) {
    let n = rho.len();
    let y = &y[..n];
    let kp = p.kp;
    let inv_kp = 1.0 / kp;
    let vac = VACUUM * p.rho_max;
    let (w, v) = (&wk.w[..n], &wk.v[..n]);
    let ring = matches!(grid.boundary, Boundary::Ring);
    let (gl, gr) = match grid.boundary {
        Boundary::Ring => ((rho[n - 1], w[n - 1], v[n - 1]), (rho[0], w[0], v[0])),
        Boundary::Open { left, right } => (
            ghost(p, left, rho[0], y[0]),
            ghost(p, right, rho[n - 1], y[n - 1]),
        ),
    };
    let (q, fy) = (&mut wk.q[..n + 1], &mut wk.fy[..n + 1]);
    if !second {
        for ((((qk, fk), (&rl, &wl)), &rr), &vr) in q[1..n]
            .iter_mut()
            .zip(&mut fy[1..n])
            .zip(rho[..n - 1].iter().zip(&w[..n - 1]))
            .zip(&rho[1..])
            .zip(&v[1..])
        {
            (*qk, *fk) = face(kp, inv_kp, vac, rl, wl, rr, vr);
        }
    } else {
        // Per cell: the face values (rho, w) on its right ("+") and left ("-") sides
        // ([`reconstruct`]); the edge cells of an open road stay first order.
        let inv = &wk.inv[..n];
        let (rp, wp) = (&mut wk.rp[..n], &mut wk.wp[..n]);
        let (rmn, vmn) = (&mut wk.rmn[..n], &mut wk.vmn[..n]);
        // The interior cells, over slices of one length (so that the loop vectorizes).
        let m = n - 2;
        let (r0, r1, r2) = (&rho[..m], &rho[1..m + 1], &rho[2..]);
        let (w0, w1, w2) = (&w[..m], &w[1..m + 1], &w[2..]);
        let (i1, v1) = (&inv[1..m + 1], &v[1..m + 1]);
        let (rp1, wp1) = (&mut rp[1..m + 1], &mut wp[1..m + 1]);
        let (rmn1, vmn1) = (&mut rmn[1..m + 1], &mut vmn[1..m + 1]);
        for j in 0..m {
            (rp1[j], wp1[j], rmn1[j], vmn1[j]) = reconstruct(
                kp,
                vac,
                (r0[j], r1[j], r2[j]),
                (w0[j], w1[j], w2[j]),
                i1[j],
                v1[j],
            );
        }
        if ring {
            let (a, b) = (n - 1, n - 2);
            (rp[0], wp[0], rmn[0], vmn[0]) = reconstruct(
                kp,
                vac,
                (rho[a], rho[0], rho[1]),
                (w[a], w[0], w[1]),
                inv[0],
                v[0],
            );
            (rp[a], wp[a], rmn[a], vmn[a]) = reconstruct(
                kp,
                vac,
                (rho[b], rho[a], rho[0]),
                (w[b], w[a], w[0]),
                inv[a],
                v[a],
            );
        } else {
            for j in [0, n - 1] {
                (rp[j], wp[j], rmn[j], vmn[j]) = (rho[j], w[j], rho[j], v[j]);
            }
        }
        for ((((qk, fk), (&ra, &wa)), &rb), &vb) in q[1..n]
            .iter_mut()
            .zip(&mut fy[1..n])
            .zip(rp[..n - 1].iter().zip(&wp[..n - 1]))
            .zip(&rmn[1..])
            .zip(&vmn[1..])
        {
            (*qk, *fk) = face(kp, inv_kp, vac, ra, wa, rb, vb);
        }
        if ring {
            let f = face(kp, inv_kp, vac, rp[n - 1], wp[n - 1], rmn[0], vmn[0]);
            (q[0], fy[0]) = f;
            (q[n], fy[n]) = f;
        }
    }
    if !(ring && second) {
        (q[0], fy[0]) = face(kp, inv_kp, vac, gl.0, gl.1, rho[0], v[0]);
        (q[n], fy[n]) = face(kp, inv_kp, vac, rho[n - 1], w[n - 1], gr.0, gr.2);
    }

    // The AV cells' boundary faces ([`crate::avcell`], planned once per step).
    if has_avs {
        for &(k, f) in overrides {
            q[k] = f[0];
            fy[k] = f[1];
            if ring && (k == 0 || k == n) {
                q[n - k] = f[0];
                fy[n - k] = f[1];
            }
        }
    }
}
