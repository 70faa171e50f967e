//! The state of many environments of one scenario ([`Batch`], struct-of-arrays: `[env][cell]`
//! densities in one buffer, `[env][av]` AV arrays, `[env]` scalars), the borrowed view of one
//! environment that the models step ([`EnvMut`]), and its capacity factors
//! ([`update_capacity`]). Plain data below the models: `crate::lwr::step` and
//! `crate::arz::road` advance it, `crate::solver` resets it and dispatches the step.

use crate::arz::state::{ArzBatch, ArzEnvMut};
use crate::avcell::{AvCells, AvIn};
use crate::scenario::config::{Config, Model};
use crate::scenario::profile::Profile;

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
    pub av_in: Vec<AvIn>,
    /// Scratch: the AV cells' buffers ([`crate::avcell`]).
    pub av_cells: AvCells,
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
    pub av_in: &'a mut Vec<AvIn>,
    pub av_cells: &'a mut AvCells,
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
            av_cells: AvCells::new(na),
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
            + self.av_in.capacity() * size_of::<AvIn>()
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
