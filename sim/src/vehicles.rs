//! Vehicle trajectories from cumulative counts: the per-vehicle side of the metrics.
//!
//! # The count curve (Newell 1993)
//! G. F. Newell, "A simplified theory of kinematic waves in highway traffic, part I: general
//! theory", Transportation Research B 27(4), 281-287, 1993: N(x, t), the number of vehicles that
//! passed x by time t counted from a reference vehicle, is a potential of the flow,
//! N_x = -rho and N_t = q, and vehicle k is the level curve N(x_k(t), t) = k. Here
//!
//!   N(x, t) = mass_in(t) - integral_0^x rho(x', t) dx'
//!
//! with `mass_in` the mass that crossed face 0 since the reset (on a ring the flux through
//! x = 0 = L). The scheme is conservative (every face has one flux), so N at every face is
//! exactly what the face fluxes counted: N_{j+1/2}^{n+1} = N_{j+1/2}^n + dt F_{j+1/2}^n (LWR,
//! and the rho component of ARZ). Inside a cell N is linear (the cell average is uniform),
//! except in an AV's cell, which the scheme keeps split at the AV (`av_ahead`): behind the
//! first AV of the cell the density is rho_B = (rho_m dx - sum of the ahead masses of the cell's
//! AVs) / (y_first - x_m), and each AV's ahead mass is spread uniformly up to the next AV in the
//! cell or the cell's right face. So N at an AV is N(right face) + its ahead mass + those of the
//! AVs ahead of it in the cell, and for an AV that cannot be passed (alpha = 0) its label is
//! constant in time. (A state whose ahead masses are negative or exceed the cell's mass, which
//! the scheme does not produce, is read with them clamped to [0, rho_m dx] so that N stays
//! monotone.) On a ring N is extended periodically in the unwrapped coordinate,
//! N(x + L) = N(x) - m with m the road's mass.
//!
//! A label's position is x_k = inf { x : N(x, t) <= k } (in a vacuum stretch, where N is flat,
//! the upstream end: the front of the platoon behind the gap).
//!
//! # The labels
//! A lattice k_j = k_0 + j Delta (j an integer; k grows upstream: the vehicles downstream
//! passed first).
//! - Ring: M = `[vehicles] count` labels over the road's mass, Delta = m / M, j in 0..M; k_0 is
//!   the first AV's label at reset (so that the AV is vehicle 0; without AVs N(0) at reset).
//! - Open road: Delta = m_nom / M with m_nom the road mass of the initial data at the middle of
//!   every range (no shift, no noise; one `[physical]` vehicle per label when it is 0), fixed
//!   per scenario so that the live labels are bounded once ([`VehicleSpec`]); k_0 as on a ring,
//!   with N(0) = 0 at reset. With A(t) = mass_in + queue the arrivals counted at the entrance
//!   and E(t) = N(L, t) = mass_out - m_0 the exits (m_0 the road mass at reset), label k is
//!   live while E < k <= A: on the road while k <= mass_in, queued (position 0, speed 0) while
//!   mass_in < k <= A; it has left once k <= E.
//! - Each AV replaces the lattice label nearest its current label (on a ring modulo M; on an
//!   open road among the labels on the road): that label's positions are the AV's own.
//!
//! # Speeds, accelerations, fuel
//! A vehicle's speed is its displacement over h = `[vehicles] speed_interval` (a whole number of
//! PDE steps, 2 h <= the control interval): with positions sampled at t - 2h, t - h and t (t the
//! end of a control step), v = (x(t) - x(t - h)) / h and a = (v - (x(t - h) - x(t - 2h)) / h) / h.
//! On an open road a label that was queued at an earlier sample stood at 0, and one that had not
//! arrived yet stood upstream of the road, as if the first cell's density went on upstream (so
//! that uniform flow gives every label the same speed). (When the control interval is a single
//! PDE step, the sample at t - 2h is the previous control step's, and the first step of an
//! episode has a = 0.) `speed_std` is the standard deviation of v / V_max across the live labels
//! (queued ones at 0); fuel is the Biggs & Akcelik model ([`crate::FuelModel`]; Biggs & Akcelik,
//! "An energy-related model of instantaneous fuel consumption", Traffic Engineering and Control
//! 27(6), 1986) on each label's own (v, a), queued labels idling, each label standing for Delta
//! vehicles of mass.
//!
//! # Travel times
//! For a label that arrives (A reaches k) and exits (E reaches k) during the episode, the
//! travel time is t_E(k) - t_A(k), both read from the boundary curves with linear interpolation
//! inside the PDE step: the fluxes are constant within a step, so A and E are linear there and
//! the times are exact for the scheme. The delay is the travel time minus L / V_max.
//!
//! Nothing here allocates after construction: every buffer is sized from the validated
//! configuration.

use std::collections::VecDeque;

use crate::Simulation;
use crate::metrics::FuelModel;
use crate::scenario::Config;
use crate::solver::{EnvMut, cell_of, local};

/// The fewest labels `[vehicles] count` may ask for.
pub const MIN_LABELS: usize = 2;
/// The most labels `[vehicles] count` may ask for.
pub const MAX_LABELS: usize = 10_000;
/// The most labels an open road may have live at once (on the road and in the entrance queue);
/// a scenario whose bound exceeds it is refused (`vehicles.count`).
pub const MAX_LIVE_LABELS: usize = 1_000_000;

/// The default speed interval h, in seconds of `[physical]` time (rounded to whole PDE steps,
/// at least one, at most half the control interval). On `ring-stopgo` (dt = 0.1 s) that is 3
/// steps; the episode's per-vehicle speed std then changes by about 1% between h and 2h
/// (tested), while h = 6 steps already loses 2-3% of it to the averaging over h: a speed
/// measured over a longer interval smooths the jumps at the waves' fronts.
pub const DEFAULT_SPEED_INTERVAL_S: f64 = 0.3;

/// `[vehicles]`, validated.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct VehicleSpec {
    /// M.
    pub count: usize,
    /// h in PDE steps (>= 1).
    pub speed_steps: usize,
    /// Delta on an open road (mass units per label).
    pub open_spacing: f64,
    /// Ring: M; open road: the most labels the road can hold (a jam-full road) + 2.
    pub road_capacity: usize,
    /// Open road: the most labels live at once (road and the largest queue) + 2; ring: 0.
    pub trip_capacity: usize,
}

/// What a label evaluation reads of one environment's state.
#[derive(Clone, Copy)]
pub(crate) struct State<'a> {
    pub rho: &'a [f64],
    pub av_y: &'a [f64],
    pub av_ahead: &'a [f64],
    pub mass_in: f64,
    pub mass_out: f64,
    pub queue: f64,
    pub t: f64,
}

impl<'a> State<'a> {
    pub fn of(s: &'a EnvMut<'_>) -> State<'a> {
        State {
            rho: s.rho,
            av_y: s.av_y,
            av_ahead: s.av_ahead,
            mass_in: *s.mass_in,
            mass_out: *s.mass_out,
            queue: *s.queue,
            t: *s.t,
        }
    }
}

/// One knot of the piecewise-linear N(., t) on [0, L].
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct Knot {
    x: f64,
    n: f64,
}

/// N(., t) through its knots: every face, and every AV on the road (scratch, reused).
#[derive(Clone, Debug, Default)]
pub(crate) struct Curve {
    knots: Vec<Knot>,
    /// N at each AV's position (input order; NaN for an AV off an open road), road frame.
    av_n: Vec<f64>,
    /// The AVs on the road in road order, and their cells (scratch).
    order: Vec<usize>,
    order_cell: Vec<usize>,
}

impl Curve {
    pub fn new(cells: usize, avs: usize) -> Curve {
        Curve {
            knots: Vec::with_capacity(cells + 1 + avs),
            av_n: vec![f64::NAN; avs],
            order: Vec::with_capacity(avs),
            order_cell: Vec::with_capacity(avs),
        }
    }

    fn heap_bytes(&self) -> usize {
        self.knots.capacity() * std::mem::size_of::<Knot>()
            + self.av_n.capacity() * 8
            + (self.order.capacity() + self.order_cell.capacity()) * 8
    }

    /// Builds N(., t) of `st` (see the module docs).
    pub fn build(&mut self, cfg: &Config, st: &State<'_>) {
        let n = cfg.cells;
        let dx = cfg.dx;
        let na = st.av_y.len();
        self.knots.clear();
        self.order.clear();
        self.av_n.fill(f64::NAN);
        if cfg.ring {
            if na > 0 {
                // AVs never overtake, so the wrapped order is a rotation of the index order.
                let w = |i: usize| local(cfg, st.av_y[i]);
                let mut r0 = 0;
                for i in 1..na {
                    if w(i) < w(r0) {
                        r0 = i;
                    }
                }
                for q in 0..na {
                    self.order.push((r0 + q) % na);
                }
            }
        } else {
            for (i, &y) in st.av_y.iter().enumerate() {
                if (0.0..cfg.length).contains(&y) {
                    self.order.push(i);
                }
            }
        }
        self.order_cell.clear();
        for &i in &self.order {
            self.order_cell.push(cell_of(cfg, st.av_y[i]));
        }
        let Curve {
            knots,
            av_n,
            order,
            order_cell,
        } = self;
        // Every face and every AV on the road: written by index (no reallocation: the
        // capacity is cells + 1 + AVs).
        knots.resize(n + 1 + order.len(), Knot::default());
        let kn = &mut knots[..];
        let mut b = 0;
        let mut nl = st.mass_in;
        let mut q = 0;
        // The next AV's cell (n: none left).
        let mut next = order_cell.first().copied().unwrap_or(n);
        let rho = &st.rho[..n];
        for (j, &r) in rho.iter().enumerate() {
            let xl = j as f64 * dx;
            kn[b] = Knot { x: xl, n: nl };
            b += 1;
            let cell_mass = r * dx;
            let nr = nl - cell_mass;
            if next == j {
                let q0 = q;
                while q < order.len() && order_cell[q] == j {
                    q += 1;
                }
                next = order_cell.get(q).copied().unwrap_or(n);
                let xr = xl + dx;
                let mut ahead: f64 = (q0..q).map(|r| st.av_ahead[order[r]].max(0.0)).sum();
                for &i in &order[q0..q] {
                    let y = local(cfg, st.av_y[i]).clamp(xl, xr);
                    // N(y_i) = N(right face) + the ahead masses of AV i and of the cell's AVs
                    // ahead of it, never above N at the left face.
                    let v = (nr + ahead.min(cell_mass.max(0.0))).min(nl);
                    kn[b] = Knot { x: y, n: v };
                    b += 1;
                    av_n[i] = v;
                    ahead -= st.av_ahead[i].max(0.0);
                }
            }
            nl = nr;
        }
        kn[b] = Knot {
            x: n as f64 * dx,
            n: nl,
        };
        // An AV whose cell could not be matched in road order (round-off at a face) is no knot.
        knots.truncate(b + 1);
    }

    /// N at x = 0.
    #[inline]
    fn n0(&self) -> f64 {
        self.knots[0].n
    }

    /// N at x = L.
    #[inline]
    fn nl(&self) -> f64 {
        self.knots[self.knots.len() - 1].n
    }

    /// x = inf { x in [0, L] : N(x) <= target }, walking forward from knot `*b`: successive
    /// calls must come with non-increasing targets (positions then come out non-decreasing).
    /// A target below N(L) gives L.
    #[inline]
    fn locate(&self, b: &mut usize, target: f64) -> f64 {
        let k = &self.knots;
        let mut i = *b;
        while i < k.len() && k[i].n > target {
            i += 1;
        }
        *b = i;
        if i == 0 {
            return k[0].x;
        }
        if i == k.len() {
            return k[i - 1].x;
        }
        let (a, c) = (k[i - 1], k[i]);
        // a.n > target >= c.n.
        a.x + (c.x - a.x) * ((a.n - target) / (a.n - c.n))
    }
}

/// The label lattice of one episode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Lattice {
    pub ring: bool,
    /// k_0.
    pub anchor: f64,
    /// Delta (0: no vehicles at all, e.g. an empty ring).
    pub spacing: f64,
    /// Ring: M; open road: unused.
    pub count: usize,
    pub length: f64,
}

impl Lattice {
    /// k_j.
    #[inline]
    pub fn label(&self, j: i64) -> f64 {
        self.anchor + j as f64 * self.spacing
    }

    /// The largest j with k_j <= `n` (open roads).
    #[inline]
    fn floor_index(&self, n: f64) -> i64 {
        ((n - self.anchor) / self.spacing).floor() as i64
    }

    /// The positions of the labels on the road at the state `curve` was built from, into
    /// `out`: on a ring all M, unwrapped (label j's position grows with time), returning 0; on
    /// an open road the labels E < k <= mass_in, downstream first, returning the lattice index
    /// of `out[0]`.
    pub fn positions(&self, curve: &Curve, out: &mut Vec<f64>) -> i64 {
        out.clear();
        if self.spacing <= 0.0 {
            return 0;
        }
        if self.ring {
            let m = self.count;
            let mass = curve.n0() - curve.nl();
            out.resize(m, 0.0);
            if mass <= 0.0 {
                return 0;
            }
            let n0 = curve.n0();
            // The lap p_j that brings k_j + p_j m into [N(L), N(0)): then x_j = x'(k_j + p_j m)
            // + p_j L is the inf over the unwrapped road. p_j is non-increasing in j and takes
            // at most two values, p_0 and p_0 - 1 (the labels span less than m), so the targets
            // in decreasing order are j = d - 1, .., 0, then M - 1, .., d, d the first j with
            // p_j < p_0.
            let p0 = ((n0 - self.label(0)) / mass).ceil() - 1.0;
            let lap = |j: usize| {
                if self.label(j as i64) + p0 * mass < n0 {
                    p0
                } else {
                    p0 - 1.0
                }
            };
            let (mut lo, mut hi) = (0usize, m);
            while lo < hi {
                let mid = (lo + hi) / 2;
                if lap(mid) == p0 {
                    lo = mid + 1;
                } else {
                    hi = mid;
                }
            }
            let d = lo;
            let mut b = 0;
            for j in (0..d).rev().chain((d..m).rev()) {
                let p = lap(j);
                let t = self.label(j as i64) + p * mass;
                out[j] = curve.locate(&mut b, t) + p * self.length;
            }
            0
        } else {
            let first = self.floor_index(curve.nl()) + 1;
            let last = self.floor_index(curve.n0());
            if last < first {
                return first;
            }
            let count = (last - first + 1) as usize;
            out.resize(count, 0.0);
            let mut b = 0;
            for j in (first..=last).rev() {
                out[(j - first) as usize] = curve.locate(&mut b, self.label(j));
            }
            first
        }
    }

    /// The lattice label each AV replaces (see the module docs), into `out` (input order): the
    /// one nearest its current label, among the labels `first..first + on_road` on an open
    /// road; an AV whose nearest labels are all taken by AVs before it, or that is off the
    /// road, replaces none.
    fn av_labels(
        &self,
        curve: &Curve,
        av_y: &[f64],
        first: i64,
        on_road: usize,
        out: &mut [Option<i64>],
    ) {
        out.fill(None);
        if self.spacing <= 0.0 {
            return;
        }
        let na = av_y.len();
        let mass = curve.n0() - curve.nl();
        for i in 0..na {
            let n = curve.av_n[i];
            if !n.is_finite() {
                continue;
            }
            let k = if self.ring {
                n - (av_y[i] / self.length).floor() * mass
            } else {
                n
            };
            let r = (k - self.anchor) / self.spacing;
            let base = r.round() as i64;
            let up = r >= base as f64;
            'search: for d in 0..=na as i64 {
                let (c1, c2) = if up {
                    (base + d, base - d)
                } else {
                    (base - d, base + d)
                };
                for c in [c1, c2] {
                    let c = if self.ring {
                        c.rem_euclid(self.count as i64)
                    } else if c < first || c >= first + on_road as i64 {
                        continue;
                    } else {
                        c
                    };
                    if !out[..i].contains(&Some(c)) {
                        out[i] = Some(c);
                        break 'search;
                    }
                }
            }
        }
    }
}

/// Every live label of a state, for recordings (allocates only in `out`'s growth).
#[derive(Clone, Debug)]
pub(crate) struct Snapshot {
    curve: Curve,
    av: Vec<Option<i64>>,
}

impl Snapshot {
    pub fn new(cfg: &Config) -> Snapshot {
        Snapshot {
            curve: Curve::new(cfg.cells, cfg.avs.len()),
            av: vec![None; cfg.avs.len()],
        }
    }

    /// The positions of the live labels of `st` under `lat` into `out`: those on the road (as
    /// [`Vehicles::positions`], the AVs' labels at the AVs), then on an open road one 0 per
    /// queued label. Returns (lattice index of `out[0]`, how many are on the road).
    pub fn take(
        &mut self,
        cfg: &Config,
        lat: &Lattice,
        st: &State<'_>,
        out: &mut Vec<f64>,
    ) -> (i64, usize) {
        self.curve.build(cfg, st);
        let first = lat.positions(&self.curve, out);
        let on_road = out.len();
        lat.av_labels(&self.curve, st.av_y, first, on_road, &mut self.av);
        for (i, lab) in self.av.iter().enumerate() {
            if let Some(j) = *lab {
                let p = &mut out[(j - first) as usize];
                let y = st.av_y[i];
                *p = if cfg.ring {
                    y + cfg.length * ((*p - y) / cfg.length).round()
                } else {
                    y
                };
            }
        }
        if !cfg.ring && lat.spacing > 0.0 {
            let last = lat.floor_index(st.mass_in + st.queue);
            let queued = (last - (first + on_road as i64 - 1)).max(0) as usize;
            out.resize(on_road + queued, 0.0);
        }
        (first, on_road)
    }
}

/// Positions of the labels and of the AVs at one sample time.
#[derive(Clone, Debug, Default)]
struct Slot {
    /// Positions of the labels on the road (see [`Lattice::positions`]).
    pos: Vec<f64>,
    /// Lattice index of `pos[0]`.
    first: i64,
    /// The AVs' positions.
    av_y: Vec<f64>,
    /// Open road: A = mass_in + queue, and the first cell's density, at the sample.
    arrived: f64,
    rho0: f64,
}

impl Slot {
    fn new(road: usize, avs: usize) -> Slot {
        Slot {
            pos: Vec::with_capacity(road),
            first: 0,
            av_y: vec![0.0; avs],
            arrived: 0.0,
            rho0: 0.0,
        }
    }

    /// Label j's position on an open road: L once it has left, 0 while it waits in the
    /// queue, and before it arrived upstream of the road as if the first cell's density went on
    /// upstream, x = -(k_j - A) / rho_0 (0 on an empty first cell).
    #[inline]
    fn at(&self, j: i64, lat: &Lattice) -> f64 {
        if j < self.first {
            lat.length
        } else if j < self.first + self.pos.len() as i64 {
            self.pos[(j - self.first) as usize]
        } else {
            let k = lat.label(j);
            if k <= self.arrived || self.rho0 <= 0.0 {
                0.0
            } else {
                -(k - self.arrived) / self.rho0
            }
        }
    }
}

/// Travel times of one episode's labels (open roads).
#[derive(Clone, Debug, Default)]
struct TripState {
    /// Arrival times of the timed labels that have not left, oldest first.
    arrivals: VecDeque<f64>,
    next_arrival: i64,
    next_exit: i64,
    first_timed: i64,
    a_prev: f64,
    e_prev: f64,
    t_prev: f64,
    sum: f64,
    min: f64,
    max: f64,
    count: u64,
}

/// Per-vehicle travel times of the episode so far: the labels that both arrived and left
/// during it (open roads; none on a ring).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Trips {
    /// How many labels arrived and left.
    pub count: u64,
    /// Their mean travel time t_exit - t_arrival (scenario time units; 0 when none).
    pub mean_travel_time: f64,
    /// The shortest (0 when none).
    pub min_travel_time: f64,
    /// The longest (0 when none).
    pub max_travel_time: f64,
    /// Their mean delay, the travel time minus L / V_max (0 when none).
    pub mean_delay: f64,
}

/// The per-vehicle metrics of one control step (normalized like [`crate::StepMetrics`]).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(crate) struct VehicleStep {
    /// Standard deviation of v / V_max across the live labels (queued at 0).
    pub speed_std: f64,
    /// sum over live labels of Delta f(v, a) / (rho_max L f(V_max, 0)).
    pub fuel: f64,
}

/// One environment's vehicle labels: the lattice, the positions at the three sample times of
/// the current control step, each label's speed and acceleration at the end of the last one,
/// and the episode's travel times (see the module docs).
#[derive(Clone, Debug)]
pub struct Vehicles {
    spec: VehicleSpec,
    lat: Lattice,
    /// Road mass at reset.
    mass0: f64,
    curve: Curve,
    slots: [Slot; 3],
    /// Labels on the road at the end of the last control step: speed, acceleration (scenario
    /// units), for the labels `slots[2].first..`.
    speed: Vec<f64>,
    accel: Vec<f64>,
    /// Queued labels at the end of the last control step.
    queued: usize,
    /// The label each AV replaces at the end of the last control step.
    av_label: Vec<Option<i64>>,
    trips: TripState,
    /// h in time units.
    h: f64,
    /// L / V_max, the free-flow travel time.
    free_time: f64,
    /// False until the first control step of an episode has ended (for the one-PDE-step
    /// control interval, whose earliest sample is the previous step's).
    prev_valid: bool,
}

impl Vehicles {
    /// The buffers of one environment of `cfg`.
    pub(crate) fn new(cfg: &Config) -> Vehicles {
        let spec = cfg.vehicles;
        let na = cfg.avs.len();
        let road = spec.road_capacity;
        Vehicles {
            spec,
            lat: Lattice {
                ring: cfg.ring,
                anchor: 0.0,
                spacing: 0.0,
                count: spec.count,
                length: cfg.length,
            },
            mass0: 0.0,
            curve: Curve::new(cfg.cells, na),
            slots: [
                Slot::new(road, na),
                Slot::new(road, na),
                Slot::new(road, na),
            ],
            speed: Vec::with_capacity(road),
            accel: Vec::with_capacity(road),
            queued: 0,
            av_label: vec![None; na],
            trips: TripState {
                arrivals: VecDeque::with_capacity(spec.trip_capacity),
                ..TripState::default()
            },
            h: spec.speed_steps as f64 * cfg.dt,
            free_time: cfg.length / cfg.fd.v_max,
            prev_valid: false,
        }
    }

    /// Heap bytes held.
    pub(crate) fn heap_bytes(&self) -> usize {
        let f = 8;
        self.curve.heap_bytes()
            + self
                .slots
                .iter()
                .map(|s| (s.pos.capacity() + s.av_y.capacity()) * f)
                .sum::<usize>()
            + (self.speed.capacity() + self.accel.capacity()) * f
            + self.av_label.capacity() * std::mem::size_of::<Option<i64>>()
            + self.trips.arrivals.capacity() * f
    }

    /// Starts an episode on the state `st` at t = 0.
    pub(crate) fn reset(&mut self, cfg: &Config, st: &State<'_>) {
        self.curve.build(cfg, st);
        let mass = self.curve.n0() - self.curve.nl();
        self.mass0 = mass;
        let spacing = if cfg.ring {
            if mass > 0.0 {
                mass / self.spec.count as f64
            } else {
                0.0
            }
        } else {
            self.spec.open_spacing
        };
        // k_0: the first AV's label (on the road), else N(0).
        let first_av = self.curve.order.iter().copied().min();
        let anchor = match first_av {
            Some(i) if self.curve.av_n[i].is_finite() => {
                let n = self.curve.av_n[i];
                if cfg.ring {
                    n - (st.av_y[i] / cfg.length).floor() * mass
                } else {
                    n
                }
            }
            _ => self.curve.n0(),
        };
        self.lat.anchor = anchor;
        self.lat.spacing = spacing;
        self.prev_valid = false;
        let tr = &mut self.trips;
        tr.arrivals.clear();
        tr.sum = 0.0;
        tr.min = f64::INFINITY;
        tr.max = 0.0;
        tr.count = 0;
        if !cfg.ring && spacing > 0.0 {
            tr.a_prev = st.mass_in + st.queue;
            tr.e_prev = st.mass_out - mass;
            tr.t_prev = st.t;
            tr.next_arrival = self.lat.floor_index(tr.a_prev) + 1;
            tr.next_exit = self.lat.floor_index(tr.e_prev) + 1;
            tr.first_timed = tr.next_arrival;
        }
        // The labels at reset (no speeds yet); for a one-step control interval also the
        // earliest sample of the first step.
        self.sample_built(st, 2);
        if self.two_h_exceeds(cfg) {
            self.sample_built(st, 1);
        }
        self.speed.clear();
        self.accel.clear();
        let n_road = self.slots[2].pos.len();
        self.speed.resize(n_road, 0.0);
        self.accel.resize(n_road, 0.0);
        self.queued = self.queued_at(st, 2);
        let (first, on_road) = (self.slots[2].first, n_road);
        self.lat
            .av_labels(&self.curve, st.av_y, first, on_road, &mut self.av_label);
        self.place_avs(cfg, st);
    }

    /// Puts the labels the AVs replace at the AVs (on a ring in the label's own lap).
    fn place_avs(&mut self, cfg: &Config, st: &State<'_>) {
        let l = cfg.length;
        let first = self.slots[2].first;
        for (i, lab) in self.av_label.iter().enumerate() {
            if let Some(j) = *lab {
                let y = st.av_y[i];
                let p = &mut self.slots[2].pos[(j - first) as usize];
                *p = if cfg.ring {
                    y + l * ((*p - y) / l).round()
                } else {
                    y
                };
            }
        }
    }

    /// True when 2 h exceeds the control interval (a one-PDE-step control interval).
    #[inline]
    fn two_h_exceeds(&self, cfg: &Config) -> bool {
        2 * self.spec.speed_steps > cfg.substeps
    }

    /// Samples slot `s` from `st`, with the curve already built from it.
    fn sample_built(&mut self, st: &State<'_>, s: usize) {
        let slot = &mut self.slots[s];
        slot.first = self.lat.positions(&self.curve, &mut slot.pos);
        slot.av_y.copy_from_slice(st.av_y);
        slot.arrived = st.mass_in + st.queue;
        slot.rho0 = st.rho[0];
    }

    fn sample(&mut self, cfg: &Config, st: &State<'_>, s: usize) {
        self.curve.build(cfg, st);
        self.sample_built(st, s);
    }

    /// Queued labels at `st` given slot `s` sampled from it (open roads).
    fn queued_at(&self, st: &State<'_>, s: usize) -> usize {
        if self.lat.ring || self.lat.spacing <= 0.0 {
            return 0;
        }
        let slot = &self.slots[s];
        let last_road = slot.first + slot.pos.len() as i64 - 1;
        let last = self.lat.floor_index(st.mass_in + st.queue);
        (last - last_road).max(0) as usize
    }

    /// The substep index (PDE steps into the control step) of sample `s`: S - (2 - s) h.
    #[inline]
    fn sample_index(&self, cfg: &Config, s: usize) -> i64 {
        cfg.substeps as i64 - (2 - s as i64) * self.spec.speed_steps as i64
    }

    /// Called at the start of a control step, before its first PDE step.
    pub(crate) fn begin_step(&mut self, cfg: &Config, st: &State<'_>) {
        if self.two_h_exceeds(cfg) {
            // h = one step = the control interval: the earliest sample is the previous step's
            // middle one (the state at its start).
            self.slots.swap(0, 1);
            self.sample(cfg, st, 1);
            return;
        }
        if self.sample_index(cfg, 0) == 0 {
            self.sample(cfg, st, 0);
        }
    }

    /// Called after PDE step `i` (1-based) of a control step: the travel times, and the samples
    /// due at this step.
    pub(crate) fn after_substep_in(&mut self, cfg: &Config, st: &State<'_>, i: usize) {
        if !cfg.ring {
            self.count_trips(st);
        }
        let first = self.sample_index(cfg, 0);
        if (i as i64) < first {
            return;
        }
        for s in 0..3 {
            if (s > 0 || !self.two_h_exceeds(cfg)) && self.sample_index(cfg, s) == i as i64 {
                self.sample(cfg, st, s);
            }
        }
    }

    /// Advances the travel-time counters over the PDE step that ended at `st`.
    fn count_trips(&mut self, st: &State<'_>) {
        let lat = self.lat;
        if lat.spacing <= 0.0 {
            return;
        }
        let tr = &mut self.trips;
        let a = st.mass_in + st.queue;
        let e = st.mass_out - self.mass0;
        let dt = st.t - tr.t_prev;
        loop {
            let k = lat.label(tr.next_arrival);
            if k > a {
                break;
            }
            let ta = tr.t_prev + dt * ((k - tr.a_prev) / (a - tr.a_prev));
            // Bounded by the validated capacity (a jam-full road and the largest queue); a
            // VecDeque would grow rather than drop a label.
            tr.arrivals.push_back(ta);
            tr.next_arrival += 1;
        }
        loop {
            let j = tr.next_exit;
            let k = lat.label(j);
            // Only labels that arrived can leave (round-off could put E a hair above A).
            if k > e || (j >= tr.first_timed && j >= tr.next_arrival) {
                break;
            }
            if j >= tr.first_timed {
                let te = tr.t_prev + dt * ((k - tr.e_prev) / (e - tr.e_prev));
                if let Some(ta) = tr.arrivals.pop_front() {
                    let trip = te - ta;
                    tr.sum += trip;
                    tr.min = tr.min.min(trip);
                    tr.max = tr.max.max(trip);
                    tr.count += 1;
                }
            }
            tr.next_exit += 1;
        }
        tr.a_prev = a;
        tr.e_prev = e;
        tr.t_prev = st.t;
    }

    /// Ends a control step at `st` (all samples taken): each live label's speed and
    /// acceleration, and the step's per-vehicle speed spread and fuel.
    pub(crate) fn end_step(&mut self, cfg: &Config, st: &State<'_>) -> VehicleStep {
        let h = self.h;
        let inv_h = 1.0 / h;
        let [s0, s1, s2] = &self.slots;
        let first = s2.first;
        let n_road = s2.pos.len();
        self.lat
            .av_labels(&self.curve, st.av_y, first, n_road, &mut self.av_label);
        self.queued = self.queued_at(st, 2);
        self.speed.clear();
        self.accel.clear();
        let ring = cfg.ring;
        let has_prev = !self.two_h_exceeds(cfg) || self.prev_valid;
        for q in 0..n_road {
            let j = first + q as i64;
            let (x0, x1, x2) = match self.av_label.iter().position(|&a| a == Some(j)) {
                Some(i) => (s0.av_y[i], s1.av_y[i], s2.av_y[i]),
                None if ring => (s0.pos[q], s1.pos[q], s2.pos[q]),
                None => (s0.at(j, &self.lat), s1.at(j, &self.lat), s2.pos[q]),
            };
            let v = (x2 - x1) * inv_h;
            let a = if has_prev {
                (v - (x1 - x0) * inv_h) * inv_h
            } else {
                0.0
            };
            self.speed.push(v);
            self.accel.push(a);
        }
        self.prev_valid = true;
        self.place_avs(cfg, st);
        self.measure(cfg)
    }

    /// The spread and fuel of the speeds and accelerations of the last step.
    fn measure(&self, cfg: &Config) -> VehicleStep {
        let n = self.speed.len() + self.queued;
        if n == 0 {
            return VehicleStep::default();
        }
        let inv_v = 1.0 / cfg.fd.v_max;
        // Shifted data (the first speed), so that equal speeds give exactly 0.
        let shift = self.speed.first().map_or(0.0, |v| v * inv_v);
        let (mut sum, mut sum2) = (0.0, 0.0);
        for &v in &self.speed {
            let d = v * inv_v - shift;
            sum += d;
            sum2 += d * d;
        }
        let dq = -shift;
        sum += self.queued as f64 * dq;
        sum2 += self.queued as f64 * dq * dq;
        let nf = n as f64;
        let var = ((sum2 - sum * sum / nf) / nf).max(0.0);
        // Fuel: SI speed and acceleration from `[physical]`.
        let ph = &cfg.physical;
        let fm = &FuelModel::LIGHT_VEHICLE;
        let m_per_len = ph.length / cfg.length;
        let secs = m_per_len / (ph.v_max / cfg.fd.v_max);
        let v_si = m_per_len / secs;
        let a_si = m_per_len / (secs * secs);
        let mut f = self.queued as f64 * fm.alpha;
        for (&v, &a) in self.speed.iter().zip(&self.accel) {
            f += fm.rate((v * v_si).max(0.0), a * a_si);
        }
        let f_ref = fm.rate(ph.v_max, 0.0);
        VehicleStep {
            speed_std: var.sqrt(),
            fuel: f * self.lat.spacing / (cfg.fd.rho_max * cfg.length) / f_ref,
        }
    }

    /// Labels for a raw [`Simulation`] stepped by hand, started on its current state as an
    /// episode's reset would. Drive them like [`crate::Env`] does: per control step,
    /// [`Vehicles::begin_control_step`], then after each of the scenario's
    /// [`crate::Scenario::substeps`] calls of [`Simulation::substep`]
    /// [`Vehicles::after_substep`] with its 1-based index, then [`Vehicles::end_control_step`].
    pub fn on_simulation(sim: &Simulation) -> Vehicles {
        let cfg = sim.scenario().config();
        let mut v = Vehicles::new(cfg);
        v.reset(cfg, &sim.label_state());
        v
    }

    /// Before the first PDE step of a control step of `sim`.
    pub fn begin_control_step(&mut self, sim: &Simulation) {
        self.begin_step(sim.scenario().config(), &sim.label_state());
    }

    /// After PDE step `substep` (1-based) of a control step of `sim`.
    pub fn after_substep(&mut self, sim: &Simulation, substep: usize) {
        self.after_substep_in(sim.scenario().config(), &sim.label_state(), substep);
    }

    /// After the last PDE step of a control step of `sim`: every label's speed and
    /// acceleration; returns the standard deviation of speed across vehicles, / V_max (the
    /// step's `speed_std`).
    pub fn end_control_step(&mut self, sim: &Simulation) -> f64 {
        self.end_step(sim.scenario().config(), &sim.label_state())
            .speed_std
    }

    /// The lattice of the current episode.
    pub(crate) fn lattice(&self) -> Lattice {
        self.lat
    }

    /// Delta: the mass each label stands for (density x length units).
    pub fn spacing(&self) -> f64 {
        self.lat.spacing
    }

    /// k_0: label 0 (the first AV's at reset, else N(0) at reset).
    pub fn anchor(&self) -> f64 {
        self.lat.anchor
    }

    /// k_j = k_0 + j Delta.
    pub fn label(&self, j: i64) -> f64 {
        self.lat.label(j)
    }

    /// The lattice index of `positions()[0]` (0 on a ring).
    pub fn first(&self) -> i64 {
        self.slots[2].first
    }

    /// Positions of the labels on the road at the end of the last control step (at reset
    /// after a reset): on a ring all M labels, label j at index j, unwrapped (each grows with
    /// time; wrap with `rem_euclid(L)`); on an open road the labels `first()..`, downstream
    /// first. The label an AV replaces is at the AV.
    pub fn positions(&self) -> &[f64] {
        &self.slots[2].pos
    }

    /// Their speeds over [t - h, t], scenario units (0 after a reset).
    pub fn speeds(&self) -> &[f64] {
        &self.speed
    }

    /// Their accelerations (the change of the speed over [t - 2h, t - h] to that over
    /// [t - h, t], over h), scenario units.
    pub fn accelerations(&self) -> &[f64] {
        &self.accel
    }

    /// Labels waiting in the entrance queue (speed 0) at the end of the last control step;
    /// their indices follow the labels on the road.
    pub fn queued(&self) -> usize {
        self.queued
    }

    /// The lattice label each AV replaces (None: off the road, or no label near it).
    pub fn av_labels(&self) -> &[Option<i64>] {
        &self.av_label
    }

    /// h, the interval the speeds are measured over (scenario time units).
    pub fn speed_interval(&self) -> f64 {
        self.h
    }

    /// The travel times of the episode so far.
    pub fn trips(&self) -> Trips {
        let tr = &self.trips;
        if tr.count == 0 {
            return Trips::default();
        }
        let mean = tr.sum / tr.count as f64;
        Trips {
            count: tr.count,
            mean_travel_time: mean,
            min_travel_time: tr.min,
            max_travel_time: tr.max,
            mean_delay: mean - self.free_time,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Scenario;

    fn four_cells(ring: bool) -> Scenario {
        let boundary = if ring { "ring" } else { "open" };
        let text = format!(
            r#"
name = "four"
[road]
cells = 4
boundary = "{boundary}"
[initial]
segments = [ {{ from = 0.0, to = 1.0, rho = 0.5 }} ]
[time]
horizon = 1.0
cfl = 0.9
[control]
interval = 0.25
"#
        );
        Scenario::from_toml_str(&text, "four").unwrap()
    }

    fn state<'a>(rho: &'a [f64], av_y: &'a [f64], ahead: &'a [f64], mass_in: f64) -> State<'a> {
        State {
            rho,
            av_y,
            av_ahead: ahead,
            mass_in,
            mass_out: 0.0,
            queue: 0.0,
            t: 0.0,
        }
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    /// The AV's cell is read split at the AV: rho_B behind it, its ahead mass spread up to the
    /// next AV or the cell's right face (dx = 1/4 below).
    #[test]
    fn the_count_curve_splits_the_av_cell_at_the_av() {
        let sc = four_cells(false);
        let cfg = sc.config();
        let rho = [0.4, 0.8, 0.2, 0.0];
        let mut c = Curve::new(4, 2);
        // One AV at 0.3 with 0.15 ahead of it: N(0) = 1, N(1/4) = 0.9, N(1/2) = 0.7, so
        // N(0.3) = 0.7 + 0.15 = 0.85 (behind it rho_B = 0.05 / 0.05 = 1).
        c.build(cfg, &state(&rho, &[0.3], &[0.15], 1.0));
        let want = [
            (0.0, 1.0),
            (0.25, 0.9),
            (0.3, 0.85),
            (0.5, 0.7),
            (0.75, 0.65),
            (1.0, 0.65),
        ];
        assert_eq!(c.knots.len(), want.len());
        for (k, (x, n)) in c.knots.iter().zip(want) {
            assert!(close(k.x, x) && close(k.n, n), "{:?}", c.knots);
        }
        assert!(close(c.av_n[0], 0.85));
        // Positions: inside the part behind the AV, ahead of it, and the vacuum's upstream end.
        let mut b = 0;
        assert!(close(c.locate(&mut b, 0.875), 0.275));
        assert!(close(c.locate(&mut b, 0.8), 0.3 + 0.2 / 3.0));
        assert!(close(c.locate(&mut b, 0.65), 0.75));
        assert!(close(c.locate(&mut b, 0.6), 1.0));
        // Two AVs in the cell: N(0.4) = N(1/2) + 0.1, N(0.3) = N(0.4) + 0.05.
        c.build(cfg, &state(&rho, &[0.3, 0.4], &[0.05, 0.1], 1.0));
        assert!(
            close(c.av_n[0], 0.85) && close(c.av_n[1], 0.8),
            "{:?}",
            c.av_n
        );
        // An ahead mass above the cell's mass is read clamped: N stays monotone.
        c.build(cfg, &state(&rho, &[0.3], &[0.5], 1.0));
        assert!(close(c.av_n[0], 0.9));
        assert!(
            c.knots
                .windows(2)
                .all(|w| w[1].n <= w[0].n && w[1].x >= w[0].x)
        );
        // An AV beyond the exit of an open road is no knot.
        c.build(cfg, &state(&rho, &[1.2], &[0.0], 1.0));
        assert_eq!(c.knots.len(), 5);
        assert!(c.av_n[0].is_nan());
    }

    /// On a ring the labels are placed in the unwrapped coordinate: x_k = (N(0) - k) / rho on
    /// a uniform road, whatever lap k falls in.
    #[test]
    fn ring_labels_are_placed_in_their_own_lap() {
        let sc = four_cells(true);
        let cfg = sc.config();
        let rho = [0.5; 4];
        let mut c = Curve::new(4, 0);
        c.build(cfg, &state(&rho, &[], &[], 1.3));
        let lat = Lattice {
            ring: true,
            anchor: 0.0,
            spacing: 0.125,
            count: 4,
            length: 1.0,
        };
        let mut out = Vec::new();
        assert_eq!(lat.positions(&c, &mut out), 0);
        let want = [2.6, 2.35, 2.1, 1.85];
        for (x, w) in out.iter().zip(want) {
            assert!(close(*x, w), "{out:?}");
        }
        // An open road: the labels with N(L) < k <= N(0), downstream first.
        let sc = four_cells(false);
        c.build(sc.config(), &state(&rho, &[], &[], 1.3));
        let lat = Lattice { ring: false, ..lat };
        let first = lat.positions(&c, &mut out);
        // k in (0.8, 1.3]: j = 7..=10 (k = 0.875 .. 1.25).
        assert_eq!((first, out.len()), (7, 4));
        for (q, x) in out.iter().enumerate() {
            let k = lat.label(first + q as i64);
            assert!(close(*x, (1.3 - k) / 0.5), "{out:?}");
        }
    }

    /// Each AV replaces the lattice label nearest its own; two AVs that share the nearest one
    /// take the next nearest free one.
    #[test]
    fn avs_replace_the_nearest_free_labels() {
        let sc = four_cells(false);
        let cfg = sc.config();
        let rho = [0.5; 4];
        let mut c = Curve::new(4, 2);
        // N(0) = 1.3, N(1/4) = 1.175, N(1/2) = 1.05; AVs at 0.3 and 0.32 with 0.02 and 0.03
        // ahead of them: their labels are 1.05 + 0.05 = 1.10 and 1.05 + 0.03 = 1.08.
        c.build(cfg, &state(&rho, &[0.3, 0.32], &[0.02, 0.03], 1.3));
        assert!(
            close(c.av_n[0], 1.1) && close(c.av_n[1], 1.08),
            "{:?}",
            c.av_n
        );
        let lat = Lattice {
            ring: false,
            anchor: 0.0,
            spacing: 0.25,
            count: 0,
            length: 1.0,
        };
        let mut out = Vec::new();
        let first = lat.positions(&c, &mut out);
        // On the road (N(L) = 0.8 < k <= 1.3): k = 1.0 and 1.25, j = 4 and 5.
        assert_eq!((first, out.len()), (4, 2));
        let mut av = [None; 2];
        lat.av_labels(&c, &[0.3, 0.32], first, out.len(), &mut av);
        // 1.10 -> label 4 (1.0); 1.08 -> its nearest, label 4, is taken: label 5.
        assert_eq!(av, [Some(4), Some(5)]);
        // Off the road's labels: none.
        lat.av_labels(&c, &[0.3, 0.32], first, 1, &mut av);
        assert_eq!(av, [Some(4), None]);
    }

    /// The spread and the fuel of given speeds and accelerations, by hand.
    #[test]
    fn spread_and_fuel_by_hand() {
        let sc = four_cells(false);
        let cfg = sc.config();
        let mut v = Vehicles::new(cfg);
        v.lat.spacing = 0.1;
        v.speed = vec![0.5, 1.0];
        v.accel = vec![0.0, 0.9];
        v.queued = 2;
        let m = v.measure(cfg);
        // Speeds 0.5, 1, 0, 0: mean 0.375, variance (0.125^2 + 0.625^2 + 2 0.375^2) / 4.
        let var: f64 = (0.125f64.powi(2) + 0.625f64.powi(2) + 2.0 * 0.375f64.powi(2)) / 4.0;
        assert!(close(m.speed_std, var.sqrt()), "{m:?}");
        // Fuel: V_max = 30 m/s, 1 km per length unit (33.3 s per time unit), so a = 0.9 is
        // 0.9 * 1000 / 33.3^2 = 0.81 m/s^2; each label stands for 0.1 of rho_max L = 1.
        let fm = FuelModel::LIGHT_VEHICLE;
        let secs = 1000.0 / 30.0;
        let f = fm.rate(15.0, 0.0) + fm.rate(30.0, 0.9 * 1000.0 / (secs * secs)) + 2.0 * fm.alpha;
        assert!(close(m.fuel, 0.1 * f / fm.rate(30.0, 0.0)), "{m:?}");
        // Nobody on the road: nothing to measure.
        v.speed.clear();
        v.accel.clear();
        v.queued = 0;
        assert_eq!(v.measure(cfg), VehicleStep::default());
    }
}
