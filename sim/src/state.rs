//! The state of many environments of one scenario ([`Batch`], struct-of-arrays: `[env][cell]`
//! densities in one buffer, `[env][slot]` AV arrays, `[env]` scalars), the borrowed view of one
//! environment that the models step ([`EnvMut`]), and its capacity factors
//! ([`update_capacity`]). Plain data below the models: `crate::lwr::step` and
//! `crate::arz::road` advance it, `crate::solver` resets it and dispatches the step.
//!
//! AV slots: each env has `Config::av_capacity` slots (the `[[av]]` AVs plus `[inflow]
//! max_avs` arriving ones), of which the first `av_n[e]` hold the AVs present, in road order
//! (slot i + 1 is the AV ahead of slot i), each with its id, entry and exit times. The models see
//! the AVs present through [`AvSlots::live`] and never change which are present; AVs enter at
//! slot 0 and leave ([`AvSlots::insert_front`], [`AvSlots::remove`]) only in `crate::arrivals`,
//! between PDE steps, by shifting the slots (no allocation).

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
    /// AV slots per env: the fixed AVs plus `[inflow] max_avs` arriving ones
    /// (`Config::av_capacity`). Env e's AVs are slots `e * av_cap .. e * av_cap + av_n[e]`, in
    /// road order (slot i + 1 is the AV ahead of slot i); the rest are free.
    av_cap: usize,
    /// The fixed AVs (`[[av]]`): ids 0..n_fixed, never removed.
    n_fixed: usize,
    /// `[env]` AVs present.
    pub av_n: Vec<usize>,
    /// `[env][slot]` AV positions (unwrapped on a ring: they only grow, and keep the AV order).
    pub av_y: Vec<f64>,
    /// `[env][slot]` AV speed during the last substep, physical units.
    pub av_speed: Vec<f64>,
    /// `[env][slot]` desired speed V (the action), physical units, in [0, V_max].
    pub av_v: Vec<f64>,
    /// `[env][slot]` position at the start of the current control step (for the ego speed).
    pub av_y0: Vec<f64>,
    /// `[env][slot]` the mass ahead of each AV inside its own cell: between the AV and the
    /// nearer of its cell's downstream face and the next AV in the same cell (mass units,
    /// density x length). The scheme keeps it as part of the state (the AV cell is split at the
    /// AV, [`crate::lwr::step`], [`crate::arz::scheme`]), so that the AV is a vehicle: for an
    /// AV that cannot be passed, the count of vehicles ahead of it changes only by what leaves
    /// through that face.
    pub av_ahead: Vec<f64>,
    /// `[env][slot]` the y = rho w of the same part (ARZ; 0 for LWR).
    pub av_ahead_y: Vec<f64>,
    /// `[env][slot]` each AV's lane fraction alpha.
    pub av_alpha: Vec<f64>,
    /// `[env][slot]` each AV's id, unique within its episode: the fixed AVs 0..n_fixed, the
    /// arriving ones from n_fixed on in the order they entered.
    pub av_id: Vec<u64>,
    /// `[env][slot]` the time each AV entered the road (0 for the fixed AVs; negative for an AV
    /// that entered during the warm-up).
    pub av_entry: Vec<f64>,
    /// `[env][slot]` the time each AV passed the exit of an open road (NaN while on the road).
    pub av_exit: Vec<f64>,
    /// `[env]` the id the next arriving AV gets.
    pub av_next_id: Vec<u64>,
    /// `[env][slot]` the AVs that passed the exit during the last substep, and `[env]` how many.
    pub exits: Vec<AvExit>,
    pub exit_n: Vec<usize>,
    /// `[env]` the arrival counters of `crate::arrivals`: the count N at which admission 0's
    /// label crosses the entrance face (label k crosses at `arr_base + k Delta`), the next
    /// admission index, the episode seed the AVs are drawn from, and the episode time at which
    /// more than `max_avs` arriving AVs would have been on the road (NaN: never).
    pub arr_base: Vec<f64>,
    pub arr_next: Vec<u64>,
    pub arr_seed: Vec<u64>,
    pub overflow: Vec<f64>,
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
    pub av: AvSlots<'a>,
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
        let na = cfg.av_capacity;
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
            av_cap: na,
            n_fixed: cfg.avs.len(),
            av_n: vec![0; n],
            av_y: vec![0.0; n * na],
            av_speed: vec![0.0; n * na],
            av_v: vec![0.0; n * na],
            av_y0: vec![0.0; n * na],
            av_ahead: vec![0.0; n * na],
            av_ahead_y: vec![0.0; n * na],
            av_alpha: vec![0.0; n * na],
            av_id: vec![0; n * na],
            av_entry: vec![0.0; n * na],
            av_exit: vec![f64::NAN; n * na],
            av_next_id: vec![0; n],
            exits: vec![AvExit::default(); n * na],
            exit_n: vec![0; n],
            arr_base: vec![0.0; n],
            arr_next: vec![0; n],
            arr_seed: vec![0; n],
            overflow: vec![f64::NAN; n],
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
            + self.av_alpha.capacity()
            + self.av_id.capacity()
            + self.av_entry.capacity()
            + self.av_exit.capacity()
            + self.av_next_id.capacity()
            + self.arr_base.capacity()
            + self.arr_next.capacity()
            + self.arr_seed.capacity()
            + self.overflow.capacity()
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
            + (self.av_n.capacity() + self.exit_n.capacity()) * size_of::<usize>()
            + self.exits.capacity() * size_of::<AvExit>()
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
        let na = self.av_cap;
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
            av: AvSlots {
                n_fixed: self.n_fixed,
                n: &mut self.av_n[e],
                y: chunk(&mut self.av_y, e, na),
                speed: chunk(&mut self.av_speed, e, na),
                v: chunk(&mut self.av_v, e, na),
                y0: chunk(&mut self.av_y0, e, na),
                ahead: chunk(&mut self.av_ahead, e, na),
                ahead_y: chunk(&mut self.av_ahead_y, e, na),
                alpha: chunk(&mut self.av_alpha, e, na),
                id: chunk(&mut self.av_id, e, na),
                entry: chunk(&mut self.av_entry, e, na),
                exit: chunk(&mut self.av_exit, e, na),
                next_id: &mut self.av_next_id[e],
                exits: chunk(&mut self.exits, e, na),
                exit_n: &mut self.exit_n[e],
                arr_base: &mut self.arr_base[e],
                arr_next: &mut self.arr_next[e],
                arr_seed: &mut self.arr_seed[e],
                overflow: &mut self.overflow[e],
            },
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

    /// Env e's slots (`e * av_cap ..` + the AVs present).
    #[inline]
    pub fn av_range(&self, e: usize) -> std::ops::Range<usize> {
        let a = e * self.av_cap;
        a..a + self.av_n[e]
    }

    /// Env e's AV positions (the AVs present, in road order).
    #[inline]
    pub fn av_ys(&self, e: usize) -> &[f64] {
        &self.av_y[self.av_range(e)]
    }

    /// Env e's AV speeds.
    #[inline]
    pub fn av_speeds(&self, e: usize) -> &[f64] {
        &self.av_speed[self.av_range(e)]
    }

    /// Env e's AV ids.
    #[inline]
    pub fn av_ids(&self, e: usize) -> &[u64] {
        &self.av_id[self.av_range(e)]
    }

    /// Env e's AV ahead masses.
    #[inline]
    pub fn av_aheads(&self, e: usize) -> &[f64] {
        &self.av_ahead[self.av_range(e)]
    }

    /// Env e's AV entry times.
    #[inline]
    pub fn av_entries(&self, e: usize) -> &[f64] {
        &self.av_entry[self.av_range(e)]
    }
}

/// One AV that passed the exit of an open road.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(crate) struct AvExit {
    /// Its id.
    pub id: u64,
    /// When it entered the road.
    pub entry: f64,
    /// When it passed the exit.
    pub exit: f64,
}

/// An AV entering the road ([`AvSlots::insert_front`]).
#[derive(Clone, Copy, Debug)]
pub(crate) struct NewAv {
    pub y: f64,
    pub speed: f64,
    pub v: f64,
    pub ahead: f64,
    pub ahead_y: f64,
    pub alpha: f64,
    pub entry: f64,
}

/// The AVs of one environment: the slots with the AVs present, in road order (slot i + 1 is
/// the AV ahead of slot i), their ids and entry and exit times, the exits of the last substep
/// and the arrival counters. The models read the AVs present through [`AvSlots::live`]; only
/// [`AvSlots::insert_front`], [`AvSlots::remove`] and [`AvSlots::sort_by_position`] change
/// which AVs are present (`crate::arrivals`, `crate::solver::reset`).
pub(crate) struct AvSlots<'a> {
    n_fixed: usize,
    n: &'a mut usize,
    y: &'a mut [f64],
    speed: &'a mut [f64],
    v: &'a mut [f64],
    y0: &'a mut [f64],
    ahead: &'a mut [f64],
    ahead_y: &'a mut [f64],
    alpha: &'a mut [f64],
    id: &'a mut [u64],
    entry: &'a mut [f64],
    exit: &'a mut [f64],
    next_id: &'a mut u64,
    exits: &'a mut [AvExit],
    exit_n: &'a mut usize,
    /// The arrival counters (see [`Batch::arr_base`]).
    pub arr_base: &'a mut f64,
    pub arr_next: &'a mut u64,
    pub arr_seed: &'a mut u64,
    pub overflow: &'a mut f64,
}

/// The AVs present of one environment, in road order, as the models step them.
pub(crate) struct AvLive<'b> {
    pub y: &'b mut [f64],
    pub speed: &'b mut [f64],
    pub v: &'b mut [f64],
    pub y0: &'b mut [f64],
    pub ahead: &'b mut [f64],
    pub ahead_y: &'b mut [f64],
    pub alpha: &'b mut [f64],
    pub id: &'b [u64],
    pub entry: &'b mut [f64],
    pub exit: &'b mut [f64],
}

impl AvSlots<'_> {
    /// AVs present.
    #[inline]
    pub fn len(&self) -> usize {
        *self.n
    }

    /// The fixed AVs (`[[av]]`, ids 0..n_fixed).
    #[inline]
    pub fn n_fixed(&self) -> usize {
        self.n_fixed
    }

    /// Slots available (fixed + `max_avs`).
    #[inline]
    pub fn capacity(&self) -> usize {
        self.y.len()
    }

    /// The AVs present, mutable.
    #[inline]
    pub fn live(&mut self) -> AvLive<'_> {
        let n = *self.n;
        AvLive {
            y: &mut self.y[..n],
            speed: &mut self.speed[..n],
            v: &mut self.v[..n],
            y0: &mut self.y0[..n],
            ahead: &mut self.ahead[..n],
            ahead_y: &mut self.ahead_y[..n],
            alpha: &mut self.alpha[..n],
            id: &self.id[..n],
            entry: &mut self.entry[..n],
            exit: &mut self.exit[..n],
        }
    }

    /// Positions of the AVs present.
    #[inline]
    pub fn ys(&self) -> &[f64] {
        &self.y[..*self.n]
    }

    /// Speeds of the AVs present.
    #[inline]
    pub fn speeds(&self) -> &[f64] {
        &self.speed[..*self.n]
    }

    /// Ahead masses of the AVs present.
    #[inline]
    pub fn aheads(&self) -> &[f64] {
        &self.ahead[..*self.n]
    }

    /// Ahead y of the AVs present.
    #[inline]
    pub fn ahead_ys(&self) -> &[f64] {
        &self.ahead_y[..*self.n]
    }

    /// Ids of the AVs present.
    #[inline]
    pub fn ids(&self) -> &[u64] {
        &self.id[..*self.n]
    }

    /// Entry times of the AVs present.
    #[inline]
    pub fn entries(&self) -> &[f64] {
        &self.entry[..*self.n]
    }

    /// The AVs that passed the exit during the last substep.
    #[inline]
    pub fn exits(&self) -> &[AvExit] {
        &self.exits[..*self.exit_n]
    }

    /// The slot of the AV with id `id`, if present (the fixed AV i is in slot i unless AVs
    /// arrive).
    #[inline]
    pub fn slot_of(&self, id: u64) -> Option<usize> {
        let n = *self.n;
        let i = id as usize;
        if i < n && self.id[i] == id {
            return Some(i);
        }
        self.id[..n].iter().position(|&x| x == id)
    }

    /// Starts an episode with the fixed AVs only: slots 0..n_fixed, ids 0..n_fixed, entry at
    /// t = 0, the lane fractions of `[[av]]`; no exits.
    pub fn reset_fixed(&mut self, alphas: impl Iterator<Item = f64>) {
        let nf = self.n_fixed;
        *self.n = nf;
        for (i, a) in alphas.enumerate().take(nf) {
            self.alpha[i] = a;
        }
        for i in 0..nf {
            self.id[i] = i as u64;
            self.entry[i] = 0.0;
            self.exit[i] = f64::NAN;
        }
        *self.next_id = nf as u64;
        *self.exit_n = 0;
    }

    /// Inserts an AV behind every AV present (slot 0; the others move up one slot) with the
    /// next id. Returns false, changing nothing, when every slot is taken.
    pub fn insert_front(&mut self, a: NewAv) -> bool {
        let n = *self.n;
        if n == self.capacity() {
            return false;
        }
        self.y.copy_within(0..n, 1);
        self.speed.copy_within(0..n, 1);
        self.v.copy_within(0..n, 1);
        self.y0.copy_within(0..n, 1);
        self.ahead.copy_within(0..n, 1);
        self.ahead_y.copy_within(0..n, 1);
        self.alpha.copy_within(0..n, 1);
        self.id.copy_within(0..n, 1);
        self.entry.copy_within(0..n, 1);
        self.exit.copy_within(0..n, 1);
        self.y[0] = a.y;
        self.speed[0] = a.speed;
        self.v[0] = a.v;
        self.y0[0] = a.y;
        self.ahead[0] = a.ahead;
        self.ahead_y[0] = a.ahead_y;
        self.alpha[0] = a.alpha;
        self.id[0] = *self.next_id;
        self.entry[0] = a.entry;
        self.exit[0] = f64::NAN;
        *self.next_id += 1;
        *self.n = n + 1;
        true
    }

    /// Removes the AV in slot `i` (the AVs ahead of it move down one slot).
    pub fn remove(&mut self, i: usize) {
        let n = *self.n;
        debug_assert!(i < n);
        self.y.copy_within(i + 1..n, i);
        self.speed.copy_within(i + 1..n, i);
        self.v.copy_within(i + 1..n, i);
        self.y0.copy_within(i + 1..n, i);
        self.ahead.copy_within(i + 1..n, i);
        self.ahead_y.copy_within(i + 1..n, i);
        self.alpha.copy_within(i + 1..n, i);
        self.id.copy_within(i + 1..n, i);
        self.entry.copy_within(i + 1..n, i);
        self.exit.copy_within(i + 1..n, i);
        *self.n = n - 1;
    }

    /// Puts the AVs present in road order by position (a stable insertion sort, no
    /// allocation): after a warm-up the fixed AVs enter at their drawn positions among the
    /// AVs that arrived during it.
    pub fn sort_by_position(&mut self) {
        let n = *self.n;
        for i in 1..n {
            let mut j = i;
            while j > 0 && self.y[j - 1] > self.y[j] {
                self.y.swap(j - 1, j);
                self.speed.swap(j - 1, j);
                self.v.swap(j - 1, j);
                self.y0.swap(j - 1, j);
                self.ahead.swap(j - 1, j);
                self.ahead_y.swap(j - 1, j);
                self.alpha.swap(j - 1, j);
                self.id.swap(j - 1, j);
                self.entry.swap(j - 1, j);
                self.exit.swap(j - 1, j);
                j -= 1;
            }
        }
    }

    /// Forgets the exits of the previous substep.
    #[inline]
    pub fn clear_exits(&mut self) {
        *self.exit_n = 0;
    }

    /// Records an exit of this substep (at most one per slot per substep).
    #[inline]
    pub fn log_exit(&mut self, e: AvExit) {
        let k = *self.exit_n;
        if k < self.exits.len() {
            self.exits[k] = e;
            *self.exit_n = k + 1;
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
