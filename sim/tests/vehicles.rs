//! The vehicle labels of `sim::vehicles` (Newell's cumulative counts): uniform flow, a two-speed
//! platoon against its analytic solution, the labels' spacing on a ring, travel times on a
//! constant-speed road, the per-vehicle and cell-based speed spreads without gaps, the speed
//! interval h against 2h on ring-stopgo, the recorded trajectories, and bad `[vehicles]` input.

use sim::{Env, FuelModel, Scenario, run_episode};

fn scenario(text: &str) -> Scenario {
    Scenario::from_toml_str(text, "vehicles-test.toml").unwrap()
}

/// `sc` with `[vehicles]` set to `table` (the body of the table).
fn with_vehicles(sc: &Scenario, table: &str) -> Scenario {
    scenario(&format!("{}\n[vehicles]\n{table}\n", sc.to_toml_string()))
}

/// A uniform LWR ring at density 0.5 on 16 cells: every number of the scheme (dx = 1/16,
/// dt = 1/32, the flux 1/4, the labels' spacing 1/16) is a dyadic rational, so the arithmetic
/// of the labels is exact and a spread of exactly 0 is the right answer, not a round-off.
const UNIFORM_RING: &str = r#"
name = "uniform-ring"
[road]
length = 1.0
cells = 16
boundary = "ring"
[initial]
segments = [ { from = 0.0, to = 1.0, rho = 0.5 } ]
[time]
horizon = 2.0
cfl = 0.5
[control]
interval = 0.125
[vehicles]
count = 8
speed_interval = 0.03125
"#;

/// A uniform LWR open road at density 0.25 fed at its own flux 3/16 (free flow, no queue),
/// dyadic like `UNIFORM_RING`; labels enter and leave.
const UNIFORM_OPEN: &str = r#"
name = "uniform-open"
[road]
length = 1.0
cells = 16
[initial]
segments = [ { from = 0.0, to = 1.0, rho = 0.25 } ]
[time]
horizon = 4.0
cfl = 0.5
[control]
interval = 0.125
[inflow]
points = [ { t = 0.0, flux = 0.1875 } ]
[vehicles]
count = 8
speed_interval = 0.0625
"#;

#[test]
fn uniform_flow_has_a_per_vehicle_speed_std_of_exactly_zero() {
    for (text, v) in [(UNIFORM_RING, 0.5), (UNIFORM_OPEN, 0.75)] {
        let sc = scenario(text);
        let mut env = Env::new(&sc);
        env.reset(0);
        let mut entered = 0;
        let first0 = env.vehicles().first();
        for _ in 0..sc.episode_steps() {
            let out = env.step(&[]).unwrap();
            let veh = env.vehicles();
            assert!(!veh.positions().is_empty());
            assert_eq!(veh.queued(), 0);
            // Every vehicle, those that entered during the last 2h included, drives at v.
            assert!(veh.speeds().iter().all(|&s| s == v), "{:?}", veh.speeds());
            assert!(veh.accelerations().iter().all(|&a| a == 0.0));
            assert_eq!(out.metrics.speed_std, 0.0, "{}", sc.name());
            // All of them at one speed and no acceleration: M Delta vehicles at f(v, 0).
            let fm = FuelModel::LIGHT_VEHICLE;
            let n = veh.positions().len() as f64 * veh.spacing();
            let fuel = n * fm.rate(30.0 * v, 0.0) / fm.rate(30.0, 0.0);
            assert!((out.metrics.fuel - fuel).abs() < 1e-12, "{out:?}");
            entered = veh.first() - first0;
        }
        if !sc.is_ring() {
            // Labels left at the exit and entered upstream: 3/16 per time unit over 4, at 32
            // labels per mass unit.
            assert_eq!(entered, 24, "labels that left the open road");
        }
    }
    // With an AV that cannot be passed following the traffic (it is one of the vehicles, at
    // the same speed), LWR and ARZ: zero up to round-off (the AV's cut cell divides by its
    // region widths, so the arithmetic is no longer exact).
    for model in ["", "[model]\nkind = \"arz\"\n"] {
        let text = format!(
            "{}{model}[[av]]\nposition = 0.34375\nalpha = 0.0\nspeed = 1.0\n",
            UNIFORM_RING.replace("cfl = 0.5", "cfl = 0.3")
        );
        let sc = scenario(&text);
        let mut env = Env::new(&sc);
        for _ in 0..sc.episode_steps() {
            let out = env.step(&[1.0]).unwrap();
            assert_eq!(env.vehicles().av_labels(), &[Some(0)]);
            assert!(out.metrics.speed_std < 1e-12, "{model}: {:?}", out.metrics);
        }
    }
    // The same without dyadic numbers: zero up to round-off.
    let text = UNIFORM_RING
        .replace("rho = 0.5", "rho = 0.37")
        .replace("cells = 16", "cells = 50")
        .replace("count = 8", "count = 23")
        .replace("speed_interval = 0.03125", "speed_interval = 0.01");
    let sc = scenario(&text);
    let mut env = Env::new(&sc);
    for _ in 0..sc.episode_steps() {
        let out = env.step(&[]).unwrap();
        assert!(out.metrics.speed_std < 1e-12, "{:?}", out.metrics);
        for &s in env.vehicles().speeds() {
            assert!((s - 0.63).abs() < 1e-12, "{s}");
        }
    }
}

/// Two platoons on an open LWR road (Greenshields, V_max = rho_max = 1): density 0.2 (speed
/// 0.8) on [0, 0.5) upstream of density 0.6 (speed 0.4), with transparent ends. The shock
/// moves at s = (f(0.2) - f(0.6)) / (0.2 - 0.6) = 0.2; upstream the flux f(0.2) = 0.16 keeps
/// entering. A vehicle with label k (N(0, 0) = 0, labels growing upstream) starting in the
/// dense platoon (k <= -0.1) drives at 0.4 throughout; one starting upstream of the shock
/// (or entering at t_in = k / 0.16) drives at 0.8 from x0 = -k / 0.2 until it meets the shock,
/// at t* = (0.5 - x0) / 0.6, then at 0.4.
fn platoon_position(k: f64, t: f64) -> f64 {
    if k <= -0.1 {
        return 0.5 + (-0.1 - k) / 0.6 + 0.4 * t;
    }
    let x0 = -k / 0.2;
    let free = x0 + 0.8 * t;
    if free <= 0.5 + 0.2 * t {
        free
    } else {
        let ts = (0.5 - x0) / 0.6;
        0.5 + 0.2 * ts + 0.4 * (t - ts)
    }
}

const PLATOON: &str = r#"
name = "two-speed-platoon"
[road]
length = 1.0
cells = 400
[initial]
segments = [ { from = 0.0, to = 0.5, rho = 0.2 }, { from = 0.5, to = 1.0, rho = 0.6 } ]
[time]
horizon = 1.0
cfl = 0.9
[control]
interval = 0.045
[vehicles]
count = 400
"#;

#[test]
fn a_two_speed_platoon_matches_its_analytic_solution() {
    let sc = scenario(PLATOON);
    let dx = 1.0 / 400.0;
    let h = sc.speed_interval();
    assert!(h >= sc.dt() && 2.0 * h <= sc.control_interval() + 1e-12);
    let mut env = Env::new(&sc);
    env.reset(0);
    let (mut num, mut ana) = (0.0, 0.0);
    let (mut exact, mut total) = (0usize, 0usize);
    for _ in 0..sc.episode_steps() {
        let out = env.step(&[]).unwrap();
        let t = env.time();
        let veh = env.vehicles();
        assert_eq!(veh.anchor(), 0.0);
        let shock = 0.5 + 0.2 * t;
        let mut speeds = Vec::new();
        for (q, (&x, &v)) in veh.positions().iter().zip(veh.speeds()).enumerate() {
            let k = veh.label(veh.first() + q as i64);
            // Every vehicle where the solution puts it, to within the shock's numerical width.
            let xa = platoon_position(k, t);
            assert!((x - xa).abs() < 2.0 * dx, "label {k} at t {t}: {x} vs {xa}");
            let va = (xa - platoon_position(k, t - h)) / h;
            speeds.push(va);
            // Away from the shock (over the whole interval), exactly the platoon's speed.
            if (xa - shock).abs() > 3.0 * dx + 2.0 * h {
                assert!((v - va).abs() < 1e-9, "label {k} at t {t}: {v} vs {va}");
                exact += 1;
            }
            total += 1;
        }
        let n = speeds.len() as f64;
        let mean = speeds.iter().sum::<f64>() / n;
        let std = (speeds.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt();
        num += out.metrics.speed_std;
        ana += std;
        // Both platoons are on the road all episode: the analytic spread is that of two speeds.
        assert!(std > 0.1, "{std}");
    }
    assert!(exact as f64 > 0.9 * total as f64, "{exact} of {total}");
    assert!(
        (num - ana).abs() < 0.02 * ana,
        "per-vehicle speed std {num} vs the analytic {ana} (summed over the steps)"
    );
}

/// The mass of the cell field (uniform cells) between x_a <= x_b on a ring (unwrapped).
fn ring_mass_between(rho: &[f64], length: f64, xa: f64, xb: f64) -> f64 {
    let n = rho.len();
    let dx = length / n as f64;
    let cum = |x: f64| {
        let laps = (x / length).floor();
        let r = x - laps * length;
        let j = ((r / dx).floor() as usize).min(n - 1);
        let whole: f64 = rho[..j].iter().sum::<f64>() * dx;
        laps * rho.iter().sum::<f64>() * dx + whole + rho[j] * (r - j as f64 * dx)
    };
    cum(xb) - cum(xa)
}

#[test]
fn on_a_ring_the_label_spacings_add_up_to_the_vehicles_on_the_road() {
    let sc = Scenario::load("ring-stopgo").unwrap();
    for sc in [
        sc.without_avs(),
        with_vehicles(&sc.without_avs(), "count = 137"),
    ] {
        let mut env = Env::new(&sc);
        env.reset(3);
        for step in 0..12 {
            env.step(&[]).unwrap();
            let veh = env.vehicles();
            let x = veh.positions();
            let m = x.len();
            assert_eq!(m, sc.vehicle_count());
            let mass: f64 = env.density().iter().sum::<f64>() / sc.cells() as f64;
            assert!((m as f64 * veh.spacing() - mass).abs() < 1e-12 * mass);
            // Label j + 1 is behind label j, and label M is label 0 one lap behind.
            let mut sum = 0.0;
            for j in 0..m {
                let behind = if j + 1 < m { x[j + 1] } else { x[0] - 1.0 };
                let gap = ring_mass_between(env.density(), 1.0, behind, x[j]);
                assert!(
                    (gap - veh.spacing()).abs() < 1e-9,
                    "step {step}, gap {j}: {gap} vs spacing {}",
                    veh.spacing()
                );
                sum += gap;
            }
            // The gaps add up to the vehicles on the road (of the [physical] vehicle size).
            assert!((sum - mass).abs() < 1e-9, "{sum} vs {mass}");
        }
    }
}

#[test]
fn the_av_is_one_of_the_vehicles_on_a_ring() {
    let sc = Scenario::load("ring-stopgo").unwrap();
    let mut env = Env::new(&sc);
    env.reset(1);
    let veh = env.vehicles();
    // At reset the AV is vehicle 0: label 0 is its label and its position.
    assert_eq!(veh.av_labels(), &[Some(0)]);
    assert!((veh.positions()[0] - env.av_positions()[0]).abs() < 1e-12);
    // Commands that slow it, free it and jerk it about.
    let commands = [0.57f32, 0.2, 1.0, 0.0, 0.8, 0.45];
    for k in 0..sc.episode_steps() as usize {
        env.step(&[commands[k % commands.len()]]).unwrap();
        let veh = env.vehicles();
        let mass = veh.spacing() * sc.vehicle_count() as f64;
        let j = veh.av_labels()[0].expect("the AV replaces a label");
        // An AV that cannot be passed keeps its label (no vehicle crosses it): it stays
        // vehicle 0.
        assert_eq!(j, 0, "step {k}");
        let x = veh.positions();
        let y = env.av_positions()[0];
        // Its label's trajectory is the AV's (in the label's lap), its speed the AV's.
        assert!((x[j as usize] - y - (x[j as usize] - y).round()).abs() < 1e-12);
        // The labels are in order behind one another, once round the ring.
        for w in x.windows(2) {
            assert!(w[1] <= w[0], "{x:?}");
        }
        assert!(x[0] - x[x.len() - 1] < 1.0);
        assert!(mass > 0.0);
    }
}

/// A uniform open LWR road fed at its own flux: rho = 0.3, v = 0.7, length 2, so that every
/// vehicle takes L / v = 2 / 0.7 from the entrance to the exit.
const CONSTANT_SPEED: &str = r#"
name = "constant-speed"
[road]
length = 2.0
cells = 100
[initial]
segments = [ { from = 0.0, to = 2.0, rho = 0.3 } ]
[time]
horizon = 5.9
cfl = 0.9
[control]
interval = 0.1
[inflow]
points = [ { t = 0.0, flux = 0.21 } ]
"#;

#[test]
fn on_a_constant_speed_road_each_vehicles_travel_time_is_analytic() {
    let sc = scenario(CONSTANT_SPEED);
    let mut env = Env::new(&sc);
    env.reset(0);
    for _ in 0..sc.episode_steps() {
        env.step(&[]).unwrap();
    }
    let tt = 2.0 / 0.7;
    let trips = env.vehicles().trips();
    // The labels that arrived after t = 0 and left before the end: k in (0, 0.21 T - 0.6].
    let spacing = env.vehicles().spacing();
    let expected = ((0.21 * sc.horizon() - 0.6) / spacing).floor() as u64;
    assert!(expected > 50, "{expected}");
    assert!(
        trips.count.abs_diff(expected) <= 1,
        "{} timed vs {expected}",
        trips.count
    );
    for t in [
        trips.min_travel_time,
        trips.max_travel_time,
        trips.mean_travel_time,
    ] {
        assert!((t - tt).abs() < 1e-9 * tt, "{trips:?} vs {tt}");
    }
    assert!((trips.mean_delay - (tt - 2.0)).abs() < 1e-9, "{trips:?}");
    let s = env.summary();
    assert_eq!(s.timed_vehicles, trips.count);
    assert_eq!(
        (s.mean_travel_time, s.mean_delay),
        (trips.mean_travel_time, trips.mean_delay)
    );
    // A ring times nobody.
    let ring = Scenario::load("ring-stopgo").unwrap();
    let mut env = Env::new(&ring);
    env.step(&[1.0]).unwrap();
    assert_eq!(env.summary().timed_vehicles, 0);
}

#[test]
fn without_gaps_the_cell_based_and_per_vehicle_speed_std_agree_to_one_percent() {
    // ring-stopgo without its AV: jamitons, no vacuum (the density stays above 0.3). With the
    // speeds taken over one PDE step, both read the same instantaneous spread; over the default
    // h (3 steps) the per-vehicle one is about 1% lower, the averaging over h.
    let base = Scenario::load("ring-stopgo").unwrap().without_avs();
    let sc = with_vehicles(&base, &format!("speed_interval = {}", base.dt()));
    assert_eq!(sc.speed_interval(), sc.dt());
    for seed in 0..3 {
        let mut env = Env::new(&sc);
        env.reset(seed);
        let mut min_rho = f64::INFINITY;
        for _ in 0..sc.episode_steps() {
            env.step(&[]).unwrap();
            min_rho = env.density().iter().copied().fold(min_rho, f64::min);
        }
        assert!(min_rho >= 0.2, "seed {seed}: min density {min_rho}");
        let s = env.summary();
        assert!(s.cell_speed_std > 0.1, "{s:?}");
        let rel = (s.speed_std - s.cell_speed_std).abs() / s.cell_speed_std;
        assert!(
            rel < 0.01,
            "seed {seed}: per vehicle {} vs cells {} ({:.2}%)",
            s.speed_std,
            s.cell_speed_std,
            100.0 * rel
        );
    }
}

#[test]
fn the_per_vehicle_speed_std_agrees_between_h_and_2h_on_ring_stopgo() {
    let sc = Scenario::load("ring-stopgo").unwrap();
    let h = sc.speed_interval();
    assert_eq!((h / sc.dt()).round(), 3.0, "the default h on ring-stopgo");
    let sc2 = with_vehicles(&sc, &format!("speed_interval = {}", 2.0 * h));
    assert!((sc2.speed_interval() - 2.0 * h).abs() < 1e-12);
    // No control, and a constant command that dissolves the waves.
    for action in [1.0f32, 0.57] {
        let mean = |sc: &Scenario| {
            let mut acc = 0.0;
            for seed in 0..4 {
                let mut env = Env::new(sc);
                env.reset(seed);
                for _ in 0..sc.episode_steps() {
                    env.step(&[action]).unwrap();
                }
                acc += env.summary().speed_std / 4.0;
            }
            acc
        };
        let (a, b) = (mean(&sc), mean(&sc2));
        assert!(
            (a - b).abs() < 0.02 * a,
            "action {action}: speed std {a} (h) vs {b} (2h)"
        );
    }
}

#[test]
fn run_episode_records_every_vehicles_trajectory() {
    // A ring: all M labels at every save, vehicle 0 the AV, every trajectory moving forward.
    let sc = scenario(
        &Scenario::load("ring-stopgo")
            .unwrap()
            .to_toml_string()
            .replace("horizon = 20.0", "horizon = 2.0"),
    );
    let rec = run_episode(&sc, 2, &mut |_: &[f32], a: &mut [f32]| a.fill(0.6)).unwrap();
    let m = sc.vehicle_count();
    assert_eq!(rec.vehicle_positions.len(), rec.times.len());
    assert!(rec.vehicle_first.iter().all(|&f| f == 0));
    assert!(rec.vehicle_on_road.iter().all(|&n| n == m));
    let at_av = |x: f64, av: f64| (x.rem_euclid(1.0) - av).abs() < 1e-9;
    for (f, x) in rec.vehicle_positions.iter().enumerate() {
        assert_eq!(x.len(), m);
        let av = rec.avs[f].position;
        // The AV cannot be passed: it is vehicle 0 throughout.
        assert!(at_av(x[0], av), "frame {f}");
        assert_eq!(x.iter().filter(|&&p| at_av(p, av)).count(), 1, "frame {f}");
        assert!(x.windows(2).all(|w| w[1] <= w[0]) && x[0] - x[m - 1] < 1.0);
        if f > 0 {
            let prev = &rec.vehicle_positions[f - 1];
            for (j, (&a, &b)) in x.iter().zip(prev).enumerate() {
                assert!(a >= b, "frame {f} label {j}: {a} < {b}");
            }
        }
    }
    assert!((rec.vehicle_spacing * m as f64 - 0.45).abs() < 0.01);
    // An open road with an entrance queue: live labels on the road, then queued ones at 0.
    let sc = Scenario::load("highway-stopgo").unwrap();
    let rec = run_episode(&sc, 0, &mut |_: &[f32], _: &mut [f32]| {}).unwrap();
    for (f, x) in rec.vehicle_positions.iter().enumerate() {
        let on = rec.vehicle_on_road[f];
        assert!(on <= x.len());
        assert!(x[..on].windows(2).all(|w| w[0] >= w[1]));
        assert!(x[..on].iter().all(|&p| (0.0..=2.0).contains(&p)));
        assert!(x[on..].iter().all(|&p| p == 0.0));
        if f > 0 {
            assert!(rec.vehicle_first[f] >= rec.vehicle_first[f - 1]);
        }
    }
    assert!(
        rec.vehicle_first.last() > rec.vehicle_first.first(),
        "vehicles left the road"
    );
}

fn err(text: &str) -> String {
    match Scenario::from_toml_str(text, "bad.toml") {
        Ok(_) => panic!("accepted:\n{text}"),
        Err(e) => e.to_string(),
    }
}

fn assert_names(msg: &str, parts: &[&str]) {
    for p in ["bad.toml"].iter().chain(parts) {
        assert!(msg.contains(p), "the message must mention `{p}`: {msg}");
    }
}

#[test]
fn bad_vehicles_input_names_the_field_the_value_and_what_was_expected() {
    // ring-stopgo: dt = 0.5 / 167, control interval 0.5.
    let base = Scenario::load("ring-stopgo").unwrap().to_toml_string();
    let with = |table: &str| format!("{base}\n[vehicles]\n{table}\n");
    for bad in ["0", "1", "-3", "10001"] {
        let m = err(&with(&format!("count = {bad}")));
        assert_names(&m, &["vehicles.count", bad, "[2, 10000]"]);
    }
    // Shorter than one PDE step, not a positive number, longer than half the control interval.
    for (bad, shown) in [
        ("0.001", "0.001"),
        ("0.0", "= 0:"),
        ("-0.1", "-0.1"),
        ("nan", "NaN"),
        ("inf", "inf"),
    ] {
        let m = err(&with(&format!("speed_interval = {bad}")));
        assert_names(
            &m,
            &[
                "vehicles.speed_interval",
                shown,
                "at least one PDE time step",
            ],
        );
    }
    for bad in ["0.3", "0.26"] {
        let m = err(&with(&format!("speed_interval = {bad}")));
        assert_names(
            &m,
            &[
                "vehicles.speed_interval",
                bad,
                "at most half the control interval",
            ],
        );
    }
    // A key the table does not have.
    let m = err(&with("labels = 4"));
    assert_names(&m, &["labels", "[vehicles]"]);
    // The bounds themselves are accepted, and h is rounded to whole PDE steps.
    let dt = 0.5 / 167.0;
    for ok in [
        "count = 2",
        "count = 10000",
        "speed_interval = 0.25",
        &format!("speed_interval = {dt}"),
    ] {
        Scenario::from_toml_str(&with(ok), "ok.toml").unwrap_or_else(|e| panic!("{ok}: {e}"));
    }
    let sc =
        Scenario::from_toml_str(&with(&format!("speed_interval = {}", 2.4 * dt)), "x").unwrap();
    assert!((sc.speed_interval() - 2.0 * dt).abs() < 1e-15);
    // A control interval of one PDE step leaves no room for an explicit h (2 h <= it).
    let one = UNIFORM_RING.replace("interval = 0.125", "interval = 0.03125");
    let m = err(&one);
    assert_names(&m, &["vehicles.speed_interval", "control.interval"]);
    // Without the key it takes one step, and the first acceleration of an episode is 0.
    let one = one.replace("speed_interval = 0.03125\n", "");
    let sc = scenario(&one);
    assert_eq!(sc.speed_interval(), sc.dt());
    let mut env = Env::new(&sc);
    for _ in 0..4 {
        let out = env.step(&[]).unwrap();
        assert_eq!(out.metrics.speed_std, 0.0);
        assert!(env.vehicles().accelerations().iter().all(|&a| a == 0.0));
    }
}

#[test]
fn labels_driven_over_a_simulation_read_what_env_reads() {
    // The public driving API (`Vehicles::on_simulation`) over raw PDE steps gives the step's
    // `speed_std` of `Env::step`, bit for bit.
    let sc = Scenario::load("ring-stopgo").unwrap();
    let mut env = Env::new(&sc);
    env.reset(4);
    let mut sim = sim::Simulation::new(&sc, 4);
    sim.set_desired_speeds(&[0.57f32 as f64]).unwrap();
    let mut labels = sim::Vehicles::on_simulation(&sim);
    assert_eq!(labels.positions(), env.vehicles().positions());
    for _ in 0..6 {
        let out = env.step(&[0.57]).unwrap();
        labels.begin_control_step(&sim);
        for i in 1..=sc.substeps() {
            sim.substep();
            labels.after_substep(&sim, i);
        }
        let std = labels.end_control_step(&sim);
        assert_eq!(std, out.metrics.speed_std);
        assert_eq!(labels.speeds(), env.vehicles().speeds());
        assert_eq!(labels.positions(), env.vehicles().positions());
    }
}
