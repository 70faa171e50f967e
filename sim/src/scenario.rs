//! Scenario files: the TOML schema, its validation into [`Scenario`], and the built-in scenarios.
//!
//! A scenario is parsed with serde (`deny_unknown_fields` everywhere) into a raw mirror of the
//! file, then validated once into a [`Config`] whose fields the solver uses without re-checking.
//! The raw mirror is kept so that [`Scenario::to_toml_string`] round-trips. Every validation
//! error names the file, the field path, the offending value and what was expected. The schema
//! is documented field by field in `docs/scenarios.md`.

use std::fmt;
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::flux::Greenshields;
use crate::metrics::{Deviation, ObsFrame, Physical, RewardSpec, Units};

/// Built-in scenarios, embedded from `scenarios/*.toml`; the first is the default.
const BUILTINS: &[(&str, &str)] = &[
    ("shockwave", include_str!("../../scenarios/shockwave.toml")),
    ("ring", include_str!("../../scenarios/ring.toml")),
    (
        "bottleneck",
        include_str!("../../scenarios/bottleneck.toml"),
    ),
    ("peak-hour", include_str!("../../scenarios/peak-hour.toml")),
    ("incident", include_str!("../../scenarios/incident.toml")),
    (
        "variable-demand",
        include_str!("../../scenarios/variable-demand.toml"),
    ),
    (
        "ring-stopgo",
        include_str!("../../scenarios/ring-stopgo.toml"),
    ),
    (
        "highway-stopgo",
        include_str!("../../scenarios/highway-stopgo.toml"),
    ),
];

const BUILTIN_NAMES: &[&str] = &[
    "shockwave",
    "ring",
    "bottleneck",
    "peak-hour",
    "incident",
    "variable-demand",
    "ring-stopgo",
    "highway-stopgo",
];

/// Substeps per control step when `[control] interval` is not given.
pub const DEFAULT_SUBSTEPS: usize = 10;
/// Sensor bins of the observation when `[control] sensors` is not given.
pub const DEFAULT_SENSORS: usize = 50;
/// Reward weights [w1, w2, w3] when `[control] reward_weights` is not given.
pub const DEFAULT_REWARD_WEIGHTS: [f64; 3] = [0.2, 0.3, 0.5];

/// A scenario that could not be loaded: every variant names the file (`origin`).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    /// Neither a built-in name nor an existing file.
    #[error(
        "unknown scenario `{name}`: expected a built-in name ({known}) or a path to a .toml file"
    )]
    UnknownScenario {
        /// What was asked for.
        name: String,
        /// The built-in names, comma separated.
        known: String,
    },
    /// The file could not be read.
    #[error("{origin}: cannot read the scenario file: {message}")]
    Io {
        /// The path.
        origin: String,
        /// The OS error.
        message: String,
    },
    /// TOML syntax, an unknown or missing key, or a value of the wrong type.
    #[error("{origin}: {message}")]
    Parse {
        /// The file.
        origin: String,
        /// The parser's message (it names the key, the line and, for unknown keys, the allowed ones).
        message: String,
    },
    /// A value that parses but is out of range or inconsistent.
    #[error("{origin}: field `{field}` = {value}: expected {expected}")]
    Invalid {
        /// The file.
        origin: String,
        /// The field path, e.g. `road.cells` or `av[1].alpha`.
        field: String,
        /// The offending value as written.
        value: String,
        /// What would have been accepted.
        expected: String,
    },
}

// ---------------------------------------------------------------------------------------------
// The raw file, as serde reads it.

/// Road boundary condition.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum BoundaryKind {
    /// An open road: transparent ends unless `[inflow]`/`[outflow]` are given.
    #[default]
    Open,
    /// A ring road (periodic), as in the Sugiyama experiment.
    Ring,
}

fn one() -> f64 {
    1.0
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawScenario {
    name: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    description: Option<String>,
    road: RawRoad,
    initial: RawInitial,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    av: Vec<RawAv>,
    time: RawTime,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    control: Option<RawControl>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    inflow: Option<RawProfile>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    outflow: Option<RawProfile>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    capacity: Option<RawCapacity>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    physical: Option<RawPhysical>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    model: Option<RawModel>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    vehicles: Option<RawVehicles>,
}

/// `[vehicles]`: the vehicle labels of the per-vehicle metrics (`sim::vehicles`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct RawVehicles {
    /// M, the number of labels (ring: over the road's mass; open road: over the initial road's).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    count: Option<i64>,
    /// h, the interval a vehicle's speed is measured over (scenario time units).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    speed_interval: Option<f64>,
}

/// The traffic model of `[model] kind`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum ModelKind {
    /// First-order LWR with the Greenshields flux (the default).
    #[default]
    Lwr,
    /// Second-order Aw-Rascle-Zhang with relaxation (`sim::arz`).
    Arz,
}

impl ModelKind {
    /// "lwr" or "arz", as written in `[model] kind`.
    pub fn as_str(&self) -> &'static str {
        match self {
            ModelKind::Lwr => "lwr",
            ModelKind::Arz => "arz",
        }
    }
}

/// `[model]`: which traffic model, and the ARZ parameters (docs/arz.md). Every ARZ key is
/// optional and defaults to the values of `sim::arz::ArzSpec::default()`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct RawModel {
    #[serde(default)]
    kind: ModelKind,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    beta: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    tau: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    b: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    lambda: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    order: Option<i64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    noise: Option<RawNoise>,
}

/// `[model.noise]`: the persistent forcing of the ARZ relaxation target (`sim::arz::noise`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawNoise {
    amplitude: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    modes: Option<i64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    correlation_time: Option<f64>,
}

/// `[physical]`: what the scenario's units are in SI, for the fuel model (which needs speeds in
/// m/s, accelerations in m/s^2 and vehicle counts).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct RawPhysical {
    /// The scenario's V_max in m/s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    v_max: Option<f64>,
    /// The road's length in m.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    length: Option<f64>,
    /// The scenario's rho_max in vehicles per m (all lanes).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    rho_max: Option<f64>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRoad {
    #[serde(default = "one")]
    length: f64,
    cells: i64,
    #[serde(default = "one")]
    v_max: f64,
    #[serde(default = "one")]
    rho_max: f64,
    #[serde(default)]
    boundary: BoundaryKind,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawInitial {
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    segments: Vec<RawSegment>,
    /// An explicit profile: densities over equal bins tiling [0, length] (e.g. measured data).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    profile: Option<Vec<f64>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    shift_range: Option<[f64; 2]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    noise: Option<f64>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSegment {
    from: f64,
    to: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    rho: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    rho_range: Option<[f64; 2]>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawAv {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    position: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    position_range: Option<[f64; 2]>,
    alpha: f64,
    speed: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTime {
    horizon: f64,
    cfl: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    save_every: Option<f64>,
    /// Simulated time before the episode starts (AVs at their configured speed): waves form
    /// during it, and the episode judges control on them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    warmup: Option<f64>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct RawControl {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    interval: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    sensors: Option<i64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    frame: Option<ObsFrame>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    reward_weights: Option<[f64; 3]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    deviation: Option<Deviation>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    delay_weight: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    fuel_weight: Option<f64>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawProfile {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    points: Option<Vec<RawPoint>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    random: Option<RawRandom>,
    /// `initial = true`: a constant demand equal to the demand of the first cell's initial
    /// density (the arriving traffic keeps arriving at the rate it had at t = 0).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    initial: Option<bool>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPoint {
    t: f64,
    flux: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRandom {
    every: f64,
    min: f64,
    max: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawCapacity {
    zones: Vec<RawZone>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawZone {
    from: f64,
    to: f64,
    factor: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    start: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    end: Option<f64>,
}

// ---------------------------------------------------------------------------------------------
// The validated configuration the solver reads.

/// A value or a uniform range drawn from the reset seed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Range {
    pub lo: f64,
    pub hi: f64,
}

impl Range {
    fn fixed(v: f64) -> Range {
        Range { lo: v, hi: v }
    }
    /// Draws from the range; a fixed value consumes no randomness so that adding a range to one
    /// field does not change the draws of the others.
    pub fn draw(&self, rng: &mut impl rand::Rng) -> f64 {
        if self.hi > self.lo {
            rng.random_range(self.lo..self.hi)
        } else {
            self.lo
        }
    }
}

/// One initial segment, in physical units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Segment {
    pub from: f64,
    pub to: f64,
    pub rho: Range,
}

/// One AV's configuration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct AvConfig {
    pub position: Range,
    pub alpha: f64,
    /// sqrt(1 - alpha), for rho_check and rho_hat.
    pub root: f64,
    /// Desired speed when no policy drives the AV, physical units.
    pub speed: f64,
}

/// A boundary flux profile (upstream demand or downstream supply), in flux units.
#[derive(Clone, Debug, PartialEq)]
pub(crate) enum Profile {
    /// Piecewise linear through (t, flux), constant before the first and after the last point.
    Points(Vec<(f64, f64)>),
    /// Piecewise linear through knots every `every`, each knot uniform in [lo, hi] from the seed.
    Random {
        every: f64,
        lo: f64,
        hi: f64,
        knots: usize,
    },
    /// A constant demand fixed at reset: the demand D(rho_1(0)) of the first cell's initial
    /// density, kept in the one knot (upstream profiles only).
    Initial,
}

impl Profile {
    /// Number of per-episode random knots this profile needs.
    pub fn knots(&self) -> usize {
        match self {
            Profile::Points(_) => 0,
            Profile::Random { knots, .. } => *knots,
            Profile::Initial => 1,
        }
    }

    /// The profile value at time `t`; `knots` are this episode's random knot values.
    #[inline]
    pub fn value(&self, t: f64, knots: &[f64]) -> f64 {
        match self {
            Profile::Points(p) => {
                if t <= p[0].0 {
                    return p[0].1;
                }
                for w in p.windows(2) {
                    let ((t0, q0), (t1, q1)) = (w[0], w[1]);
                    if t < t1 {
                        return q0 + (q1 - q0) * (t - t0) / (t1 - t0);
                    }
                }
                p[p.len() - 1].1
            }
            Profile::Random { every, .. } => {
                let s = (t / every).max(0.0);
                let k = (s.floor() as usize).min(knots.len() - 1);
                if k + 1 >= knots.len() {
                    return knots[knots.len() - 1];
                }
                let w = s - k as f64;
                knots[k] + (knots[k + 1] - knots[k]) * w
            }
            Profile::Initial => knots[0],
        }
    }
}

/// A capacity zone: cells whose centre lies in [from, to) keep a fraction `factor` of the
/// capacity (scaled rho_max) while start <= t < end.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Zone {
    pub from: f64,
    pub to: f64,
    pub factor: f64,
    pub start: f64,
    pub end: f64,
}

/// The validated configuration: everything the solver needs, checked once.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Config {
    pub name: String,
    pub fd: Greenshields,
    pub length: f64,
    pub cells: usize,
    pub dx: f64,
    pub ring: bool,
    pub segments: Vec<Segment>,
    pub shift: Range,
    pub noise: f64,
    pub avs: Vec<AvConfig>,
    /// Horizon actually simulated: `episode_steps * control_dt`.
    pub horizon: f64,
    pub cfl: f64,
    /// PDE time step; V_max dt / dx <= cfl.
    pub dt: f64,
    pub substeps: usize,
    pub control_dt: f64,
    pub episode_steps: u32,
    pub save_every: f64,
    /// PDE steps simulated at reset before the episode starts (`[time] warmup` / dt).
    pub warmup_steps: usize,
    pub sensors: usize,
    /// The frame the observation's density bins are measured in (`[control] frame`).
    pub frame: ObsFrame,
    pub weights: [f64; 3],
    /// The reward's deviation term and its optional delay / fuel terms.
    pub reward: RewardSpec,
    /// SI scales of the scenario's units (fuel model).
    pub physical: Physical,
    /// Factors from normalized step metrics to the episode summary's units.
    pub units: Units,
    pub inflow: Option<Profile>,
    pub outflow: Option<Profile>,
    pub zones: Vec<Zone>,
    /// The traffic model and its validated parameters.
    pub model: Model,
    /// The vehicle labels of the per-vehicle metrics (`[vehicles]`).
    pub vehicles: crate::vehicles::VehicleSpec,
}

/// The validated traffic model of a scenario.
#[derive(Clone, Debug, PartialEq)]
pub(crate) enum Model {
    /// LWR with `Config::fd` (Greenshields).
    Lwr,
    /// ARZ with relaxation.
    Arz(crate::arz::road::ArzModel),
}

/// A validated scenario (cheap to clone: the configuration is shared).
#[derive(Clone, Debug, PartialEq)]
pub struct Scenario {
    raw: RawScenario,
    origin: String,
    cfg: Arc<Config>,
}

struct Check<'a> {
    origin: &'a str,
}

impl Check<'_> {
    fn err(
        &self,
        field: impl Into<String>,
        value: impl fmt::Display,
        expected: impl Into<String>,
    ) -> ConfigError {
        ConfigError::Invalid {
            origin: self.origin.to_string(),
            field: field.into(),
            value: value.to_string(),
            expected: expected.into(),
        }
    }
    fn finite(&self, field: &str, v: f64) -> Result<f64, ConfigError> {
        if v.is_finite() {
            Ok(v)
        } else {
            Err(self.err(field, v, "a finite number"))
        }
    }
    fn positive(&self, field: &str, v: f64) -> Result<f64, ConfigError> {
        if v.is_finite() && v > 0.0 {
            Ok(v)
        } else {
            Err(self.err(field, v, "a finite number > 0"))
        }
    }
    fn within(&self, field: &str, v: f64, lo: f64, hi: f64) -> Result<f64, ConfigError> {
        if v.is_finite() && v >= lo && v <= hi {
            Ok(v)
        } else {
            Err(self.err(field, v, format!("a number in [{lo}, {hi}]")))
        }
    }
    fn range(&self, field: &str, r: [f64; 2], lo: f64, hi: f64) -> Result<Range, ConfigError> {
        let shown = format!("[{}, {}]", r[0], r[1]);
        if !(r[0].is_finite() && r[1].is_finite() && r[0] <= r[1] && r[0] >= lo && r[1] <= hi) {
            return Err(self.err(
                field,
                shown,
                format!("[lo, hi] with {lo} <= lo <= hi <= {hi}"),
            ));
        }
        Ok(Range { lo: r[0], hi: r[1] })
    }
}

/// Finds the `[table]` header that precedes byte offset `at`, to name the table of a parse error.
fn table_at(text: &str, at: usize) -> Option<String> {
    // Include the line the error points at: a missing key points at its table's header.
    let at = at.min(text.len());
    let end = text[at..].find('\n').map_or(text.len(), |k| at + k);
    let head = text.get(..end)?;
    head.lines()
        .rev()
        .map(str::trim)
        .find(|l| l.starts_with('['))
        .map(|l| l.to_string())
}

/// A bound on the cells a vehicle label crosses in one PDE step, for the reward's bounds: with
/// the CFL condition a face passes less than the mass of its upstream cell, so a label moves
/// less than two cells per step on the plain grid; the AV cells, which can pass a region's whole
/// content in one step, are allowed twice that.
const LABEL_CELLS_PER_STEP: f64 = 4.0;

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

fn validate(raw: &RawScenario, origin: &str) -> Result<Config, ConfigError> {
    let c = Check { origin };
    if raw.name.trim().is_empty() {
        return Err(c.err("name", "\"\"", "a non-empty name"));
    }
    // [road]
    let r = &raw.road;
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

    // [initial]
    let profile = profile_segments(&c, &raw.initial, length, rho_max)?;
    let segs = &raw.initial.segments;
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
    let shift = match raw.initial.shift_range {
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
    let noise = match raw.initial.noise {
        None => 0.0,
        Some(v) => c.within("initial.noise", v, 0.0, rho_max)?,
    };

    // [[av]]
    let is_arz = raw.model.as_ref().is_some_and(|m| m.kind == ModelKind::Arz);
    let mut avs = Vec::with_capacity(raw.av.len());
    for (i, a) in raw.av.iter().enumerate() {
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

    // [time] and [control]
    let t = &raw.time;
    let horizon_req = c.positive("time.horizon", t.horizon)?;
    if !(t.cfl.is_finite() && t.cfl > 0.0 && t.cfl < 1.0) {
        return Err(c.err(
            "time.cfl",
            t.cfl,
            "a CFL number in (0, 1): V_max dt / dx <= cfl < 1",
        ));
    }
    let cfl = t.cfl;
    let model = validate_model(&c, raw.model.as_ref(), v_max, rho_max, cfl)?;
    // The CFL bound uses the largest characteristic speed of the model: V_max for LWR, and
    // max(V_max, p(rho_max)) on the ARZ invariant domain.
    let dt_max = match &model {
        Model::Lwr => cfl * dx / v_max,
        Model::Arz(m) => m.params.fixed_dt(dx),
    };
    let ctl = raw.control.clone().unwrap_or_default();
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

    // [physical]
    let ph = raw.physical.clone().unwrap_or_default();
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

    // [inflow], [outflow]
    let profile = |name: &str, p: &Option<RawProfile>| -> Result<Option<Profile>, ConfigError> {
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
                    let fk =
                        c.within(&format!("{name}.points[{k}].flux"), q.flux, 0.0, f64::MAX)?;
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
    };
    let inflow = profile("inflow", &raw.inflow)?;
    let outflow = profile("outflow", &raw.outflow)?;
    if is_arz {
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
    }

    // [capacity]
    let mut zones = Vec::new();
    if let Some(cap) = &raw.capacity {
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

    // [vehicles]
    let vehicles = validate_vehicles(
        &c,
        raw.vehicles.as_ref(),
        &VehicleInputs {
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
        weights,
        reward,
        physical,
        units: Units::new(&fd, length, control_dt, &physical),
        inflow,
        outflow,
        zones,
        model,
        vehicles,
    })
}

/// What `[vehicles]` is validated against.
struct VehicleInputs<'a> {
    fd: &'a Greenshields,
    length: f64,
    ring: bool,
    segments: &'a [Segment],
    physical: &'a Physical,
    dt: f64,
    substeps: usize,
    control_dt: f64,
    /// Warm-up and horizon: how long an entrance queue can grow.
    t_total: f64,
    inflow: Option<&'a Profile>,
}

/// Validates `[vehicles]` (absent: every default). See [`crate::vehicles`] and docs/scenarios.md.
fn validate_vehicles(
    c: &Check<'_>,
    raw: Option<&RawVehicles>,
    v: &VehicleInputs<'_>,
) -> Result<crate::vehicles::VehicleSpec, ConfigError> {
    use crate::vehicles::{MAX_LABELS, MAX_LIVE_LABELS, MIN_LABELS, VehicleSpec};
    let raw = raw.cloned().unwrap_or_default();
    // Vehicles per mass unit (density unit x length unit) of `[physical]`.
    let ph = v.physical;
    let per_mass = ph.rho_max * ph.length / (v.fd.rho_max * v.length);
    // The road mass of the initial data with every range at its middle (no shift, no noise).
    let nominal: f64 = v
        .segments
        .iter()
        .map(|s| 0.5 * (s.rho.lo + s.rho.hi) * (s.to - s.from))
        .sum();
    let count = match raw.count {
        None => ((nominal * per_mass).round() as usize).clamp(MIN_LABELS, MAX_LABELS),
        Some(k) if (MIN_LABELS as i64..=MAX_LABELS as i64).contains(&k) => k as usize,
        Some(k) => {
            return Err(c.err(
                "vehicles.count",
                k,
                format!(
                    "an integer in [{MIN_LABELS}, {MAX_LABELS}] (the number of vehicle labels; by \
                     default the vehicles on the road at reset, {} here)",
                    ((nominal * per_mass).round() as usize).clamp(MIN_LABELS, MAX_LABELS)
                ),
            ));
        }
    };
    // h in whole PDE steps: explicit (rounded to the nearest whole step), or the step count
    // nearest to DEFAULT_SPEED_INTERVAL_S of `[physical]` time; at least one step, at most half
    // the control interval.
    let half = v.substeps / 2;
    let speed_steps = match raw.speed_interval {
        Some(h) => {
            if !h.is_finite() || h < v.dt * (1.0 - 1e-9) {
                return Err(c.err(
                    "vehicles.speed_interval",
                    h,
                    format!(
                        "at least one PDE time step, dt = {} (a whole number of steps; 2 h at \
                         most the control interval {})",
                        v.dt, v.control_dt
                    ),
                ));
            }
            if 2.0 * h > v.control_dt * (1.0 + 1e-9) || half == 0 {
                return Err(c.err(
                    "vehicles.speed_interval",
                    h,
                    format!(
                        "at most half the control interval, {} (speeds at t - 2h, t - h and t \
                         of a control step; dt = {}{})",
                        0.5 * v.control_dt,
                        v.dt,
                        if half == 0 {
                            ", and the control interval holds a single PDE step: set \
                             control.interval to at least 2 dt"
                        } else {
                            ""
                        }
                    ),
                ));
            }
            ((h / v.dt).round() as usize).clamp(1, half)
        }
        None => {
            let secs = (ph.length / v.length) / (ph.v_max / v.fd.v_max);
            let steps = (crate::vehicles::DEFAULT_SPEED_INTERVAL_S / (v.dt * secs)).round();
            (steps.max(1.0) as usize).min(half.max(1))
        }
    };
    // Open roads: a fixed spacing, from the nominal initial mass (one `[physical]` vehicle per
    // label on a road that starts empty), so that the live labels are bounded once.
    let open_spacing = if nominal > 0.0 {
        nominal / count as f64
    } else {
        1.0 / per_mass
    };
    let (road_capacity, trip_capacity) = if v.ring {
        (count, 0)
    } else {
        let road_max = v.fd.rho_max * v.length;
        let demand_max = match v.inflow {
            None => 0.0,
            Some(Profile::Points(p)) => p.iter().map(|q| q.1).fold(0.0, f64::max),
            Some(Profile::Random { hi, .. }) => *hi,
            Some(Profile::Initial) => v.fd.v_max * v.fd.rho_max,
        };
        let queue_max = demand_max * v.t_total;
        let road = (road_max / open_spacing).ceil() + 2.0;
        let live = ((road_max + queue_max) / open_spacing).ceil() + 2.0;
        if live.is_nan() || live > MAX_LIVE_LABELS as f64 {
            return Err(c.err(
                "vehicles.count",
                count,
                format!(
                    "fewer labels: on this open road up to {live:.0} labels can be live at once \
                     (a jam-full road and the largest entrance queue the demand can build, at \
                     {open_spacing} mass units per label), and at most {MAX_LIVE_LABELS} are \
                     tracked"
                ),
            ));
        }
        (road as usize, live as usize)
    };
    Ok(VehicleSpec {
        count,
        speed_steps,
        open_spacing,
        road_capacity,
        trip_capacity,
    })
}

/// Validates `[model]` (absent: LWR).
fn validate_model(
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
    let d = crate::arz::ArzSpec::default();
    let spec = crate::arz::ArzSpec {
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
        1 => crate::arz::Order::First,
        2 => crate::arz::Order::Second,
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
            (amplitude > 0.0).then_some(crate::arz::noise::NoiseSpec {
                amplitude,
                modes,
                corr_time,
            })
        }
    };
    Ok(Model::Arz(crate::arz::road::ArzModel {
        params,
        order,
        noise,
    }))
}

impl Scenario {
    /// Parses and validates a scenario; `origin` (a file name) prefixes every error.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Scenario, ConfigError> {
        let raw: RawScenario = toml::from_str(text).map_err(|e| {
            let table = e.span().and_then(|s| table_at(text, s.start));
            let mut message = e.message().trim().to_string();
            if let Some(t) = table {
                message = format!("in table {t}: {message}");
            } else {
                message = format!("at top level: {message}");
            }
            if let Some(span) = e.span() {
                let line = text[..span.start.min(text.len())].matches('\n').count() + 1;
                let snippet = text.lines().nth(line - 1).unwrap_or("").trim();
                message = format!("line {line} (`{snippet}`), {message}");
            }
            ConfigError::Parse {
                origin: origin.to_string(),
                message,
            }
        })?;
        Scenario::from_raw(raw, origin)
    }

    fn from_raw(raw: RawScenario, origin: &str) -> Result<Scenario, ConfigError> {
        let cfg = validate(&raw, origin)?;
        Ok(Scenario {
            raw,
            origin: origin.to_string(),
            cfg: Arc::new(cfg),
        })
    }

    /// Loads a built-in scenario by name, or a scenario file by path.
    pub fn load(name_or_path: &str) -> Result<Scenario, ConfigError> {
        if let Some((name, text)) = BUILTINS.iter().find(|(n, _)| *n == name_or_path) {
            return Scenario::from_toml_str(text, &format!("scenarios/{name}.toml (built-in)"));
        }
        let path = std::path::Path::new(name_or_path);
        if path.is_file() {
            // Reading the scenario file is the only IO this crate does.
            let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Io {
                origin: name_or_path.to_string(),
                message: e.to_string(),
            })?;
            if let Ok(table) = text.parse::<toml::Table>()
                && table.contains_key("data")
            {
                return Err(ConfigError::Invalid {
                    origin: name_or_path.to_string(),
                    field: "data".to_string(),
                    value: "(a table)".to_string(),
                    expected: "a scenario without a [data] table here: data-driven scenarios \
                               are resolved by the `learner` tool (server::ngsim_scenario), as \
                               sim reads no data files"
                        .to_string(),
                });
            }
            return Scenario::from_toml_str(&text, name_or_path);
        }
        if name_or_path.ends_with(".toml") || name_or_path.contains(std::path::MAIN_SEPARATOR) {
            return Err(ConfigError::Io {
                origin: name_or_path.to_string(),
                message: "no such file".to_string(),
            });
        }
        Err(ConfigError::UnknownScenario {
            name: name_or_path.to_string(),
            known: BUILTIN_NAMES.join(", "),
        })
    }

    /// The built-in scenario names; "shockwave" first, the default.
    pub fn builtin_names() -> &'static [&'static str] {
        BUILTIN_NAMES
    }

    /// Serializes the scenario; [`Scenario::from_toml_str`] reads it back to an equal scenario.
    pub fn to_toml_string(&self) -> String {
        toml::to_string(&self.raw).unwrap_or_else(|e| format!("# cannot serialize scenario: {e}\n"))
    }

    /// The scenario's name.
    pub fn name(&self) -> &str {
        &self.cfg.name
    }

    /// Where it was read from (a path or `scenarios/<name>.toml (built-in)`).
    pub fn origin(&self) -> &str {
        &self.origin
    }

    /// Number of AVs.
    pub fn n_avs(&self) -> usize {
        self.cfg.avs.len()
    }

    /// The same road, initial data and time settings, without any AV (the `--no-av` case).
    pub fn without_avs(&self) -> Scenario {
        let mut raw = self.raw.clone();
        raw.av.clear();
        self.rebuilt(raw)
    }

    /// The same scenario with reward weights [w1, w2, w3].
    pub fn with_reward_weights(&self, w: [f64; 3]) -> Scenario {
        let mut raw = self.raw.clone();
        raw.control
            .get_or_insert_with(RawControl::default)
            .reward_weights = Some(w);
        self.rebuilt(raw)
    }

    /// The same scenario with the whole reward `spec` (weights, deviation form, delay and fuel
    /// weights).
    pub fn with_reward(&self, spec: &RewardSpec) -> Scenario {
        let mut raw = self.raw.clone();
        let ctl = raw.control.get_or_insert_with(RawControl::default);
        ctl.reward_weights = Some(spec.weights);
        ctl.deviation = Some(spec.deviation);
        ctl.delay_weight = (spec.delay != 0.0).then_some(spec.delay);
        ctl.fuel_weight = (spec.fuel != 0.0).then_some(spec.fuel);
        self.rebuilt(raw)
    }

    fn rebuilt(&self, raw: RawScenario) -> Scenario {
        match validate(&raw, &self.origin) {
            Ok(cfg) => Scenario {
                raw,
                origin: self.origin.clone(),
                cfg: Arc::new(cfg),
            },
            // Removing AVs or changing finite weights cannot invalidate a valid scenario; a
            // non-finite weight keeps the previous configuration.
            Err(_) => self.clone(),
        }
    }

    /// Observation length of one env: sensor bins + 2 per AV.
    pub fn obs_dim(&self) -> usize {
        self.cfg.sensors + 2 * self.cfg.avs.len()
    }

    /// Action length of one env: one desired speed per AV.
    pub fn act_dim(&self) -> usize {
        self.cfg.avs.len()
    }

    /// Free-flow speed V_max in the scenario's units.
    pub fn v_max(&self) -> f64 {
        self.cfg.fd.v_max
    }

    /// Jam density rho_max in the scenario's units.
    pub fn rho_max(&self) -> f64 {
        self.cfg.fd.rho_max
    }

    /// Road length.
    pub fn length(&self) -> f64 {
        self.cfg.length
    }

    /// Number of cells.
    pub fn cells(&self) -> usize {
        self.cfg.cells
    }

    /// True on a ring road.
    pub fn is_ring(&self) -> bool {
        self.cfg.ring
    }

    /// Each AV's configured desired speed as a fraction of V_max (the "no policy" action).
    pub fn av_speeds(&self) -> Vec<f64> {
        self.cfg
            .avs
            .iter()
            .map(|a| a.speed / self.cfg.fd.v_max)
            .collect()
    }

    /// Reward weights [w1, w2, w3].
    pub fn reward_weights(&self) -> [f64; 3] {
        self.cfg.weights
    }

    /// The whole reward: weights, deviation form, delay and fuel weights.
    pub fn reward(&self) -> RewardSpec {
        self.cfg.reward
    }

    /// SI scales of the scenario's units (used by the fuel model).
    pub fn physical(&self) -> Physical {
        self.cfg.physical
    }

    /// True on an open road whose upstream boundary is a demand (`[inflow]`), i.e. with an
    /// entrance queue.
    pub fn has_entrance_queue(&self) -> bool {
        !self.cfg.ring && self.cfg.inflow.is_some()
    }

    /// Bounds `[lo, hi]` of one step's reward in this scenario: the weights of
    /// [`crate::StepMetrics::reward_range`] (min flux, ego speed, deviation, the deviation bounded
    /// by the TV's [0, cells], which also holds the std's [0, 1]), plus the delay and fuel terms
    /// when weighted. Conservative on purpose: the learner refuses batches outside it.
    pub fn reward_range(&self) -> (f64, f64) {
        let cfg = &self.cfg;
        // A vehicle label moves less than `LABEL_CELLS_PER_STEP` cells per PDE step (see
        // below), so its speed is below that many dx / dt and the std across vehicles below
        // half of it (in units of V_max); the TV's [0, cells] usually holds it already.
        let v_label = LABEL_CELLS_PER_STEP * cfg.dx / cfg.dt;
        let dev_max = cfg
            .cells
            .max((0.5 * v_label / cfg.fd.v_max).ceil() as usize);
        let (mut lo, mut hi) = crate::StepMetrics::reward_range(&cfg.weights, dev_max);
        let spec = cfg.reward;
        // The entrance queue / (rho_max L) can hold at most what arrived over the warm-up and
        // the episode.
        let t_total = cfg.horizon + cfg.warmup_steps as f64 * cfg.dt;
        let queue = if self.has_entrance_queue() {
            let d_max = match &cfg.inflow {
                Some(Profile::Points(p)) => p.iter().map(|q| q.1).fold(0.0, f64::max),
                Some(Profile::Random { hi, .. }) => *hi,
                _ => cfg.fd.v_max * cfg.fd.rho_max,
            };
            d_max * t_total / (cfg.fd.rho_max * cfg.length)
        } else {
            0.0
        };
        let mut add = |w: f64, max: f64| {
            let (x, y): (f64, f64) = (0.0, -w * max);
            lo += x.min(y);
            hi += x.max(y);
        };
        // Delay rate: (sum rho (1 - v / V_max) dx + queue) / (rho_max L) <= 1 + queue.
        if spec.delay != 0.0 {
            add(spec.delay, 1.0 + queue);
        }
        // Fuel rate, per vehicle label: each label at most at the label speed bound with the
        // largest acceleration it allows (that speed gained over h), the labels holding at
        // most a jam-full road, the queue and one spacing of round-up, against the jam-full
        // road cruising at V_max.
        if spec.fuel != 0.0 {
            let ph = &cfg.physical;
            let secs = (ph.length / cfg.length) / (ph.v_max / cfg.fd.v_max);
            let m_per_len = ph.length / cfg.length;
            let v_max_si = v_label * m_per_len / secs;
            let h_si = cfg.vehicles.speed_steps as f64 * cfg.dt * secs;
            let a_max = v_max_si / h_si;
            let fm = crate::FuelModel::LIGHT_VEHICLE;
            let f_ref = fm.rate(ph.v_max, 0.0);
            let road = cfg.fd.rho_max * cfg.length;
            let spacing = if cfg.ring {
                road / crate::vehicles::MIN_LABELS as f64
            } else {
                cfg.vehicles.open_spacing
            };
            let labels = (road + queue * road + spacing) / road;
            add(spec.fuel, labels * fm.rate(v_max_si, a_max) / f_ref);
        }
        (lo, hi)
    }

    /// `[vehicles] count`, validated: M, the number of vehicle labels (ring: over the road's
    /// mass; open road: over the nominal initial road's, see `sim::vehicles`).
    pub fn vehicle_count(&self) -> usize {
        self.cfg.vehicles.count
    }

    /// `[vehicles] speed_interval`, validated: h, the interval a vehicle's speed is measured
    /// over, a whole number of PDE steps (scenario time units).
    pub fn speed_interval(&self) -> f64 {
        self.cfg.vehicles.speed_steps as f64 * self.cfg.dt
    }

    /// Control steps per episode (the time limit).
    pub fn episode_steps(&self) -> u32 {
        self.cfg.episode_steps
    }

    /// Simulated time per control step.
    pub fn control_interval(&self) -> f64 {
        self.cfg.control_dt
    }

    /// PDE substeps per control step.
    pub fn substeps(&self) -> usize {
        self.cfg.substeps
    }

    /// PDE time step.
    pub fn dt(&self) -> f64 {
        self.cfg.dt
    }

    /// Simulated episode length (`episode_steps * control_interval`).
    pub fn horizon(&self) -> f64 {
        self.cfg.horizon
    }

    /// Number of observation sensor bins.
    pub fn sensors(&self) -> usize {
        self.cfg.sensors
    }

    /// PDE steps simulated at every reset before the episode starts (`[time] warmup` / dt).
    pub fn warmup_steps(&self) -> usize {
        self.cfg.warmup_steps
    }

    /// The frame the observation's density bins are measured in (`[control] frame`).
    pub fn obs_frame(&self) -> crate::ObsFrame {
        self.cfg.frame
    }

    /// The equilibrium speed of a uniform road at density `rho` (both normalized: rho / rho_max
    /// in [0, 1], speed / V_max): the Greenshields speed 1 - rho for LWR. This is the speed
    /// the FollowerStopper baseline commands.
    pub fn equilibrium_speed(&self, rho: f64) -> f64 {
        let r = rho.clamp(0.0, 1.0);
        match &self.cfg.model {
            Model::Lwr => 1.0 - r,
            Model::Arz(m) => m.params.v_eq(r * m.params.rho_max) / m.params.v_max,
        }
        .clamp(0.0, 1.0)
    }

    /// The traffic model: `[model] kind`.
    pub fn model_kind(&self) -> ModelKind {
        match self.cfg.model {
            Model::Lwr => ModelKind::Lwr,
            Model::Arz(_) => ModelKind::Arz,
        }
    }

    /// The validated ARZ parameters, for an ARZ scenario.
    pub fn arz_params(&self) -> Option<&crate::arz::ArzParams> {
        match &self.cfg.model {
            Model::Lwr => None,
            Model::Arz(m) => Some(&m.params),
        }
    }

    pub(crate) fn config(&self) -> &Config {
        &self.cfg
    }
}

impl Default for Scenario {
    /// The default built-in scenario, `shockwave`.
    fn default() -> Scenario {
        Scenario::load(BUILTIN_NAMES[0]).expect("built-in scenarios are valid (tested)")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtins_load_and_round_trip() {
        for name in Scenario::builtin_names() {
            let s = Scenario::load(name).unwrap_or_else(|e| panic!("{name}: {e}"));
            assert_eq!(s.name(), *name);
            let back = Scenario::from_toml_str(&s.to_toml_string(), "round-trip").unwrap();
            assert_eq!(back.cfg, s.cfg, "{name}");
        }
        assert_eq!(Scenario::builtin_names()[0], "shockwave");
    }

    /// `[vehicles]` defaults: about the vehicles on the road at reset, h the whole PDE steps
    /// nearest 0.3 s, and on open roads buffers for every label that can be live at once.
    #[test]
    fn vehicle_label_defaults_of_the_builtins() {
        for name in Scenario::builtin_names() {
            let s = Scenario::load(name).unwrap();
            let v = s.cfg.vehicles;
            assert!((crate::vehicles::MIN_LABELS..=crate::vehicles::MAX_LABELS).contains(&v.count));
            assert!(
                v.speed_steps >= 1 && 2 * v.speed_steps <= s.cfg.substeps,
                "{name}"
            );
            assert!(v.trip_capacity < 100_000, "{name}: {v:?}");
        }
        let r = Scenario::load("ring-stopgo").unwrap();
        // 0.45 of a 1 km ring of 7.5 m vehicles: 60; dt = 0.1 s, so h = 3 steps.
        assert_eq!((r.vehicle_count(), r.cfg.vehicles.speed_steps), (60, 3));
        assert_eq!(r.cfg.vehicles.road_capacity, 60);
    }

    #[test]
    fn shockwave_defaults() {
        let s = Scenario::load("shockwave").unwrap();
        assert_eq!(s.cells(), 200);
        assert_eq!(s.n_avs(), 1);
        assert_eq!(s.obs_dim(), 52);
        assert_eq!(s.act_dim(), 1);
        assert_eq!(s.substeps(), 10);
        assert_eq!(s.reward_weights(), [0.2, 0.3, 0.5]);
        assert!(s.v_max() * s.dt() / (s.length() / s.cells() as f64) <= s.cfg.cfl + 1e-12);
    }

    #[test]
    fn without_avs_and_weights() {
        let s = Scenario::load("shockwave").unwrap();
        let n = s.without_avs();
        assert_eq!(n.n_avs(), 0);
        assert_eq!(n.obs_dim(), 50);
        assert_eq!(n.act_dim(), 0);
        let w = s.with_reward_weights([0.9, 0.0, 0.1]);
        assert_eq!(w.reward_weights(), [0.9, 0.0, 0.1]);
        let back = Scenario::from_toml_str(&w.to_toml_string(), "x").unwrap();
        assert_eq!(back.reward_weights(), [0.9, 0.0, 0.1]);
    }

    #[test]
    fn profile_interpolates() {
        let p = Profile::Points(vec![(0.0, 1.0), (1.0, 3.0)]);
        assert_eq!(p.value(-1.0, &[]), 1.0);
        assert_eq!(p.value(0.5, &[]), 2.0);
        assert_eq!(p.value(2.0, &[]), 3.0);
        let r = Profile::Random {
            every: 1.0,
            lo: 0.0,
            hi: 1.0,
            knots: 3,
        };
        assert_eq!(r.value(0.5, &[0.0, 1.0, 1.0]), 0.5);
        assert_eq!(r.value(10.0, &[0.0, 1.0, 0.25]), 0.25);
    }
}
