//! Data-driven scenarios: a scenario TOML with a `[data]` table naming a measured NGSIM site is
//! resolved here into a concrete [`sim::Scenario`] (the `sim` crate reads no data files).
//!
//! Units of the resolved scenario: lengths in metres, times in seconds, speeds in m/s
//! (`v_max` = the reference free speed V_f), density normalized by the reference jam density
//! (`rho_max` = 1), so fluxes are in (rho / rho_jam) m/s; V_f and rho_jam come from the
//! least-squares Greenshields fit of the site (`ngsim::Site::fit_greenshields`) unless given.
//!
//! What is taken from the data (columns are 5 s time bins, read as snapshots at t = c dt):
//! - road: the space bins `data.rows` (inclusive; by default all), length = their number x 20 ft;
//! - initial density: the measured profile at the start column, / rho_jam, clipped to [0, 1],
//!   given as `[initial] profile` (sim resamples it conservatively onto the cells);
//! - upstream demand D_in(t) (`demand = "density"`, the default): the Greenshields demand of
//!   the measured density rho_0 of the first used row, D(rho_0) = f(rho_0) below rho_c =
//!   rho_jam / 2, else the capacity V_f rho_jam / 4; with `demand = "flow"`: its measured flow
//!   / rho_jam (the scenario's flux units), capped at capacity. The upstream face then passes
//!   min(D_in, S(rho_1)) (Godunov supply/demand, Lebacque 1996);
//! - downstream supply S_out(t): from the measured density rho_N of the last used row, the
//!   supply of the Greenshields diagram, S(rho_N) = f(rho_N) if rho_N > rho_c, else the
//!   capacity; the downstream face passes min(D(rho_N_model), S_out).
//!
//! Demand and supply from the measured boundary densities are the standard boundary treatment
//! of first-order models (Lebacque 1996, "The Godunov scheme and what it means for first order
//! traffic flow models"; Strub & Bayen 2006, "Weak formulation of boundary conditions for scalar
//! conservation laws"): a congested measured boundary lets the model's queue stand. Measured
//! flow as demand forces free flow at the upstream end whenever the measured boundary is
//! congested (docs/ngsim.md, "Replay", compares the two).
//!
//! Both profiles are the `[inflow]`/`[outflow]` piecewise-linear `points` of sim, one point per
//! time bin, so a resolved scenario is an ordinary sim scenario: it serializes to TOML for the
//! workers, who never see the data files.

use std::path::{Path, PathBuf};

use ngsim::{GreenshieldsFit, Reference, Site, SiteSpec};
use serde::{Deserialize, Serialize};
use sim::{ConfigError, Scenario};

/// Data-driven scenarios shipped in `scenarios/` and known by name.
pub const BUILTINS: &[(&str, &str)] = &[
    (
        "ngsim-us101",
        include_str!("../../scenarios/ngsim-us101.toml"),
    ),
    ("ngsim-i80", include_str!("../../scenarios/ngsim-i80.toml")),
];

/// Width of a density bin of the `fit = "binned"` reference, veh/km (as in docs/ngsim.md).
pub const BINNED_FIT_WIDTH: f64 = 10.0;
/// Fewest space-time bins a density bin needs in the `fit = "binned"` reference.
pub const BINNED_FIT_MIN_COUNT: usize = 20;
/// Km/h per m/s.
const KMH_PER_MS: f64 = 3.6;

/// The repository root the built-in scenarios' relative `data.dir` is taken from (the workspace
/// this binary was built from).
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("."))
}

/// The one entry point scenarios are loaded through (the `learner` tools, the Python package),
/// once, before anything starts: a data scenario (a built-in such as `ngsim-us101`, or a file with a `[data]` table)
/// is resolved here into a plain sim scenario; any other name or path is `sim::Scenario::load`'s.
/// Everything downstream (the training loop, the service, the workers) takes the loaded
/// scenario.
pub fn load(name_or_path: &str) -> Result<Scenario, ConfigError> {
    resolve_name(name_or_path).unwrap_or_else(|| Scenario::load(name_or_path))
}

/// The scenario of a run, loaded once: [`load`] of `train.scenario` with the run's reward
/// applied (`TrainConfig::scenario_for_training`) and pinned into `train`, so the run's
/// config.toml and every checkpoint's TrainConfig state the whole reward it trains on, including
/// what the scenario left to defaults. Both training paths and the Python package start here;
/// `learner::Trainer::new` applies the same reward again, which a pinned config makes a no-op.
pub fn load_for_run(train: &mut learner::TrainConfig) -> Result<Scenario, ConfigError> {
    let scenario = train.scenario_for_training(load(&train.scenario)?);
    train.pin_reward(&scenario.reward());
    Ok(scenario)
}

/// A data scenario resolved: `None` unless `name_or_path` is one.
pub fn resolve_name(name_or_path: &str) -> Option<Result<Scenario, ConfigError>> {
    let source = data_source(name_or_path)?;
    Some(source.and_then(|(text, origin)| resolve_str(&text, &origin).map(|r| r.scenario)))
}

/// The text and origin of a data scenario: a built-in name (`ngsim-us101`, `ngsim-i80`) or a
/// TOML file with a top-level `data` key. `None` for anything else (sim handles it).
pub fn data_source(name_or_path: &str) -> Option<Result<(String, String), ConfigError>> {
    if let Some((name, text)) = BUILTINS.iter().find(|(n, _)| *n == name_or_path) {
        return Some(Ok((
            text.to_string(),
            format!("scenarios/{name}.toml (built-in)"),
        )));
    }
    let path = Path::new(name_or_path);
    if !path.is_file() {
        return None;
    }
    let text = std::fs::read_to_string(path).ok()?;
    let table = text.parse::<toml::Table>().ok()?;
    table
        .contains_key("data")
        .then(|| Ok((text, name_or_path.to_string())))
}

// ---------------------------------------------------------------------------------------------
// The data scenario file.

/// A data scenario file as written (`scenarios/ngsim-*.toml`); documented in docs/scenarios.md.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DataScenarioFile {
    /// Scenario name.
    pub name: String,
    /// Free text.
    #[serde(default)]
    pub description: Option<String>,
    /// Which data, which window, which grid.
    pub data: DataTable,
    /// AVs, upstream to downstream (positions in metres from the upstream end).
    #[serde(default)]
    pub av: Vec<DataAv>,
    /// Observation and reward settings.
    #[serde(default)]
    pub control: Option<DataControl>,
}

/// The `[data]` table.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DataTable {
    /// `"us101"` or `"i80"`.
    pub site: String,
    /// Directory of the NGSIM files: absolute, or relative to the repository root.
    pub dir: String,
    /// Start of the window, seconds after the first time bin (rounded down to a time bin).
    pub start: f64,
    /// Length of the window, seconds; start + horizon must stay within the recording.
    pub horizon: f64,
    /// Space bins used, `[first, last]` (0-based, inclusive); default: all.
    #[serde(default)]
    pub rows: Option<[i64; 2]>,
    /// The Greenshields reference: `"plain"` (default) or `"binned"` least squares on the site.
    #[serde(default)]
    pub fit: Option<String>,
    /// Or an explicit reference instead of a fit.
    #[serde(default)]
    pub reference: Option<ReferenceTable>,
    /// Upstream demand D_in(t): `"density"` (default: the Greenshields demand of the measured
    /// density of the first row) or `"flow"` (its measured flow, capped at capacity).
    #[serde(default)]
    pub demand: Option<String>,
    /// Cells of the simulated road; default: one per space bin used.
    #[serde(default)]
    pub cells: Option<i64>,
    /// CFL number (default 0.9).
    #[serde(default)]
    pub cfl: Option<f64>,
    /// Control interval, seconds (default: one time bin, 5 s).
    #[serde(default)]
    pub interval: Option<f64>,
    /// Recording interval of `learner simulate`, seconds (default: one time bin).
    #[serde(default)]
    pub save_every: Option<f64>,
}

/// An explicit normalization reference.
#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReferenceTable {
    /// V_f, km/h.
    pub free_speed_km_per_h: f64,
    /// rho_jam, veh/km over all lanes.
    pub jam_density_veh_per_km: f64,
}

/// One `[[av]]` of a data scenario.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DataAv {
    /// Metres from the upstream end of the road.
    #[serde(default)]
    pub position: Option<f64>,
    /// Or drawn uniformly from this range (metres).
    #[serde(default)]
    pub position_range: Option<[f64; 2]>,
    /// Lane fraction left open next to the AV, in (0, 1).
    pub alpha: f64,
    /// Desired speed when no policy drives the AV, as a fraction of V_f (default 1).
    #[serde(default)]
    pub speed: Option<f64>,
}

/// The `[control]` table of a data scenario (the interval is `data.interval`, in seconds).
#[derive(Clone, Debug, PartialEq, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct DataControl {
    /// Observation density bins.
    #[serde(default)]
    pub sensors: Option<i64>,
    /// [w1, w2, w3].
    #[serde(default)]
    pub reward_weights: Option<[f64; 3]>,
}

/// A resolved data scenario and what it was made from (for `learner replay`).
#[derive(Clone, Debug)]
pub struct Resolved {
    /// The concrete sim scenario.
    pub scenario: Scenario,
    /// The site as loaded (NGSIM units, all rows and columns).
    pub site: Site,
    /// The site's layout.
    pub spec: SiteSpec,
    /// The normalization reference (V_f km/h, rho_jam veh/km).
    pub reference: Reference,
    /// The fit the reference came from, unless it was given explicitly.
    pub fit: Option<GreenshieldsFit>,
    /// Space bins used, inclusive.
    pub rows: (usize, usize),
    /// Time bins of the window, inclusive: the start column and the last one.
    pub cols: (usize, usize),
    /// Initial bins above rho_jam clipped to it.
    pub clipped: usize,
}

impl Resolved {
    /// V_f in km/h.
    pub fn free_speed_km_per_h(&self) -> f64 {
        self.reference.free_speed_km_per_h
    }
    /// rho_jam in veh/km.
    pub fn jam_density_veh_per_km(&self) -> f64 {
        self.reference.jam_density_veh_per_km
    }
}

/// Parses a data scenario file.
pub fn parse(text: &str, origin: &str) -> Result<DataScenarioFile, ConfigError> {
    toml::from_str(text).map_err(|e| {
        let mut message = e.message().trim().to_string();
        if let Some(span) = e.span() {
            let line = text[..span.start.min(text.len())].matches('\n').count() + 1;
            let snippet = text.lines().nth(line - 1).unwrap_or("").trim();
            message = format!("line {line} (`{snippet}`): {message}");
        }
        ConfigError::Parse {
            origin: origin.to_string(),
            message,
        }
    })
}

/// Parses and resolves a data scenario.
pub fn resolve_str(text: &str, origin: &str) -> Result<Resolved, ConfigError> {
    resolve(&parse(text, origin)?, origin)
}

fn invalid(
    origin: &str,
    field: &str,
    value: impl ToString,
    expected: impl Into<String>,
) -> ConfigError {
    ConfigError::Invalid {
        origin: origin.to_string(),
        field: field.to_string(),
        value: value.to_string(),
        expected: expected.into(),
    }
}

/// Where a `data.dir` points: absolute as given; relative from the repository root, or from the
/// current directory if the repository is not there (an installed binary).
pub fn data_dir(dir: &str) -> PathBuf {
    let p = Path::new(dir);
    if p.is_absolute() {
        return p.to_path_buf();
    }
    let in_repo = repo_root().join(p);
    if in_repo.is_dir() || !p.is_dir() {
        in_repo
    } else {
        p.to_path_buf()
    }
}

/// The serialized sim scenario (the schema of docs/scenarios.md).
#[derive(Serialize)]
struct SimFile<'a> {
    name: &'a str,
    #[serde(skip_serializing_if = "Option::is_none")]
    description: Option<&'a str>,
    road: SimRoad,
    initial: SimInitial,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    av: Vec<SimAv>,
    time: SimTime,
    control: SimControl,
    inflow: SimProfile,
    outflow: SimProfile,
    physical: SimPhysical,
}
/// `[physical]`: the SI scales the fuel model needs (V_f in m/s, the section in m, rho_jam per m).
#[derive(Serialize)]
struct SimPhysical {
    v_max: f64,
    length: f64,
    rho_max: f64,
}
#[derive(Serialize)]
struct SimRoad {
    length: f64,
    cells: i64,
    v_max: f64,
    rho_max: f64,
    boundary: &'static str,
}
#[derive(Serialize)]
struct SimInitial {
    profile: Vec<f64>,
}
#[derive(Serialize)]
struct SimAv {
    #[serde(skip_serializing_if = "Option::is_none")]
    position: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    position_range: Option<[f64; 2]>,
    alpha: f64,
    speed: f64,
}
#[derive(Serialize)]
struct SimTime {
    horizon: f64,
    cfl: f64,
    save_every: f64,
}
#[derive(Serialize)]
struct SimControl {
    interval: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    sensors: Option<i64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    reward_weights: Option<[f64; 3]>,
}
#[derive(Serialize)]
struct SimProfile {
    points: Vec<SimPoint>,
}
#[derive(Serialize)]
struct SimPoint {
    t: f64,
    flux: f64,
}

/// The layout of `data.site`.
pub fn site_spec(site: &str, origin: &str) -> Result<SiteSpec, ConfigError> {
    match site {
        "us101" => Ok(ngsim::US101),
        "i80" => Ok(ngsim::I80),
        other => Err(invalid(
            origin,
            "data.site",
            format!("\"{other}\""),
            "one of \"us101\", \"i80\" (the NGSIM sites of docs/ngsim.md)",
        )),
    }
}

/// Resolves a parsed data scenario against its data: every `[data]` error names the field.
///
/// The steps, each in a function of its own: the site's files, the time window and the rows,
/// the reference diagram (given or fitted), the grid and time settings, the measured initial
/// profile, the boundary profiles, the AVs; then the LWR scenario they make, read back through
/// [`Scenario::from_toml_str`] so that it is validated like any scenario file.
pub fn resolve(file: &DataScenarioFile, origin: &str) -> Result<Resolved, ConfigError> {
    let d = &file.data;
    let spec = site_spec(&d.site, origin)?;
    let site = load_site(d, &spec, origin)?;
    let (n_rows, n_cols) = site.shape();
    let (c0, c1) = window(d, &spec, n_cols, origin)?;
    let (r0, r1) = rows(d, n_rows, origin)?;
    let n_used = r1 - r0 + 1;
    let length = n_used as f64 * spec.dx_m;
    let (reference, fit) = reference_diagram(d, &site, origin)?;
    let v_max = reference.free_speed_km_per_h / KMH_PER_MS; // m/s
    let rho_jam = reference.jam_density_veh_per_km;
    let settings = settings(d, n_used, spec.dt_s, origin)?;

    // Initial profile: measured density at the start column, normalized, clipped to [0, 1].
    let rho_si = site
        .density
        .to_si()
        .map_err(|e| invalid(origin, "data.dir", &d.dir, format!("convertible data: {e}")))?;
    let q_si = site
        .flow
        .to_si()
        .map_err(|e| invalid(origin, "data.dir", &d.dir, format!("convertible data: {e}")))?;
    let mut clipped = 0;
    let profile: Vec<f64> = (r0..=r1)
        .map(|r| {
            let x = rho_si.get(r, c0) / rho_jam;
            if x > 1.0 {
                clipped += 1;
            }
            x.clamp(0.0, 1.0)
        })
        .collect();
    let measured = Measured {
        rho: &rho_si,
        q: &q_si,
        rows: (r0, r1),
        cols: (c0, c1),
        dt: spec.dt_s,
        v_max,
        rho_jam,
    };
    let (inflow, outflow) = boundaries(d, &measured, origin)?;
    let avs = avs(file, v_max, origin)?;
    let control = file.control.clone().unwrap_or_default();
    let sim_file = SimFile {
        name: &file.name,
        description: file.description.as_deref(),
        road: SimRoad {
            length,
            cells: settings.cells,
            v_max,
            rho_max: 1.0,
            boundary: "open",
        },
        initial: SimInitial { profile },
        av: avs,
        time: SimTime {
            horizon: d.horizon,
            cfl: settings.cfl,
            save_every: settings.save_every,
        },
        control: SimControl {
            interval: settings.interval,
            sensors: control.sensors,
            reward_weights: control.reward_weights,
        },
        inflow: SimProfile { points: inflow },
        outflow: SimProfile { points: outflow },
        physical: SimPhysical {
            v_max,
            length,
            rho_max: reference.jam_density_veh_per_km / 1000.0,
        },
    };
    let text = toml::to_string(&sim_file).map_err(|e| ConfigError::Parse {
        origin: origin.to_string(),
        message: format!("cannot write the resolved scenario: {e}"),
    })?;
    let scenario = Scenario::from_toml_str(&text, origin)?;
    Ok(Resolved {
        scenario,
        site,
        spec,
        reference,
        fit,
        rows: (r0, r1),
        cols: (c0, c1),
        clipped,
    })
}

/// The site's three NGSIM files from `data.dir`.
fn load_site(d: &DataTable, spec: &SiteSpec, origin: &str) -> Result<Site, ConfigError> {
    let bad = |field: &str, value: &dyn std::fmt::Display, expected: String| {
        invalid(origin, field, value, expected)
    };
    let dir = data_dir(&d.dir);
    if !dir.is_dir() {
        return Err(bad(
            "data.dir",
            &format!("\"{}\"", d.dir),
            format!(
                "a directory holding {}_{{Density,Velocity,Flow}}_Data.txt (relative paths are \
                 taken from the repository root {}); {} is not a directory",
                spec.prefix,
                repo_root().display(),
                dir.display()
            ),
        ));
    }
    Site::load(&dir, spec).map_err(|e| {
        bad(
            "data.dir",
            &format!("\"{}\"", d.dir),
            format!("NGSIM files that load: {e}"),
        )
    })
}

/// The time window `data.start`, `data.horizon`: columns c0..=c1, read as snapshots at
/// t = (c - c0) dt.
fn window(
    d: &DataTable,
    spec: &SiteSpec,
    n_cols: usize,
    origin: &str,
) -> Result<(usize, usize), ConfigError> {
    let bad = |field: &str, value: &dyn std::fmt::Display, expected: String| {
        invalid(origin, field, value, expected)
    };
    let dt = spec.dt_s;
    let t_last = (n_cols - 1) as f64 * dt;
    if !(d.start.is_finite() && d.start >= 0.0 && d.start <= t_last - dt) {
        return Err(bad(
            "data.start",
            &d.start,
            format!(
                "a time in [0, {}] s: the {} recording has {n_cols} time bins of {dt} s (the \
                 last one at {t_last} s) and the window needs at least one step after the start",
                t_last - dt,
                spec.name
            ),
        ));
    }
    let c0 = (d.start / dt + 1e-9).floor() as usize;
    let start = c0 as f64 * dt;
    if !(d.horizon.is_finite() && d.horizon > 0.0 && start + d.horizon <= t_last * (1.0 + 1e-12)) {
        return Err(bad(
            "data.horizon",
            &d.horizon,
            format!(
                "a length in (0, {}] s: start ({start} s) + horizon must stay within the \
                 recording, whose last time bin is at {t_last} s",
                t_last - start
            ),
        ));
    }
    let steps = ((d.horizon / dt) - 1e-9).ceil().max(1.0) as usize;
    let c1 = (c0 + steps).min(n_cols - 1);
    Ok((c0, c1))
}

/// The space bins `data.rows` (all of them by default).
fn rows(d: &DataTable, n_rows: usize, origin: &str) -> Result<(usize, usize), ConfigError> {
    Ok(match d.rows {
        None => (0, n_rows - 1),
        Some([a, b]) => {
            if !(0 <= a && a < b && (b as usize) < n_rows) {
                return Err(invalid(
                    origin,
                    "data.rows",
                    &format!("[{a}, {b}]"),
                    format!(
                        "[first, last] space bins with 0 <= first < last <= {} (the site has {n_rows} rows)",
                        n_rows - 1
                    ),
                ));
            }
            (a as usize, b as usize)
        }
    })
}

/// The reference diagram: `data.reference` as given, or Greenshields fitted to the site
/// (`data.fit`, plain by default).
fn reference_diagram(
    d: &DataTable,
    site: &Site,
    origin: &str,
) -> Result<(Reference, Option<GreenshieldsFit>), ConfigError> {
    let bad = |field: &str, value: &dyn std::fmt::Display, expected: String| {
        invalid(origin, field, value, expected)
    };
    Ok(match (&d.fit, &d.reference) {
        (Some(_), Some(_)) => {
            return Err(bad(
                "data.reference",
                &"(a table)",
                "either `fit` or `reference`, not both".into(),
            ));
        }
        (_, Some(r)) => {
            for (field, v) in [
                ("data.reference.free_speed_km_per_h", r.free_speed_km_per_h),
                (
                    "data.reference.jam_density_veh_per_km",
                    r.jam_density_veh_per_km,
                ),
            ] {
                if !(v.is_finite() && v > 0.0) {
                    return Err(bad(field, &v, "a finite number > 0".into()));
                }
            }
            (
                Reference {
                    free_speed_km_per_h: r.free_speed_km_per_h,
                    jam_density_veh_per_km: r.jam_density_veh_per_km,
                },
                None,
            )
        }
        (method, None) => {
            let fitted = match method.as_deref().unwrap_or("plain") {
                "plain" => site.fit_greenshields(),
                "binned" => site.fit_greenshields_binned(BINNED_FIT_WIDTH, BINNED_FIT_MIN_COUNT),
                other => {
                    return Err(bad(
                        "data.fit",
                        &format!("\"{other}\""),
                        "\"plain\" (least squares on every bin) or \"binned\"".into(),
                    ));
                }
            }
            .map_err(|e| {
                bad(
                    "data.fit",
                    &"(the fit)",
                    format!("a fit that succeeds: {e}"),
                )
            })?;
            (fitted.reference(), Some(fitted))
        }
    })
}

/// The grid and time settings of a data scenario.
struct Settings {
    cells: i64,
    cfl: f64,
    interval: f64,
    save_every: f64,
}

/// `data.cells` (one per used row by default), `data.cfl`, `data.interval` and
/// `data.save_every` (one time bin `dt` by default).
fn settings(d: &DataTable, n_used: usize, dt: f64, origin: &str) -> Result<Settings, ConfigError> {
    let bad = |field: &str, value: &dyn std::fmt::Display, expected: String| {
        invalid(origin, field, value, expected)
    };
    let cells = d.cells.unwrap_or(n_used as i64);
    if !(1..=100_000).contains(&cells) {
        return Err(bad(
            "data.cells",
            &cells,
            "an integer in [1, 100000]".into(),
        ));
    }
    let cfl = d.cfl.unwrap_or(0.9);
    if !(cfl.is_finite() && cfl > 0.0 && cfl < 1.0) {
        return Err(bad("data.cfl", &cfl, "a CFL number in (0, 1)".into()));
    }
    let interval = d.interval.unwrap_or(dt);
    if !(interval.is_finite() && interval > 0.0 && interval <= d.horizon) {
        return Err(bad(
            "data.interval",
            &interval,
            format!("a control interval in (0, data.horizon = {}] s", d.horizon),
        ));
    }
    let save_every = d.save_every.unwrap_or(dt);
    if !(save_every.is_finite() && save_every > 0.0) {
        return Err(bad(
            "data.save_every",
            &save_every,
            "a finite number of seconds > 0".into(),
        ));
    }
    Ok(Settings {
        cells,
        cfl,
        interval,
        save_every,
    })
}

/// The measured fields of the window, in the units the boundary profiles need.
struct Measured<'a> {
    rho: &'a ngsim::Field,
    q: &'a ngsim::Field,
    rows: (usize, usize),
    cols: (usize, usize),
    dt: f64,
    /// Free speed, m/s.
    v_max: f64,
    /// Jam density, veh/km.
    rho_jam: f64,
}

/// The inflow and outflow profiles, one point per time bin of the window (`data.demand`).
fn boundaries(
    d: &DataTable,
    m: &Measured<'_>,
    origin: &str,
) -> Result<(Vec<SimPoint>, Vec<SimPoint>), ConfigError> {
    let bad = |field: &str, value: &dyn std::fmt::Display, expected: String| {
        invalid(origin, field, value, expected)
    };
    let ((r0, r1), (c0, c1)) = (m.rows, m.cols);
    let (dt, v_max, rho_jam) = (m.dt, m.v_max, m.rho_jam);
    let (rho_si, q_si) = (m.rho, m.q);
    let capacity = v_max / 4.0; // flux units: (rho / rho_jam) m/s
    let by_flow = match d.demand.as_deref().unwrap_or("density") {
        "density" => false,
        "flow" => true,
        other => {
            return Err(bad(
                "data.demand",
                &format!("\"{other}\""),
                "\"density\" (Greenshields demand of the measured density) or \"flow\" (measured flow, capped at capacity)".into(),
            ));
        }
    };
    let inflow: Vec<SimPoint> = (c0..=c1)
        .map(|c| {
            let flux = if by_flow {
                // veh/h / (veh/km) = km/h -> m/s: the scenario's flux units, capped at capacity.
                (q_si.get(r0, c) / rho_jam / KMH_PER_MS).clamp(0.0, capacity)
            } else {
                // Greenshields demand D(rho_0) = f(rho_0) below rho_c = 1/2, capacity above.
                let rho_0 = (rho_si.get(r0, c) / rho_jam).clamp(0.0, 1.0);
                if rho_0 < 0.5 {
                    v_max * rho_0 * (1.0 - rho_0)
                } else {
                    capacity
                }
            };
            SimPoint {
                t: (c - c0) as f64 * dt,
                flux,
            }
        })
        .collect();
    let outflow: Vec<SimPoint> = (c0..=c1)
        .map(|c| {
            let rho_n = (rho_si.get(r1, c) / rho_jam).clamp(0.0, 1.0);
            // Greenshields supply S(rho) = f(rho) above rho_c = 1/2, capacity below.
            let supply = if rho_n > 0.5 {
                v_max * rho_n * (1.0 - rho_n)
            } else {
                capacity
            };
            SimPoint {
                t: (c - c0) as f64 * dt,
                flux: supply.max(0.0),
            }
        })
        .collect();
    Ok((inflow, outflow))
}

/// The AVs: positions in metres, speed as a fraction of V_f.
fn avs(file: &DataScenarioFile, v_max: f64, origin: &str) -> Result<Vec<SimAv>, ConfigError> {
    let bad = |field: &str, value: &dyn std::fmt::Display, expected: String| {
        invalid(origin, field, value, expected)
    };
    let mut avs = Vec::with_capacity(file.av.len());
    for (i, a) in file.av.iter().enumerate() {
        let speed = a.speed.unwrap_or(1.0);
        if !(speed.is_finite() && (0.0..=1.0).contains(&speed)) {
            return Err(bad(
                &format!("av[{i}].speed"),
                &speed,
                "a fraction of the free speed V_f, in [0, 1]".into(),
            ));
        }
        avs.push(SimAv {
            position: a.position,
            position_range: a.position_range,
            alpha: a.alpha,
            speed: speed * v_max,
        });
    }
    Ok(avs)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtins_parse() {
        for (name, text) in BUILTINS {
            let f = parse(text, name).unwrap();
            assert_eq!(f.name, *name);
            assert_eq!(f.av.len(), 1, "{name}");
        }
    }
}
