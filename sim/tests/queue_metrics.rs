//! The entrance queue of demand boundaries and the operator metrics: mass balance with the queue,
//! travel time, delay, vehicles served and fuel against analytic values, and the property the
//! transparent upstream boundary broke (holding the AV back cannot lower total travel time once
//! the vehicles it holds are counted).

use sim::{Env, FuelModel, Scenario, Simulation};

/// An open road with a fixed demand `demand` and an AV at x = 0.1 (or none).
fn demand_road(demand: f64, av: bool) -> Scenario {
    let av = if av {
        "[[av]]\nposition = 0.1\nalpha = 0.6\nspeed = 1.0\n"
    } else {
        ""
    };
    let text = format!(
        r#"
name = "demand-road"
[road]
length = 1.0
cells = 100
boundary = "open"
[initial]
segments = [ {{ from = 0.0, to = 0.6, rho = 0.3 }}, {{ from = 0.6, to = 1.0, rho = 0.8 }} ]
{av}
[time]
horizon = 2.0
cfl = 0.9
[inflow]
points = [ {{ t = 0.0, flux = {demand} }} ]
"#
    );
    Scenario::from_toml_str(&text, "demand-road").unwrap()
}

#[test]
fn on_road_mass_plus_queue_changes_by_demand_minus_outflow() {
    // The AV stops near the entrance: the road cannot take the demand, and the queue must grow.
    let sc = demand_road(0.24, true);
    let mut sim = Simulation::new(&sc, 0);
    let m0 = sim.mass();
    let mut max_queue: f64 = 0.0;
    for k in 0..4000 {
        // Stopped for a while, then released, then stopped again: the queue fills and drains.
        let v = if (k / 600) % 2 == 0 { 0.0 } else { 1.0 };
        sim.set_desired_speeds(&[v]).unwrap();
        sim.substep();
        let q = sim.queue();
        assert!(q >= 0.0, "queue {q} < 0 at step {k}");
        max_queue = max_queue.max(q);
        let expected = m0 + sim.mass_demand() - sim.mass_out();
        let err = (sim.mass() + q - expected).abs() / expected.max(1e-300);
        assert!(
            err < 1e-12,
            "step {k}: mass + queue off by {err:e} (relative)"
        );
        // The entering flux is what the demand and the queue gave.
        let entered = sim.mass_in();
        assert!(
            (sim.mass_demand() - entered - q).abs() < 1e-12 * sim.mass_demand().max(1.0),
            "step {k}: demand {} != entered {entered} + queue {q}",
            sim.mass_demand()
        );
    }
    assert!(
        max_queue > 0.01,
        "the stopped AV must back traffic up into the queue (max {max_queue})"
    );
}

#[test]
fn queue_stays_empty_without_av_below_capacity() {
    // Free flow downstream too (no jam whose tail could reach the entrance).
    let text = demand_road(0.2, false)
        .to_toml_string()
        .replace("rho = 0.8", "rho = 0.1");
    let sc = Scenario::from_toml_str(&text, "free").unwrap();
    let mut sim = Simulation::new(&sc, 3);
    for _ in 0..3000 {
        sim.substep();
        assert_eq!(sim.queue(), 0.0);
    }
    assert!(sim.mass_in() > 0.3, "the demand entered: {}", sim.mass_in());
}

#[test]
fn transparent_upstream_boundary_has_no_queue() {
    let text = r#"
name = "transparent"
[road]
cells = 50
[initial]
segments = [ { from = 0.0, to = 1.0, rho = 0.3 } ]
[[av]]
position = 0.1
alpha = 0.6
speed = 0.0
[time]
horizon = 1.0
cfl = 0.9
"#;
    let sc = Scenario::from_toml_str(text, "transparent").unwrap();
    assert!(!sc.has_entrance_queue());
    let mut sim = Simulation::new(&sc, 0);
    for _ in 0..500 {
        sim.substep();
    }
    assert_eq!(sim.queue(), 0.0);
    assert!(demand_road(0.2, false).has_entrance_queue());
}

/// A uniform free-flow road in non-normalized units, fed exactly its own flux.
fn uniform_free_flow() -> Scenario {
    // rho = 0.8 of rho_max = 4 is 0.2 normalized; speed 0.8 V_max = 2.4; flux 1.92.
    let text = r#"
name = "uniform"
[road]
length = 2.0
cells = 80
v_max = 3.0
rho_max = 4.0
[initial]
segments = [ { from = 0.0, to = 2.0, rho = 0.8 } ]
[time]
horizon = 1.5
cfl = 0.9
[control]
interval = 0.1
[inflow]
points = [ { t = 0.0, flux = 1.92 } ]
[physical]
v_max = 25.0      # m/s
length = 2000.0   # m
rho_max = 0.12    # vehicles per m
"#;
    Scenario::from_toml_str(text, "uniform").unwrap()
}

#[test]
fn travel_time_delay_served_and_fuel_of_a_uniform_free_flow_road_are_analytic() {
    let sc = uniform_free_flow();
    let mut env = Env::new(&sc);
    env.reset(0);
    for _ in 0..sc.episode_steps() {
        let out = env.step(&[]).unwrap();
        let m = out.metrics;
        // Normalized: 0.2 of a jam-full road on it, none queued, the delay rate 0.2 (1 - 0.8).
        assert!((m.vehicles - 0.2).abs() < 1e-12, "{m:?}");
        assert_eq!(m.queue, 0.0);
        assert!((m.delay - 0.2 * 0.2).abs() < 1e-12, "{m:?}");
        assert!(m.cell_speed_std.abs() < 1e-7, "{m:?}");
        assert!(m.speed_std.abs() < 1e-7, "{m:?}");
    }
    let s = env.summary();
    let t = sc.horizon();
    assert!((t - 1.5).abs() < 1e-12);
    let close = |a: f64, b: f64| (a - b).abs() < 1e-9 * b.abs().max(1.0);
    // 1.6 vehicles (0.8 x 2.0) on the road for 1.5 time units.
    assert!(close(s.travel_time, 0.8 * 2.0 * t), "{s:?}");
    // Each travels at 0.8 V_max: delay = (1 - 0.8) of the travel time.
    assert!(close(s.delay, 0.2 * 0.8 * 2.0 * t), "{s:?}");
    // The exit passes the flux 1.92 all along.
    assert!(close(s.vehicles_served, 1.92 * t), "{s:?}");
    assert_eq!((s.queue, s.queue_end), (0.0, 0.0));
    // Fuel: 0.2 x 0.12 x 2000 = 48 vehicles at 20 m/s, no acceleration, for 1.5 time units of
    // (2000 m / 2) / (25 m/s / 3) = 120 s each. Biggs & Akcelik with the light vehicle:
    // f = 0.375 + 0.09 (0.333 + 0.00108 * 20^2) * 20 = 1.752 mL/s.
    let f = 0.375 + 0.09 * (0.333 + 0.00108 * 20.0 * 20.0) * 20.0;
    assert!((FuelModel::LIGHT_VEHICLE.rate(20.0, 0.0) - f).abs() < 1e-12);
    let litres = 48.0 * f * t * 120.0 / 1000.0;
    assert!(close(s.fuel, litres), "fuel {} vs {litres}", s.fuel);
    // Per distance: 1.752 mL/s at 20 m/s = 0.0876 L/km = 8.76 L/100 km.
    assert!(close(s.fuel_per_100km, f / 20.0 * 100.0), "{s:?}");
}

/// The shockwave scenario's total travel time under a constant desired speed.
fn shockwave_travel_time(sc: &Scenario, seed: u64, schedule: &dyn Fn(u32) -> f32) -> (f64, f64) {
    let mut env = Env::new(sc);
    env.reset(seed);
    for k in 0..sc.episode_steps() {
        env.step(&[schedule(k)]).unwrap();
    }
    let s = env.summary();
    (s.travel_time, s.queue_end)
}

#[test]
fn holding_the_av_back_cannot_lower_total_travel_time_on_shockwave() {
    let sc = Scenario::load("shockwave").unwrap();
    assert!(sc.has_entrance_queue(), "shockwave has a demand boundary");
    let mut queued = 0.0f64;
    for seed in [0, 1, 2] {
        let (free, _) = shockwave_travel_time(&sc, seed, &|_| 1.0);
        let stops: [(&str, &dyn Fn(u32) -> f32); 4] = [
            ("stopped all episode", &|_| 0.0),
            ("stopped for 24 steps", &|k| if k < 24 { 0.0 } else { 1.0 }),
            ("0.3 V_max", &|_| 0.3),
            ("alternating", &|k| if k % 4 < 2 { 0.0 } else { 1.0 }),
        ];
        for (what, sched) in stops {
            let (tt, q) = shockwave_travel_time(&sc, seed, sched);
            assert!(
                tt >= free - 1e-9 * free,
                "seed {seed}, {what}: travel time {tt} < {free} with the AV at V_max"
            );
            queued = queued.max(q);
        }
    }
    // The AV's queue does reach the entrance, and it is counted instead of leaving the road.
    assert!(queued > 0.0, "no held-back vehicle ever reached the queue");
}

#[test]
fn old_scenario_files_keep_working_and_the_reward_form_round_trips() {
    // No [control] deviation: the default is the std across vehicles; delay/fuel weights 0.
    let sc = demand_road(0.2, true);
    let r = sc.reward();
    assert_eq!(r.deviation, sim::Deviation::Std);
    assert_eq!((r.delay, r.fuel), (0.0, 0.0));
    let spec = sim::RewardSpec {
        weights: [0.1, 0.2, 0.7],
        deviation: sim::Deviation::Tv,
        delay: 0.5,
        fuel: 0.25,
    };
    let t = sc.with_reward(&spec);
    assert_eq!(t.reward(), spec);
    let back = Scenario::from_toml_str(&t.to_toml_string(), "round-trip").unwrap();
    assert_eq!(back.reward(), spec);
    assert!(t.to_toml_string().contains("deviation = \"tv\""));
    // A wrong form is named with the field and what is expected.
    let bad = sc
        .to_toml_string()
        .replace("[time]", "[control]\ndeviation = \"variance\"\n[time]");
    let e = Scenario::from_toml_str(&bad, "bad.toml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("bad.toml") && e.contains("deviation"), "{e}");
}

#[test]
fn the_reward_uses_the_selected_deviation_and_the_delay_and_fuel_weights() {
    let base = Scenario::load("shockwave").unwrap();
    for spec in [
        sim::RewardSpec::from_weights([0.2, 0.3, 0.5]),
        sim::RewardSpec {
            weights: [0.2, 0.3, 0.5],
            deviation: sim::Deviation::Tv,
            delay: 0.0,
            fuel: 0.0,
        },
        sim::RewardSpec {
            weights: [1.0, 0.0, 0.0],
            deviation: sim::Deviation::Std,
            delay: 2.0,
            fuel: 3.0,
        },
    ] {
        let sc = base.with_reward(&spec);
        let mut env = Env::new(&sc);
        env.reset(4);
        for k in 0..10 {
            let out = env.step(&[if k < 5 { 0.0 } else { 1.0 }]).unwrap();
            let m = out.metrics;
            let dev = match spec.deviation {
                sim::Deviation::Std => m.speed_std,
                sim::Deviation::Tv => m.speed_tv,
            };
            let w = spec.weights;
            let expected = w[0] * m.min_flux + w[1] * m.ego_speed
                - w[2] * dev
                - spec.delay * m.delay
                - spec.fuel * m.fuel;
            assert!((out.reward - expected).abs() < 1e-12, "{spec}: {out:?}");
            assert!(m.fuel > 0.0 && m.delay > 0.0, "{m:?}");
        }
    }
}

/// Queue growth is (queue at the end - queue at the start) / the episode's duration: 0 with
/// the AV at V_max below capacity, > 0 when a stopped AV holds the demand back; on a road with
/// a warm-up that fills the queue before the episode, the start is the queue after the warm-up.
#[test]
fn queue_growth_is_the_queue_change_over_the_episode_duration() {
    let sc = Scenario::load("shockwave").unwrap();
    let duration = sc.episode_steps() as f64 * sc.control_interval();
    for (speed, grows) in [(1.0f32, false), (0.0, true)] {
        let rec = sim::run_episode(&sc, 3, &mut |_: &[f32], a: &mut [f32]| a.fill(speed)).unwrap();
        let s = &rec.summary;
        let want = (s.queue_end - rec.queue[0]) / duration;
        assert!(
            (s.queue_growth - want).abs() <= 1e-12 * want.abs().max(1.0),
            "AV at {speed}: growth {} vs {want}",
            s.queue_growth
        );
        assert_eq!(s.queue_growth > 1e-6, grows, "AV at {speed}: {s:?}");
    }
    // A warm-up that builds a queue (the jam's tail, a shock at speed about -0.28, reaches the
    // entrance at t ~ 2.1 here, slowed by the AV): the growth counts only the episode's part, from the queue after the
    // warm-up.
    let file = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/shockwave.toml");
    let text = std::fs::read_to_string(file)
        .unwrap()
        .replace("[time]\n", "[time]\nwarmup = 2.4\n");
    assert!(text.contains("warmup = 2.4"), "{text}");
    let warm = Scenario::from_toml_str(&text, "warm.toml").unwrap();
    let rec = sim::run_episode(&warm, 3, &mut |_: &[f32], a: &mut [f32]| a.fill(1.0)).unwrap();
    let s = &rec.summary;
    assert!(
        rec.queue[0] > 1e-3,
        "the warm-up built a queue: {:?} {s:?}",
        rec.queue
    );
    let want = (s.queue_end - rec.queue[0]) / duration;
    assert!(
        (s.queue_growth - want).abs() <= 1e-12 * want.abs().max(1.0),
        "{} vs {want}",
        s.queue_growth
    );
    assert!(s.queue_growth * duration < s.queue_end - 1e-3, "{s:?}");
}
