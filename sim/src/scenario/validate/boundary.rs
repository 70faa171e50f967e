//! `[inflow]` and `[outflow]`: the boundary time profiles of an open road, and the tables the
//! second-order model does not (yet) define.

use crate::scenario::error::ConfigError;
use crate::scenario::profile::Profile;
use crate::scenario::schema::{RawProfile, RawScenario};

use super::check::Check;

/// Validates the boundary profile `[name]` (`inflow` or `outflow`; absent: none) over the
/// simulated `horizon`.
pub(super) fn profile(
    c: &Check<'_>,
    name: &str,
    p: &Option<RawProfile>,
    ring: bool,
    horizon: f64,
) -> Result<Option<Profile>, ConfigError> {
    let Some(p) = p else { return Ok(None) };
    if ring {
        return Err(c.err(
            name,
            "(a table)",
            "no boundary profile on a ring road (road.boundary = \"ring\")",
        ));
    }
    if p.initial == Some(true) {
        if name != "inflow" || p.points.is_some() || p.random.is_some() {
            return Err(c.err(
                format!("{name}.initial"),
                "true",
                "`initial = true` alone, and only in [inflow] (the demand of the first cell's initial density)",
            ));
        }
        return Ok(Some(Profile::Initial));
    }
    match (&p.points, &p.random) {
        (Some(pts), None) => {
            if pts.is_empty() {
                return Err(c.err(
                    format!("{name}.points"),
                    "[]",
                    "at least one { t, flux } point",
                ));
            }
            let mut out = Vec::with_capacity(pts.len());
            for (k, q) in pts.iter().enumerate() {
                let tk = c.finite(&format!("{name}.points[{k}].t"), q.t)?;
                let fk = c.within(&format!("{name}.points[{k}].flux"), q.flux, 0.0, f64::MAX)?;
                if let Some(&(tp, _)) = out.last()
                    && tk <= tp
                {
                    return Err(c.err(
                        format!("{name}.points[{k}].t"),
                        tk,
                        format!("a time > {tp} (points in increasing time)"),
                    ));
                }
                out.push((tk, fk));
            }
            Ok(Some(Profile::Points(out)))
        }
        (None, Some(rd)) => {
            let every = c.positive(&format!("{name}.random.every"), rd.every)?;
            let lo = c.within(&format!("{name}.random.min"), rd.min, 0.0, f64::MAX)?;
            let hi = c.within(&format!("{name}.random.max"), rd.max, lo, f64::MAX)?;
            let knots = (horizon / every).ceil() as usize + 2;
            if knots > 1_000_000 {
                return Err(c.err(
                    format!("{name}.random.every"),
                    every,
                    "at most 10^6 knots over the horizon",
                ));
            }
            Ok(Some(Profile::Random {
                every,
                lo,
                hi,
                knots,
            }))
        }
        _ => Err(c.err(
            name,
            "(a table)",
            "exactly one of `points`, `random` or (in [inflow]) `initial = true`",
        )),
    }
}

/// Refuses the tables that are not (yet) defined for the second-order model.
pub(super) fn arz_tables(c: &Check<'_>, raw: &RawScenario) -> Result<(), ConfigError> {
    // Not (yet) defined for the second-order model: say so rather than ignore the table.
    if raw.outflow.is_some() {
        return Err(c.err(
            "outflow",
            "(a table)",
            "no [outflow] with [model] kind = \"arz\" (its downstream end is a free outflow)",
        ));
    }
    if raw.capacity.is_some() {
        return Err(c.err(
            "capacity",
            "(a table)",
            "no [capacity] zones with [model] kind = \"arz\" (they are defined for LWR only)",
        ));
    }
    Ok(())
}
