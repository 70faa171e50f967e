//! [`Scenario::reward_range`]: the bounds of one step's reward in a scenario, which the learner
//! checks every batch against.

use crate::metrics::fuel::FuelModel;
use crate::metrics::step::StepMetrics;
use crate::scenario::profile::Profile;
use crate::scenario::validated::Scenario;
use crate::vehicles::spec::MIN_LABELS;

/// A bound on the cells a vehicle label crosses in one PDE step, for the reward's bounds: with
/// the CFL condition a face passes less than the mass of its upstream cell, so a label moves
/// less than two cells per step on the plain grid; the AV cells, which can pass a region's whole
/// content in one step, are allowed twice that.
const LABEL_CELLS_PER_STEP: f64 = 4.0;

impl Scenario {
    /// Bounds `[lo, hi]` of one step's reward in this scenario: the weights of
    /// [`crate::StepMetrics::reward_range`] (min flux, ego speed, deviation, the deviation bounded
    /// by the TV's [0, cells], which also holds the std's [0, 1]), plus the delay and fuel terms
    /// when weighted. Conservative on purpose: the learner refuses batches outside it.
    pub fn reward_range(&self) -> (f64, f64) {
        let cfg = self.config();
        // A vehicle label moves less than `LABEL_CELLS_PER_STEP` cells per PDE step (see
        // below), so its speed is below that many dx / dt and the std across vehicles below
        // half of it (in units of V_max); the TV's [0, cells] usually holds it already.
        let v_label = LABEL_CELLS_PER_STEP * cfg.dx / cfg.dt;
        let dev_max = cfg
            .cells
            .max((0.5 * v_label / cfg.fd.v_max).ceil() as usize);
        let (mut lo, mut hi) = StepMetrics::reward_range(&cfg.weights, dev_max);
        let spec = cfg.reward;
        // The entrance queue / (rho_max L) can hold at most what arrived over the warm-up and
        // the episode.
        let t_total = cfg.horizon + cfg.warmup_steps as f64 * cfg.dt;
        let queue = if self.has_entrance_queue() {
            let d_max = match &cfg.inflow {
                Some(Profile::Points(p)) => p.iter().map(|q| q.1).fold(0.0, f64::max),
                Some(Profile::Random { hi, .. }) => *hi,
                _ => cfg.fd.v_max * cfg.fd.rho_max,
            };
            d_max * t_total / (cfg.fd.rho_max * cfg.length)
        } else {
            0.0
        };
        let mut add = |w: f64, max: f64| {
            let (x, y): (f64, f64) = (0.0, -w * max);
            lo += x.min(y);
            hi += x.max(y);
        };
        // Delay rate: (sum rho (1 - v / V_max) dx + queue) / (rho_max L) <= 1 + queue.
        if spec.delay != 0.0 {
            add(spec.delay, 1.0 + queue);
        }
        // Fuel rate, per vehicle label: each label at most at the label speed bound with the
        // largest acceleration it allows (that speed gained over h), the labels holding at
        // most a jam-full road, the queue and one spacing of round-up, against the jam-full
        // road cruising at V_max.
        if spec.fuel != 0.0 {
            let ph = &cfg.physical;
            let secs = (ph.length / cfg.length) / (ph.v_max / cfg.fd.v_max);
            let m_per_len = ph.length / cfg.length;
            let v_max_si = v_label * m_per_len / secs;
            let h_si = cfg.vehicles.speed_steps as f64 * cfg.dt * secs;
            let a_max = v_max_si / h_si;
            let fm = FuelModel::LIGHT_VEHICLE;
            let f_ref = fm.rate(ph.v_max, 0.0);
            let road = cfg.fd.rho_max * cfg.length;
            let spacing = if cfg.ring {
                road / MIN_LABELS as f64
            } else {
                cfg.vehicles.open_spacing
            };
            let labels = (road + queue * road + spacing) / road;
            add(spec.fuel, labels * fm.rate(v_max_si, a_max) / f_ref);
        }
        (lo, hi)
    }
}
