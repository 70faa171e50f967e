//! Rendering a recorded episode: what `learner simulate` writes (density.csv, speed.csv,
//! av.csv, vehicles.csv, metrics.json, time_space.png, speed_time_space.png) and the RGB
//! time-space picture the Python package's `render()` returns.
//!
//! The figure: the density heatmap (time on x, position on y, labelled colour bar) with every
//! k-th vehicle's trajectory (thin grey lines, about 10 of them) and the AV trajectories over it.

use std::fmt::Write as _;
use std::fs;
use std::path::Path;

use anyhow::Context as _;
use sim::{EpisodeRecord, Scenario};

use crate::plot::{self, TimeSpace, Trajectory};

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

    let mut av = String::from("t,av,position,speed,id\n");
    for s in &record.avs {
        let _ = writeln!(av, "{},{},{},{},{}", s.t, s.av, s.position, s.speed, s.id);
    }
    write_file(&out.join("av.csv"), av.as_bytes())?;
    // Each AV's entry and exit (the AVs of `[[av]]` enter at 0; arriving AVs when their label
    // crossed the entrance, negative in the warm-up; the exit is empty while on the road).
    let mut tracks = String::from("id,entry,exit\n");
    for tr in &record.av_tracks {
        let exit = tr.exit.map(|x| x.to_string()).unwrap_or_default();
        let _ = writeln!(tracks, "{},{},{exit}", tr.id, tr.entry);
    }
    write_file(&out.join("av_tracks.csv"), tracks.as_bytes())?;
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

/// The most AVs with a legend entry of their own in a time-space figure.
const MAX_AV_LEGEND: usize = 4;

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
    // One path per AV id (an AV's index among the AVs present changes as AVs enter and leave).
    let mut by_id: std::collections::BTreeMap<u64, Vec<(f64, f64)>> = Default::default();
    for s in &record.avs {
        by_id.entry(s.id).or_default().push((s.t, s.position));
    }
    let paths: Vec<(u64, Vec<(f64, f64)>)> = by_id.into_iter().collect();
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
    // A legend entry per AV for a few; beyond that one entry stands for all of them.
    let many = paths.len() > MAX_AV_LEGEND;
    trajectories.extend(paths.iter().enumerate().map(|(k, (id, p))| Trajectory {
        label: match (many, k) {
            (false, _) => format!("AV {id}"),
            (true, 0) => format!("AVs ({} in all)", paths.len()),
            (true, _) => String::new(),
        },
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
    Ok(crate::rundir::write_atomic(path, bytes)?)
}
