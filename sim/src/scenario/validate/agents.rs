//! `[control]`'s per-agent keys (`observation`, `ahead`, `behind`, `bins`, `reward`): the
//! per-AV observation of `crate::agents`, validated against the road's length.

use crate::metrics::observation::{AgentSpec, ObsKind};
use crate::metrics::reward::AgentReward;
use crate::scenario::error::ConfigError;
use crate::scenario::schema::RawControl;

use super::check::Check;

/// Default window downstream of the AV (length units; the road's length if shorter).
pub(crate) const DEFAULT_AHEAD: f64 = 1.0;
/// Default bins per window.
pub(crate) const DEFAULT_BINS: usize = 10;

/// `Some` with the agent observation's window when `[control] observation = "agent"`; `None`
/// for the road observation, which refuses the agent keys by name.
pub(super) fn agents(
    c: &Check<'_>,
    ctl: &RawControl,
    length: f64,
) -> Result<Option<AgentSpec>, ConfigError> {
    if ctl.observation.unwrap_or_default() == ObsKind::Road {
        let set = [
            ("control.ahead", ctl.ahead.map(|v| v.to_string())),
            ("control.behind", ctl.behind.map(|v| v.to_string())),
            ("control.bins", ctl.bins.map(|v| v.to_string())),
            (
                "control.reward",
                ctl.reward.map(|r| format!("\"{}\"", r.as_str())),
            ),
        ];
        if let Some((field, Some(v))) = set.into_iter().find(|(_, v)| v.is_some()) {
            return Err(c.err(
                field,
                v,
                "no per-agent key with control.observation = \"road\" (the default): set \
                 control.observation = \"agent\"",
            ));
        }
        return Ok(None);
    }
    let window = |field: &str, v: f64, lo_open: bool| -> Result<f64, ConfigError> {
        let ok = v.is_finite() && v <= length && if lo_open { v > 0.0 } else { v >= 0.0 };
        if ok {
            Ok(v)
        } else {
            let lo = if lo_open { "(0" } else { "[0" };
            Err(c.err(
                field,
                v,
                format!("a window length in {lo}, {length}] (at most the road's length, road.length = {length})"),
            ))
        }
    };
    let ahead = window(
        "control.ahead",
        ctl.ahead.unwrap_or(DEFAULT_AHEAD.min(length)),
        true,
    )?;
    let behind = window("control.behind", ctl.behind.unwrap_or(0.0), false)?;
    let bins = match ctl.bins {
        None => DEFAULT_BINS,
        Some(b) if (1..=10_000).contains(&b) => b as usize,
        Some(b) => return Err(c.err("control.bins", b, "an integer in [1, 10000]")),
    };
    let reward = ctl.reward.unwrap_or_default();
    if reward == AgentReward::Local && ctl.fuel_weight.is_some_and(|w| w != 0.0) {
        return Err(c.err(
            "control.reward",
            "\"local\"",
            "\"global\" with control.fuel_weight != 0 (the local reward has no fuel term yet)",
        ));
    }
    Ok(Some(AgentSpec {
        ahead,
        behind,
        bins,
        reward,
    }))
}
