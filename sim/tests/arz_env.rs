//! The ARZ model behind the common environment interface: `[model] kind = "arz"` scenarios
//! through `Env`, `VecEnv`, the metrics and `run_episode`.

use sim::{ConfigError, Env, ModelKind, Scenario, Simulation, VecEnv, run_episode};

/// A small ARZ ring (fast in tests): mean density 0.45, second order, optional AV and noise.
fn ring(cells: usize, av: Option<(f64, f64)>, noise: f64, horizon: f64) -> Scenario {
    let av = match av {
        Some((alpha, speed)) => {
            format!("[[av]]\nposition = 0.5\nalpha = {alpha}\nspeed = {speed}\n")
        }
        None => String::new(),
    };
    let noise_table = if noise > 0.0 {
        format!("[model.noise]\namplitude = {noise}\nmodes = 4\ncorrelation_time = 5.0\n")
    } else {
        String::new()
    };
    let text = format!(
        r#"
name = "arz-ring-test"
[road]
cells = {cells}
boundary = "ring"
[model]
kind = "arz"
order = 2
{noise_table}
[initial]
segments = [{{ from = 0.0, to = 1.0, rho = 0.45 }}]
noise = 0.01
{av}
[time]
horizon = {horizon}
cfl = 0.9
[control]
interval = 0.25
sensors = 20
"#
    );
    Scenario::from_toml_str(&text, "arz-ring-test.toml").unwrap()
}

fn second_half_mean_std(scenario: &Scenario, action: f32, seed: u64) -> (f64, f64) {
    let mut env = Env::new(scenario);
    env.reset(seed);
    let n = scenario.episode_steps() as usize;
    let (mut std, mut ego, mut k) = (0.0, 0.0, 0.0);
    let actions = vec![action; scenario.act_dim()];
    for step in 0..n {
        let out = env.step(&actions).unwrap();
        if step >= n / 2 {
            std += out.metrics.speed_std;
            ego += out.metrics.ego_speed;
            k += 1.0;
        }
    }
    (std / k, ego / k)
}

#[test]
fn ring_conserves_mass_and_keeps_the_invariant_domain_with_noise_and_an_av() {
    let sc = ring(100, Some((0.0, 1.0)), 0.01, 5.0);
    assert_eq!(sc.model_kind(), ModelKind::Arz);
    let mut sim = Simulation::new(&sc, 3);
    let m0 = sim.mass();
    let p = *sc.arz_params().unwrap();
    let steps = (5.0 / sc.dt()) as usize;
    for _ in 0..steps {
        sim.substep();
    }
    assert!(
        (sim.mass() - m0).abs() < 1e-12,
        "mass {} -> {}",
        m0,
        sim.mass()
    );
    for (j, (&r, &y)) in sim.density().iter().zip(sim.y()).enumerate() {
        assert!((0.0..=1.0 + 1e-12).contains(&r), "cell {j}: rho {r}");
        if r > 1e-9 {
            let v = y / r - p.kp * r;
            assert!(v >= -1e-9, "cell {j}: v {v}");
            assert!(y / r <= p.w_max() + 1e-9, "cell {j}: w {}", y / r);
        }
    }
    for &v in &sim.speeds() {
        assert!((0.0..=1.0 + 1e-12).contains(&v));
    }
}

#[test]
fn without_relaxation_y_is_conserved_on_a_ring_too() {
    let text = r#"
name = "arz-no-relax"
[road]
cells = 80
boundary = "ring"
[model]
kind = "arz"
tau = inf
order = 1
[initial]
segments = [{ from = 0.0, to = 0.5, rho = 0.3 }, { from = 0.5, to = 1.0, rho = 0.6 }]
[[av]]
position = 0.2
alpha = 0.5
speed = 0.4
[time]
horizon = 1.0
cfl = 0.9
"#;
    let sc = Scenario::from_toml_str(text, "t.toml").unwrap();
    let mut sim = Simulation::new(&sc, 1);
    let (m0, y0) = (sim.mass(), sim.y_total());
    for _ in 0..200 {
        sim.substep();
    }
    assert!((sim.mass() - m0).abs() < 1e-12);
    assert!(
        (sim.y_total() - y0).abs() < 1e-12,
        "{} -> {}",
        y0,
        sim.y_total()
    );
}

#[test]
fn uncontrolled_ring_grows_stop_and_go_waves_and_a_slower_av_dissolves_them() {
    // No AV command (V_max): the AV follows traffic and jamitons form from the 1% perturbation.
    let sc = ring(100, Some((0.0, 1.0)), 0.0, 30.0);
    let (free, _) = second_half_mean_std(&sc, 1.0, 5);
    assert!(
        free > 0.08,
        "speed std across vehicles without control: {free}"
    );
    // An AV that cannot be passed, commanding 0.9 V_eq(0.45): the waves are dissolved.
    let v = 0.9 * sc.equilibrium_speed(0.45);
    let (held, ego) = second_half_mean_std(&sc, v as f32, 5);
    assert!(
        held < 0.4 * free,
        "std {held} with the AV at {v} vs {free} without"
    );
    assert!((ego - v).abs() < 0.02, "AV speed {ego} vs command {v}");
}

#[test]
fn episodes_repeat_per_seed_and_noise_depends_on_it() {
    let sc = ring(60, Some((0.0, 1.0)), 0.01, 2.0);
    let a = run_episode(&sc, 11, &mut |_: &[f32], _: &mut [f32]| {}).unwrap();
    let b = run_episode(&sc, 11, &mut |_: &[f32], _: &mut [f32]| {}).unwrap();
    let c = run_episode(&sc, 12, &mut |_: &[f32], _: &mut [f32]| {}).unwrap();
    assert_eq!(a.density, b.density);
    assert_eq!(a.speed, b.speed);
    assert_ne!(a.density, c.density);
    assert_eq!(a.speed.len(), a.density.len());
    // The recorded speed field is the model's (not Greenshields): v != V_max (1 - rho).
    let k = a.density.len() - 1;
    let differs = a.density[k]
        .iter()
        .zip(&a.speed[k])
        .any(|(r, v)| (v - (1.0 - r)).abs() > 1e-3);
    assert!(differs);
}

#[test]
fn vec_env_matches_env_on_arz() {
    let sc = ring(60, Some((0.0, 1.0)), 0.01, 1.0);
    let mut venv = VecEnv::new(&sc, 2, 7);
    venv.reset();
    let seed0 = sim::episode_seed(7, 0, 0);
    let mut env = Env::new(&sc);
    env.reset(seed0);
    for _ in 0..3 {
        venv.step(&[0.6, 0.6]).unwrap();
        let out = env.step(&[0.6]).unwrap();
        assert_eq!(&venv.obs()[..sc.obs_dim()], &out.obs[..]);
        assert_eq!(venv.density(0), env.density());
    }
}

#[test]
fn open_arz_road_with_a_demand_counts_its_queue() {
    let text = r#"
name = "arz-open-demand"
[road]
cells = 100
[model]
kind = "arz"
[initial]
segments = [{ from = 0.0, to = 0.5, rho = 0.3 }, { from = 0.5, to = 1.0, rho = 0.9 }]
[inflow]
points = [{ t = 0.0, flux = 0.28 }]
[[av]]
position = 0.2
alpha = 0.3
speed = 0.1
[time]
horizon = 2.0
cfl = 0.9
"#;
    let sc = Scenario::from_toml_str(text, "t.toml").unwrap();
    let mut sim = Simulation::new(&sc, 1);
    let m0 = sim.mass();
    let mut max_q: f64 = 0.0;
    for _ in 0..((2.0 / sc.dt()) as usize) {
        sim.substep();
        assert!(sim.queue() >= 0.0);
        max_q = max_q.max(sim.queue());
        let balance = sim.mass() + sim.queue() - m0 - (sim.mass_demand() - sim.mass_out());
        assert!(balance.abs() < 1e-12, "balance {balance}");
    }
    // The AV holds traffic back at 0.1: the jam spills back to the entrance and a queue forms.
    assert!(max_q > 1e-3, "queue {max_q}");
    assert!((sim.mass_demand() - 0.28 * sim.time()).abs() < 1e-9);
}

#[test]
fn bad_arz_parameters_are_refused_naming_field_and_value() {
    let base = |model: &str, av_alpha: f64| {
        format!(
            "name = \"x\"\n[road]\ncells = 10\nboundary = \"ring\"\n{model}\n[initial]\nsegments = [{{ from = 0.0, to = 1.0, rho = 0.4 }}]\n[[av]]\nposition = 0.1\nalpha = {av_alpha}\nspeed = 1.0\n[time]\nhorizon = 1.0\ncfl = 0.9\n"
        )
    };
    let cases = [
        (
            "[model]\nkind = \"arz\"\nbeta = -1.0",
            0.0,
            "model.beta",
            "-1",
        ),
        ("[model]\nkind = \"arz\"\ntau = 0.0", 0.0, "model.tau", "0"),
        (
            "[model]\nkind = \"arz\"\norder = 3",
            0.0,
            "model.order",
            "3",
        ),
        (
            "[model]\nkind = \"arz\"\n[model.noise]\namplitude = 2.0",
            0.0,
            "model.noise.amplitude",
            "2",
        ),
        ("[model]\nkind = \"arz\"", 1.0, "av[0].alpha", "1"),
        (
            "[model]\nkind = \"lwr\"\ntau = 0.5",
            0.5,
            "model.tau",
            "(set)",
        ),
        ("", 1.0, "av[0].alpha", "1"),
    ];
    for (model, alpha, field, value) in cases {
        let err = Scenario::from_toml_str(&base(model, alpha), "bad.toml").unwrap_err();
        match &err {
            ConfigError::Invalid {
                origin,
                field: f,
                value: v,
                ..
            } => {
                assert_eq!(origin, "bad.toml");
                assert_eq!(f, field, "{err}");
                assert_eq!(v, value, "{err}");
            }
            other => panic!("{model}: {other}"),
        }
    }
    // A CFL number of 1 or more is refused for ARZ as for LWR.
    let text = base("[model]\nkind = \"arz\"", 0.0).replace("cfl = 0.9", "cfl = 1.2");
    let err = Scenario::from_toml_str(&text, "bad.toml").unwrap_err();
    assert!(err.to_string().contains("time.cfl"), "{err}");
}

#[test]
fn the_arz_time_step_obeys_the_cfl_bound_of_the_model() {
    let sc = ring(100, None, 0.0, 1.0);
    let p = sc.arz_params().unwrap();
    let dx = 1.0 / 100.0;
    assert!(p.check_dt(sc.dt(), dx).is_ok());
    assert!(sc.dt() * p.speed_bound() / dx <= 0.9 * (1.0 + 1e-9));
}

/// On an open road the warm-up does not carry the AVs off the road: they enter at their drawn
/// positions when it ends (on `highway-stopgo`, in [0.1, 0.3] of a road of length 2, after 5
/// time units in which free traffic would cross it), and then they act: commanding a crawl
/// holds traffic back behind them, which following traffic does not.
#[test]
fn open_road_avs_enter_when_the_warm_up_ends() {
    let sc = Scenario::load("highway-stopgo").unwrap();
    let mut env = Env::new(&sc);
    let mut slow = Env::new(&sc);
    for seed in 0..4 {
        env.reset(seed);
        slow.reset(seed);
        let y = env.av_positions()[0];
        assert!(
            (0.1..=0.3).contains(&y),
            "seed {seed}: AV at {y} after the warm-up"
        );
        let (mut fast, mut held) = (0.0, 0.0);
        for _ in 0..10 {
            fast += env.step(&[1.0]).unwrap().metrics.avg_speed / 10.0;
            held += slow.step(&[0.1]).unwrap().metrics.avg_speed / 10.0;
        }
        assert!(
            env.av_positions()[0] < sc.length(),
            "seed {seed}: left the road in 1 time unit"
        );
        println!("seed {seed}: traffic's mean speed {held:.4} behind a crawling AV, {fast:.4}");
        assert!(held < fast - 0.01, "{held} vs {fast}");
    }
}
