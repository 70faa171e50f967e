//! `[inflow] av_share` and its companions (`av_mode`, `av_alpha`, `av_speed`, `max_avs`): AVs
//! that enter with the traffic (`crate::arrivals`). They need an open road with an `[inflow]`
//! demand (the counted entrance queue orders the vehicles), and are refused in `[outflow]`.

use crate::scenario::config::Arrivals;
use crate::scenario::error::ConfigError;
use crate::scenario::schema::{RawProfile, RawScenario};

use super::check::Check;

/// The largest `max_avs` accepted (AV slots are allocated per environment up front).
pub(crate) const MAX_ARRIVING_AVS: i64 = 100_000;

/// The arrival keys of `[inflow]`, checked before the road's capacity in labels is known.
pub(super) struct Pending {
    share: f64,
    arrivals: Option<Arrivals>,
    max_avs: Option<usize>,
}

/// Whether a profile table sets any of the arrival keys (the first one set, for the error).
fn first_arrival_key(p: &RawProfile) -> Option<(&'static str, String)> {
    if let Some(v) = p.av_share {
        return Some(("av_share", v.to_string()));
    }
    if let Some(v) = p.av_mode {
        return Some(("av_mode", format!("\"{}\"", v.as_str())));
    }
    if let Some(v) = p.av_alpha {
        return Some(("av_alpha", v.to_string()));
    }
    if let Some(v) = p.av_speed {
        return Some(("av_speed", v.to_string()));
    }
    p.max_avs.map(|v| ("max_avs", v.to_string()))
}

/// Checks the arrival keys of `[inflow]` (and that `[outflow]` has none) on a road with free-flow
/// speed `v_max`. Runs before the boundary profiles are validated, so that arrivals on a ring
/// are refused naming the arrival key rather than the table.
pub(super) fn check(c: &Check<'_>, raw: &RawScenario, v_max: f64) -> Result<Pending, ConfigError> {
    if let Some((key, v)) = raw.outflow.as_ref().and_then(first_arrival_key) {
        return Err(c.err(
            format!("outflow.{key}"),
            v,
            "no AV arrival keys in [outflow]: AVs arrive with the demand, set them in [inflow]",
        ));
    }
    let none = Pending {
        share: 0.0,
        arrivals: None,
        max_avs: None,
    };
    let Some(p) = raw.inflow.as_ref() else {
        return Ok(none);
    };
    let ring = raw.road.boundary == crate::scenario::schema::BoundaryKind::Ring;
    if ring && let Some((key, v)) = first_arrival_key(p) {
        return Err(c.err(
            format!("inflow.{key}"),
            v,
            "an open road (road.boundary = \"open\") with an [inflow] demand: AVs arrive with the \
             traffic through the entrance queue, and a ring has no entrance",
        ));
    }
    let share = match p.av_share {
        None => 0.0,
        Some(s) if s.is_finite() && (0.0..=1.0).contains(&s) => s,
        Some(s) => {
            return Err(c.err(
                "inflow.av_share",
                s,
                "a share of the admitted vehicles in [0, 1] (0: no AV arrivals)",
            ));
        }
    };
    let alpha = match p.av_alpha {
        None => 0.6,
        Some(a) if a.is_finite() && (0.0..=1.0).contains(&a) => a,
        Some(a) => {
            return Err(c.err(
                "inflow.av_alpha",
                a,
                "a lane fraction in [0, 1] (0: an AV that cannot be passed; default 0.6)",
            ));
        }
    };
    let speed = match p.av_speed {
        None => v_max,
        Some(s) => c.within("inflow.av_speed", s, 0.0, v_max)?,
    };
    let max_avs = match p.max_avs {
        None => None,
        Some(m) if (1..=MAX_ARRIVING_AVS).contains(&m) => Some(m as usize),
        Some(m) => {
            return Err(c.err(
                "inflow.max_avs",
                m,
                format!(
                    "a positive integer, at most {MAX_ARRIVING_AVS} (the most arriving AVs on the \
                     road at once)"
                ),
            ));
        }
    };
    let arrivals = (share > 0.0).then_some(Arrivals {
        share,
        mode: p.av_mode.unwrap_or_default(),
        alpha,
        speed,
        max_avs: 0,
    });
    Ok(Pending {
        share,
        arrivals,
        max_avs,
    })
}

/// The default `max_avs` on a road that holds at most `road_labels` vehicle labels (a jam-full
/// road, `VehicleSpec::road_capacity`) at share p: ceil(p C) + 2. In `regular` mode with AVs
/// that are never passed (alpha = 0) the AVs on the road are among its labels, and any run of
/// n consecutive labels holds at most floor(n p) + 1 <= ceil(C p) + 1 of them, so the default is
/// never exceeded. AVs that can be passed (alpha > 0) and drive slower than the traffic
/// around them can accumulate beyond it, and the `random` mode can exceed it by chance: the
/// step then fails naming `inflow.max_avs` (docs/scenarios.md).
pub(crate) fn default_max_avs(share: f64, road_labels: usize) -> usize {
    (share * road_labels as f64).ceil() as usize + 2
}

/// The validated arrivals, with `max_avs` defaulted from the road's capacity in labels.
pub(super) fn finish(pending: Pending, road_labels: usize) -> Option<Arrivals> {
    let mut a = pending.arrivals?;
    a.max_avs = pending
        .max_avs
        .unwrap_or_else(|| default_max_avs(pending.share, road_labels));
    Some(a)
}
