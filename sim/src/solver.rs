//! The numerical scheme: Godunov (supply/demand) for LWR with a space/time capacity profile, and
//! the conservative reconstruction of Chalons, Delle Monache & Goatin (2017) at each AV.
//!
//! State lives in [`Batch`], struct-of-arrays over many environments (`[env][cell]` densities in
//! one buffer, `[env][av]` AV arrays, `[env]` scalars). [`substep`] advances one environment by one
//! PDE time step through a borrowed [`EnvMut`] view and allocates nothing.
//!
//! Per time step (dt fixed by the validated configuration, V_max dt / dx <= cfl < 1):
//! 1. face fluxes F_{j-1/2} = min(D_{j-1}(rho_{j-1}), S_j(rho_j)) (Godunov in supply/demand form, Lebacque 1996; each
//!    side with its own capacity, the discontinuous-flux Godunov);
//! 2. boundary faces: periodic on a ring; on an open road min(D_in(t), S(rho_1)) upstream and
//!    min(D(rho_N), S_out(t)) downstream, with D_in = D(rho_1), S_out = S(rho_N) (ghost cells that
//!    copy the edge cells: transparent ends) when no `[inflow]`/`[outflow]` table is given; with
//!    an `[inflow]` demand D(t), D_in = D(t) + q / dt where q is the entrance point queue, which
//!    then changes by dt (D(t) - F_{1/2}) (a demand boundary: nothing leaves the system upstream);
//! 3. AV faces: where the local Riemann problem (rho_m, rho_{m+1}) at AV speed V is non-classical
//!    (see [`crate::riemann::branch`]), the two faces of the AV cell m are replaced by the
//!    reconstruction fluxes (see [`av_faces`]);
//! 4. rho_j -= dt / dx (F_{j+1/2} - F_{j-1/2}): conservative, so total mass changes only by the
//!    boundary fluxes;
//! 5. each AV moves by dt min(V, v(rho_{m+1})), never beyond the AV ahead.

use rand::Rng;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::arz::road::{ArzBatch, ArzEnvMut, ArzModel};
use crate::flux::{Constraint, Greenshields};
use crate::riemann::{self, Branch};
use crate::scenario::{Config, Model, Profile};

/// Struct-of-arrays state of `n` environments of one scenario.
#[derive(Clone, Debug)]
pub(crate) struct Batch {
    pub n: usize,
    /// Random inflow / outflow knots per env (kept so that building a view divides nothing).
    kin: usize,
    kout: usize,
    /// `[env][cell]` densities, physical units.
    pub rho: Vec<f64>,
    /// `[env][cell]` capacity factors (empty when the scenario has no capacity zones).
    pub cap: Vec<f64>,
    /// `[env]` bit mask of the zones active when `cap` was last computed (u64::MAX = never).
    pub cap_mask: Vec<u64>,
    /// `[env][av]` AV positions (unwrapped on a ring: they only grow, and keep the AV order).
    pub av_y: Vec<f64>,
    /// `[env][av]` AV speed during the last substep, physical units.
    pub av_speed: Vec<f64>,
    /// `[env][av]` desired speed V (the action), physical units, in [0, V_max].
    pub av_v: Vec<f64>,
    /// `[env][av]` position at the start of the current control step (for the ego speed).
    pub av_y0: Vec<f64>,
    /// `[env][segment]` this episode's segment densities.
    pub seg_rho: Vec<f64>,
    /// `[env]` this episode's shift of the initial breakpoints.
    pub shift: Vec<f64>,
    /// `[env][knot]` this episode's random inflow knots.
    pub knots_in: Vec<f64>,
    /// `[env][knot]` this episode's random outflow knots.
    pub knots_out: Vec<f64>,
    /// `[env]` simulated time.
    pub t: Vec<f64>,
    /// `[env]` cumulative mass that entered through the upstream face.
    pub mass_in: Vec<f64>,
    /// `[env]` cumulative mass that left through the downstream face (on a ring: crossed x = L).
    pub mass_out: Vec<f64>,
    /// `[env]` vehicles waiting in the entrance point queue (open road with `[inflow]`), mass
    /// units (density x length).
    pub queue: Vec<f64>,
    /// `[env]` cumulative upstream demand that arrived (entered the road or joined the queue).
    pub mass_demand: Vec<f64>,
    /// `[env][cell]` the speed field / V_max at the end of the last control step (the fuel
    /// model's acceleration is taken against it).
    pub vel: Vec<f64>,
    /// Scratch: `[cell]` the new speed field of the current control step.
    pub vel_new: Vec<f64>,
    /// `[env][cell]` y = rho w of the ARZ model (empty for LWR), physical units.
    pub y: Vec<f64>,
    /// ARZ state beyond rho and y (None for LWR).
    pub arz: Option<ArzBatch>,
    /// Scratch: `[face]` fluxes, shared by the envs (they are stepped one after the other).
    pub faces: Vec<f64>,
    /// Scratch: AV face overrides of one substep, `(face, flux, classical flux)`.
    pub overrides: Vec<(usize, f64, f64)>,
    /// Scratch: `rho_{m+1}` seen by each AV in the current substep.
    pub av_rr: Vec<f64>,
}

/// A mutable view of one environment of a [`Batch`].
pub(crate) struct EnvMut<'a> {
    pub rho: &'a mut [f64],
    pub cap: &'a mut [f64],
    pub cap_mask: &'a mut u64,
    pub av_y: &'a mut [f64],
    pub av_speed: &'a mut [f64],
    pub av_v: &'a mut [f64],
    pub av_y0: &'a mut [f64],
    pub seg_rho: &'a mut [f64],
    pub shift: &'a mut f64,
    pub knots_in: &'a mut [f64],
    pub knots_out: &'a mut [f64],
    pub t: &'a mut f64,
    pub mass_in: &'a mut f64,
    pub mass_out: &'a mut f64,
    pub queue: &'a mut f64,
    pub mass_demand: &'a mut f64,
    pub vel: &'a mut [f64],
    pub vel_new: &'a mut [f64],
    pub y: &'a mut [f64],
    pub arz: Option<ArzEnvMut<'a>>,
    pub faces: &'a mut [f64],
    pub overrides: &'a mut Vec<(usize, f64, f64)>,
    pub av_rr: &'a mut [f64],
}

fn chunk<T>(v: &mut [T], e: usize, k: usize) -> &mut [T] {
    &mut v[e * k..(e + 1) * k]
}

impl Batch {
    /// Allocates the state of `n` environments (all buffers, once).
    pub fn new(cfg: &Config, n: usize) -> Batch {
        let nc = cfg.cells;
        let na = cfg.avs.len();
        let kin = cfg.inflow.as_ref().map_or(0, Profile::knots);
        let kout = cfg.outflow.as_ref().map_or(0, Profile::knots);
        Batch {
            n,
            kin,
            kout,
            rho: vec![0.0; n * nc],
            cap: if cfg.zones.is_empty() {
                Vec::new()
            } else {
                vec![1.0; n * nc]
            },
            cap_mask: vec![u64::MAX; n],
            av_y: vec![0.0; n * na],
            av_speed: vec![0.0; n * na],
            av_v: vec![0.0; n * na],
            av_y0: vec![0.0; n * na],
            seg_rho: vec![0.0; n * cfg.segments.len()],
            shift: vec![0.0; n],
            knots_in: vec![0.0; n * kin],
            knots_out: vec![0.0; n * kout],
            t: vec![0.0; n],
            mass_in: vec![0.0; n],
            mass_out: vec![0.0; n],
            queue: vec![0.0; n],
            mass_demand: vec![0.0; n],
            vel: vec![0.0; n * nc],
            vel_new: vec![0.0; nc],
            y: match &cfg.model {
                Model::Lwr => Vec::new(),
                Model::Arz(_) => vec![0.0; n * nc],
            },
            arz: match &cfg.model {
                Model::Lwr => None,
                Model::Arz(m) => Some(ArzBatch::new(cfg, m, n)),
            },
            faces: vec![0.0; nc + 1],
            overrides: Vec::with_capacity(2 * na + 2),
            av_rr: vec![0.0; na],
        }
    }

    /// Heap bytes held by the buffers (for the memory budget of the benchmark).
    pub fn heap_bytes(&self) -> usize {
        use std::mem::size_of;
        let f = size_of::<f64>();
        (self.rho.capacity()
            + self.cap.capacity()
            + self.av_y.capacity()
            + self.av_speed.capacity()
            + self.av_v.capacity()
            + self.av_y0.capacity()
            + self.seg_rho.capacity()
            + self.shift.capacity()
            + self.knots_in.capacity()
            + self.knots_out.capacity()
            + self.t.capacity()
            + self.mass_in.capacity()
            + self.mass_out.capacity()
            + self.queue.capacity()
            + self.mass_demand.capacity()
            + self.vel.capacity()
            + self.vel_new.capacity()
            + self.y.capacity()
            + self.faces.capacity()
            + self.av_rr.capacity())
            * f
            + self.cap_mask.capacity() * size_of::<u64>()
            + self.overrides.capacity() * size_of::<(usize, f64, f64)>()
            + self
                .arz
                .as_ref()
                .map_or(0, |a| a.heap_bytes(self.vel_new.len()))
    }

    /// The view of environment `e`.
    pub fn env(&mut self, cfg: &Config, e: usize) -> EnvMut<'_> {
        let nc = cfg.cells;
        let na = cfg.avs.len();
        let ns = cfg.segments.len();
        let (kin, kout) = (self.kin, self.kout);
        EnvMut {
            rho: chunk(&mut self.rho, e, nc),
            cap: if self.cap.is_empty() {
                &mut []
            } else {
                chunk(&mut self.cap, e, nc)
            },
            cap_mask: &mut self.cap_mask[e],
            av_y: chunk(&mut self.av_y, e, na),
            av_speed: chunk(&mut self.av_speed, e, na),
            av_v: chunk(&mut self.av_v, e, na),
            av_y0: chunk(&mut self.av_y0, e, na),
            seg_rho: chunk(&mut self.seg_rho, e, ns),
            shift: &mut self.shift[e],
            knots_in: chunk(&mut self.knots_in, e, kin),
            knots_out: chunk(&mut self.knots_out, e, kout),
            t: &mut self.t[e],
            mass_in: &mut self.mass_in[e],
            mass_out: &mut self.mass_out[e],
            queue: &mut self.queue[e],
            mass_demand: &mut self.mass_demand[e],
            vel: chunk(&mut self.vel, e, nc),
            vel_new: &mut self.vel_new,
            y: if self.y.is_empty() {
                &mut []
            } else {
                chunk(&mut self.y, e, nc)
            },
            arz: self.arz.as_mut().map(|a| a.env(e)),
            faces: &mut self.faces,
            overrides: &mut self.overrides,
            av_rr: &mut self.av_rr,
        }
    }
}

/// Integral of the piecewise-constant initial density over [a, b] (0 <= a <= b <= L), with the
/// episode's segment densities and breakpoint shift.
fn initial_integral(cfg: &Config, seg_rho: &[f64], shift: f64, a: f64, b: f64) -> f64 {
    let l = cfg.length;
    let last = cfg.segments.len() - 1;
    let mut acc = 0.0;
    for (k, s) in cfg.segments.iter().enumerate() {
        let r = seg_rho[k];
        if cfg.ring {
            // The whole pattern is rotated by `shift`; sum over the periodic images.
            for img in [-l, 0.0, l] {
                let lo = (s.from + shift + img).max(a);
                let hi = (s.to + shift + img).min(b);
                if hi > lo {
                    acc += r * (hi - lo);
                }
            }
        } else {
            // Interior breakpoints move by `shift`; the road's ends stay.
            let from = if k == 0 { 0.0 } else { s.from + shift };
            let to = if k == last { l } else { s.to + shift };
            let lo = from.max(a);
            let hi = to.min(b);
            if hi > lo {
                acc += r * (hi - lo);
            }
        }
    }
    acc
}

/// Draws a new episode from `seed` and writes its initial state. Allocates nothing.
///
/// Draw order (fixed, so a seed always gives the same episode): breakpoint shift, segment
/// densities, per-cell noise, inflow knots, outflow knots, AV positions.
pub(crate) fn reset(cfg: &Config, s: &mut EnvMut<'_>, seed: u64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    *s.shift = cfg.shift.draw(&mut rng);
    for (k, seg) in cfg.segments.iter().enumerate() {
        s.seg_rho[k] = seg.rho.draw(&mut rng);
    }
    let dx = cfg.dx;
    for (j, r) in s.rho.iter_mut().enumerate() {
        let a = j as f64 * dx;
        let b = if j + 1 == cfg.cells {
            cfg.length
        } else {
            (j + 1) as f64 * dx
        };
        // The cell average of the initial data (exact for piecewise-constant data).
        *r = initial_integral(cfg, s.seg_rho, *s.shift, a, b) / (b - a);
    }
    if cfg.noise > 0.0 {
        for r in s.rho.iter_mut() {
            let u: f64 = rng.random_range(-1.0..1.0);
            *r = (*r + cfg.noise * u).clamp(0.0, cfg.fd.rho_max);
        }
    }
    if let Some(Profile::Random { lo, hi, .. }) = &cfg.inflow {
        for k in s.knots_in.iter_mut() {
            *k = if hi > lo {
                rng.random_range(*lo..*hi)
            } else {
                *lo
            };
        }
    }
    if let Some(Profile::Random { lo, hi, .. }) = &cfg.outflow {
        for k in s.knots_out.iter_mut() {
            *k = if hi > lo {
                rng.random_range(*lo..*hi)
            } else {
                *lo
            };
        }
    }
    // AV positions last, so that removing the AVs leaves the road's draws unchanged.
    for (i, av) in cfg.avs.iter().enumerate() {
        s.av_y[i] = av.position.draw(&mut rng);
        s.av_v[i] = av.speed;
    }
    *s.t = 0.0;
    *s.mass_in = 0.0;
    *s.mass_out = 0.0;
    *s.queue = 0.0;
    *s.mass_demand = 0.0;
    *s.cap_mask = u64::MAX;
    update_capacity(cfg, s);
    // Clip the initial data to the reduced jam density where a zone is active at t = 0.
    if !s.cap.is_empty() {
        for (r, c) in s.rho.iter_mut().zip(s.cap.iter()) {
            *r = r.min(c * cfg.fd.rho_max);
        }
    }
    if let Some(Profile::Initial) = &cfg.inflow {
        // The arriving traffic keeps arriving at the demand of the first cell's initial state.
        s.knots_in[0] = if s.cap.is_empty() {
            cfg.fd.demand(s.rho[0])
        } else {
            cfg.fd.demand_scaled(s.rho[0], s.cap[0])
        };
    }
    if let (Model::Arz(m), Some(a)) = (&cfg.model, s.arz.as_mut()) {
        crate::arz::road::reset(m, s.rho, s.y, a, seed);
    }
    start_avs(cfg, s);
    if cfg.warmup_steps > 0 {
        // `[time] warmup`: the road evolves, then the episode starts from that state at t = 0
        // with fresh boundary counters (the entrance queue, part of the state, is kept). On a
        // ring the AVs ride through the warm-up at their configured speeds. On an open road it
        // would carry them off the road before the episode began: they wait beyond the exit,
        // where an AV constrains nothing, and enter at their drawn positions when it ends.
        if !cfg.ring {
            s.av_y.fill(cfg.length);
        }
        for _ in 0..cfg.warmup_steps {
            substep(cfg, s);
        }
        *s.t = 0.0;
        *s.mass_in = 0.0;
        *s.mass_out = 0.0;
        *s.mass_demand = 0.0;
        if cfg.ring {
            s.av_y0.copy_from_slice(s.av_y);
        } else {
            s.av_y.copy_from_slice(s.av_y0);
            start_avs(cfg, s);
        }
    }
    speed_field(cfg, s.rho, s.cap, s.y, s.vel);
}

/// Each AV's speed at the start of an episode, min(V, v just downstream), and its start
/// position (from which its distance travelled is counted).
fn start_avs(cfg: &Config, s: &mut EnvMut<'_>) {
    for i in 0..cfg.avs.len() {
        let v_down = match &cfg.model {
            Model::Lwr => cfg.fd.speed(downstream_density(cfg, s.rho, s.av_y[i])),
            Model::Arz(m) => crate::arz::road::downstream_speed(cfg, m, s.rho, s.y, s.av_y[i]),
        };
        s.av_speed[i] = s.av_v[i].min(v_down).max(0.0);
        s.av_y0[i] = s.av_y[i];
    }
}

/// The speed field / V_max of one environment's state, whatever the model: v_j = V_max (1 -
/// rho_j / (c_j rho_max)) for LWR, v_j = y_j / rho_j - p(rho_j) for ARZ (V_max on vacuum).
pub(crate) fn speed_field(cfg: &Config, rho: &[f64], cap: &[f64], y: &[f64], out: &mut [f64]) {
    match &cfg.model {
        Model::Lwr => crate::metrics::lwr_speed_field(cfg, rho, cap, out),
        Model::Arz(m) => {
            let inv = 1.0 / cfg.fd.v_max;
            for ((o, &r), &yy) in out.iter_mut().zip(rho).zip(y) {
                *o = (crate::arz::road::cell_speed(m, r, yy) * inv).clamp(0.0, 1.0);
            }
        }
    }
}

/// The cell containing position `y` (wrapped on a ring, clamped on an open road).
#[inline]
pub(crate) fn cell_of(cfg: &Config, y: f64) -> usize {
    let k = (y / cfg.dx).floor();
    if cfg.ring {
        (k as i64).rem_euclid(cfg.cells as i64) as usize
    } else {
        k.clamp(0.0, (cfg.cells - 1) as f64) as usize
    }
}

/// rho_{m+1}: the density of the cell downstream of the one containing `y` (the ghost cell copies
/// the last cell on an open road).
#[inline]
fn downstream_density(cfg: &Config, rho: &[f64], y: f64) -> f64 {
    let m = cell_of(cfg, y);
    if m + 1 < cfg.cells {
        rho[m + 1]
    } else if cfg.ring {
        rho[0]
    } else {
        rho[cfg.cells - 1]
    }
}

/// Recomputes the capacity factors when the set of active zones changed.
fn update_capacity(cfg: &Config, s: &mut EnvMut<'_>) {
    if cfg.zones.is_empty() {
        return;
    }
    let t = *s.t;
    let mut mask = 0u64;
    for (k, z) in cfg.zones.iter().enumerate() {
        if t >= z.start && t < z.end {
            mask |= 1 << k;
        }
    }
    if mask == *s.cap_mask {
        return;
    }
    *s.cap_mask = mask;
    s.cap.fill(1.0);
    for (k, z) in cfg.zones.iter().enumerate() {
        if mask & (1 << k) == 0 {
            continue;
        }
        for (j, c) in s.cap.iter_mut().enumerate() {
            let x = (j as f64 + 0.5) * cfg.dx;
            if x >= z.from && x < z.to {
                *c = c.min(z.factor);
            }
        }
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

/// Advances one environment by one PDE step dt. Allocates nothing.
///
/// Implementation: the classical Godunov update runs as one fused pass over the cells (step 1
/// and 4 of the module docs); the AV faces (step 3) are computed beforehand from the same old
/// densities and applied afterwards as corrections: a face whose flux changes from F_c to F_o
/// moves dt / dx (F_o - F_c) from its left cell to its right cell. This is exactly the update
/// with the AV fluxes, and it stays conservative (each correction is one value added to one cell
/// and subtracted from its neighbour).
pub(crate) fn substep(cfg: &Config, s: &mut EnvMut<'_>) {
    if let Model::Arz(m) = &cfg.model {
        arz_substep(cfg, m, s);
        return;
    }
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

/// One ARZ substep of one environment (`arz::road::substep`), with the boundary counters.
fn arz_substep(cfg: &Config, m: &ArzModel, s: &mut EnvMut<'_>) {
    let Some(arz) = s.arz.as_mut() else {
        return;
    };
    let moved = crate::arz::road::substep(
        cfg,
        m,
        crate::arz::road::ArzStep {
            rho: s.rho,
            y: s.y,
            av_y: s.av_y,
            av_v: s.av_v,
            av_speed: s.av_speed,
            queue: s.queue,
            knots_in: s.knots_in,
            t: *s.t,
            arz,
        },
    );
    *s.mass_in += moved.mass_in;
    *s.mass_out += moved.mass_out;
    if cfg.inflow.is_some() {
        *s.mass_demand += moved.arrived;
    } else if !cfg.ring {
        *s.mass_demand += moved.mass_in;
    }
    *s.t += cfg.dt;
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
#[inline]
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
#[inline]
fn update_cells(rho: &mut [f64], faces: &[f64], lam: f64) {
    let n = rho.len();
    let (fl, fr) = (&faces[..n], &faces[1..n + 1]);
    for j in 0..n {
        rho[j] -= lam * (fr[j] - fl[j]);
    }
}

/// Total mass sum rho_j dx of one environment.
pub(crate) fn mass(cfg: &Config, rho: &[f64]) -> f64 {
    rho.iter().sum::<f64>() * cfg.dx
}
