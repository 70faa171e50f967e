//! `[[av]]`: the AVs, listed from upstream to downstream.

use crate::scenario::config::{AvConfig, Range};
use crate::scenario::error::ConfigError;
use crate::scenario::schema::RawAv;

use super::check::Check;

/// Validates `[[av]]` on a road of `length` with free-flow speed `v_max`.
pub(super) fn avs(
    c: &Check<'_>,
    raw: &[RawAv],
    length: f64,
    v_max: f64,
) -> Result<Vec<AvConfig>, ConfigError> {
    let mut avs = Vec::with_capacity(raw.len());
    for (i, a) in raw.iter().enumerate() {
        let f = format!("av[{i}]");
        let on_road = |field: &str, v: f64| -> Result<f64, ConfigError> {
            if v.is_finite() && v >= 0.0 && v < length {
                Ok(v)
            } else {
                Err(c.err(
                    field,
                    v,
                    format!("a position on the road, in [0, {length})"),
                ))
            }
        };
        let position = match (a.position, a.position_range) {
            (Some(p), None) => Range::fixed(on_road(&format!("{f}.position"), p)?),
            (None, Some(rg)) => {
                on_road(&format!("{f}.position_range"), rg[0])?;
                on_road(&format!("{f}.position_range"), rg[1])?;
                c.range(&format!("{f}.position_range"), rg, 0.0, length)?
            }
            (Some(p), Some(_)) => {
                return Err(c.err(
                    format!("{f}.position"),
                    p,
                    "either `position` or `position_range`, not both",
                ));
            }
            (None, None) => {
                return Err(c.err(
                    format!("{f}.position"),
                    "(missing)",
                    format!("a position in [0, {length})"),
                ));
            }
        };
        // alpha = 0: an AV that cannot be passed (a single-lane road), in both models. For LWR
        // the constraint's formulas hold at alpha = 0 (F_0 = 0, rho_check = 0: vacuum ahead,
        // rho_hat = rho_max (1 - V / V_max) behind, Delle Monache & Goatin 2014).
        if !(a.alpha.is_finite() && a.alpha >= 0.0 && a.alpha < 1.0) {
            return Err(c.err(
                format!("{f}.alpha"),
                a.alpha,
                "a lane fraction in [0, 1) (0: an AV that cannot be passed)",
            ));
        }
        let speed = c.within(&format!("{f}.speed"), a.speed, 0.0, v_max)?;
        if let Some(prev) = avs.last() {
            let prev: &AvConfig = prev;
            if position.lo < prev.position.hi
                || (position.lo == prev.position.hi && position.hi == position.lo)
            {
                return Err(c.err(
                    format!("{f}.position"),
                    position.lo,
                    format!(
                        "a position beyond av[{}] (at most {}): AVs are listed from upstream to downstream and never overtake",
                        i - 1,
                        prev.position.hi
                    ),
                ));
            }
        }
        avs.push(AvConfig {
            position,
            alpha: a.alpha,
            root: (1.0 - a.alpha).sqrt(),
            speed,
        });
    }
    Ok(avs)
}
