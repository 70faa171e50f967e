//! `[model]`: the traffic model and the ARZ parameters (docs/arz.md).

use crate::arz::noise::NoiseSpec;
use crate::arz::params::ArzSpec;
use crate::arz::scheme::Order;
use crate::scenario::config::{ArzModel, Model};
use crate::scenario::error::ConfigError;
use crate::scenario::schema::{ArzExit, ModelKind, RawModel};

use super::check::Check;

/// Validates `[model]` (absent: LWR).
pub(super) fn validate_model(
    c: &Check<'_>,
    raw: Option<&RawModel>,
    v_max: f64,
    rho_max: f64,
    cfl: f64,
) -> Result<Model, ConfigError> {
    let Some(m) = raw else {
        return Ok(Model::Lwr);
    };
    if m.kind == ModelKind::Lwr {
        let extra = [
            ("beta", m.beta.is_some()),
            ("tau", m.tau.is_some()),
            ("b", m.b.is_some()),
            ("lambda", m.lambda.is_some()),
            ("order", m.order.is_some()),
            ("noise", m.noise.is_some()),
            ("exit", m.exit.is_some()),
        ];
        if let Some((k, _)) = extra.iter().find(|(_, set)| *set) {
            return Err(c.err(
                format!("model.{k}"),
                "(set)",
                "no ARZ parameter with kind = \"lwr\" (set kind = \"arz\")",
            ));
        }
        return Ok(Model::Lwr);
    }
    let d = ArzSpec::default();
    let spec = ArzSpec {
        beta: m.beta.unwrap_or(d.beta),
        tau: m.tau.unwrap_or(d.tau),
        b: m.b.unwrap_or(d.b),
        lambda: m.lambda.unwrap_or(d.lambda),
        rho_max,
        v_max,
        cfl,
    };
    let params = spec
        .validate()
        .map_err(|e| e.into_config_error(c.origin, "model"))?;
    let order = match m.order.unwrap_or(2) {
        1 => Order::First,
        2 => Order::Second,
        o => return Err(c.err("model.order", o, "1 (Godunov) or 2 (MUSCL + SSP-RK2)")),
    };
    let noise = match &m.noise {
        None => None,
        Some(n) => {
            let amplitude = c.within("model.noise.amplitude", n.amplitude, 0.0, 0.5)?;
            let modes = match n.modes.unwrap_or(4) {
                k if (1..=64).contains(&k) => k as usize,
                k => return Err(c.err("model.noise.modes", k, "an integer in [1, 64]")),
            };
            let corr_time = c.positive(
                "model.noise.correlation_time",
                n.correlation_time.unwrap_or(5.0),
            )?;
            (amplitude > 0.0).then_some(NoiseSpec {
                amplitude,
                modes,
                corr_time,
            })
        }
    };
    Ok(Model::Arz(ArzModel {
        params,
        order,
        noise,
        free_exit: m.exit == Some(ArzExit::Free),
    }))
}
