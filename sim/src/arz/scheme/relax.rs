//! The exact relaxation of the source term y_t = rho (V_eq(rho) (1 + eta) - v) / tau, per cell
//! (module docs of [`super`]).

use crate::arz::params::ArzParams;

/// V + p(rho): the relaxation's target marker for density `r` (module docs; the forcing's
/// clamp as in [`relaxed`]).
#[inline(always)]
pub(super) fn target(kp: f64, wmax: f64, r: f64, veq: f64, eta: Option<f64>) -> f64 {
    let pr = kp * r;
    match eta {
        None => veq + pr,
        Some(eta) => (veq * (1.0 + eta)).clamp(0.0, (wmax - pr).max(0.0)) + pr,
    }
}

/// The exact relaxation with factor e = exp(-t / tau) over a time t (module docs).
#[inline(always)]
pub(super) fn relax(p: &ArzParams, e: f64, rho: &[f64], y: &mut [f64], forcing: Option<&[f64]>) {
    let n = rho.len();
    let (kp, wmax) = (p.kp, p.w_max());
    let y = &mut y[..n];
    each_cell!(n, forcing, |j, eta| {
        y[j] = relaxed(e, kp, wmax, rho[j], y[j], p.v_eq(rho[j]), eta);
    });
}

/// y of one cell after the exact relaxation with factor e towards the target speed V = V_eq
/// (`veq`), or V = V_eq (1 + eta) clamped to [0, p(rho_max) - p(rho)] with a forcing eta:
/// y <- e y + (1 - e) rho (V + p(rho)) (module docs).
#[inline(always)]
pub(super) fn relaxed(
    e: f64,
    kp: f64,
    wmax: f64,
    r: f64,
    y: f64,
    veq: f64,
    eta: Option<f64>,
) -> f64 {
    match eta {
        None => {
            let target = veq + kp * r;
            e * y + (1.0 - e) * r * target
        }
        Some(eta) => {
            let pr = kp * r;
            let v = (veq * (1.0 + eta)).clamp(0.0, (wmax - pr).max(0.0));
            e * y + (1.0 - e) * r * (v + pr)
        }
    }
}
