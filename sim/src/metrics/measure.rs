//! [`measure`]: the metrics of one step from a density field and a speed field.

use super::fuel::FuelModel;
use super::step::StepMetrics;
use crate::scenario::config::Config;
use crate::vehicles::labels::VehicleStep;

/// The fields one step's metrics are computed from: the model's density and speed fields on the
/// cells (any traffic model), and the speed field one control interval earlier.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Field<'a> {
    /// Cell densities, physical units.
    pub rho: &'a [f64],
    /// 1 / rho_max.
    pub inv_rho_max: f64,
    /// Cell speeds / V_max, this step.
    pub v: &'a [f64],
    /// Cell speeds / V_max at the end of the previous control step (at reset for the first).
    pub v_prev: &'a [f64],
}

/// What a step's metrics need besides the fields: all normalized.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct StepInputs {
    /// Mean AV speed / V_max over the step (None: no AV).
    pub ego: Option<f64>,
    /// Mean exit flux / (V_max rho_max) over the step.
    pub throughput: f64,
    /// Vehicles on the road and in the queue / (rho_max L), averaged over the step.
    pub vehicle_count: f64,
    /// Entrance queue / (rho_max L) at the end of the step.
    pub queue: f64,
    /// The per-vehicle speed spread and fuel of the step ([`crate::vehicles`]).
    pub vehicles: VehicleStep,
}

/// Computes the metrics of one step from the fields `f` (see [`Field`]).
///
/// - Flux f_j = (rho_j / rho_max) v_j; avg_speed = sum rho v / (sum rho + queue);
///   cell_speed_std weighted by rho, the queue's vehicles at v = 0; spatial_speed_std over
///   cells; speed_tv = sum |v_{j+1} - v_j| (+ the wrap on a ring). `speed_std` and `fuel` are
///   the per-vehicle ones of `inp.vehicles`.
/// - Delay rate = sum_j rho_j (1 - v_j) dx / (rho_max L) + queue.
/// - Fuel: a_j = (v_j - v_prev_j) / dt_c + (v_j^2 - v_{j-1}^2) / (2 dx), the material derivative
///   v_t + (v^2 / 2)_x by a backward difference over the control interval dt_c and an upwind
///   (v >= 0) difference of v^2 / 2 in space (v_{-1} = v_0 on an open road, periodic on a ring),
///   converted to SI by the `[physical]` scales; cell_fuel rate = sum_j rho_j f(v_j, a_j) dx /
///   (rho_max L f(V_max, 0)). The conservative form v v_x = (v^2 / 2)_x makes the power M a v of
///   the vehicles crossing a steady speed jump from v_L to v_R equal to their kinetic-energy gain
///   rho v M (v_R^2 - v_L^2) / 2 per unit time, whatever the grid.
pub(crate) fn measure(cfg: &Config, f: &Field<'_>, inp: &StepInputs) -> StepMetrics {
    let n = f.rho.len();
    let ph = &cfg.physical;
    let fm = &FuelModel::LIGHT_VEHICLE;
    // SI scales: speed (m/s per normalized speed) and acceleration (m/s^2 per normalized unit
    // V_max^2 / L).
    let v_si = ph.v_max;
    let a_si = ph.v_max * ph.v_max / ph.length;
    // Normalized control interval and cell width (time unit L / V_max, length unit L).
    let dt_n = cfg.control_dt * cfg.fd.v_max / cfg.length;
    let inv_dt_n = 1.0 / dt_n;
    let inv_dx_n = n as f64;
    let fuel_ref = 1.0 / fm.rate(v_si, 0.0);
    let mut min_f = f64::INFINITY;
    let (mut sum_f, mut sum_r, mut sum_v, mut sum_v2, mut sum_rv2) = (0.0, 0.0, 0.0, 0.0, 0.0);
    let (mut tv, mut slow, mut fuel) = (0.0, 0.0, 0.0);
    let mut prev = if cfg.ring { f.v[n - 1] } else { f.v[0] };
    for j in 0..n {
        let rn = f.rho[j] * f.inv_rho_max;
        let v = f.v[j];
        let flux = rn * v;
        min_f = min_f.min(flux);
        sum_f += flux;
        sum_r += rn;
        sum_v += v;
        sum_v2 += v * v;
        sum_rv2 += flux * v;
        slow += rn * (1.0 - v).max(0.0);
        if j > 0 || cfg.ring {
            tv += (v - prev).abs();
        }
        let a = (v - f.v_prev[j]) * inv_dt_n + 0.5 * (v * v - prev * prev) * inv_dx_n;
        fuel += rn * fm.rate(v * v_si, a * a_si);
        prev = v;
    }
    let nf = n as f64;
    let mean_v = sum_v / nf;
    // Vehicles (normalized by rho_max L): on the road sum_r / n, and the entrance queue, whose
    // vehicles stand still (v = 0) and idle.
    let on_road = sum_r / nf;
    let all = on_road + inp.queue;
    let (avg_speed, vstd) = if all > 1e-12 {
        let a = (sum_f / nf) / all;
        (a, ((sum_rv2 / nf) / all - a * a).max(0.0).sqrt())
    } else {
        (1.0, 0.0)
    };
    StepMetrics {
        min_flux: min_f,
        mean_flux: sum_f / nf,
        ego_speed: inp.ego.unwrap_or(avg_speed),
        avg_speed,
        speed_tv: tv,
        speed_std: inp.vehicles.speed_std,
        throughput: inp.throughput,
        cell_speed_std: vstd,
        vehicles: inp.vehicle_count,
        queue: inp.queue,
        delay: slow / nf + inp.queue,
        fuel: inp.vehicles.fuel,
        spatial_speed_std: (sum_v2 / nf - mean_v * mean_v).max(0.0).sqrt(),
        cell_fuel: (fuel / nf + inp.queue * fm.alpha) * fuel_ref,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Scenario;
    use crate::lwr::speed::lwr_speed_field;
    use crate::metrics::episode::EpisodeAcc;

    /// A 4-cell open road, normalized units, control interval 0.25, 1 km and 30 m/s by default.
    fn four_cells() -> Scenario {
        let text = r#"
name = "four"
[road]
cells = 4
[initial]
segments = [ { from = 0.0, to = 1.0, rho = 0.5 } ]
[time]
horizon = 1.0
cfl = 0.9
[control]
interval = 0.25
"#;
        Scenario::from_toml_str(text, "four").unwrap()
    }

    #[test]
    fn standard_deviations_by_hand() {
        let sc = four_cells();
        let cfg = sc.config();
        // An empty cell (v = 1), two half-full ones (v = 0.5) and a jammed one (v = 0).
        let rho = [0.0, 0.5, 0.5, 1.0];
        let mut v = [0.0; 4];
        lwr_speed_field(cfg, &rho, &[], &mut v);
        assert_eq!(v, [1.0, 0.5, 0.5, 0.0]);
        let f = Field {
            rho: &rho,
            inv_rho_max: 1.0,
            v: &v,
            v_prev: &v,
        };
        let m = measure(cfg, &f, &StepInputs::default());
        // Vehicles: 0.5 at 0.5, 0.5 at 0.5, 1 at 0 => mean 0.25, variance
        // (0.5 * 0.0625 * 2 + 1 * 0.0625) / 2 = 0.0625 => std 0.25. The empty cell counts not.
        assert!((m.avg_speed - 0.25).abs() < 1e-15, "{m:?}");
        assert!((m.cell_speed_std - 0.25).abs() < 1e-15, "{m:?}");
        // Cells: mean 0.5, variance (0.25 + 0 + 0 + 0.25) / 4 => std sqrt(0.125).
        assert!(
            (m.spatial_speed_std - 0.125f64.sqrt()).abs() < 1e-15,
            "{m:?}"
        );
        // TV: 0.5 + 0 + 0.5.
        assert!((m.speed_tv - 1.0).abs() < 1e-15, "{m:?}");
        // Delay rate: (0.5 * 0.5 + 0.5 * 0.5 + 1 * 1) / 4 = 0.375.
        assert!((m.delay - 0.375).abs() < 1e-15, "{m:?}");
        assert!(m.cell_fuel > 0.0, "{m:?}");
        // With a queue of as many vehicles as the road holds (0.5 of rho_max L): they count at
        // speed 0. Mean (0.5 * 0.5 / 4 + 0.5 * 0.5 / 4) / 1 = 0.125; E[v^2] = 0.0625.
        let q = measure(
            cfg,
            &f,
            &StepInputs {
                queue: 0.5,
                ..StepInputs::default()
            },
        );
        assert!((q.avg_speed - 0.125).abs() < 1e-15, "{q:?}");
        let want = (0.0625f64 - 0.125 * 0.125).sqrt();
        assert!((q.cell_speed_std - want).abs() < 1e-15, "{q:?}");
        assert!((q.delay - (0.375 + 0.5)).abs() < 1e-15, "{q:?}");
        // Each queued vehicle idles: + 0.5 alpha / f(V_max, 0).
        let fm = FuelModel::LIGHT_VEHICLE;
        assert!((q.cell_fuel - m.cell_fuel - 0.5 * fm.alpha / fm.rate(30.0, 0.0)).abs() < 1e-15);
        // An empty road has no spread at all.
        let z = [0.0; 4];
        let one = [1.0; 4];
        let e = measure(
            cfg,
            &Field {
                rho: &z,
                inv_rho_max: 1.0,
                v: &one,
                v_prev: &one,
            },
            &StepInputs::default(),
        );
        assert_eq!(
            (e.cell_speed_std, e.avg_speed, e.cell_fuel),
            (0.0, 1.0, 0.0)
        );
    }

    #[test]
    fn fuel_by_hand_with_accelerations() {
        let sc = four_cells();
        let cfg = sc.config();
        let fm = FuelModel::LIGHT_VEHICLE;
        // Defaults: V_max 30 m/s, L 1000 m, rho_max 1/7.5 per m; time unit L / V_max = 33.3 s;
        // acceleration unit V_max^2 / L = 0.9 m/s^2; control interval 0.25 (normalized).
        let rho = [0.2, 0.4, 0.4, 0.2];
        let v = [0.8, 0.6, 0.6, 0.8];
        let v_prev = [0.8, 0.7, 0.5, 0.8];
        let m = measure(
            cfg,
            &Field {
                rho: &rho,
                inv_rho_max: 1.0,
                v: &v,
                v_prev: &v_prev,
            },
            &StepInputs::default(),
        );
        // a_j = (v_j - v_prev_j) / 0.25 + (v_j^2 - v_{j-1}^2) / (2 / 4) (dx = 1/4, v_{-1} = v_0).
        let a = [
            0.0,
            (0.6 - 0.7) / 0.25 + (0.36 - 0.64) / 0.5,
            (0.6 - 0.5) / 0.25 + 0.0,
            0.0 + (0.64 - 0.36) / 0.5,
        ];
        let mut expected = 0.0;
        for j in 0..4 {
            let (vs, as_) = (v[j] * 30.0, a[j] * 0.9);
            // Biggs & Akcelik by hand: R_T = b1 + b2 v^2 + M a; f = alpha + beta1 R_T v +
            // beta2 M a^2 v (a > 0), or alpha when R_T <= 0.
            let rt = 0.333 + 0.00108 * vs * vs + 1.4 * as_;
            let f = if rt <= 0.0 {
                0.375
            } else {
                // The quadratic term's acceleration capped at 3 m/s^2.
                let ac = as_.min(3.0);
                0.375
                    + 0.09 * rt * vs
                    + if as_ > 0.0 {
                        0.03 * 1.4 * ac * ac * vs
                    } else {
                        0.0
                    }
            };
            assert!((fm.rate(vs, as_) - f).abs() < 1e-12);
            expected += rho[j] * f / 4.0;
        }
        let f_ref = 0.375 + 0.09 * (0.333 + 0.00108 * 900.0) * 30.0;
        assert!(
            (m.cell_fuel - expected / f_ref).abs() < 1e-12,
            "{} vs {}",
            m.cell_fuel,
            expected / f_ref
        );
        // Cell 1 decelerates hard (R_T < 0): only the idle rate.
        assert!(0.333 + 0.00108 * 18.0 * 18.0 + 1.4 * a[1] * 0.9 < 0.0);
        assert_eq!(fm.rate(18.0, a[1] * 0.9), 0.375);
    }

    #[test]
    fn fuel_of_a_uniform_field_is_the_model_at_that_speed() {
        let sc = four_cells();
        let cfg = sc.config();
        let rho = [0.3; 4];
        let v = [0.7; 4];
        let m = measure(
            cfg,
            &Field {
                rho: &rho,
                inv_rho_max: 1.0,
                v: &v,
                v_prev: &v,
            },
            &StepInputs::default(),
        );
        let fm = FuelModel::LIGHT_VEHICLE;
        let expected = 0.3 * fm.rate(21.0, 0.0) / fm.rate(30.0, 0.0);
        assert!(
            (m.cell_fuel - expected).abs() < 1e-14,
            "{} vs {expected}",
            m.cell_fuel
        );
        // And the episode totals: 40 vehicles (0.3 x 133.3) burning f(21, 0) mL/s each.
        let u = cfg.units;
        let mut acc = EpisodeAcc::default();
        acc.add(&m, 0.0);
        let s = acc.summary(&u, &crate::vehicles::Trips::default());
        let secs = 0.25 * 1000.0 / 30.0;
        let litres = 0.3 * (1000.0 / 7.5) * fm.rate(21.0, 0.0) * secs / 1000.0;
        assert!(
            (s.cell_fuel - litres).abs() < 1e-12 * litres,
            "{} vs {litres}",
            s.cell_fuel
        );
    }
}
