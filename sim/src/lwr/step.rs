//! The LWR step: Godunov (supply/demand) with a space/time capacity profile, and the conservative
//! reconstruction of Chalons, Delle Monache & Goatin (2017) at each AV. [`substep`] advances one
//! environment (the state of [`crate::solver::Batch`], through an [`EnvMut`] view) by one PDE time
//! step and allocates nothing.
//!
//! Per time step (dt fixed by the validated configuration, V_max dt / dx <= cfl < 1):
//! 1. face fluxes F_{j-1/2} = min(D_{j-1}(rho_{j-1}), S_j(rho_j)) (Godunov in supply/demand
//!    form, Lebacque 1996; each side with its own capacity, the discontinuous-flux Godunov);
//! 2. boundary faces: periodic on a ring; on an open road min(D_in(t), S(rho_1)) upstream and
//!    min(D(rho_N), S_out(t)) downstream, with D_in = D(rho_1), S_out = S(rho_N) (ghost cells that
//!    copy the edge cells: transparent ends) when no `[inflow]`/`[outflow]` table is given; with
//!    an `[inflow]` demand D(t), D_in = D(t) + q / dt where q is the entrance point queue, which
//!    then changes by dt (D(t) - F_{1/2}) (a demand boundary: nothing leaves the system upstream);
//! 3. AV faces: where the local Riemann problem (rho_m, rho_{m+1}) at AV speed V is non-classical
//!    (see [`crate::lwr::riemann::branch`]), the two faces of the AV cell m are replaced by the
//!    reconstruction fluxes (see [`av_faces`]);
//! 4. rho_j -= dt / dx (F_{j+1/2} - F_{j-1/2}): conservative, so total mass changes only by the
//!    boundary fluxes;
//! 5. each AV moves by dt min(V, v(rho_{m+1})), never beyond the AV ahead.

use super::flux::{Constraint, Greenshields};
use super::riemann::{self, Branch};
use crate::scenario::Config;
use crate::solver::{EnvMut, cell_of, update_capacity};

/// rho_{m+1}: the density of the cell downstream of the one containing `y` (the ghost cell copies
/// the last cell on an open road).
#[inline]
pub(crate) fn downstream_density(cfg: &Config, rho: &[f64], y: f64) -> f64 {
    let m = cell_of(cfg, y);
    if m + 1 < cfg.cells {
        rho[m + 1]
    } else if cfg.ring {
        rho[0]
    } else {
        rho[cfg.cells - 1]
    }
}

/// The reconstruction fluxes of one AV cell (Chalons, Delle Monache & Goatin, "A conservative
/// scheme for non-classical solutions to a strongly coupled PDE-ODE problem", Interfaces Free
/// Bound. 19, 2017), given that the local Riemann problem is non-classical.
///
/// - `rho_m` in [rho_check, rho_hat]: the cell is read as rho_hat on its left part of width
///   d dx and rho_check on its right part, d = (rho_m - rho_check) / (rho_hat - rho_check) (this
///   conserves the cell's mass). The left face then sees rho_hat: F_L = min(D_left, S(rho_hat)).
///   The jump moves at V and reaches the right face after tau = (1 - d) dx / V; the right face
///   passes min(f(rho_check), S_right) until then and min(f(rho_hat), S_right) after, time-weighted
///   over the step: dt F_R = min(tau, dt) G_check + max(dt - tau, 0) G_hat.
/// - `rho_m` < rho_check (no congested part yet): the classical fluxes, the right face limited by
///   the flux just downstream of a non-classical shock, f(rho_check) = F_alpha + V rho_check (not
///   F_alpha + V rho_m: that is the known bistable trap).
/// - `rho_m` > rho_hat (over-full: the reconstructed jump has reached the right face, d = 1):
///   the classical fluxes, the right face limited by min(f(rho_hat), S_right), its value at d = 1,
///   so the fluxes are continuous in rho_m.
///
/// Returns (F_L, F_R).
#[inline]
#[allow(clippy::too_many_arguments)]
fn av_faces(
    fd: &Greenshields,
    c: &Constraint,
    rho_m: f64,
    demand_left: f64,
    supply_right: f64,
    classical_left: f64,
    classical_right: f64,
    dt: f64,
    dx: f64,
) -> (f64, f64) {
    let g_check = fd.flux(c.rho_check).min(supply_right);
    if rho_m >= c.rho_check && rho_m <= c.rho_hat {
        let d = (rho_m - c.rho_check) / (c.rho_hat - c.rho_check);
        let f_left = demand_left.min(fd.supply(c.rho_hat));
        let travel = c.v * dt; // distance the jump moves in this step
        let room = (1.0 - d) * dx; // distance to the right face
        let f_right = if travel <= room {
            g_check
        } else {
            let theta = room / travel; // = tau / dt
            let g_hat = fd.flux(c.rho_hat).min(supply_right);
            theta * g_check + (1.0 - theta) * g_hat
        };
        (f_left, f_right)
    } else if rho_m > c.rho_hat {
        // Over-full: the cell is upstream of the jump (d = 1, the jump at or past the right
        // face). The right face passes at most the congested-side flux min(f(rho_hat), S_right),
        // which makes the fluxes continuous in rho_m at rho_hat (no spike when round-off puts a
        // full cell just above rho_hat).
        let g_hat = fd.flux(c.rho_hat).min(supply_right);
        (classical_left, classical_right.min(g_hat))
    } else {
        // Below rho_check: the cell holds no congested part yet; continuous at rho_check on the
        // right face.
        (classical_left, classical_right.min(g_check))
    }
}

crate::simd::multiversion! {
    /// Advances one environment by one PDE step dt. Allocates nothing.
    ///
    /// Implementation: the classical Godunov update runs as one fused pass over the cells (step 1
    /// and 4 of the module docs); the AV faces (step 3) are computed beforehand from the same old
    /// densities and applied afterwards as corrections: a face whose flux changes from F_c to F_o
    /// moves dt / dx (F_o - F_c) from its left cell to its right cell. This is exactly the update
    /// with the AV fluxes, and it stays conservative (each correction is one value added to one cell
    /// and subtracted from its neighbour). Compiled for baseline x86-64, AVX2 and AVX-512 and run
    /// with the widest the CPU has ([`crate::simd`]), with bit-identical results.
    pub(crate) fn substep(cfg: &Config, s: &mut EnvMut<'_>) => substep_body;
}

/// [`substep`]'s body, inlined into each of its instruction-set versions.
#[inline(always)]
fn substep_body(cfg: &Config, s: &mut EnvMut<'_>) {
    let n = cfg.cells;
    let fd = cfg.fd;
    let dt = cfg.dt;
    let dx = cfg.dx;
    let lam = dt / dx;
    let t = *s.t;
    update_capacity(cfg, s);
    let has_cap = !s.cap.is_empty();
    let rho: &mut [f64] = s.rho;
    let cap: &[f64] = s.cap;
    let demand_of = |r: f64, j: usize| {
        if has_cap {
            fd.demand_scaled(r, cap[j])
        } else {
            fd.demand(r)
        }
    };
    let supply_of = |r: f64, j: usize| {
        if has_cap {
            fd.supply_scaled(r, cap[j])
        } else {
            fd.supply(r)
        }
    };

    // 2. Boundary faces (flux units): periodic, or boundary demand/supply (ghost = edge cell).
    // With an `[inflow]` demand D(t) the upstream face is fed by a point queue q (the vertical
    // queue of the cell transmission model, Daganzo 1994): its demand is D(t) + q / dt, so the
    // face passes min(D + q / dt, S(rho_1)) and whatever it cannot take waits in q.
    let (d_in, s_out, f_first, f_last);
    let mut arriving = 0.0;
    if cfg.ring {
        d_in = demand_of(rho[n - 1], n - 1);
        s_out = supply_of(rho[0], 0);
        f_first = d_in.min(s_out);
        f_last = f_first;
    } else {
        d_in = match &cfg.inflow {
            Some(p) => {
                arriving = p.value(t, s.knots_in);
                arriving + *s.queue / dt
            }
            None => demand_of(rho[0], 0),
        };
        s_out = match &cfg.outflow {
            Some(p) => p.value(t, s.knots_out),
            None => supply_of(rho[n - 1], n - 1),
        };
        f_first = d_in.min(supply_of(rho[0], 0));
        f_last = demand_of(rho[n - 1], n - 1).min(s_out);
    }
    // The classical flux through face k (0..=n) of the old densities.
    let classical = |rho: &[f64], k: usize| {
        if k == 0 {
            f_first
        } else if k == n {
            f_last
        } else {
            demand_of(rho[k - 1], k - 1).min(supply_of(rho[k], k))
        }
    };

    // 3. AV faces (Chalons, Delle Monache & Goatin 2017), from the old densities.
    let na = cfg.avs.len();
    s.overrides.clear();
    for i in 0..na {
        let y = s.av_y[i];
        let exited = !cfg.ring && y >= cfg.length;
        let m = cell_of(cfg, y);
        let rr = if m + 1 < n {
            rho[m + 1]
        } else if cfg.ring {
            rho[0]
        } else {
            rho[n - 1]
        };
        s.av_rr[i] = rr;
        if exited {
            continue;
        }
        // Two AVs in one cell: the downstream one's constraint governs the cell.
        if i + 1 < na
            && cell_of(cfg, s.av_y[i + 1]) == m
            && (cfg.ring || s.av_y[i + 1] < cfg.length)
        {
            continue;
        }
        let v = s.av_v[i];
        // Inside a capacity zone the AV blocks a fraction of the remaining lanes: its constraint
        // uses the cell's scaled diagram. At a zone edge (neighbours with different factors) the
        // reconstruction is not defined; the classical fluxes are kept with the right face
        // limited by f_c(rho_check), which preserves the invariant domain.
        let (fd_m, uniform) = if has_cap {
            let c_m = cap[m];
            let c_l = if m > 0 {
                cap[m - 1]
            } else if cfg.ring {
                cap[n - 1]
            } else {
                c_m
            };
            let c_r = if m + 1 < n {
                cap[m + 1]
            } else if cfg.ring {
                cap[0]
            } else {
                c_m
            };
            (fd.scaled(c_m), c_l == c_m && c_r == c_m)
        } else {
            (fd, true)
        };
        let c = Constraint::with_root(&fd_m, cfg.avs[i].alpha, cfg.avs[i].root, v);
        if riemann::branch(&fd_m, &c, rho[m], rr) != Branch::NonClassical {
            continue;
        }
        let demand_left = if m > 0 {
            demand_of(rho[m - 1], m - 1)
        } else {
            d_in
        };
        let supply_right = if m + 1 < n {
            supply_of(rr, m + 1)
        } else {
            s_out
        };
        let right_face = if m + 1 == n && cfg.ring { 0 } else { m + 1 };
        let (cl, cr) = (classical(rho, m), classical(rho, m + 1));
        let (fl, fr) = if uniform {
            av_faces(&fd_m, &c, rho[m], demand_left, supply_right, cl, cr, dt, dx)
        } else {
            (cl, cr.min(fd_m.flux(c.rho_check)))
        };
        push_override(s.overrides, m, fl, cl);
        push_override(s.overrides, right_face, fr, cr);
    }

    // 1 + 4. The classical conservative update rho_j -= dt/dx (F_{j+1/2} - F_{j-1/2}).
    if has_cap {
        let faces: &mut [f64] = s.faces;
        faces[0] = f_first;
        faces[n] = f_last;
        for j in 1..n {
            faces[j] = fd
                .demand_scaled(rho[j - 1], cap[j - 1])
                .min(fd.supply_scaled(rho[j], cap[j]));
        }
        update_cells(rho, faces, lam);
    } else {
        fused_update(&fd, rho, f_first, f_last, lam);
    }

    // 3'. AV corrections: the face flux becomes F_o instead of F_c.
    let (mut f0, mut fnn) = (f_first, f_last);
    for &(k, fo, fc) in s.overrides.iter() {
        let q = lam * (fo - fc);
        if k > 0 {
            rho[k - 1] -= q;
        } else if cfg.ring {
            rho[n - 1] -= q;
        }
        if k < n {
            rho[k] += q;
        }
        if k == 0 {
            f0 += fo - fc;
            if cfg.ring {
                fnn += fo - fc;
            }
        }
        if k == n {
            fnn += fo - fc;
        }
    }
    *s.mass_in += dt * f0;
    *s.mass_out += dt * fnn;
    if cfg.inflow.is_some() {
        // The queue takes the arriving demand and gives what the face passed (f0 <= D + q / dt,
        // so it stays >= 0 up to round-off).
        *s.queue = (*s.queue + dt * (arriving - f0)).max(0.0);
        *s.mass_demand += dt * arriving;
    } else if !cfg.ring {
        *s.mass_demand += dt * f0;
    }

    // 5. AVs: dy/dt = min(V, v(rho_{m+1})), no overtaking (from the front AV backwards).
    for i in (0..na).rev() {
        let y = s.av_y[i];
        let v_down = if has_cap {
            let m = cell_of(cfg, y);
            let k = if m + 1 < n {
                m + 1
            } else if cfg.ring {
                0
            } else {
                n - 1
            };
            fd.scaled(cap[k]).speed(s.av_rr[i])
        } else {
            fd.speed(s.av_rr[i])
        };
        let mut y_new = y + dt * s.av_v[i].min(v_down).max(0.0);
        if i + 1 < na {
            y_new = y_new.min(s.av_y[i + 1]);
        } else if cfg.ring && na > 1 {
            y_new = y_new.min(s.av_y[0] + cfg.length);
        }
        s.av_y[i] = y_new.max(y);
        s.av_speed[i] = (s.av_y[i] - y) / dt;
    }
    *s.t = t + dt;
}

/// Records an AV face flux `f` (classical value `fc`); two AVs touching one face keep the
/// smaller flux.
#[inline]
fn push_override(ov: &mut Vec<(usize, f64, f64)>, k: usize, f: f64, fc: f64) {
    for o in ov.iter_mut() {
        if o.0 == k {
            o.1 = o.1.min(f);
            return;
        }
    }
    ov.push((k, f, fc));
}

/// Steps 1 and 4 without capacity zones, fused in one pass over the cells.
///
/// Greenshields f is symmetric about rho_c, f(rho_c +- delta) = f_max - (V_max / rho_max) delta^2,
/// so the Godunov flux G(u, w) = min(f(min(u, rho_c)), f(max(w, rho_c))) is the flux at whichever
/// distance from rho_c is larger: G(u, w) = f_max - k e, k = V_max / rho_max, e = delta^2,
/// delta = max(rho_c - u, w - rho_c, 0). The constant f_max cancels in the difference of two
/// faces, F_{j+1/2} - F_{j-1/2} = -k (e_{j+1/2} - e_{j-1/2}), so the update is
/// rho_j += lam k (e_{j+1/2} - e_{j-1/2}). Same values as the demand/supply form up to round-off;
/// each face is computed once from the old densities (rho_{j+1} is read before it is written),
/// and comparisons instead of f64::max keep the loop branch-free (no NaN handling).
#[inline(always)]
fn fused_update(fd: &Greenshields, rho: &mut [f64], f_first: f64, f_last: f64, lam: f64) {
    let n = rho.len();
    let rc = fd.critical();
    let k = fd.v_max / fd.rho_max;
    let fmax = fd.capacity();
    let c = lam * k;
    let inv_k = fd.rho_max / fd.v_max;
    let mut el = (fmax - f_first) * inv_k;
    let e_last = (fmax - f_last) * inv_k;
    for j in 0..n - 1 {
        let a = rc - rho[j];
        let b = rho[j + 1] - rc;
        let d = if a > b { a } else { b };
        let d = if d > 0.0 { d } else { 0.0 };
        let er = d * d;
        rho[j] += c * (er - el);
        el = er;
    }
    rho[n - 1] += c * (e_last - el);
}

/// Step 4: rho_j -= lam (F_{j+1/2} - F_{j-1/2}).
#[inline(always)]
fn update_cells(rho: &mut [f64], faces: &[f64], lam: f64) {
    let n = rho.len();
    let (fl, fr) = (&faces[..n], &faces[1..n + 1]);
    for j in 0..n {
        rho[j] -= lam * (fr[j] - fl[j]);
    }
}
