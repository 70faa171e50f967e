//! Travel times: the labels that both arrived and left during the episode, from the count
//! curves at the entrance and the exit (see the module docs of [`crate::vehicles`]).

use std::collections::VecDeque;

use super::curve::State;
use super::lattice::Lattice;

/// Travel times of one episode's labels (open roads).
#[derive(Clone, Debug, Default)]
pub(super) struct TripState {
    /// Arrival times of the timed labels that have not left, oldest first.
    pub(super) arrivals: VecDeque<f64>,
    pub(super) next_arrival: i64,
    pub(super) next_exit: i64,
    pub(super) first_timed: i64,
    pub(super) a_prev: f64,
    pub(super) e_prev: f64,
    pub(super) t_prev: f64,
    pub(super) sum: f64,
    pub(super) min: f64,
    pub(super) max: f64,
    pub(super) count: u64,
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

impl TripState {
    /// Advances the travel-time counters over the PDE step that ended at `st`, with the
    /// episode's lattice `lat` and road mass at reset `mass0`.
    pub(super) fn count(&mut self, lat: Lattice, mass0: f64, st: &State<'_>) {
        if lat.spacing <= 0.0 {
            return;
        }
        let tr = self;
        let a = st.mass_in + st.queue;
        let e = st.mass_out - mass0;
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

    /// The travel times counted so far; `free_time` is L / V_max, the free-flow travel time.
    pub(super) fn summary(&self, free_time: f64) -> Trips {
        let tr = self;
        if tr.count == 0 {
            return Trips::default();
        }
        let mean = tr.sum / tr.count as f64;
        Trips {
            count: tr.count,
            mean_travel_time: mean,
            min_travel_time: tr.min,
            max_travel_time: tr.max,
            mean_delay: mean - free_time,
        }
    }
}
