//! `[vehicles]`: the vehicle labels of the per-vehicle metrics ([`crate::vehicles`]).

use crate::lwr::flux::Greenshields;
use crate::metrics::units::Physical;
use crate::scenario::config::Segment;
use crate::scenario::error::ConfigError;
use crate::scenario::profile::Profile;
use crate::scenario::schema::RawVehicles;
use crate::vehicles::spec::{
    DEFAULT_SPEED_INTERVAL_S, MAX_LABELS, MAX_LIVE_LABELS, MIN_LABELS, VehicleSpec,
};

use super::check::Check;

/// What `[vehicles]` is validated against.
pub(super) struct VehicleInputs<'a> {
    pub fd: &'a Greenshields,
    pub length: f64,
    pub ring: bool,
    pub segments: &'a [Segment],
    pub physical: &'a Physical,
    pub dt: f64,
    pub substeps: usize,
    pub control_dt: f64,
    /// Warm-up and horizon: how long an entrance queue can grow.
    pub t_total: f64,
    pub inflow: Option<&'a Profile>,
}

/// Validates `[vehicles]` (absent: every default). See [`crate::vehicles`] and docs/scenarios.md.
pub(super) fn validate_vehicles(
    c: &Check<'_>,
    raw: Option<&RawVehicles>,
    v: &VehicleInputs<'_>,
) -> Result<VehicleSpec, ConfigError> {
    let raw = raw.cloned().unwrap_or_default();
    // Vehicles per mass unit (density unit x length unit) of `[physical]`.
    let ph = v.physical;
    let per_mass = ph.rho_max * ph.length / (v.fd.rho_max * v.length);
    // The road mass of the initial data with every range at its middle (no shift, no noise).
    let nominal: f64 = v
        .segments
        .iter()
        .map(|s| 0.5 * (s.rho.lo + s.rho.hi) * (s.to - s.from))
        .sum();
    let count = match raw.count {
        None => ((nominal * per_mass).round() as usize).clamp(MIN_LABELS, MAX_LABELS),
        Some(k) if (MIN_LABELS as i64..=MAX_LABELS as i64).contains(&k) => k as usize,
        Some(k) => {
            return Err(c.err(
                "vehicles.count",
                k,
                format!(
                    "an integer in [{MIN_LABELS}, {MAX_LABELS}] (the number of vehicle labels; by \
                     default the vehicles on the road at reset, {} here)",
                    ((nominal * per_mass).round() as usize).clamp(MIN_LABELS, MAX_LABELS)
                ),
            ));
        }
    };
    // h in whole PDE steps: explicit (rounded to the nearest whole step), or the step count
    // nearest to DEFAULT_SPEED_INTERVAL_S of `[physical]` time; at least one step, at most half
    // the control interval.
    let half = v.substeps / 2;
    let speed_steps = match raw.speed_interval {
        Some(h) => {
            if !h.is_finite() || h < v.dt * (1.0 - 1e-9) {
                return Err(c.err(
                    "vehicles.speed_interval",
                    h,
                    format!(
                        "at least one PDE time step, dt = {} (a whole number of steps; 2 h at \
                         most the control interval {})",
                        v.dt, v.control_dt
                    ),
                ));
            }
            if 2.0 * h > v.control_dt * (1.0 + 1e-9) || half == 0 {
                return Err(c.err(
                    "vehicles.speed_interval",
                    h,
                    format!(
                        "at most half the control interval, {} (speeds at t - 2h, t - h and t \
                         of a control step; dt = {}{})",
                        0.5 * v.control_dt,
                        v.dt,
                        if half == 0 {
                            ", and the control interval holds a single PDE step: set \
                             control.interval to at least 2 dt"
                        } else {
                            ""
                        }
                    ),
                ));
            }
            ((h / v.dt).round() as usize).clamp(1, half)
        }
        None => {
            let secs = (ph.length / v.length) / (ph.v_max / v.fd.v_max);
            let steps = (DEFAULT_SPEED_INTERVAL_S / (v.dt * secs)).round();
            (steps.max(1.0) as usize).min(half.max(1))
        }
    };
    // Open roads: a fixed spacing, from the nominal initial mass (one `[physical]` vehicle per
    // label on a road that starts empty), so that the live labels are bounded once.
    let open_spacing = if nominal > 0.0 {
        nominal / count as f64
    } else {
        1.0 / per_mass
    };
    let (road_capacity, trip_capacity) = if v.ring {
        (count, 0)
    } else {
        let road_max = v.fd.rho_max * v.length;
        let demand_max = match v.inflow {
            None => 0.0,
            Some(Profile::Points(p)) => p.iter().map(|q| q.1).fold(0.0, f64::max),
            Some(Profile::Random { hi, .. }) => *hi,
            Some(Profile::Initial) => v.fd.v_max * v.fd.rho_max,
        };
        let queue_max = demand_max * v.t_total;
        let road = (road_max / open_spacing).ceil() + 2.0;
        let live = ((road_max + queue_max) / open_spacing).ceil() + 2.0;
        if live.is_nan() || live > MAX_LIVE_LABELS as f64 {
            return Err(c.err(
                "vehicles.count",
                count,
                format!(
                    "fewer labels: on this open road up to {live:.0} labels can be live at once \
                     (a jam-full road and the largest entrance queue the demand can build, at \
                     {open_spacing} mass units per label), and at most {MAX_LIVE_LABELS} are \
                     tracked"
                ),
            ));
        }
        (road as usize, live as usize)
    };
    Ok(VehicleSpec {
        count,
        speed_steps,
        open_spacing,
        road_capacity,
        trip_capacity,
    })
}
