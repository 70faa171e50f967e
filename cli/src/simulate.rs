//! `learner simulate`: run one episode of a scenario and write what a traffic engineer looks at.
//!
//! Output files (in `--out DIR`, created if needed):
//! - `speed.csv` (second-order models only): the speed field, same layout as density.csv without
//!   the queue column; `speed_time_space.png` draws it.
//! - `density.csv`: header `t,c0,c1,...,queue`, one row per saved time, cell averages in the
//!   scenario's units, and last the vehicles waiting in the entrance queue (density x length
//!   units; 0 without an `[inflow]` demand);
//! - `av.csv`: header `t,av,position,speed`, one row per AV per saved time;
//! - `vehicles.csv`: header `t,vehicle,position,queued`, one row per vehicle label
//!   (`sim::vehicles`: Newell's cumulative count from the scheme's face fluxes) per saved time,
//!   position wrapped onto the road, `queued` 1 for a vehicle waiting in the entrance queue;
//! - `metrics.json`: the episode summary ([`sim::EpisodeSummary`]: the paper's metrics, the
//!   speed spreads, travel time, delay, vehicles served, queue and fuel) plus what was run and
//!   the reward its return was computed with;
//! - `time_space.png`: the density heatmap (time on x, position on y, labelled colour bar) with
//!   every k-th vehicle's trajectory (thin grey lines, about 10 of them) and the AV
//!   trajectories drawn over it.
//!
//! Progress (one unit per control step) goes to standard error: a bar on a terminal, plain
//! lines otherwise ([`crate::progress`]); standard output only gets the summary.

use std::fmt::Write as _;
use std::fs;
use std::path::{Path, PathBuf};

use anyhow::Context as _;
use sim::{EpisodeRecord, Scenario};

use crate::UsageError;
use crate::plot::{self, TimeSpace, Trajectory};
use crate::progress::Progress;

/// Flags of `learner simulate`.
#[derive(clap::Args, Debug, Clone)]
pub struct SimulateArgs {
    /// A built-in scenario name (see `docs/scenarios.md`) or a path to a scenario TOML file.
    #[arg(long, default_value = "shockwave")]
    pub scenario: String,
    /// Drive every AV at this constant desired speed, in the scenario's speed units
    /// (a fraction of V_max in normalized units). Default: each AV's `speed` from the scenario.
    #[arg(long, conflicts_with = "no_av")]
    pub av_speed: Option<f64>,
    /// Remove the AVs: pure human traffic on the same road and initial data.
    #[arg(long)]
    pub no_av: bool,
    /// Who drives the AVs: `checkpoint:DIR` (a trained policy, its mean action unless
    /// --stochastic; DIR as for `learner eval --checkpoint`), `no-control` (V_max), `constant:V`
    /// (V a fraction of V_max), `rule` (the density rule of `learner eval`, default parameters),
    /// `follower-stopper` (V_eq of the mean density) or `pi` (the PI controller with saturation).
    #[arg(long, conflicts_with_all = ["no_av", "av_speed"])]
    pub policy: Option<String>,
    /// With `--policy checkpoint:DIR`: sample the actions (noise seeded by --seed).
    #[arg(long, requires = "policy")]
    pub stochastic: bool,
    /// Seed of the episode's initial data (the same seed gives the same episode, bit for bit).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output directory.
    #[arg(long)]
    pub out: PathBuf,
}

/// What `metrics.json` holds.
#[derive(serde::Serialize)]
struct MetricsFile<'a> {
    scenario: &'a str,
    seed: u64,
    controller: String,
    /// The reward `summary.episode_return` was computed with.
    reward: sim::RewardSpec,
    summary: &'a sim::EpisodeSummary,
}

/// Runs `learner simulate`.
pub fn run(args: &SimulateArgs) -> anyhow::Result<()> {
    let scenario = crate::ngsim_scenario::load(&args.scenario)?;
    let scenario = if args.no_av {
        scenario.without_avs()
    } else {
        scenario
    };
    let (controller_name, speeds) = match args.av_speed {
        Some(v) => {
            if !v.is_finite() || v < 0.0 || v > scenario.v_max() {
                return Err(UsageError(format!(
                    "--av-speed {v}: expected a speed in [0, {}] (the scenario's v_max)",
                    scenario.v_max()
                ))
                .into());
            }
            (
                format!("constant speed {v}"),
                vec![v / scenario.v_max(); scenario.n_avs()],
            )
        }
        None if scenario.n_avs() == 0 => ("no AV".to_string(), Vec::new()),
        None => ("scenario speeds".to_string(), scenario.av_speeds()),
    };
    let loaded = match args
        .policy
        .as_deref()
        .and_then(|p| p.strip_prefix("checkpoint:"))
    {
        Some(dir) => {
            let loaded = crate::eval::load_policy(Path::new(dir), crate::eval::Select::Latest)
                .map_err(|e| UsageError(e.to_string()))?;
            crate::eval::check_compatible(&loaded.policy, &scenario, &loaded.checkpoint)
                .map_err(|e| UsageError(e.to_string()))?;
            Some(loaded)
        }
        None => None,
    };
    let (controller_name, mut driver): (String, crate::eval::baselines::Controller<'_>) =
        match (args.policy.as_deref(), &loaded) {
            (_, Some(l)) => {
                let mode = if args.stochastic {
                    learner::ActMode::Stochastic
                } else {
                    learner::ActMode::Deterministic
                };
                let name = format!(
                    "policy v{} ({})",
                    l.weights.version,
                    if args.stochastic {
                        "stochastic"
                    } else {
                        "deterministic"
                    }
                );
                (
                    name,
                    Box::new(crate::eval::policy_controller(&l.policy, mode, args.seed)),
                )
            }
            (Some(p), None) => {
                let b = parse_baseline(p)?;
                (b.describe(), b.controller(&scenario))
            }
            (None, None) => (
                controller_name,
                Box::new(move |_obs: &[f32], actions: &mut [f32]| {
                    for (a, &s) in actions.iter_mut().zip(&speeds) {
                        *a = s as f32;
                    }
                }),
            ),
        };
    tracing::info!(scenario = scenario.name(), seed = args.seed, controller = %controller_name, "simulating");
    // One unit per control step: the driver is called once per step.
    let progress = Progress::new(
        "simulate",
        u64::from(scenario.episode_steps()),
        "control steps",
    );
    let mut counted = |obs: &[f32], actions: &mut [f32]| {
        driver(obs, actions);
        progress.inc(1);
    };
    let record = sim::run_episode(&scenario, args.seed, &mut counted)?;
    progress.finish();
    write_outputs(&args.out, &scenario, &record, args.seed, &controller_name)?;
    let s = &record.summary;
    println!(
        "{}: avg flux {:.4}, min flux {:.4}, ego speed {:.4}, avg speed {:.4}, speed std {:.4} (cells {:.4}), speed TV {:.4}, throughput {:.4}",
        scenario.name(),
        s.avg_flux,
        s.min_flux,
        s.ego_speed,
        s.avg_speed,
        s.speed_std,
        s.cell_speed_std,
        s.speed_tv,
        s.throughput
    );
    println!(
        "  travel time {:.4}, delay {:.4}, vehicles served {:.4}, queue at the end {:.4}, fuel {:.3} L ({:.2} L/100 km); return {:.4} under {}",
        s.travel_time,
        s.delay,
        s.vehicles_served,
        s.queue_end,
        s.fuel,
        s.fuel_per_100km,
        s.episode_return,
        scenario.reward()
    );
    println!("wrote {}", args.out.display());
    Ok(())
}

/// Parses `--policy` values other than `checkpoint:DIR`.
fn parse_baseline(p: &str) -> Result<crate::eval::baselines::Baseline, UsageError> {
    use crate::eval::baselines::{Baseline, PiParams, RuleParams};
    let bad = || {
        UsageError(format!(
            "--policy {p}: expected checkpoint:DIR, no-control, constant:V (V in [0, 1]), rule, follower-stopper or pi"
        ))
    };
    match p {
        "no-control" => Ok(Baseline::NoControl),
        "rule" => Ok(Baseline::Rule(RuleParams::default())),
        "follower-stopper" => Ok(Baseline::FollowerStopper),
        "pi" => Ok(Baseline::Pi(PiParams::default())),
        _ => {
            let v: f64 = p
                .strip_prefix("constant:")
                .ok_or_else(bad)?
                .parse()
                .map_err(|_| bad())?;
            crate::eval::baselines::validate_constant(v).map_err(|_| bad())?;
            Ok(Baseline::Constant(v))
        }
    }
}

/// Writes density.csv, av.csv, metrics.json and time_space.png for one recorded episode.
pub fn write_outputs(
    out: &Path,
    scenario: &Scenario,
    record: &EpisodeRecord,
    seed: u64,
    controller: &str,
) -> anyhow::Result<()> {
    fs::create_dir_all(out)
        .with_context(|| format!("creating output directory {}", out.display()))?;

    // density.csv ends with the entrance queue (vehicles waiting at x = 0, 0 without [inflow]).
    write_file(
        &out.join("density.csv"),
        field_csv(
            &record.times,
            &record.density,
            Some(("queue", &record.queue)),
        )
        .as_bytes(),
    )?;
    let second_order = scenario.model_kind() == sim::ModelKind::Arz;
    if second_order {
        // A second-order model has its own speed field (not a function of the density).
        write_file(
            &out.join("speed.csv"),
            field_csv(&record.times, &record.speed, None).as_bytes(),
        )?;
    }

    let mut av = String::from("t,av,position,speed\n");
    for s in &record.avs {
        let _ = writeln!(av, "{},{},{},{}", s.t, s.av, s.position, s.speed);
    }
    write_file(&out.join("av.csv"), av.as_bytes())?;
    write_file(&out.join("vehicles.csv"), vehicles_csv(record).as_bytes())?;

    let metrics = MetricsFile {
        scenario: scenario.name(),
        seed,
        controller: controller.to_string(),
        reward: scenario.reward(),
        summary: &record.summary,
    };
    write_file(
        &out.join("metrics.json"),
        serde_json::to_string_pretty(&metrics)?.as_bytes(),
    )?;

    let title = format!("{} (seed {seed}, {controller})", scenario.name());
    with_time_space(record, Quantity::Density, |field, trajectories| {
        plot::time_space_png(
            &out.join("time_space.png"),
            &title,
            field,
            trajectories,
            TIME_SPACE_SIZE,
        )
    })?;
    if second_order {
        with_time_space(record, Quantity::Speed, |field, trajectories| {
            plot::time_space_png(
                &out.join("speed_time_space.png"),
                &format!("{title}: speed"),
                field,
                trajectories,
                TIME_SPACE_SIZE,
            )
        })?;
    }
    Ok(())
}

/// Width and height in pixels of `time_space.png`.
pub const TIME_SPACE_SIZE: (u32, u32) = (900, 520);

/// The picture of `time_space.png` for `record`, as `height x width x 3` RGB bytes (the
/// Python package's `render()` draws it from the episode it recorded).
pub fn time_space_rgb(
    record: &EpisodeRecord,
    title: &str,
    size: (u32, u32),
) -> Result<Vec<u8>, plot::PlotError> {
    with_time_space(record, Quantity::Density, |field, trajectories| {
        plot::time_space_rgb(title, field, trajectories, size)
    })
}

/// Which field a time-space figure shows.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Quantity {
    /// The density (with the entrance-queue strip where the road has one).
    Density,
    /// The speed field (second-order models, whose speed is not a function of the density).
    Speed,
}

/// The density or speed field and the AV trajectories of `record`, as the time-space figures
/// take them.
fn with_time_space<R>(
    record: &EpisodeRecord,
    quantity: Quantity,
    draw: impl FnOnce(&TimeSpace<'_>, &[Trajectory<'_>]) -> R,
) -> R {
    let n_avs = record.avs.iter().map(|s| s.av + 1).max().unwrap_or(0);
    let paths: Vec<Vec<(f64, f64)>> = (0..n_avs)
        .map(|k| {
            record
                .avs
                .iter()
                .filter(|s| s.av == k)
                .map(|s| (s.t, s.position))
                .collect()
        })
        .collect();
    let vehicles = vehicle_paths(record, VEHICLE_LINES);
    let every = vehicle_every(record, VEHICLE_LINES);
    let mut trajectories: Vec<Trajectory<'_>> = vehicles
        .iter()
        .map(|p| Trajectory {
            label: if every == 1 {
                "every vehicle".to_string()
            } else {
                format!("every {} vehicle", ordinal(every))
            },
            points: p,
            vehicle: true,
        })
        .collect();
    trajectories.extend(paths.iter().enumerate().map(|(k, p)| Trajectory {
        label: format!("AV {k}"),
        points: p,
        vehicle: false,
    }));
    let field = match quantity {
        Quantity::Density => TimeSpace {
            times: &record.times,
            positions: &record.cell_centers,
            values: &record.density,
            range: (0.0, record.rho_max),
            length: record.length,
            value_label: "density",
            queue: record.entrance_queue.then_some(record.queue.as_slice()),
        },
        Quantity::Speed => TimeSpace {
            times: &record.times,
            positions: &record.cell_centers,
            values: &record.speed,
            range: (0.0, record.v_max),
            length: record.length,
            value_label: "speed",
            queue: None,
        },
    };
    draw(&field, &trajectories)
}

/// About this many human-driven vehicles' trajectories are drawn in a time-space figure (more
/// hide the field on a ring, where each of them laps it about ten times an episode).
const VEHICLE_LINES: usize = 10;

/// "2nd", "3rd", "11th", ...
fn ordinal(k: usize) -> String {
    let suffix = match (k % 10, k % 100) {
        (_, 11..=13) => "th",
        (1, _) => "st",
        (2, _) => "nd",
        (3, _) => "rd",
        _ => "th",
    };
    format!("{k}{suffix}")
}

/// k of "every k-th vehicle": the most vehicles live at one saved time over `lines`, at least 1.
fn vehicle_every(record: &EpisodeRecord, lines: usize) -> usize {
    let most = record.vehicle_on_road.iter().copied().max().unwrap_or(0);
    most.div_ceil(lines.max(1)).max(1)
}

/// The (t, position) path on the road of every k-th vehicle label of `record` (k from
/// [`vehicle_every`]), positions wrapped onto the road; vehicle 0 on a ring is the first AV,
/// drawn as the AV. A vehicle that is queued or has left is not drawn then.
fn vehicle_paths(record: &EpisodeRecord, lines: usize) -> Vec<Vec<(f64, f64)>> {
    let every = vehicle_every(record, lines) as i64;
    let mut paths: std::collections::BTreeMap<i64, Vec<(f64, f64)>> = Default::default();
    let ring_av = record.vehicle_first.iter().all(|&f| f == 0) && !record.avs.is_empty();
    for (f, &t) in record.times.iter().enumerate() {
        let (Some(&first), Some(xs), Some(&on_road)) = (
            record.vehicle_first.get(f),
            record.vehicle_positions.get(f),
            record.vehicle_on_road.get(f),
        ) else {
            continue;
        };
        for (i, &x) in xs.iter().take(on_road).enumerate() {
            let label = first + i as i64;
            if label.rem_euclid(every) != 0 || (ring_av && label == 0) {
                continue;
            }
            paths
                .entry(label)
                .or_default()
                .push((t, x.rem_euclid(record.length)));
        }
    }
    paths.into_values().filter(|p| p.len() > 1).collect()
}

/// `vehicles.csv`: `t,vehicle,position,queued`, one row per vehicle label per saved time
/// (position wrapped onto the road; a queued vehicle waits at 0).
fn vehicles_csv(record: &EpisodeRecord) -> String {
    let mut csv = String::from("t,vehicle,position,queued\n");
    for (f, &t) in record.times.iter().enumerate() {
        let (Some(&first), Some(xs), Some(&on_road)) = (
            record.vehicle_first.get(f),
            record.vehicle_positions.get(f),
            record.vehicle_on_road.get(f),
        ) else {
            continue;
        };
        for (i, &x) in xs.iter().enumerate() {
            let queued = i >= on_road;
            let _ = writeln!(
                csv,
                "{t},{},{},{}",
                first + i as i64,
                x.rem_euclid(record.length),
                u8::from(queued)
            );
        }
    }
    csv
}

/// `t,c0,..,c{n-1}[,extra]` then one row per saved time.
fn field_csv(times: &[f64], rows: &[Vec<f64>], extra: Option<(&str, &[f64])>) -> String {
    let n = rows.first().map_or(0, Vec::len);
    let mut csv = String::with_capacity(times.len() * (n * 10 + 16));
    csv.push('t');
    for j in 0..n {
        let _ = write!(csv, ",c{j}");
    }
    if let Some((name, _)) = extra {
        let _ = write!(csv, ",{name}");
    }
    csv.push('\n');
    for (k, (t, row)) in times.iter().zip(rows).enumerate() {
        let _ = write!(csv, "{t}");
        for v in row {
            let _ = write!(csv, ",{v}");
        }
        if let Some((_, col)) = extra {
            let _ = write!(csv, ",{}", col.get(k).copied().unwrap_or(0.0));
        }
        csv.push('\n');
    }
    csv
}

fn write_file(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    Ok(server::rundir::write_atomic(path, bytes)?)
}
