//! [`Vehicles`]: one environment's vehicle labels over an episode: their samples, speeds and
//! accelerations, the per-vehicle speed spread and fuel of each control step
//! ([`VehicleStep`]), and the travel times.

use std::collections::VecDeque;

use super::curve::{Curve, State};
use super::lattice::{Lattice, Slot};
use super::spec::VehicleSpec;
use super::trips::{TripState, Trips};
use crate::metrics::fuel::FuelModel;
use crate::scenario::config::Config;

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
    pub(super) spec: VehicleSpec,
    pub(super) lat: Lattice,
    /// Road mass at reset.
    pub(super) mass0: f64,
    pub(super) curve: Curve,
    pub(super) slots: [Slot; 3],
    /// Labels on the road at the end of the last control step: speed, acceleration (scenario
    /// units), for the labels `slots[2].first..`.
    pub(super) speed: Vec<f64>,
    pub(super) accel: Vec<f64>,
    /// Queued labels at the end of the last control step.
    pub(super) queued: usize,
    /// The label each AV replaces at the end of the last control step.
    pub(super) av_label: Vec<Option<i64>>,
    pub(super) trips: TripState,
    /// h in time units.
    pub(super) h: f64,
    /// L / V_max, the free-flow travel time.
    pub(super) free_time: f64,
    /// False until the first control step of an episode has ended (for the one-PDE-step
    /// control interval, whose earliest sample is the previous step's).
    pub(super) prev_valid: bool,
}

impl Vehicles {
    /// The buffers of one environment of `cfg`.
    pub(crate) fn new(cfg: &Config) -> Vehicles {
        let spec = cfg.vehicles;
        // AV slots: the fixed AVs and the arriving ones (`Config::av_capacity`).
        let na = cfg.av_capacity;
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
            av_label: Vec::with_capacity(na),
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
                .map(|s| (s.pos.capacity() + s.av_y.capacity() + s.av_id.capacity()) * f)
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
        // k_0: with AV arrivals the count at which admission 0 entered (so that each arriving
        // AV is its own label); else the first AV's label (on the road), else N(0).
        let first_av = self.curve.order.iter().copied().min();
        let anchor = match first_av {
            _ if cfg.arrivals.is_some() && !cfg.ring => st.label_base,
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
        self.av_labels_of(st, first, on_road);
        self.place_avs(cfg, st);
    }

    /// The label each AV present in `st` replaces (the curve built from `st`).
    fn av_labels_of(&mut self, st: &State<'_>, first: i64, on_road: usize) {
        // Within the capacity reserved for every AV slot: no allocation.
        self.av_label.clear();
        self.av_label.resize(st.av_y.len(), None);
        self.lat
            .av_labels(&self.curve, st.av_y, first, on_road, &mut self.av_label);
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
        // Within the capacity reserved for every AV slot: no allocation.
        slot.av_y.clear();
        slot.av_y.extend_from_slice(st.av_y);
        slot.av_id.clear();
        slot.av_id.extend_from_slice(st.av_id);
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
        self.trips.count(self.lat, self.mass0, st);
    }

    /// Ends a control step at `st` (all samples taken): each live label's speed and
    /// acceleration, and the step's per-vehicle speed spread and fuel.
    pub(crate) fn end_step(&mut self, cfg: &Config, st: &State<'_>) -> VehicleStep {
        let h = self.h;
        let inv_h = 1.0 / h;
        let [s0, s1, s2] = &self.slots;
        let first = s2.first;
        let n_road = s2.pos.len();
        self.av_label.clear();
        self.av_label.resize(st.av_y.len(), None);
        self.lat
            .av_labels(&self.curve, st.av_y, first, n_road, &mut self.av_label);
        self.queued = self.queued_at(st, 2);
        self.speed.clear();
        self.accel.clear();
        let ring = cfg.ring;
        let has_prev = !self.two_h_exceeds(cfg) || self.prev_valid;
        for q in 0..n_road {
            let j = first + q as i64;
            // A label an AV replaces moves with the AV, found by its id at the earlier samples
            // (an AV that entered since then was its label there: queued or upstream).
            let label_at = |sl: &Slot| if ring { sl.pos[q] } else { sl.at(j, &self.lat) };
            let (x0, x1, x2) = match self.av_label.iter().position(|&a| a == Some(j)) {
                Some(i) => {
                    let id = s2.av_id[i];
                    (
                        s0.av_at(id, i).unwrap_or_else(|| label_at(s0)),
                        s1.av_at(id, i).unwrap_or_else(|| label_at(s1)),
                        s2.av_y[i],
                    )
                }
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
    pub(super) fn measure(&self, cfg: &Config) -> VehicleStep {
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

    /// The lattice label each AV present replaces (None: off the road, or no label near it),
    /// in the order of the AVs at the end of the last control step (`Env::av_positions`).
    pub fn av_labels(&self) -> &[Option<i64>] {
        &self.av_label
    }

    /// h, the interval the speeds are measured over (scenario time units).
    pub fn speed_interval(&self) -> f64 {
        self.h
    }

    /// The travel times of the episode so far.
    pub fn trips(&self) -> Trips {
        self.trips.summary(self.free_time)
    }
}
