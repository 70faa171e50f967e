//! LWR's speed field: the Greenshields speed of every cell, with its capacity factor.

use crate::scenario::config::Config;

/// The LWR speed field v_j / V_max = max(0, 1 - rho_j / (c_j rho_max)) (Greenshields, with the
/// cell's capacity factor c_j; `cap` empty = no capacity zones).
pub(crate) fn lwr_speed_field(cfg: &Config, rho: &[f64], cap: &[f64], out: &mut [f64]) {
    let inv_rm = 1.0 / cfg.fd.rho_max;
    if cap.is_empty() {
        for (o, &r) in out.iter_mut().zip(rho) {
            *o = (1.0 - r * inv_rm).max(0.0);
        }
    } else {
        for ((o, &r), &c) in out.iter_mut().zip(rho).zip(cap) {
            *o = (1.0 - r * inv_rm / c).max(0.0);
        }
    }
}
