//! `learner simulate`, the real binary: the four output files and their formats, `--no-av`,
//! `--av-speed`, `--seed`, and bad input (exit code 2, the file, field and value named, nothing
//! written). The scenario is the schema example of the simulator issue,
//! scenarios/examples/riemann-example.toml.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The schema example: uniform 0.35 on [0, 1], one AV at 0.5 with alpha 0.6 and desired
/// speed 0.3, horizon 0.5, a frame every 0.05.
const RIEMANN_EXAMPLE: &str = include_str!("../../scenarios/examples/riemann-example.toml");

fn learner() -> Command {
    Command::new(env!("CARGO_BIN_EXE_learner"))
}

fn simulate(args: &[&str], scenario: &Path, out: &Path) -> Output {
    learner()
        .arg("simulate")
        .arg("--scenario")
        .arg(scenario)
        .args(args)
        .arg("--out")
        .arg(out)
        .output()
        .expect("the learner binary runs")
}

fn ok(o: Output) -> Output {
    assert!(
        o.status.success(),
        "learner simulate failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

/// density.csv as (header, rows of numbers) without its last column, the entrance queue
/// (checked to be named `queue`; see [`read_queue`]).
fn read_density(dir: &Path) -> (Vec<String>, Vec<Vec<f64>>) {
    let (mut header, mut rows) = read_density_with_queue(dir);
    assert_eq!(header.pop().as_deref(), Some("queue"), "the last column");
    for r in &mut rows {
        r.pop();
    }
    (header, rows)
}

/// density.csv's last column: vehicles in the entrance queue at each saved time.
fn read_queue(dir: &Path) -> Vec<f64> {
    let (_, rows) = read_density_with_queue(dir);
    rows.iter().map(|r| *r.last().unwrap()).collect()
}

/// density.csv as (header, rows of numbers), every column.
fn read_density_with_queue(dir: &Path) -> (Vec<String>, Vec<Vec<f64>>) {
    let text = std::fs::read_to_string(dir.join("density.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<String> = lines
        .next()
        .unwrap()
        .split(',')
        .map(str::to_string)
        .collect();
    let rows = lines
        .map(|l| {
            l.split(',')
                .map(|v| {
                    v.parse::<f64>()
                        .unwrap_or_else(|_| panic!("not a number: {v}"))
                })
                .collect::<Vec<f64>>()
        })
        .collect();
    (header, rows)
}

/// av.csv as rows (t, av, position, speed); with the `[[av]]` AVs alone, the id column is the
/// AV's index.
fn read_av(dir: &Path) -> Vec<(f64, usize, f64, f64)> {
    let text = std::fs::read_to_string(dir.join("av.csv")).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("t,av,position,speed,id"));
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            assert_eq!(f.len(), 5, "av.csv row {l}");
            assert_eq!(f[4], f[1], "a fixed AV's id is its index: {l}");
            (
                f[0].parse().unwrap(),
                f[1].parse().unwrap(),
                f[2].parse().unwrap(),
                f[3].parse().unwrap(),
            )
        })
        .collect()
}

/// Decodes time_space.png: (width, height, RGB(A) pixels, bytes per pixel).
fn read_png(path: &Path) -> (u32, u32, Vec<u8>, usize) {
    let decoder = png::Decoder::new(std::fs::File::open(path).unwrap());
    let mut reader = decoder.read_info().expect("a valid PNG");
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).expect("a PNG frame");
    buf.truncate(info.buffer_size());
    let bpp = info.color_type.samples();
    (info.width, info.height, buf, bpp)
}

/// The most frequent colour of an image.
fn dominant_colour(px: &[u8], bpp: usize) -> [u8; 3] {
    let mut counts = std::collections::HashMap::new();
    for p in px.chunks_exact(bpp) {
        *counts.entry([p[0], p[1], p[2]]).or_insert(0usize) += 1;
    }
    counts.into_iter().max_by_key(|&(_, n)| n).unwrap().0
}

fn example(dir: &Path) -> PathBuf {
    let p = dir.join("riemann-example.toml");
    std::fs::write(&p, RIEMANN_EXAMPLE).unwrap();
    p
}

#[test]
fn writes_the_four_files_in_their_documented_formats() {
    let dir = tempfile::tempdir().unwrap();
    let scenario = example(dir.path());
    let out = dir.path().join("out");
    let o = ok(simulate(&[], &scenario, &out));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("min flux"), "summary line: {stdout}");

    // density.csv: t, c0..c399; one row per saved time 0, 0.05, ..., 0.5.
    let (header, rows) = read_density(&out);
    assert_eq!(header.len(), 401);
    assert_eq!(header[0], "t");
    assert_eq!(header[1], "c0");
    assert_eq!(header[400], "c399");
    assert_eq!(rows.len(), 11, "frames at t = 0, 0.05, ..., 0.5");
    for (k, r) in rows.iter().enumerate() {
        assert_eq!(r.len(), 401);
        assert!(
            (r[0] - 0.05 * k as f64).abs() < 1e-2,
            "frame {k} at t = {}",
            r[0]
        );
        assert!(
            r[1..].iter().all(|&v| (0.0..=1.0).contains(&v)),
            "0 <= rho <= rho_max in frame {k}"
        );
    }
    assert!(rows[0][1..].iter().all(|&v| (v - 0.35).abs() < 1e-12));
    // A transparent upstream end (no [inflow]) has no entrance queue.
    assert_eq!(read_queue(&out), vec![0.0; 11]);
    // The AV is slower than traffic (0.3 < v(0.35) = 0.65): it builds a queue behind it and
    // leaves a lighter zone ahead.
    let last = &rows[10][1..];
    assert!(
        last.iter().cloned().fold(0.0, f64::max) > 0.5,
        "a queue behind the AV"
    );
    assert!(
        last.iter().cloned().fold(1.0, f64::min) < 0.3,
        "a lighter zone ahead"
    );

    // av.csv: one row per saved time; the free road ahead lets the AV drive at its 0.3.
    let av = read_av(&out);
    assert_eq!(av.len(), 11);
    assert!(av.iter().all(|r| r.1 == 0));
    assert!(
        av.windows(2).all(|w| w[1].2 >= w[0].2),
        "the AV never goes back"
    );
    assert!((av[0].2 - 0.5).abs() < 1e-12);
    let (t_end, y_end) = (av[10].0, av[10].2);
    assert!(
        (y_end - (0.5 + 0.3 * t_end)).abs() < 2.0 / 400.0,
        "AV at {y_end}, expected 0.5 + 0.3 t = {}",
        0.5 + 0.3 * t_end
    );

    // metrics.json: what was run and the episode summary.
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap();
    assert_eq!(m["scenario"], "riemann-example");
    assert_eq!(m["seed"], 0);
    for key in [
        "episode_return",
        "avg_flux",
        "min_flux",
        "ego_speed",
        "avg_speed",
        "speed_tv",
        "speed_std",
        "throughput",
    ] {
        assert!(m["summary"][key].is_f64(), "summary.{key}: {m}");
    }
    let ego = m["summary"]["ego_speed"].as_f64().unwrap();
    assert!((ego - 0.3).abs() < 1e-3, "ego speed {ego}");

    // time_space.png: a real PNG of the documented size.
    let (w, h, _, _) = read_png(&out.join("time_space.png"));
    assert_eq!((w, h), (900, 520));
}

#[test]
fn no_av_leaves_uniform_traffic_uniform_and_the_av_shows_in_the_figure() {
    let dir = tempfile::tempdir().unwrap();
    let scenario = example(dir.path());
    let free = dir.path().join("free");
    ok(simulate(&["--no-av"], &scenario, &free));
    // Uniform data on a transparent open road is an exact steady state.
    let (_, rows) = read_density(&free);
    for r in &rows {
        assert!(
            r[1..].iter().all(|&v| (v - 0.35).abs() < 1e-12),
            "t = {}",
            r[0]
        );
    }
    assert!(read_av(&free).is_empty(), "no AV rows without an AV");
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(free.join("metrics.json")).unwrap()).unwrap();
    let avg_flux = m["summary"]["avg_flux"].as_f64().unwrap();
    assert!(
        (avg_flux - 0.35 * 0.65).abs() < 1e-9,
        "f(0.35) = 0.2275, got {avg_flux}"
    );

    // The figure of the uniform field is mostly the colour map's colour for 0.35.
    let (_, _, px_free, bpp) = read_png(&free.join("time_space.png"));
    let c = run::plot::colormap(0.35);
    assert_eq!(dominant_colour(&px_free, bpp), [c.0, c.1, c.2]);

    // With an AV at --av-speed 0.1, it drives at 0.1 and the figure differs.
    let slow = dir.path().join("slow");
    ok(simulate(&["--av-speed", "0.1"], &scenario, &slow));
    let av = read_av(&slow);
    let last = av.last().unwrap();
    assert!(
        (last.2 - (0.5 + 0.1 * last.0)).abs() < 2.0 / 400.0,
        "AV at {}",
        last.2
    );
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(slow.join("metrics.json")).unwrap()).unwrap();
    assert_eq!(m["controller"], "constant speed 0.1");
    let (_, _, px_slow, _) = read_png(&slow.join("time_space.png"));
    assert_ne!(px_free, px_slow);
}

#[test]
fn the_same_seed_gives_the_same_files_and_another_seed_another_episode() {
    let dir = tempfile::tempdir().unwrap();
    let run = |seed: &str, name: &str| {
        let out = dir.path().join(name);
        ok(learner()
            .args([
                "simulate",
                "--scenario",
                "shockwave",
                "--seed",
                seed,
                "--out",
            ])
            .arg(&out)
            .output()
            .unwrap());
        std::fs::read(out.join("density.csv")).unwrap()
    };
    let a = run("7", "a");
    let b = run("7", "b");
    let c = run("8", "c");
    assert!(a == b, "same seed, bit-identical density.csv");
    assert!(a != c, "seeds 7 and 8 draw different initial data");
}

fn fails(o: &Output, needles: &[&str]) {
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "bad input exits with 2: {err}");
    for n in needles {
        assert!(err.contains(n), "stderr lacks `{n}`: {err}");
    }
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn bad_input_names_what_was_wrong_and_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let scenario = example(dir.path());

    let o = simulate(&["--av-speed", "1.5"], &scenario, &out);
    fails(&o, &["--av-speed 1.5", "[0, 1]"]);
    let o = simulate(&["--av-speed", "NaN"], &scenario, &out);
    fails(&o, &["--av-speed NaN"]);

    let bad = |name: &str, from: &str, to: &str| {
        let p = dir.path().join(name);
        assert!(RIEMANN_EXAMPLE.contains(from));
        std::fs::write(&p, RIEMANN_EXAMPLE.replace(from, to)).unwrap();
        p
    };
    let p = bad("zero-cells.toml", "cells = 400", "cells = 0");
    fails(&simulate(&[], &p, &out), &["zero-cells.toml", "cells", "0"]);
    let p = bad("alpha.toml", "alpha = 0.6", "alpha = 1.2");
    fails(&simulate(&[], &p, &out), &["alpha.toml", "alpha", "1.2"]);
    let p = bad("typo.toml", "cfl = 0.9", "cfl = 0.9\nsave_evry = 0.1");
    fails(&simulate(&[], &p, &out), &["typo.toml", "save_evry"]);
    let p = bad("cfl.toml", "cfl = 0.9", "cfl = 1.0");
    fails(&simulate(&[], &p, &out), &["cfl.toml", "cfl", "1"]);
    let p = bad("off-road.toml", "position = 0.5", "position = 1.5");
    fails(
        &simulate(&[], &p, &out),
        &["off-road.toml", "position", "1.5"],
    );
    let o = learner()
        .args(["simulate", "--scenario", "atlantis", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    fails(&o, &["atlantis"]);
    let o = simulate(&[], &dir.path().join("missing.toml"), &out);
    fails(&o, &["missing.toml"]);
    assert!(!out.exists(), "no output directory after bad input");
}

#[test]
fn a_stopped_av_fills_the_counted_entrance_queue_and_metrics_json_has_the_operator_metrics() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("stopped");
    // shockwave has a demand boundary: the vehicles the stopped AV holds back wait in the queue.
    ok(simulate(&["--av-speed", "0"], Path::new("shockwave"), &out));
    let queue = read_queue(&out);
    assert_eq!(queue[0], 0.0);
    assert!(queue.iter().all(|&q| q >= 0.0), "{queue:?}");
    assert!(*queue.last().unwrap() > 0.01, "{queue:?}");
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap();
    let s = &m["summary"];
    for k in [
        "speed_std",
        "cell_speed_std",
        "spatial_speed_std",
        "cell_fuel",
        "cell_fuel_per_100km",
        "speed_tv",
        "throughput",
        "travel_time",
        "delay",
        "vehicles_served",
        "queue",
        "queue_end",
        "fuel",
        "fuel_per_100km",
    ] {
        let v = s[k].as_f64().unwrap_or_else(|| panic!("summary.{k}: {s}"));
        assert!(v.is_finite() && v >= 0.0, "{k} = {v}");
    }
    assert!((s["queue_end"].as_f64().unwrap() - queue.last().unwrap()).abs() < 1e-12);
    assert!(s["travel_time"].as_f64().unwrap() > s["delay"].as_f64().unwrap());
    // The reward the return was computed with.
    assert_eq!(m["reward"]["weights"], serde_json::json!([0.2, 0.3, 0.5]));
    assert_eq!(m["reward"]["deviation"], "std");
}

/// `WAVEBREAK_SIMD` caps the instruction set of the PDE loops (`sim::simd`): under every set
/// this CPU has, `learner simulate` writes the same files bit for bit, for LWR (shockwave) and
/// ARZ (ring-stopgo, speed.csv too); a value that is not a set, or one this CPU lacks, is
/// refused naming the variable and its value, and nothing is written.
#[test]
fn every_instruction_set_writes_the_same_files_and_a_bad_one_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let run = |scenario: &str, isa: &str, name: &str| -> Output {
        learner()
            .env("WAVEBREAK_SIMD", isa)
            .args(["simulate", "--scenario", scenario, "--seed", "3", "--out"])
            .arg(dir.path().join(name))
            .output()
            .unwrap()
    };
    let read = |name: &str, file: &str| std::fs::read(dir.path().join(name).join(file)).unwrap();
    for scenario in ["shockwave", "ring-stopgo"] {
        ok(run(scenario, "baseline", &format!("{scenario}-baseline")));
        for isa in sim::simd::Isa::available() {
            let name = format!("{scenario}-{isa}");
            ok(run(scenario, isa.name(), &name));
            for file in ["density.csv", "av.csv"] {
                assert!(
                    read(&name, file) == read(&format!("{scenario}-baseline"), file),
                    "{scenario}: {file} under {isa} differs from baseline"
                );
            }
            if scenario == "ring-stopgo" {
                assert!(read(&name, "speed.csv") == read("ring-stopgo-baseline", "speed.csv"));
            }
        }
    }
    let o = run("shockwave", "avx1024", "bad");
    fails(
        &o,
        &["WAVEBREAK_SIMD=\"avx1024\"", "auto, avx512, avx2, baseline"],
    );
    assert!(!dir.path().join("bad").exists(), "nothing written");
    if let Some(missing) = sim::simd::Isa::ALL.into_iter().find(|i| !i.is_available()) {
        let o = run("shockwave", missing.name(), "missing");
        fails(
            &o,
            &[
                &format!("WAVEBREAK_SIMD={missing}"),
                "this CPU does not have",
            ],
        );
    }
}

/// `vehicles.csv`: (t, vehicle, position, queued) rows.
fn read_vehicles(dir: &Path) -> Vec<(f64, i64, f64, bool)> {
    let text = std::fs::read_to_string(dir.join("vehicles.csv")).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("t,vehicle,position,queued"));
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            assert_eq!(f.len(), 4, "row {l}");
            (
                f[0].parse().unwrap(),
                f[1].parse().unwrap(),
                f[2].parse().unwrap(),
                f[3] == "1",
            )
        })
        .collect()
}

#[test]
fn vehicles_csv_has_every_vehicle_and_the_av_is_vehicle_0() {
    // ring-stopgo under FollowerStopper: the AV that cannot be passed is vehicle label 0 at
    // every saved time (no vehicle crosses it), and each saved time lists every vehicle once.
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let o = learner()
        .args([
            "simulate",
            "--scenario",
            "ring-stopgo",
            "--policy",
            "follower-stopper",
        ])
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    ok(o);
    let rows = read_vehicles(&out);
    let avs = read_av(&out);
    let times: std::collections::BTreeSet<u64> = rows.iter().map(|r| r.0.to_bits()).collect();
    assert_eq!(times.len(), avs.len(), "one saved time per AV sample");
    let per_time = rows.len() / times.len();
    assert!(
        (50..=70).contains(&per_time),
        "about 60 vehicles, got {per_time}"
    );
    for &(t, _, y, _) in &avs {
        let mine: Vec<_> = rows.iter().filter(|r| r.0 == t).collect();
        assert_eq!(mine.len(), per_time, "every vehicle at t = {t}");
        let v0 = mine.iter().find(|r| r.1 == 0).expect("vehicle 0");
        let d = (v0.2 - y.rem_euclid(1.0)).abs();
        assert!(
            d.min(1.0 - d) < 1e-9,
            "t = {t}: vehicle 0 at {} but the AV at {y}",
            v0.2
        );
        assert!(mine.iter().all(|r| !r.3 && (0.0..1.0).contains(&r.2)));
    }
}

/// `highway-waves`: AVs arrive with the traffic and leave at the exit. av.csv reads each AV by
/// its id (its index among the AVs present changes), av_tracks.csv has one row per AV with its
/// entry (negative for the AVs that entered in the warm-up) and exit, and each AV's samples lie
/// between its entry and exit, on the road, moving downstream.
#[test]
fn arriving_avs_have_stable_ids_and_their_entries_and_exits_in_av_tracks_csv() {
    let dir = tempfile::tempdir().unwrap();
    let o = learner()
        .args([
            "simulate",
            "--scenario",
            "highway-waves",
            "--seed",
            "3",
            "--out",
        ])
        .arg(dir.path())
        .output()
        .expect("the learner binary runs");
    ok(o);
    let text = std::fs::read_to_string(dir.path().join("av_tracks.csv")).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("id,entry,exit"));
    let tracks: Vec<(u64, f64, Option<f64>)> = lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            assert_eq!(f.len(), 3, "av_tracks.csv row {l}");
            (
                f[0].parse().unwrap(),
                f[1].parse().unwrap(),
                (!f[2].is_empty()).then(|| f[2].parse().unwrap()),
            )
        })
        .collect();
    assert!(tracks.len() > 5, "AVs arrived: {text}");
    assert!(
        tracks.iter().any(|t| t.1 < 0.0),
        "some entered in the warm-up"
    );
    assert!(
        tracks.iter().any(|t| t.1 > 0.0),
        "some entered in the episode"
    );
    assert!(
        tracks.iter().any(|t| t.2.is_some()),
        "some left at the exit"
    );
    for w in tracks.windows(2) {
        assert!(
            w[0].0 < w[1].0 && w[0].1 <= w[1].1,
            "ids in entry order: {w:?}"
        );
    }
    let av = std::fs::read_to_string(dir.path().join("av.csv")).unwrap();
    let mut rows = av.lines();
    assert_eq!(rows.next(), Some("t,av,position,speed,id"));
    let mut last: std::collections::BTreeMap<u64, (f64, f64)> = Default::default();
    for l in rows {
        let f: Vec<f64> = l.split(',').map(|x| x.parse().unwrap()).collect();
        let (t, x, id) = (f[0], f[2], f[4] as u64);
        let tr = tracks
            .iter()
            .find(|tr| tr.0 == id)
            .expect("every sampled AV has a track");
        assert!(
            t >= tr.1 - 1e-9 && tr.2.is_none_or(|e| t <= e + 1e-9),
            "{l}: {tr:?}"
        );
        assert!((0.0..=20.0).contains(&x), "{l}");
        if let Some(&(t0, x0)) = last.get(&id) {
            assert!(t > t0 && x >= x0 - 1e-12, "AV {id} moves downstream: {l}");
        }
        last.insert(id, (t, x));
    }
    assert!(dir.path().join("time_space.png").is_file());
}
