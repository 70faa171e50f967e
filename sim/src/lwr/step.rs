//! The LWR step: Godunov (supply/demand) with a space/time capacity profile, and each AV as a
//! cut in its cell ([`crate::avcell`]). [`substep`] advances one
//! environment (the state of [`crate::state::Batch`], through an [`EnvMut`] view) by one PDE time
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
//! 3. AV cells ([`crate::avcell`]): the cells m - 1..=m + 1 around each AV (cell m) are cut at
//!    the AV into uniform regions with the constrained relative flux through the cut,
//!    clamp(G_s(behind, ahead), 0, F_alpha(s)) (0 for alpha = 0), planned from the old densities;
//!    the two boundary faces of each such cluster are overridden;
//! 4. rho_j -= dt / dx (F_{j+1/2} - F_{j-1/2}): conservative, so total mass changes only by the
//!    boundary fluxes; then the clusters' cells are written from their regions;
//! 5. each AV moves by dt s, s = min(V, v(the region just ahead of it)), never beyond the AV
//!    ahead nor compressing the vehicles ahead of it beyond jam.

use super::flux::Greenshields;
use crate::avcell::{self, AvIn, AvRoad, Geometry, U};
use crate::scenario::config::{Config, cell_of};
use crate::state::{EnvMut, update_capacity};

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

/// The LWR road as the AV cells ([`crate::avcell`]) see it: Greenshields with capacity
/// factors, and the open road's boundary demand and supply of this step.
struct LwrRoad {
    fd: Greenshields,
    /// The upstream demand D(t) + q / dt with an `[inflow]` table (else the first region's
    /// own demand, a transparent end).
    d_in: Option<f64>,
    /// The downstream supply S_out(t) with an `[outflow]` table (else the last region's own
    /// supply, or with `free_exit` the maximum flux).
    s_out: Option<f64>,
    /// [`Geometry::leave_at_exit`]: without `[outflow]`, the exit of a cluster is a free
    /// outflow, S_out = f_max (the maximum flux, DESIGN.md section 1).
    free_exit: bool,
}

impl AvRoad for LwrRoad {
    #[inline]
    fn face(&self, l: U, cl: f64, r: U, cr: f64) -> U {
        [
            self.fd
                .demand_scaled(l[0], cl)
                .min(self.fd.supply_scaled(r[0], cr)),
            0.0,
        ]
    }

    /// Godunov for the relative flux g(rho) = f_c(rho) - s rho in the AV's frame (concave, its
    /// maximum at rho_s = c rho_max (1 - s / V_max) / 2), capped by the constraint F_alpha(s) =
    /// alpha c rho_max (V_max - s)^2 / (4 V_max) (Delle Monache & Goatin 2014, with the
    /// capacity factor c of the AV's cells).
    #[inline]
    fn through(&self, behind: U, ahead: U, s: f64, alpha: f64, cap: f64) -> U {
        let fd = self.fd.scaled(cap);
        let g = |r: f64| fd.flux(r) - s * r;
        let rs = 0.5 * fd.rho_max * (1.0 - s / fd.v_max);
        let demand = g(behind[0].min(rs));
        let supply = g(ahead[0].max(rs));
        let f_alpha = alpha * fd.rho_max * (fd.v_max - s) * (fd.v_max - s) / (4.0 * fd.v_max);
        [demand.min(supply).clamp(0.0, f_alpha), 0.0]
    }

    #[inline]
    fn speed(&self, u: U, cap: f64) -> f64 {
        self.fd.scaled(cap).speed(u[0]).max(0.0)
    }

    #[inline]
    fn jam(&self, _u: U, cap: f64) -> f64 {
        self.fd.rho_max * cap
    }

    #[inline]
    fn upstream(&self, first: U, cap: f64) -> U {
        let d = self
            .d_in
            .unwrap_or_else(|| self.fd.demand_scaled(first[0], cap));
        [d.min(self.fd.supply_scaled(first[0], cap)), 0.0]
    }

    #[inline]
    fn downstream(&self, last: U, cap: f64) -> U {
        // S_out: `[outflow]`, else a free outflow (f_max = S(rho_c)) or a transparent end
        // (the ghost copies the region: S(rho)).
        let ghost = if self.free_exit {
            self.fd.critical() * cap
        } else {
            last[0]
        };
        let s = self
            .s_out
            .unwrap_or_else(|| self.fd.supply_scaled(ghost, cap));
        [self.fd.demand_scaled(last[0], cap).min(s), 0.0]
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

    // 3. The AV cells ([`crate::avcell`]): the cells around each AV, cut at the AV, planned
    // from the old densities; their boundary faces become overrides.
    // The AVs present (fixed and arriving), in road order.
    let av = s.av.live();
    let na = av.y.len();
    s.overrides.clear();
    if na > 0 {
        s.av_in.clear();
        for i in 0..na {
            s.av_in.push(AvIn {
                y: av.y[i],
                v_cmd: av.v[i],
                alpha: av.alpha[i],
                ahead: [av.ahead[i], 0.0],
            });
        }
        let road = LwrRoad {
            fd,
            d_in: if cfg.ring || cfg.inflow.is_none() {
                None
            } else {
                Some(d_in)
            },
            s_out: if cfg.ring || cfg.outflow.is_none() {
                None
            } else {
                Some(s_out)
            },
            free_exit: cfg.arrivals.is_some(),
        };
        let g = Geometry {
            cells: n,
            dx,
            ring: cfg.ring,
            // With AV arrivals, AVs follow each other out of the road.
            leave_at_exit: cfg.arrivals.is_some(),
        };
        avcell::plan(&road, g, rho, &[], cap, s.av_in, dt, s.av_cells);
        for &(k, f) in s.av_cells.overrides.iter() {
            s.overrides.push((k, f[0], classical(rho, k)));
        }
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
    let (f0, fnn) = correct_av_faces(cfg.ring, s.overrides, rho, f_first, f_last, lam);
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

    // 5. The AV cells' new states and the AVs' motion, as planned.
    if na > 0 {
        for &(j, u) in s.av_cells.writes.iter() {
            rho[j] = u[0];
        }
        for i in 0..na {
            let o = s.av_cells.out[i];
            av.y[i] = o.y;
            av.speed[i] = o.speed;
            av.ahead[i] = o.ahead[0];
        }
    }
    *s.t = t + dt;
}

/// Step 3' of [`substep`]: each AV face's flux becomes F_o instead of F_c, as a correction of
/// dt / dx (F_o - F_c) moved from the face's left cell to its right cell (`overrides` holds
/// (face, F_o, F_c)). Returns the fluxes through the upstream and downstream ends, corrected.
#[inline(always)]
fn correct_av_faces(
    ring: bool,
    overrides: &[(usize, f64, f64)],
    rho: &mut [f64],
    f_first: f64,
    f_last: f64,
    lam: f64,
) -> (f64, f64) {
    let n = rho.len();
    let (mut f0, mut fnn) = (f_first, f_last);
    for &(k, fo, fc) in overrides.iter() {
        let q = lam * (fo - fc);
        if k > 0 {
            rho[k - 1] -= q;
        } else if ring {
            rho[n - 1] -= q;
        }
        if k < n {
            rho[k] += q;
        }
        if k == 0 {
            f0 += fo - fc;
            if ring {
                fnn += fo - fc;
            }
        }
        if k == n {
            fnn += fo - fc;
        }
    }
    (f0, fnn)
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
