//! AVs that enter with the traffic (`[inflow] av_share`): which vehicles are AVs (the share
//! within 3 standard errors of p, the regular mode exact), the order they enter in (queue
//! order, ids in road order), mass and labels conserved while AVs enter and leave (LWR and
//! ARZ), determinism (same seed, VecEnv = Env), no vehicle through an arriving AV that cannot be
//! passed, their entry and exit in the recording, and the errors of bad input.

use sim::{ActionError, Env, Scenario, Simulation, VecEnv, Vehicles, episode_seed, run_episode};

/// An open road of length 1 (100 cells, dx = 0.01) starting at density 0.2, with a constant
/// demand `demand`, the `[inflow]` arrival keys `arrivals`, and `extra` tables.
fn road(model: &str, demand: f64, arrivals: &str, extra: &str) -> String {
    let model = match model {
        "arz" => "[model]\nkind = \"arz\"\norder = 1\n",
        "arz2" => "[model]\nkind = \"arz\"\norder = 2\n[model.noise]\namplitude = 0.01\n",
        _ => "",
    };
    format!(
        r#"
name = "arrivals"
[road]
length = 1.0
cells = 100
boundary = "open"
{model}
[initial]
segments = [ {{ from = 0.0, to = 1.0, rho = 0.2 }} ]
noise = 0.01
[inflow]
points = [ {{ t = 0.0, flux = {demand} }} ]
{arrivals}
[time]
horizon = 4.0
cfl = 0.9
[control]
interval = 0.1
[vehicles]
count = 100
{extra}
"#
    )
}

fn scenario(text: &str) -> Scenario {
    Scenario::from_toml_str(text, "arrivals.toml").unwrap_or_else(|e| panic!("{e}\n{text}"))
}

fn err(text: &str) -> String {
    match Scenario::from_toml_str(text, "bad.toml") {
        Ok(_) => panic!("accepted:\n{text}"),
        Err(e) => e.to_string(),
    }
}

/// Runs `sim` for `steps` PDE steps, calling `check` after each.
fn drive(sim: &mut Simulation, steps: usize, mut check: impl FnMut(&Simulation)) {
    for _ in 0..steps {
        sim.try_substep().unwrap();
        check(sim);
    }
}

/// N at face `k` (0..=cells) of an open road: mass_in - sum_{j<k} rho_j dx.
fn count_at_face(sim: &Simulation, k: usize) -> f64 {
    let sc = sim.scenario();
    let dx = sc.length() / sc.cells() as f64;
    sim.mass_in() - sim.density()[..k].iter().sum::<f64>() * dx
}

/// The exact label of the AV in slot `i` (on the road): N at its cell's right face plus the
/// ahead masses of it and of the AVs ahead of it in the same cell (sim/tests/no_leak.rs).
fn av_label(sim: &Simulation, i: usize) -> f64 {
    let sc = sim.scenario();
    let dx = sc.length() / sc.cells() as f64;
    let y = sim.av_positions();
    let k = (y[i] / dx).floor() as usize;
    let ahead: f64 = (i..y.len())
        .take_while(|&j| (y[j] / dx).floor() as usize == k && y[j] < sc.length())
        .map(|j| sim.av_ahead()[j])
        .sum();
    count_at_face(sim, k + 1) + ahead
}

/// The AVs present are in road order, the arriving ones newest first (upstream), ids unique.
fn assert_road_order(sim: &Simulation, what: &str) {
    let (y, ids, entry) = (sim.av_positions(), sim.av_ids(), sim.av_entry_times());
    for i in 1..y.len() {
        assert!(y[i - 1] <= y[i], "{what}: AVs out of road order: {y:?}");
        assert!(ids[i - 1] > ids[i], "{what}: ids not newest first: {ids:?}");
        assert!(entry[i - 1] >= entry[i], "{what}: entries {entry:?}");
    }
}

#[test]
fn the_share_of_admitted_vehicles_that_are_avs_is_within_three_standard_errors_of_p() {
    for (model, p) in [("lwr", 0.1), ("arz", 0.05), ("lwr", 0.5)] {
        let sc = scenario(&road(model, 0.22, &format!("av_share = {p}"), ""));
        let (mut veh, mut avs) = (0u64, 0u64);
        let mut per_seed = Vec::new();
        for seed in 0..8u64 {
            let mut sim = Simulation::new(&sc, seed);
            drive(&mut sim, 3000, |_| {});
            let (v, a) = sim.admissions();
            veh += v;
            avs += a;
            per_seed.push(a);
        }
        let share = avs as f64 / veh as f64;
        let se = (p * (1.0 - p) / veh as f64).sqrt();
        eprintln!("{model}, p = {p}: {avs} AVs of {veh} vehicles, share {share:.4} (SE {se:.4})");
        assert!(
            veh > 10_000,
            "{model}: too few vehicles ({veh}) to test the share"
        );
        assert!(
            (share - p).abs() <= 3.0 * se,
            "{model}, p = {p}: share {share} is more than 3 standard errors ({se}) from p"
        );
        // Seeded per episode: the seeds draw different AVs.
        per_seed.sort();
        per_seed.dedup();
        assert!(per_seed.len() > 1, "{model}: every seed drew the same AVs");
    }
}

#[test]
fn the_regular_mode_makes_exactly_every_one_over_p_th_vehicle_an_av() {
    for p in [0.25, 0.05, 0.3, 1.0] {
        let sc = scenario(&road(
            "lwr",
            0.22,
            &format!("av_share = {p}\nav_mode = \"regular\"\nmax_avs = 400"),
            "",
        ));
        let mut sim = Simulation::new(&sc, 3);
        let mut checked = 0;
        drive(&mut sim, 2000, |s| {
            let (veh, avs) = s.admissions();
            assert_eq!(
                avs,
                (veh as f64 * p).floor() as u64,
                "p = {p}: {veh} vehicles"
            );
            checked += 1;
        });
        assert!(sim.admissions().1 > 10 && checked == 2000, "p = {p}");
    }
}

#[test]
fn avs_enter_in_queue_order_and_each_is_its_own_label() {
    // Demand above the capacity (0.25 for LWR): a queue builds at the entrance and the vehicles
    // are admitted from it in order. Every 4th vehicle is an AV (admissions 3, 7, 11, ...) and
    // none can be passed, so the m-th arriving AV (id m) is label 4 m + 3 for its whole trip:
    // its count N is the one it entered with, the 4m + 4-th multiple of Delta.
    for model in ["lwr", "arz"] {
        let sc = scenario(&road(
            model,
            0.3,
            "av_share = 0.25\nav_mode = \"regular\"\nav_alpha = 0.0\nav_speed = 0.8",
            "",
        ));
        let mut sim = Simulation::new(&sc, 2);
        let mut labels = Vehicles::on_simulation(&sim);
        let delta = labels.spacing();
        let mut max_queue: f64 = 0.0;
        let mut seen = 0;
        for _ in 0..sc.episode_steps() {
            labels.begin_control_step(&sim);
            for i in 1..=sc.substeps() {
                sim.try_substep().unwrap();
                labels.after_substep(&sim, i);
                assert_road_order(&sim, model);
                for (i, &id) in sim.av_ids().iter().enumerate() {
                    if sim.av_positions()[i] < sc.length() {
                        let n = av_label(&sim, i);
                        let want = (4 * id + 4) as f64 * delta;
                        assert!(
                            (n - want).abs() < 1e-9,
                            "{model}: AV {id} at N = {n}, its label is {want}"
                        );
                    }
                }
                max_queue = max_queue.max(sim.queue());
            }
            labels.end_control_step(&sim);
            // The label each AV replaces is its own (lattice index = admission index).
            for (k, lab) in labels.av_labels().iter().enumerate() {
                let id = sim.av_ids()[k];
                if sim.av_positions()[k] < sc.length() {
                    assert_eq!(*lab, Some(4 * id as i64 + 3), "{model}: AV {id}");
                    seen += 1;
                }
            }
        }
        assert!(max_queue > 0.05, "{model}: no queue built ({max_queue})");
        assert!(seen > 50, "{model}: too few AVs checked ({seen})");
    }
}

#[test]
fn mass_and_labels_are_conserved_while_avs_enter_and_leave() {
    let cases = [
        ("lwr", "av_share = 0.2\nav_speed = 0.9"),
        ("lwr", "av_share = 0.3\nav_alpha = 0.0\nav_speed = 0.5"),
        ("arz", "av_share = 0.2\nav_speed = 0.9"),
        ("arz2", "av_share = 0.3\nav_alpha = 0.0\nav_speed = 0.6"),
    ];
    for (model, arrivals) in cases {
        for demand in [0.2, 0.3] {
            let what = format!("{model}, demand {demand}, {}", arrivals.replace('\n', " "));
            let sc = scenario(&road(model, demand, arrivals, ""));
            let mut sim = Simulation::new(&sc, 5);
            let mut labels = Vehicles::on_simulation(&sim);
            let start = sim.mass() + sim.queue();
            let (mut entered, mut left) = (0u64, 0usize);
            for _ in 0..sc.episode_steps() {
                labels.begin_control_step(&sim);
                for i in 1..=sc.substeps() {
                    let before: Vec<u64> = sim.av_ids().to_vec();
                    sim.try_substep().unwrap();
                    labels.after_substep(&sim, i);
                    left += before
                        .iter()
                        .filter(|id| !sim.av_ids().contains(id))
                        .count();
                    // Mass: road + queue changes only by the demand that arrived and the mass
                    // that left (the AVs move none of it when they enter or leave).
                    let now = sim.mass() + sim.queue();
                    let want = start + sim.mass_demand() - sim.mass_out();
                    assert!((now - want).abs() < 1e-12, "{what}: mass {now} vs {want}");
                }
                labels.end_control_step(&sim);
                // Labels: those live are exactly E < k <= A (on the road, then queued), with
                // E = N(L) and A = mass_in + queue, and each AV replaces its own.
                let (first, n) = (labels.first(), labels.positions().len() as i64);
                let last = first + n + labels.queued() as i64 - 1;
                let e = sim.mass_in() - sim.mass();
                let a = sim.mass_in() + sim.queue();
                let eps = 1e-12;
                assert!(labels.label(first - 1) <= e + eps && e < labels.label(first) + eps);
                assert!(labels.label(last) <= a + eps && a < labels.label(last + 1) + eps);
                let mut taken: Vec<i64> = labels.av_labels().iter().flatten().copied().collect();
                let on_road = sim
                    .av_positions()
                    .iter()
                    .filter(|&&y| y < sc.length())
                    .count();
                taken.sort();
                taken.dedup();
                assert_eq!(
                    taken.len(),
                    on_road,
                    "{what}: AV labels {:?}",
                    labels.av_labels()
                );
                // Admissions: the labels 0..admitted crossed the entrance (label 0 at Delta).
                let (adm, avs) = sim.admissions();
                entered = avs;
                assert!(adm == 0 || labels.label(adm as i64 - 1) <= sim.mass_in() + eps);
                assert!(sim.mass_in() < labels.label(adm as i64) + eps, "{what}");
            }
            eprintln!("{what}: {entered} AVs entered, {left} left");
            assert!(
                entered > 10 && left > 3,
                "{what}: {entered} entered, {left} left"
            );
        }
    }
}

#[test]
fn no_vehicle_passes_an_arriving_av_that_cannot_be_passed() {
    // Each arriving AV with alpha = 0 keeps its count N (its label) from entry to exit; at a
    // command of 0.4 V_max it holds a platoon behind it and opens a gap ahead.
    for model in ["lwr", "arz", "arz2"] {
        let sc = scenario(&road(
            model,
            0.24,
            "av_share = 0.2\nav_alpha = 0.0\nav_speed = 0.4",
            "",
        ));
        let mut sim = Simulation::new(&sc, 9);
        let mut first: std::collections::HashMap<u64, f64> = Default::default();
        let mut worst: f64 = 0.0;
        let mut checked = 0;
        for _ in 0..sc.episode_steps() as usize * sc.substeps() {
            sim.try_substep().unwrap();
            for i in 0..sim.av_positions().len() {
                if sim.av_positions()[i] >= sc.length() {
                    continue;
                }
                let id = sim.av_ids()[i];
                let n = av_label(&sim, i);
                let n0 = *first.entry(id).or_insert(n);
                worst = worst.max((n - n0).abs());
                checked += 1;
            }
        }
        eprintln!(
            "{model}: {} AVs, {checked} checks, worst label change {worst:e}",
            first.len()
        );
        assert!(first.len() > 20, "{model}");
        // Mass units; a vehicle label is Delta = 0.002 of them here.
        assert!(worst < 1e-12, "{model}: a label moved by {worst}");
    }
}

#[test]
fn arriving_avs_follow_their_command_and_can_be_passed_at_alpha_0_6() {
    // At alpha = 0.6 and a command of 0.3 V_max on a free road the AVs are passed: their
    // labels grow (vehicles overtake them), by at most dt F_alpha(s) per step.
    let sc = scenario(&road("lwr", 0.15, "av_share = 0.1\nav_speed = 0.3", ""));
    let mut sim = Simulation::new(&sc, 4);
    let mut prev: std::collections::HashMap<u64, f64> = Default::default();
    let mut passed = 0.0;
    let dt = sc.dt();
    drive(&mut sim, 2000, |s| {
        for i in 0..s.av_positions().len() {
            if s.av_positions()[i] >= sc.length() {
                continue;
            }
            let (id, n, v) = (s.av_ids()[i], av_label(s, i), s.av_speeds()[i]);
            assert!(v <= 0.3 + 1e-12, "AV {id} faster than its command: {v}");
            if let Some(&p) = prev.get(&id) {
                let f_alpha = 0.6 * (1.0 - v) * (1.0 - v) / 4.0;
                assert!(n - p >= -1e-12 && n - p <= dt * f_alpha + 1e-12, "AV {id}");
                passed += n - p;
            }
            prev.insert(id, n);
        }
    });
    assert!(passed > 0.01, "nothing passed the AVs ({passed})");
}

#[test]
fn the_same_seed_gives_the_same_episode() {
    let sc = scenario(&road("arz2", 0.26, "av_share = 0.15\nav_speed = 0.9", ""));
    let run = |seed: u64| {
        let mut env = Env::new(&sc);
        env.reset(seed);
        let mut trace: Vec<u64> = Vec::new();
        for _ in 0..sc.episode_steps() {
            let out = env.step(&[]).unwrap();
            trace.push(out.reward.to_bits());
            trace.extend(out.obs.iter().map(|x| x.to_bits() as u64));
            trace.extend(env.density().iter().map(|x| x.to_bits()));
            trace.extend(env.av_positions().iter().map(|x| x.to_bits()));
            trace.extend(env.av_ids().iter().copied());
            trace.extend(env.av_entry_times().iter().map(|x| x.to_bits()));
            trace.extend(env.vehicles().speeds().iter().map(|x| x.to_bits()));
        }
        trace.push(format!("{:?}", env.summary()).len() as u64);
        trace
    };
    assert_eq!(run(42), run(42), "same seed, different episode");
    assert_ne!(run(42), run(43), "the seed should matter");
}

#[test]
fn vec_env_equals_env_bit_for_bit_through_auto_resets() {
    for model in ["lwr", "arz"] {
        let text = road(
            model,
            0.26,
            "av_share = 0.2\nav_speed = 0.9",
            "[[av]]\nposition = 0.5\nalpha = 0.6\nspeed = 1.0\n",
        );
        // A fixed AV too: action 0 drives it.
        let text = text.replace(
            "[time]\nhorizon = 4.0",
            "[time]\nhorizon = 1.0\nwarmup = 0.5",
        );
        let sc = scenario(&text);
        assert_eq!(sc.act_dim(), 1);
        let (n, seed) = (3, 11);
        let mut v = VecEnv::new(&sc, n, seed);
        let mut envs: Vec<Env> = (0..n)
            .map(|e| {
                let mut env = Env::new(&sc);
                env.reset(episode_seed(seed, e, 0));
                env
            })
            .collect();
        let mut episode = vec![0u64; n];
        for k in 0..(3 * sc.episode_steps() as usize + 2) {
            let actions: Vec<f32> = (0..n).map(|e| ((k + e) % 5) as f32 / 4.0).collect();
            v.step(&actions).unwrap();
            for (e, env) in envs.iter_mut().enumerate() {
                let out = env.step(&actions[e..e + 1]).unwrap();
                let od = sc.obs_dim();
                if out.truncated {
                    assert_eq!(&v.final_obs()[e * od..(e + 1) * od], &out.obs[..]);
                    episode[e] += 1;
                    env.reset(episode_seed(seed, e, episode[e]));
                }
                assert_eq!(
                    &v.obs()[e * od..(e + 1) * od],
                    env.obs(),
                    "{model}, env {e}"
                );
                assert_eq!(v.rewards()[e], out.reward as f32, "{model}, env {e}");
                assert_eq!(v.av_positions(e), env.av_positions(), "{model}, env {e}");
                assert_eq!(v.av_ids(e), env.av_ids(), "{model}, env {e}");
                assert_eq!(v.av_entry_times(e), env.av_entry_times(), "{model}");
            }
        }
        assert!(episode.iter().all(|&k| k >= 2), "{model}: no auto-reset");
    }
}

#[test]
fn a_fixed_av_keeps_its_action_and_observation_among_arriving_avs() {
    // A warm-up lets AVs arrive before the fixed AV enters at its drawn position: the AVs are
    // then put in road order, and action 0 and observation entries sensors..sensors + 2 stay
    // the fixed AV's (id 0).
    let text = road(
        "arz",
        0.24,
        "av_share = 0.2\nav_speed = 0.9",
        "[[av]]\nposition = 0.5\nalpha = 0.6\nspeed = 1.0\n",
    )
    .replace(
        "[time]\nhorizon = 4.0",
        "[time]\nhorizon = 4.0\nwarmup = 1.5",
    );
    let sc = scenario(&text);
    let mut env = Env::new(&sc);
    env.reset(1);
    let ids = env.av_ids().to_vec();
    assert!(ids.len() > 2 && ids.contains(&0), "{ids:?}");
    let y = env.av_positions();
    assert!(y.windows(2).all(|w| w[0] <= w[1]), "{y:?}");
    let k0 = ids.iter().position(|&id| id == 0).unwrap();
    assert_eq!(y[k0], 0.5);
    // Arriving AVs entered during the warm-up, before t = 0.
    assert!(env.av_entry_times().iter().any(|&t| t < 0.0));
    let s = sc.sensors();
    assert_eq!(env.obs()[s], 0.5);
    let out = env.step(&[0.0]).unwrap();
    let k0 = env.av_ids().iter().position(|&id| id == 0).unwrap();
    assert_eq!(env.av_speeds()[k0], 0.0, "action 0 stops the fixed AV");
    assert_eq!(out.obs[s + 1], 0.0);
    assert_eq!(out.obs[s], 0.5);
    let out = env.step(&[1.0]).unwrap();
    assert!(out.obs[s + 1] > 0.1 && out.obs[s] > 0.5);
}

#[test]
fn the_recording_has_each_avs_id_entry_and_exit() {
    let sc = scenario(&road("lwr", 0.2, "av_share = 0.2\nav_speed = 0.9", ""));
    let rec = run_episode(&sc, 3, &mut |_, _| {}).unwrap();
    let l = sc.length();
    let exited: Vec<_> = rec.av_tracks.iter().filter(|t| t.exit.is_some()).collect();
    assert!(exited.len() > 10, "{:?}", rec.av_tracks);
    for t in &rec.av_tracks {
        if let Some(x) = t.exit {
            // The AVs drive at most at 0.9 V_max: a trip takes at least L / 0.9.
            assert!(x - t.entry >= l / 0.9 - 1e-9, "{t:?}");
        }
        let samples: Vec<_> = rec.avs.iter().filter(|a| a.id == t.id).collect();
        for a in &samples {
            assert!(a.t >= t.entry - 1e-12 && t.exit.is_none_or(|x| a.t <= x + sc.dt()));
        }
    }
    let ids: Vec<u64> = rec.av_tracks.iter().map(|t| t.id).collect();
    assert!(ids.windows(2).all(|w| w[0] < w[1]));
    // Entries in id order (queue order).
    assert!(rec.av_tracks.windows(2).all(|w| w[0].entry <= w[1].entry));
}

#[test]
fn more_arriving_avs_than_max_avs_is_an_error_of_the_step() {
    // Every vehicle is an AV and at most 3 may be on the road: the step fails, naming the field,
    // its value and the time.
    let sc = scenario(&road("lwr", 0.2, "av_share = 1.0\nmax_avs = 3", ""));
    assert_eq!(sc.max_avs(), 3);
    let mut env = Env::new(&sc);
    env.reset(0);
    let mut failed = None;
    for _ in 0..sc.episode_steps() {
        match env.step(&[]) {
            Ok(_) => assert!(env.av_positions().len() <= 3),
            Err(e) => {
                failed = Some(e);
                break;
            }
        }
    }
    let e = failed.expect("max_avs was never exceeded");
    assert!(
        matches!(e, ActionError::MaxAvsExceeded { max_avs: 3, .. }),
        "{e:?}"
    );
    let m = e.to_string();
    assert!(
        m.contains("inflow.max_avs = 3") && m.contains("t = ") && !m.contains("  "),
        "{m}"
    );
    // VecEnv and Simulation report it too.
    let mut v = VecEnv::new(&sc, 2, 0);
    let e = (0..sc.episode_steps()).find_map(|_| v.step(&[]).err());
    assert!(
        matches!(e, Some(ActionError::MaxAvsExceeded { .. })),
        "{e:?}"
    );
    let mut sim = Simulation::new(&sc, 0);
    let e = (0..100_000).find_map(|_| sim.try_substep().err());
    assert!(e.unwrap().to_string().contains("inflow.max_avs = 3"));
    // During a warm-up: the first step fails before anything moves.
    let warm = scenario(
        &road("lwr", 0.2, "av_share = 1.0\nmax_avs = 3", "")
            .replace("horizon = 4.0", "horizon = 4.0\nwarmup = 2.0"),
    );
    let mut env = Env::new(&warm);
    let t = env.time();
    let e = env.step(&[]).unwrap_err();
    assert_eq!(env.time(), t);
    match e {
        ActionError::MaxAvsExceeded { time, .. } => assert!(time < 0.0, "{time}"),
        other => panic!("{other:?}"),
    }
    // The default bound: ceil(p C) + 2 with C the labels of a jam-full road.
    let d = scenario(&road("lwr", 0.2, "av_share = 0.1", ""));
    let c = (1.0 / Vehicles::on_simulation(&Simulation::new(&d, 0)).spacing()).ceil() + 2.0;
    assert_eq!(d.max_avs(), (0.1 * c).ceil() as usize + 2);
    assert_eq!(d.av_capacity(), d.max_avs());
}

#[test]
fn bad_arrival_input_names_the_field_and_the_value() {
    let bad = |arrivals: &str| err(&road("lwr", 0.2, arrivals, ""));
    let m = bad("av_share = 1.5");
    assert!(
        m.contains("bad.toml") && m.contains("inflow.av_share") && m.contains("1.5"),
        "{m}"
    );
    assert!(m.contains("[0, 1]"), "{m}");
    let m = bad("av_share = -0.1");
    assert!(m.contains("inflow.av_share") && m.contains("-0.1"), "{m}");
    let m = bad("av_share = nan");
    assert!(m.contains("inflow.av_share") && m.contains("NaN"), "{m}");
    let m = bad("av_share = 0.1\nav_alpha = 1.2");
    assert!(m.contains("inflow.av_alpha") && m.contains("1.2"), "{m}");
    let m = bad("av_share = 0.1\nav_alpha = -0.5");
    assert!(m.contains("inflow.av_alpha") && m.contains("-0.5"), "{m}");
    let m = bad("av_share = 0.1\nmax_avs = 0");
    assert!(
        m.contains("inflow.max_avs") && m.contains("= 0") && m.contains("positive"),
        "{m}"
    );
    let m = bad("av_share = 0.1\nav_speed = 2.0");
    assert!(m.contains("inflow.av_speed") && m.contains('2'), "{m}");
    let m = bad("av_share = 0.1\nav_mode = \"every\"");
    assert!(m.contains("av_mode") && m.contains("every"), "{m}");
    // Arrivals need an open road with an entrance: a ring is refused by the arrival key.
    let ring = road("lwr", 0.2, "av_share = 0.1", "")
        .replace("boundary = \"open\"", "boundary = \"ring\"");
    let m = err(&ring);
    assert!(m.contains("inflow.av_share") && m.contains("ring"), "{m}");
    // Not in [outflow].
    let out = road(
        "lwr",
        0.2,
        "",
        "[outflow]\npoints = [ { t = 0.0, flux = 0.2 } ]\nav_share = 0.1\n",
    );
    let m = err(&out);
    assert!(m.contains("outflow.av_share"), "{m}");
    // The existing messages are unchanged: [inflow] on a ring without arrival keys.
    let m = err(&road("lwr", 0.2, "", "").replace("boundary = \"open\"", "boundary = \"ring\""));
    assert!(
        m.contains("`inflow`") && m.contains("no boundary profile on a ring road"),
        "{m}"
    );
    // av_share = 0 is no arrivals, and the scenario is the one without the key.
    let zero = scenario(&road("lwr", 0.2, "av_share = 0.0", ""));
    assert_eq!(zero.av_share(), 0.0);
    assert_eq!(zero.av_capacity(), 0);
}

#[test]
fn arrival_scenarios_round_trip_and_drop_their_avs_without_avs() {
    let sc = scenario(&road(
        "arz",
        0.2,
        "av_share = 0.05\nav_mode = \"regular\"\nav_alpha = 0.0\nav_speed = 0.9\nmax_avs = 7",
        "",
    ));
    let back = scenario(&sc.to_toml_string());
    assert_eq!(back, sc);
    assert_eq!(
        (
            sc.av_share(),
            sc.av_mode(),
            sc.arrival_alpha(),
            sc.max_avs()
        ),
        (0.05, sim::AvMode::Regular, Some(0.0), 7)
    );
    assert_eq!(sc.arrival_speed(), Some(0.9));
    let none = sc.without_avs();
    assert_eq!((none.av_share(), none.av_capacity()), (0.0, 0));
    let mut sim = Simulation::new(&none, 0);
    drive(&mut sim, 500, |s| assert!(s.av_positions().is_empty()));
    assert_eq!(sc.with_av_share(0.1).av_share(), 0.1);
}
