//! `[road]`, `[initial]` and `[capacity]`: the road, its initial data and its capacity zones.

use crate::lwr::flux::Greenshields;
use crate::scenario::config::{Range, Segment, Zone};
use crate::scenario::error::ConfigError;
use crate::scenario::schema::{BoundaryKind, RawCapacity, RawInitial, RawRoad};

use super::check::Check;

/// `[road]`, validated: the grid and the flux of the road.
pub(super) struct Road {
    pub length: f64,
    pub cells: usize,
    pub v_max: f64,
    pub rho_max: f64,
    pub fd: Greenshields,
    pub ring: bool,
    pub dx: f64,
    /// Tolerance on positions along the road (segment ends).
    pub tol: f64,
}

/// Validates `[road]`.
pub(super) fn road(c: &Check<'_>, r: &RawRoad) -> Result<Road, ConfigError> {
    let length = c.positive("road.length", r.length)?;
    if r.cells <= 0 || r.cells > 1_000_000 {
        return Err(c.err("road.cells", r.cells, "an integer in [1, 1000000]"));
    }
    let cells = r.cells as usize;
    let v_max = c.positive("road.v_max", r.v_max)?;
    let rho_max = c.positive("road.rho_max", r.rho_max)?;
    let fd = Greenshields { v_max, rho_max };
    let ring = r.boundary == BoundaryKind::Ring;
    let dx = length / cells as f64;
    let tol = 1e-9 * length;

    Ok(Road {
        length,
        cells,
        v_max,
        rho_max,
        fd,
        ring,
        dx,
        tol,
    })
}

/// The most bins an `[initial] profile` may have: the reset integrates every bin over every cell
/// (O(cells x bins) per episode).
pub const MAX_PROFILE_BINS: usize = 10_000;

/// `[initial] profile = [rho_0, .., rho_{n-1}]`: densities over n equal bins tiling
/// [0, length], as one fixed segment per bin. The solver's initial cell averages are exact
/// integrals of piecewise-constant data over each cell (finite-volume projection, LeVeque,
/// *Finite Volume Methods for Hyperbolic Problems*, 2002, eq. 4.3), so the profile is resampled
/// onto any number of cells conservatively: sum_j rho_j dx = sum_k rho_k (length / n).
fn profile_segments(
    c: &Check<'_>,
    init: &RawInitial,
    length: f64,
    rho_max: f64,
) -> Result<Option<Vec<Segment>>, ConfigError> {
    let Some(p) = &init.profile else {
        return Ok(None);
    };
    let shown = format!("({} values)", p.len());
    if !init.segments.is_empty() {
        return Err(c.err(
            "initial.profile",
            shown,
            "either `segments` or `profile`, not both",
        ));
    }
    if p.is_empty() || p.len() > MAX_PROFILE_BINS {
        return Err(c.err(
            "initial.profile",
            shown,
            format!("between 1 and {MAX_PROFILE_BINS} densities (equal bins along the road)"),
        ));
    }
    let n = p.len();
    let width = length / n as f64;
    let mut out = Vec::with_capacity(n);
    for (k, &rho) in p.iter().enumerate() {
        let rho = c.within(&format!("initial.profile[{k}]"), rho, 0.0, rho_max)?;
        out.push(Segment {
            from: k as f64 * width,
            to: if k + 1 == n {
                length
            } else {
                (k + 1) as f64 * width
            },
            rho: Range::fixed(rho),
        });
    }
    Ok(Some(out))
}

/// `[initial]`, validated: the segments (or the profile's bins), the breakpoint shift and the
/// per-cell noise.
pub(super) struct Initial {
    pub segments: Vec<Segment>,
    pub shift: Range,
    pub noise: f64,
}

/// Validates `[initial]` on the road `road`.
pub(super) fn initial(
    c: &Check<'_>,
    init: &RawInitial,
    road: &Road,
) -> Result<Initial, ConfigError> {
    let Road {
        length,
        rho_max,
        ring,
        tol,
        ..
    } = *road;
    let profile = profile_segments(c, init, length, rho_max)?;
    let segs = &init.segments;
    if segs.is_empty() && profile.is_none() {
        return Err(c.err(
            "initial.segments",
            "[]",
            "at least one segment covering [0, road.length] (or an `initial.profile`)",
        ));
    }
    let mut segments = Vec::with_capacity(segs.len());
    for (i, s) in segs.iter().enumerate() {
        let f = format!("initial.segments[{i}]");
        let from = c.finite(&format!("{f}.from"), s.from)?;
        let to = c.finite(&format!("{f}.to"), s.to)?;
        if to <= from {
            return Err(c.err(format!("{f}.to"), to, format!("a position > from = {from}")));
        }
        let expected_from = if i == 0 { 0.0 } else { segs[i - 1].to };
        if (from - expected_from).abs() > tol {
            let what = if i == 0 {
                "0 (the first segment starts at the road's start)".to_string()
            } else if from < expected_from {
                format!(
                    "{expected_from}: it overlaps segment {} which ends there",
                    i - 1
                )
            } else {
                format!(
                    "{expected_from}: it leaves a gap after segment {} which ends there",
                    i - 1
                )
            };
            return Err(c.err(format!("{f}.from"), from, what));
        }
        if i + 1 == segs.len() && (to - length).abs() > tol {
            return Err(c.err(
                format!("{f}.to"),
                to,
                format!("road.length = {length} (the last segment ends at the road's end)"),
            ));
        }
        let rho = match (s.rho, s.rho_range) {
            (Some(v), None) => Range::fixed(c.within(&format!("{f}.rho"), v, 0.0, rho_max)?),
            (None, Some(rg)) => c.range(&format!("{f}.rho_range"), rg, 0.0, rho_max)?,
            (Some(v), Some(_)) => {
                return Err(c.err(
                    format!("{f}.rho"),
                    v,
                    "either `rho` or `rho_range`, not both",
                ));
            }
            (None, None) => {
                return Err(c.err(
                    format!("{f}.rho"),
                    "(missing)",
                    format!("a density in [0, {rho_max}]"),
                ));
            }
        };
        segments.push(Segment {
            from: if i == 0 { 0.0 } else { from },
            to,
            rho,
        });
    }
    if let Some(p) = profile {
        segments = p;
    }
    if let Some(last) = segments.last_mut() {
        last.to = length;
    }
    let shift = match init.shift_range {
        None => Range::fixed(0.0),
        Some(rg) => {
            let rg = c.range("initial.shift_range", rg, -length, length)?;
            if !ring && segments.len() > 1 {
                // Interior breakpoints move by the shift; the first and last segments must stay non-empty.
                let room_lo = -(segments[0].to - segments[0].from);
                let last = segments[segments.len() - 1];
                let room_hi = last.to - last.from;
                if rg.lo <= room_lo || rg.hi >= room_hi {
                    return Err(c.err(
                        "initial.shift_range",
                        format!("[{}, {}]", rg.lo, rg.hi),
                        format!("a range inside ({room_lo}, {room_hi}) so that the first and last segments stay non-empty"),
                    ));
                }
            }
            rg
        }
    };
    let noise = match init.noise {
        None => 0.0,
        Some(v) => c.within("initial.noise", v, 0.0, rho_max)?,
    };

    Ok(Initial {
        segments,
        shift,
        noise,
    })
}

/// Validates `[capacity]` (absent: no zones).
pub(super) fn capacity(
    c: &Check<'_>,
    raw: Option<&RawCapacity>,
    length: f64,
) -> Result<Vec<Zone>, ConfigError> {
    let mut zones = Vec::new();
    if let Some(cap) = raw {
        if cap.zones.len() > 64 {
            return Err(c.err("capacity.zones", cap.zones.len(), "at most 64 zones"));
        }
        for (k, z) in cap.zones.iter().enumerate() {
            let f = format!("capacity.zones[{k}]");
            let from = c.within(&format!("{f}.from"), z.from, 0.0, length)?;
            let to = c.within(&format!("{f}.to"), z.to, 0.0, length)?;
            if to <= from {
                return Err(c.err(format!("{f}.to"), to, format!("a position > from = {from}")));
            }
            if !(z.factor.is_finite() && z.factor > 0.0 && z.factor <= 1.0) {
                return Err(c.err(
                    format!("{f}.factor"),
                    z.factor,
                    "a capacity fraction in (0, 1]",
                ));
            }
            let start = c.finite(&format!("{f}.start"), z.start.unwrap_or(0.0))?;
            let end = match z.end {
                None => f64::INFINITY,
                Some(e) if e.is_finite() && e > start => e,
                Some(e) => {
                    return Err(c.err(format!("{f}.end"), e, format!("a time > start = {start}")));
                }
            };
            zones.push(Zone {
                from,
                to,
                factor: z.factor,
                start,
                end,
            });
        }
    }
    Ok(zones)
}
