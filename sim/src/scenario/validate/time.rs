//! `[time]`, `[control]` and `[physical]`: the horizon and the time steps, the observation and
//! the reward, and the SI scales of the scenario's units.

use crate::metrics::observation::ObsFrame;
use crate::metrics::reward::{DEFAULT_REWARD_WEIGHTS, RewardSpec};
use crate::metrics::units::Physical;
use crate::scenario::config::Model;
use crate::scenario::error::ConfigError;
use crate::scenario::schema::{
    DEFAULT_SENSORS, DEFAULT_SUBSTEPS, RawControl, RawPhysical, RawTime,
};

use super::check::Check;

/// The first part of `[time]`: the requested horizon and the CFL number (the model's
/// validation needs the CFL number before the time steps can be derived).
pub(super) fn bounds(c: &Check<'_>, t: &RawTime) -> Result<(f64, f64), ConfigError> {
    let horizon_req = c.positive("time.horizon", t.horizon)?;
    if !(t.cfl.is_finite() && t.cfl > 0.0 && t.cfl < 1.0) {
        return Err(c.err(
            "time.cfl",
            t.cfl,
            "a CFL number in (0, 1): V_max dt / dx <= cfl < 1",
        ));
    }
    let cfl = t.cfl;
    Ok((horizon_req, cfl))
}

/// The time steps derived from `[time]` and `[control] interval`.
pub(super) struct Timing {
    pub horizon: f64,
    pub dt: f64,
    pub substeps: usize,
    pub control_dt: f64,
    pub episode_steps: u32,
    pub save_every: f64,
    pub warmup_steps: usize,
}

/// The road's grid and the model that the time steps are derived for.
pub(super) struct Grid<'a> {
    pub dx: f64,
    pub v_max: f64,
    pub cfl: f64,
    pub model: &'a Model,
}

/// The rest of `[time]`, with `[control] interval`: the control interval, the PDE time step
/// (within the model's CFL bound), the episode's control steps and the warm-up.
pub(super) fn timing(
    c: &Check<'_>,
    t: &RawTime,
    ctl: &RawControl,
    horizon_req: f64,
    g: &Grid<'_>,
) -> Result<Timing, ConfigError> {
    let Grid {
        dx,
        v_max,
        cfl,
        model,
    } = *g;
    // The CFL bound uses the largest characteristic speed of the model: V_max for LWR, and
    // max(V_max, p(rho_max)) on the ARZ invariant domain.
    let dt_max = match model {
        Model::Lwr => cfl * dx / v_max,
        Model::Arz(m) => m.params.fixed_dt(dx),
    };
    let control_dt = match ctl.interval {
        Some(iv) => c.positive("control.interval", iv)?,
        None => {
            // Default: about DEFAULT_SUBSTEPS substeps per control step, and a whole number of
            // control steps in the horizon.
            let n = (horizon_req / (DEFAULT_SUBSTEPS as f64 * dt_max) - 1e-9)
                .ceil()
                .max(1.0);
            horizon_req / n
        }
    };
    if control_dt > horizon_req * (1.0 + 1e-9) {
        return Err(c.err(
            "control.interval",
            control_dt,
            format!("at most time.horizon = {horizon_req}"),
        ));
    }
    let substeps = ((control_dt / dt_max) - 1e-9).ceil().max(1.0) as usize;
    let dt = control_dt / substeps as f64;
    // The CFL condition is a precondition of the scheme, checked here once.
    debug_assert!(v_max * dt / dx <= cfl * (1.0 + 1e-12));
    let steps_f = (horizon_req / control_dt - 1e-9).ceil().max(1.0);
    if steps_f > u32::MAX as f64 / 2.0 || substeps > 100_000_000 {
        return Err(c.err(
            "time.horizon",
            horizon_req,
            "a horizon of fewer than 2^31 control steps",
        ));
    }
    let episode_steps = steps_f as u32;
    let horizon = episode_steps as f64 * control_dt;
    let warmup_steps = match t.warmup {
        None => 0,
        Some(w) => {
            let w = c.within("time.warmup", w, 0.0, 1e6)?;
            if w / dt > 1e8 {
                return Err(c.err("time.warmup", w, "a warm-up of fewer than 10^8 PDE steps"));
            }
            (w / dt).round() as usize
        }
    };
    let save_every = match t.save_every {
        Some(s) => c.positive("time.save_every", s)?,
        None => control_dt,
    };
    Ok(Timing {
        horizon,
        dt,
        substeps,
        control_dt,
        episode_steps,
        save_every,
        warmup_steps,
    })
}

/// `[control]` beyond the interval, validated: the observation and the reward.
pub(super) struct Control {
    pub sensors: usize,
    pub frame: ObsFrame,
    pub weights: [f64; 3],
    pub reward: RewardSpec,
}

/// Validates `[control]`'s observation and reward keys.
pub(super) fn control(c: &Check<'_>, ctl: &RawControl, ring: bool) -> Result<Control, ConfigError> {
    let sensors = match ctl.sensors {
        None => DEFAULT_SENSORS,
        Some(s) if (1..=100_000).contains(&s) => s as usize,
        Some(s) => return Err(c.err("control.sensors", s, "an integer in [1, 100000]")),
    };
    let frame = ctl.frame.unwrap_or_default();
    if frame == ObsFrame::Av && !ring {
        return Err(c.err(
            "control.frame",
            "\"av\"",
            "\"road\" on an open road (\"av\" rotates a ring so that its first AV is at bin 0; \
             a road without AVs reads in the road's frame)",
        ));
    }
    let weights = ctl.reward_weights.unwrap_or(DEFAULT_REWARD_WEIGHTS);
    for (k, w) in weights.iter().enumerate() {
        c.finite(&format!("control.reward_weights[{k}]"), *w)?;
    }
    let reward = RewardSpec {
        weights,
        deviation: ctl.deviation.unwrap_or_default(),
        delay: c.finite("control.delay_weight", ctl.delay_weight.unwrap_or(0.0))?,
        fuel: c.finite("control.fuel_weight", ctl.fuel_weight.unwrap_or(0.0))?,
    };

    Ok(Control {
        sensors,
        frame,
        weights,
        reward,
    })
}

/// Validates `[physical]` (absent: the defaults of [`Physical`], one length unit = 1 km).
pub(super) fn physical(
    c: &Check<'_>,
    raw: Option<&RawPhysical>,
    length: f64,
) -> Result<Physical, ConfigError> {
    let ph = raw.cloned().unwrap_or_default();
    let physical = Physical {
        v_max: c.positive(
            "physical.v_max",
            ph.v_max.unwrap_or(Physical::DEFAULT_V_MAX),
        )?,
        length: c.positive(
            "physical.length",
            ph.length
                .unwrap_or(Physical::DEFAULT_M_PER_LENGTH_UNIT * length),
        )?,
        rho_max: c.positive(
            "physical.rho_max",
            ph.rho_max.unwrap_or(Physical::DEFAULT_RHO_MAX),
        )?,
    };

    Ok(physical)
}
