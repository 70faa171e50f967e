//! Validation of a parsed scenario file into the runtime [`Config`], one function per table, in
//! the order the checks have always run (the first error found is the one reported). Every
//! error names the file, the field path, the offending value and what was expected.
//!
//! - `check`: [`check::Check`], the shared range checks;
//! - `road`: `[road]`, `[initial]` (segments or a profile), `[capacity]`;
//! - `av`: `[[av]]`;
//! - `time`: `[time]`, `[control]`, `[physical]`;
//! - `model`: `[model]` (LWR, or ARZ and its parameters);
//! - `boundary`: `[inflow]`, `[outflow]`, and what ARZ does not define;
//! - `arrivals`: `[inflow]`'s AV arrival keys (`av_share`, `av_mode`, `av_alpha`, `av_speed`,
//!   `max_avs`);
//! - `vehicles`: `[vehicles]`;
//! - `agents`: `[control]`'s per-agent observation keys (`observation`, `ahead`, `behind`,
//!   `bins`, `reward`).

mod agents;
pub(crate) mod arrivals;
mod av;
mod boundary;
pub(crate) mod check;
mod model;
mod road;
mod time;
mod vehicles;

pub use road::MAX_PROFILE_BINS;

use crate::metrics::units::Units;
use crate::scenario::config::Config;
use crate::scenario::error::ConfigError;
use crate::scenario::schema::{ModelKind, RawScenario};

use check::Check;

/// Validates `raw`, read from `origin`, into the configuration the solver reads.
pub(super) fn validate(raw: &RawScenario, origin: &str) -> Result<Config, ConfigError> {
    let c = Check { origin };
    if raw.name.trim().is_empty() {
        return Err(c.err("name", "\"\"", "a non-empty name"));
    }
    // [road]
    let road = road::road(&c, &raw.road)?;
    let road::Road {
        length,
        cells,
        v_max,
        rho_max,
        fd,
        ring,
        dx,
        ..
    } = road;

    // [initial]
    let road::Initial {
        segments,
        shift,
        noise,
    } = road::initial(&c, &raw.initial, &road)?;

    // [[av]]
    let is_arz = raw.model.as_ref().is_some_and(|m| m.kind == ModelKind::Arz);
    let avs = av::avs(&c, &raw.av, length, v_max)?;

    // [time] and [control]
    let t = &raw.time;
    let (horizon_req, cfl) = time::bounds(&c, t)?;
    let model = model::validate_model(&c, raw.model.as_ref(), v_max, rho_max, cfl)?;
    if ring && let Some(e) = raw.model.as_ref().and_then(|m| m.exit) {
        return Err(c.err(
            "model.exit",
            format!("\"{}\"", e.as_str()),
            "no `exit` on a ring road (road.boundary = \"ring\" has no downstream end)",
        ));
    }
    let ctl = raw.control.clone().unwrap_or_default();
    let time::Timing {
        horizon,
        dt,
        substeps,
        control_dt,
        episode_steps,
        save_every,
        warmup_steps,
    } = time::timing(
        &c,
        t,
        &ctl,
        horizon_req,
        &time::Grid {
            dx,
            v_max,
            cfl,
            model: &model,
        },
    )?;
    let time::Control {
        sensors,
        frame,
        weights,
        reward,
    } = time::control(&c, &ctl, ring)?;
    let agents = agents::agents(&c, &ctl, length)?;

    // [physical]
    let physical = time::physical(&c, raw.physical.as_ref(), length)?;

    // [inflow]'s AV arrivals (before the profiles: on a ring they are refused by name)
    let pending = arrivals::check(&c, raw, v_max)?;

    // [inflow], [outflow]
    let inflow = boundary::profile(&c, "inflow", &raw.inflow, ring, horizon)?;
    let outflow = boundary::profile(&c, "outflow", &raw.outflow, ring, horizon)?;
    if is_arz {
        boundary::arz_tables(&c, raw)?;
    }

    // [capacity]
    let zones = road::capacity(&c, raw.capacity.as_ref(), length)?;

    // [vehicles]
    let vehicles = vehicles::validate_vehicles(
        &c,
        raw.vehicles.as_ref(),
        &vehicles::VehicleInputs {
            fd: &fd,
            length,
            ring,
            segments: &segments,
            physical: &physical,
            dt,
            substeps,
            control_dt,
            t_total: horizon + warmup_steps as f64 * dt,
            inflow: inflow.as_ref(),
        },
    )?;

    let arrivals = arrivals::finish(pending, vehicles.road_capacity);
    let av_capacity = avs.len() + arrivals.map_or(0, |a| a.max_avs);

    Ok(Config {
        name: raw.name.clone(),
        fd,
        length,
        cells,
        dx,
        ring,
        segments,
        shift,
        noise,
        avs,
        horizon,
        cfl,
        dt,
        substeps,
        control_dt,
        episode_steps,
        save_every,
        warmup_steps,
        sensors,
        frame,
        agents,
        weights,
        reward,
        physical,
        units: Units::new(&fd, length, control_dt, &physical),
        inflow,
        outflow,
        zones,
        model,
        vehicles,
        arrivals,
        av_capacity,
    })
}
