//! The model-agnostic side of the simulator: the state of many environments ([`Batch`],
//! struct-of-arrays: `[env][cell]` densities in one buffer, `[env][av]` AV arrays, `[env]`
//! scalars), its reset from a scenario's initial data, the capacity zones, and [`substep`], which
//! advances one environment by one PDE time step through a borrowed [`EnvMut`] view with the
//! scenario's model: [`crate::lwr::step`] (Godunov, each AV's cell cut at the AV,
//! `crate::avcell`) or [`crate::arz::road`] (Aw-Rascle-Zhang with relaxation). A third model
//! is a new module folder and one arm of each `match` here. Nothing here allocates per step.

use rand::Rng;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::arz::road::{ArzBatch, ArzEnvMut, ArzModel};
use crate::lwr::step::downstream_density;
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
    /// `[env][av]` the mass ahead of each AV inside its own cell: between the AV and the
    /// nearer of its cell's downstream face and the next AV in the same cell (mass units,
    /// density x length). The scheme keeps it as part of the state (the AV cell is split at the
    /// AV, [`crate::lwr::step`], [`crate::arz::scheme`]), so that the AV is a vehicle: for an
    /// AV that cannot be passed, the count of vehicles ahead of it changes only by what leaves
    /// through that face.
    pub av_ahead: Vec<f64>,
    /// `[env][av]` the y = rho w of the same part (ARZ; 0 for LWR).
    pub av_ahead_y: Vec<f64>,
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
    /// Scratch: the AVs of the env being stepped, as the AV cells read them.
    pub av_in: Vec<crate::avcell::AvIn>,
    /// Scratch: the AV cells' buffers ([`crate::avcell`]).
    pub av_cells: crate::avcell::AvCells,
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
    pub av_ahead: &'a mut [f64],
    pub av_ahead_y: &'a mut [f64],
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
    pub av_in: &'a mut Vec<crate::avcell::AvIn>,
    pub av_cells: &'a mut crate::avcell::AvCells,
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
            av_ahead: vec![0.0; n * na],
            av_ahead_y: vec![0.0; n * na],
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
            overrides: Vec::with_capacity(3 * na + 3),
            av_in: Vec::with_capacity(na),
            av_cells: crate::avcell::AvCells::new(na),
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
            + self.av_ahead.capacity()
            + self.av_ahead_y.capacity()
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
            + self.faces.capacity())
            * f
            + self.cap_mask.capacity() * size_of::<u64>()
            + self.overrides.capacity() * size_of::<(usize, f64, f64)>()
            + self.av_in.capacity() * size_of::<crate::avcell::AvIn>()
            + self.av_cells.heap_bytes()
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
            av_ahead: chunk(&mut self.av_ahead, e, na),
            av_ahead_y: chunk(&mut self.av_ahead_y, e, na),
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
            av_in: &mut self.av_in,
            av_cells: &mut self.av_cells,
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
    init_av_ahead(cfg, s.rho, s.av_y, s.av_ahead);
    if !s.y.is_empty() {
        // The ahead part carries its cell's w (uniform reading).
        for i in 0..cfg.avs.len() {
            let m = cell_of(cfg, s.av_y[i]);
            s.av_ahead_y[i] = if s.rho[m] > 0.0 {
                s.av_ahead[i] * s.y[m] / s.rho[m]
            } else {
                0.0
            };
        }
    }
}

/// The mass ahead of each AV in its cell ([`Batch::av_ahead`]) when the AVs are placed on a
/// road of cell averages: the cell is read as uniform, so AV i holds rho_m times the distance
/// to the nearer of its cell's downstream face and the next AV in the same cell. An AV beyond
/// the exit of an open road holds nothing.
pub(crate) fn init_av_ahead(cfg: &Config, rho: &[f64], av_y: &[f64], ahead: &mut [f64]) {
    let na = av_y.len();
    for i in 0..na {
        let y = av_y[i];
        if !cfg.ring && (y >= cfg.length || y < 0.0) {
            ahead[i] = 0.0;
            continue;
        }
        let m = cell_of(cfg, y);
        let xl = local(cfg, y);
        let mut end = (m + 1) as f64 * cfg.dx;
        if i + 1 < na && cell_of(cfg, av_y[i + 1]) == m && (cfg.ring || av_y[i + 1] < cfg.length) {
            end = end.min(xl + (av_y[i + 1] - y)).max(xl);
        } else if cfg.ring && i + 1 == na && na > 1 && cell_of(cfg, av_y[0]) == m {
            let d = av_y[0] + cfg.length - y;
            end = end.min(xl + d).max(xl);
        }
        ahead[i] = rho[m] * (end - xl).max(0.0);
    }
}

/// Position `y` on the road: wrapped into [0, L) on a ring, as is on an open road.
#[inline]
pub(crate) fn local(cfg: &Config, y: f64) -> f64 {
    if cfg.ring {
        y.rem_euclid(cfg.length)
    } else {
        y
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

/// Recomputes the capacity factors when the set of active zones changed.
pub(crate) fn update_capacity(cfg: &Config, s: &mut EnvMut<'_>) {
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

/// Advances one environment by one PDE step dt with its scenario's model. Allocates nothing.
pub(crate) fn substep(cfg: &Config, s: &mut EnvMut<'_>) {
    match &cfg.model {
        Model::Lwr => crate::lwr::step::substep(cfg, s),
        Model::Arz(m) => arz_substep(cfg, m, s),
    }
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
            av_ahead: s.av_ahead,
            av_ahead_y: s.av_ahead_y,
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

/// Total mass sum rho_j dx of one environment.
pub(crate) fn mass(cfg: &Config, rho: &[f64]) -> f64 {
    rho.iter().sum::<f64>() * cfg.dx
}
