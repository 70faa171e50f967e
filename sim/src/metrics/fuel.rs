//! The fuel model: [`FuelModel`], Biggs & Akcelik's instantaneous fuel consumption f(v, a).

use serde::{Deserialize, Serialize};

/// An instantaneous fuel consumption model f(v, a) in mL/s: the power-based model of Biggs &
/// Akcelik, "An energy-related model of instantaneous fuel consumption", Traffic Engineering and
/// Control 27(6), 320-325, 1986, in the form and with the light-vehicle parameters of Akcelik &
/// Besley, "Operating cost, fuel consumption, and emission models in aaSIDRA and aaMOTION",
/// CAITR 2003 (zero grade):
///
///   R_T = b1 + b2 v^2 + M a                       (total tractive force, kN)
///   f   = alpha + beta1 R_T v + [beta2 M a^2 v]_{a>0}   for R_T > 0,   f = alpha otherwise.
///
/// It needs only a speed and an acceleration, so it applies to a macroscopic speed field and its
/// material derivative, weighted by density (every vehicle in a cell drives at the cell's speed).
///
/// One departure, ours: in the quadratic term, a is capped at `accel_cap`. A first-order model's
/// speed jumps at shocks and at an AV are discontinuities, whose numerical acceleration grows as
/// 1 / dx, so an uncapped a^2 term would grow without bound under grid refinement. The linear
/// term is left uncapped: across a jump its integral is the vehicles' kinetic-energy change
/// (see `measure`), independent of the grid.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct FuelModel {
    /// Idle fuel rate alpha, mL/s.
    pub alpha: f64,
    /// Efficiency parameter beta1, mL/kJ.
    pub beta1: f64,
    /// Efficiency parameter beta2 for the acceleration term, mL/(kJ m/s^2).
    pub beta2: f64,
    /// Rolling resistance b1, kN.
    pub b1: f64,
    /// Aerodynamic drag b2, kN/(m/s)^2.
    pub b2: f64,
    /// Vehicle mass M, tonnes (so that M a is in kN).
    pub mass: f64,
    /// Cap on a in the quadratic term, m/s^2 (ours, not the published model's).
    pub accel_cap: f64,
}

impl FuelModel {
    /// The light vehicle of Akcelik & Besley (2003): alpha = 0.375 mL/s (1350 mL/h idle),
    /// beta1 = 0.09 mL/kJ, beta2 = 0.03 mL/(kJ m/s^2), b1 = 0.333 kN, b2 = 0.00108 kN/(m/s)^2,
    /// M = 1.4 t; the quadratic term's acceleration capped at 3 m/s^2 (a brisk acceleration of
    /// a passenger car).
    pub const LIGHT_VEHICLE: FuelModel = FuelModel {
        alpha: 0.375,
        beta1: 0.09,
        beta2: 0.03,
        b1: 0.333,
        b2: 0.00108,
        mass: 1.4,
        accel_cap: 3.0,
    };

    /// Fuel rate in mL/s at speed `v` (m/s, >= 0) and acceleration `a` (m/s^2).
    #[inline]
    pub fn rate(&self, v: f64, a: f64) -> f64 {
        let rt = self.b1 + self.b2 * v * v + self.mass * a;
        if rt <= 0.0 {
            return self.alpha;
        }
        let accel = if a > 0.0 {
            let a = a.min(self.accel_cap);
            self.beta2 * self.mass * a * a * v
        } else {
            0.0
        };
        self.alpha + self.beta1 * rt * v + accel
    }
}
