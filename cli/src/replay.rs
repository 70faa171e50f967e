//! `learner replay`: the model without control against a measured NGSIM field.
//!
//! The data scenario is resolved as for training (`run::scenario`: measured initial density,
//! measured upstream demand and downstream supply), without AVs, with one control step per data
//! time bin (5 s), over the whole recording unless `--start`/`--horizon` say otherwise. After
//! every 5 s the simulated density is averaged onto the measured space bins (overlap-weighted,
//! i.e. conservatively; the identity when cells = bins) and compared with the measured field at
//! the same time bin, over every bin of the window except the initial column (where both start
//! equal):
//!
//! - L1 = mean over space-time bins of |sim - measured| (veh/km, km/h): the discrete space-time
//!   L1 norm divided by the window's area;
//! - relative L1 = sum |sim - measured| / sum |measured|.
//!
//! The model's speed is that of its own Greenshields law, V_f (1 - rho / rho_jam), from the
//! bin density. Persistence is the measured field frozen at its initial column (density and
//! measured speed). `fd_speed_floor` is the L1 of V(measured density) against measured speed:
//! the part of the model's speed error that a perfect density cannot remove (the fit residual).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context as _;
use serde::Serialize;
use sim::Simulation;

use crate::UsageError;
use run::plot::{self, TimeSpace};
use run::scenario::{self, DataScenarioFile, Resolved};

/// Flags of `learner replay`.
#[derive(clap::Args, Debug, Clone)]
pub struct ReplayArgs {
    /// A data scenario: `ngsim-us101`, `ngsim-i80` or a TOML file with a `[data]` table.
    #[arg(long, default_value = "ngsim-us101")]
    pub scenario: String,
    /// Start, seconds after the recording's first time bin (default 0).
    #[arg(long)]
    pub start: Option<f64>,
    /// Length in seconds (default: to the end of the recording).
    #[arg(long)]
    pub horizon: Option<f64>,
    /// Replay the scenario's own `[data]` window (start, horizon) instead of the whole recording.
    #[arg(long, conflicts_with_all = ["start", "horizon"])]
    pub scenario_window: bool,
    /// Output directory (replay.json, replay.md, replay.png, replay_speed.png).
    #[arg(long)]
    pub out: PathBuf,
}

/// Errors of one predictor against the measured field.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Errors {
    /// Mean |error| of density over the space-time bins, veh/km (all lanes).
    pub density_l1: f64,
    /// sum |error| / sum |measured density|.
    pub density_rel_l1: f64,
    /// Mean |error| of speed, km/h.
    pub speed_l1: f64,
    /// sum |error| / sum |measured speed|.
    pub speed_rel_l1: f64,
}

/// The replay's figures and fields.
#[derive(Clone, Debug, Serialize)]
pub struct Replay {
    /// Scenario name.
    pub scenario: String,
    /// Site name.
    pub site: String,
    /// V_f, km/h.
    pub free_speed_km_per_h: f64,
    /// rho_jam, veh/km.
    pub jam_density_veh_per_km: f64,
    /// Space bins used, inclusive.
    pub rows: (usize, usize),
    /// Time bins, inclusive (start column, last column).
    pub cols: (usize, usize),
    /// Start, s after the first time bin.
    pub start_s: f64,
    /// Length, s.
    pub horizon_s: f64,
    /// Simulated cells.
    pub cells: usize,
    /// PDE time step, s.
    pub dt_s: f64,
    /// Space-time bins compared.
    pub bins_compared: usize,
    /// Initial bins clipped at rho_jam.
    pub initial_bins_clipped: usize,
    /// The model (LWR, Greenshields, Godunov) with measured initial and boundary data.
    pub model: Errors,
    /// The measured field frozen at its initial column.
    pub persistence: Errors,
    /// Speed L1 of V(measured density) against measured speed, km/h (the fit's floor).
    pub fd_speed_floor_l1: f64,
    /// Times of the compared columns, s after the first time bin of the recording.
    #[serde(skip)]
    pub times: Vec<f64>,
    /// Bin centres, m from the upstream end of the road.
    #[serde(skip)]
    pub positions: Vec<f64>,
    /// `[time][bin]` measured density, veh/km.
    #[serde(skip)]
    pub measured_density: Vec<Vec<f64>>,
    /// `[time][bin]` simulated density, veh/km.
    #[serde(skip)]
    pub model_density: Vec<Vec<f64>>,
    /// `[time][bin]` measured speed, km/h.
    #[serde(skip)]
    pub measured_speed: Vec<Vec<f64>>,
    /// `[time][bin]` simulated speed, km/h.
    #[serde(skip)]
    pub model_speed: Vec<Vec<f64>>,
}

/// Which part of the recording to replay.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Window {
    /// From `start` s for `horizon` s (None: to the end).
    Span {
        /// Seconds after the first time bin.
        start: f64,
        /// Seconds; None = to the end.
        horizon: Option<f64>,
    },
    /// The scenario's own `[data] start` and `horizon`.
    Scenario,
}

/// Averages `cells` equal cells onto `bins` equal bins of the same road, weighting each cell by
/// its overlap with the bin (conservative: the total mass is unchanged).
pub fn resample(cells: &[f64], bins: usize) -> Vec<f64> {
    let n = cells.len();
    if n == bins {
        return cells.to_vec();
    }
    let (wc, wb) = (1.0 / n as f64, 1.0 / bins as f64);
    (0..bins)
        .map(|b| {
            let (a, z) = (b as f64 * wb, (b + 1) as f64 * wb);
            let j0 = ((a / wc).floor() as usize).min(n - 1);
            let j1 = ((z / wc).ceil() as usize).min(n);
            let mut acc = 0.0;
            for (j, &v) in cells.iter().enumerate().take(j1).skip(j0) {
                let lo = (j as f64 * wc).max(a);
                let hi = ((j + 1) as f64 * wc).min(z);
                if hi > lo {
                    acc += v * (hi - lo);
                }
            }
            acc / wb
        })
        .collect()
}

fn errors(pred_rho: &[Vec<f64>], pred_v: &[Vec<f64>], rho: &[Vec<f64>], v: &[Vec<f64>]) -> Errors {
    let l1 = |p: &[Vec<f64>], m: &[Vec<f64>]| {
        let (mut e, mut s, mut n) = (0.0, 0.0, 0usize);
        // Column 0 is the initial state, equal for every predictor: not compared.
        for (pr, mr) in p.iter().zip(m).skip(1) {
            for (a, b) in pr.iter().zip(mr) {
                e += (a - b).abs();
                s += b.abs();
                n += 1;
            }
        }
        (e / n.max(1) as f64, if s > 0.0 { e / s } else { 0.0 })
    };
    let (density_l1, density_rel_l1) = l1(pred_rho, rho);
    let (speed_l1, speed_rel_l1) = l1(pred_v, v);
    Errors {
        density_l1,
        density_rel_l1,
        speed_l1,
        speed_rel_l1,
    }
}

/// Replays a data scenario (see the module documentation).
pub fn replay(file: &DataScenarioFile, origin: &str, window: Window) -> anyhow::Result<Replay> {
    let mut f = file.clone();
    let spec = scenario::site_spec(&f.data.site, origin)?;
    if let Window::Span { start, horizon } = window {
        f.data.start = start;
        f.data.horizon = match horizon {
            Some(h) => h,
            None => {
                // To the last time bin of the recording.
                let t_last = (spec.shape.1 - 1) as f64 * spec.dt_s;
                t_last - (start / spec.dt_s + 1e-9).floor() * spec.dt_s
            }
        };
    }
    // One control step per data time bin; no AVs (no control).
    f.data.interval = Some(spec.dt_s);
    f.data.save_every = None;
    f.av.clear();
    let r: Resolved = scenario::resolve(&f, origin)?;
    let sc = r.scenario.without_avs();
    let (rho_jam, v_f) = (r.jam_density_veh_per_km(), r.free_speed_km_per_h());
    let (r0, r1) = r.rows;
    let (c0, c1) = r.cols;
    let bins = r1 - r0 + 1;
    let rho_si = r.site.density.to_si()?;
    let v_si = r.site.velocity.to_si()?;
    let column = |field: &ngsim::Field, c: usize| -> Vec<f64> {
        (r0..=r1).map(|row| field.get(row, c)).collect()
    };
    let speed_of = |rho: &[f64]| -> Vec<f64> {
        rho.iter()
            .map(|&x| v_f * (1.0 - x / rho_jam).max(0.0))
            .collect()
    };

    let mut sim = Simulation::new(&sc, 0);
    let substeps = sc.substeps();
    let mut times = Vec::with_capacity(c1 - c0 + 1);
    let (mut m_rho, mut m_v, mut s_rho, mut s_v) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for c in c0..=c1 {
        if c > c0 {
            for _ in 0..substeps {
                sim.substep();
            }
        }
        debug_assert!((sim.time() - (c - c0) as f64 * spec.dt_s).abs() < 1e-6);
        times.push(c as f64 * spec.dt_s);
        m_rho.push(column(&rho_si, c));
        m_v.push(column(&v_si, c));
        let model: Vec<f64> = resample(sim.density(), bins)
            .iter()
            .map(|x| x * rho_jam)
            .collect();
        s_v.push(speed_of(&model));
        s_rho.push(model);
    }
    let frozen_rho = vec![m_rho[0].clone(); m_rho.len()];
    let frozen_v = vec![m_v[0].clone(); m_v.len()];
    let fd_v: Vec<Vec<f64>> = m_rho.iter().map(|r| speed_of(r)).collect();
    let model = errors(&s_rho, &s_v, &m_rho, &m_v);
    let persistence = errors(&frozen_rho, &frozen_v, &m_rho, &m_v);
    let floor = errors(&m_rho, &fd_v, &m_rho, &m_v).speed_l1;
    Ok(Replay {
        scenario: file.name.clone(),
        site: spec.name.to_string(),
        free_speed_km_per_h: v_f,
        jam_density_veh_per_km: rho_jam,
        rows: r.rows,
        cols: r.cols,
        start_s: c0 as f64 * spec.dt_s,
        horizon_s: (c1 - c0) as f64 * spec.dt_s,
        cells: sc.cells(),
        dt_s: sc.dt(),
        bins_compared: (c1 - c0) * bins,
        initial_bins_clipped: r.clipped,
        model,
        persistence,
        fd_speed_floor_l1: floor,
        times,
        positions: (0..bins).map(|b| (b as f64 + 0.5) * spec.dx_m).collect(),
        measured_density: m_rho,
        model_density: s_rho,
        measured_speed: m_v,
        model_speed: s_v,
    })
}

/// The Markdown summary of a replay.
pub fn markdown(r: &Replay) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "# Replay of `{}` ({}): the model without control against the measured field\n",
        r.scenario, r.site
    );
    let _ = writeln!(
        s,
        "Window {:.0}-{:.0} s of the recording ({} time bins of 5 s after the start), space bins {}-{} ({} cells, PDE step {:.3} s); reference V_f {:.1} km/h, rho_jam {:.1} veh/km; {} space-time bins compared.\n",
        r.start_s,
        r.start_s + r.horizon_s,
        r.cols.1 - r.cols.0,
        r.rows.0,
        r.rows.1,
        r.cells,
        r.dt_s,
        r.free_speed_km_per_h,
        r.jam_density_veh_per_km,
        r.bins_compared
    );
    let _ = writeln!(
        s,
        "| predictor | density L1 [veh/km] | density rel. L1 | speed L1 [km/h] | speed rel. L1 |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|");
    for (name, e) in [("model (LWR)", &r.model), ("persistence", &r.persistence)] {
        let _ = writeln!(
            s,
            "| {name} | {:.2} | {:.4} | {:.2} | {:.4} |",
            e.density_l1, e.density_rel_l1, e.speed_l1, e.speed_rel_l1
        );
    }
    let _ = writeln!(
        s,
        "\nSpeed L1 of the fitted law on the measured density (the fit's floor): {:.2} km/h. Initial bins clipped at rho_jam: {}.",
        r.fd_speed_floor_l1, r.initial_bins_clipped
    );
    s
}

/// Writes replay.json, replay.md, replay.png (density) and replay_speed.png into `out`.
pub fn write_outputs<'a>(out: &Path, r: &'a Replay) -> anyhow::Result<()> {
    std::fs::create_dir_all(out)
        .with_context(|| format!("creating output directory {}", out.display()))?;
    let write = |name: &str, bytes: &[u8]| {
        let p = out.join(name);
        std::fs::write(&p, bytes).with_context(|| format!("writing {}", p.display()))
    };
    write("replay.json", serde_json::to_string_pretty(r)?.as_bytes())?;
    write("replay.md", markdown(r).as_bytes())?;
    let length = r.positions.len() as f64 * 2.0 * r.positions[0];
    let max = |f: &[Vec<f64>]| f.iter().flatten().copied().fold(0.0_f64, f64::max);
    for (name, label, measured, model, hi) in [
        (
            "replay.png",
            "density [veh/km]",
            r.measured_density.as_slice(),
            r.model_density.as_slice(),
            r.jam_density_veh_per_km,
        ),
        (
            "replay_speed.png",
            "speed [km/h]",
            r.measured_speed.as_slice(),
            r.model_speed.as_slice(),
            max(&r.measured_speed).max(r.free_speed_km_per_h),
        ),
    ] {
        let field = |values: &'a [Vec<f64>]| TimeSpace {
            times: &r.times,
            positions: &r.positions,
            values,
            range: (0.0, hi),
            length,
            value_label: label,
            queue: None,
        };
        let (a, b) = (field(measured), field(model));
        let left = format!("{}: measured", r.site);
        let right = format!("{}: model, no control", r.site);
        plot::time_space_pair_png(
            &out.join(name),
            [(&left, &a), (&right, &b)],
            ("time [s]", "position [m]"),
            (1300, 480),
        )?;
    }
    Ok(())
}

/// Runs `learner replay`.
pub fn run(args: &ReplayArgs) -> anyhow::Result<()> {
    let Some(source) = scenario::data_source(&args.scenario) else {
        return Err(UsageError(format!(
            "--scenario {}: expected a data scenario (ngsim-us101, ngsim-i80 or a TOML file with a [data] table)",
            args.scenario
        ))
        .into());
    };
    let (text, origin) = source?;
    let file = scenario::parse(&text, &origin)?;
    let window = if args.scenario_window {
        Window::Scenario
    } else {
        Window::Span {
            start: args.start.unwrap_or(0.0),
            horizon: args.horizon,
        }
    };
    let r = replay(&file, &origin, window)?;
    write_outputs(&args.out, &r)?;
    print!("{}", markdown(&r));
    println!("wrote {}", args.out.display());
    Ok(())
}
