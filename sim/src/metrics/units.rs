//! Units: [`Physical`], what the scenario's units are in SI (`[physical]`), and [`Units`], the
//! factors from normalized step metrics to the episode summary's units.

use serde::{Deserialize, Serialize};

use super::fuel::FuelModel;
use crate::lwr::flux::Greenshields;

/// What the scenario's units are in SI (`[physical]`), for the fuel model.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Physical {
    /// The scenario's V_max in m/s.
    pub v_max: f64,
    /// The road's length in m.
    pub length: f64,
    /// The scenario's rho_max in vehicles per m (all lanes).
    pub rho_max: f64,
}

impl Physical {
    /// Default V_max: 30 m/s (108 km/h, a highway).
    pub const DEFAULT_V_MAX: f64 = 30.0;
    /// Default length: one length unit is 1 km.
    pub const DEFAULT_M_PER_LENGTH_UNIT: f64 = 1000.0;
    /// Default jam density: one lane, 7.5 m per stopped vehicle.
    pub const DEFAULT_RHO_MAX: f64 = 1.0 / 7.5;
}

/// Constant factors from normalized step metrics to the scenario's units and to SI, computed once
/// per scenario.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Units {
    /// rho_max L: scenario vehicles per normalized vehicle.
    pub vehicles: f64,
    /// control interval, scenario time units.
    pub control_dt: f64,
    /// V_max rho_max: scenario flux per normalized flux.
    pub flux: f64,
    /// Litres per (normalized fuel rate x scenario time unit).
    pub fuel_litres: f64,
    /// Vehicle-metres per (normalized mean flux x scenario time unit).
    pub vkt_m: f64,
}

impl Units {
    pub fn new(fd: &Greenshields, length: f64, control_dt: f64, ph: &Physical) -> Units {
        // Seconds per scenario time unit: (metres per length unit) / (m/s per speed unit).
        let secs = (ph.length / length) / (ph.v_max / fd.v_max);
        let n_phys = ph.rho_max * ph.length; // vehicles on a jam-full road
        let f_ref = FuelModel::LIGHT_VEHICLE.rate(ph.v_max, 0.0); // mL/s
        Units {
            vehicles: fd.rho_max * length,
            control_dt,
            flux: fd.v_max * fd.rho_max,
            fuel_litres: n_phys * f_ref * secs / 1000.0,
            // mean flux (normalized) x rho_max V_max (SI) x length (m) = vehicle-metres per second.
            vkt_m: ph.rho_max * ph.v_max * ph.length * secs,
        }
    }
}
