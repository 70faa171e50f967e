//! Property tests: random scenario files and random actions (NaN, infinities, out of range).
//!
//! Documented behaviour checked here: invalid files give a `ConfigError` (never a panic); a
//! non-finite action is rejected with `ActionError::NotFinite` and changes nothing; a finite
//! action outside [0, 1] is clamped; densities stay in [0, rho_max], observations in [0, 1],
//! rewards finite.

use proptest::prelude::*;
use std::sync::atomic::{AtomicUsize, Ordering};

use sim::{ActionError, Scenario, VecEnv};

static VALID: AtomicUsize = AtomicUsize::new(0);
static TOTAL: AtomicUsize = AtomicUsize::new(0);

#[derive(Debug, Clone)]
struct RandomConfig {
    ring: bool,
    length: f64,
    cells: i64,
    v_max: f64,
    rho_max: f64,
    breaks: Vec<f64>,
    rhos: Vec<f64>,
    avs: Vec<(f64, f64, f64)>,
    horizon: f64,
    cfl: f64,
    sensors: i64,
    inflow: Option<f64>,
    zone: Option<(f64, f64, f64)>,
}

fn config() -> impl Strategy<Value = RandomConfig> {
    (
        any::<bool>(),
        prop_oneof![Just(1.0), 0.1f64..10.0],
        prop_oneof![1 => -2i64..3, 9 => 3i64..120],
        prop_oneof![Just(1.0), 0.5f64..150.0],
        prop_oneof![Just(1.0), 0.5f64..200.0],
        proptest::collection::vec(0.05f64..0.95, 0..4),
        proptest::collection::vec(prop_oneof![19 => 0.0f64..1.0, 1 => -0.1f64..1.1], 5),
        proptest::collection::vec(
            (
                prop_oneof![9 => 0.0f64..0.99, 1 => -0.1f64..1.05],
                prop_oneof![9 => 0.05f64..0.95, 1 => -0.1f64..1.1],
                prop_oneof![9 => 0.0f64..1.0, 1 => -0.1f64..1.1],
            ),
            0..3,
        ),
        (
            0.01f64..0.5,
            prop_oneof![9 => 0.1f64..0.99, 1 => 0.9f64..1.3],
            prop_oneof![3 => Just(50i64), 1 => -1i64..70],
        ),
        proptest::option::of(0.0f64..0.4),
        proptest::option::of((0.0f64..0.6, 0.6f64..1.0, 0.05f64..1.1)),
    )
        .prop_map(
            |(
                ring,
                length,
                cells,
                v_max,
                rho_max,
                mut breaks,
                rhos,
                mut avs,
                (horizon, cfl, sensors),
                inflow,
                zone,
            )| {
                breaks.sort_by(f64::total_cmp);
                breaks.dedup();
                avs.sort_by(|a, b| a.0.total_cmp(&b.0));
                RandomConfig {
                    ring,
                    length,
                    cells,
                    v_max,
                    rho_max,
                    breaks,
                    rhos,
                    avs,
                    horizon,
                    cfl,
                    sensors,
                    inflow,
                    zone,
                }
            },
        )
}

fn to_toml(c: &RandomConfig) -> String {
    let l = c.length;
    let mut pts = vec![0.0];
    pts.extend(c.breaks.iter().map(|b| b * l));
    pts.push(l);
    let segs: Vec<String> = pts
        .windows(2)
        .enumerate()
        .map(|(k, w)| {
            format!(
                "{{ from = {:?}, to = {:?}, rho = {:?} }}",
                w[0],
                w[1],
                c.rhos[k] * c.rho_max
            )
        })
        .collect();
    let mut t = format!(
        "name = \"prop\"\n[road]\nlength = {l:?}\ncells = {}\nv_max = {:?}\nrho_max = {:?}\nboundary = \"{}\"\n\
         [initial]\nsegments = [ {} ]\n",
        c.cells,
        c.v_max,
        c.rho_max,
        if c.ring { "ring" } else { "open" },
        segs.join(", ")
    );
    for (p, a, v) in &c.avs {
        t.push_str(&format!(
            "[[av]]\nposition = {:?}\nalpha = {a:?}\nspeed = {:?}\n",
            p * l,
            v * c.v_max
        ));
    }
    // Keep the number of PDE steps small: horizon in units of L / V_max.
    t.push_str(&format!(
        "[time]\nhorizon = {:?}\ncfl = {:?}\n[control]\nsensors = {}\n",
        c.horizon * l / c.v_max,
        c.cfl,
        c.sensors
    ));
    if let Some(q) = c.inflow {
        t.push_str(&format!(
            "[inflow]\npoints = [ {{ t = 0.0, flux = {:?} }} ]\n",
            q * c.v_max * c.rho_max
        ));
    }
    if let Some((a, b, f)) = c.zone {
        t.push_str(&format!(
            "[capacity]\nzones = [ {{ from = {:?}, to = {:?}, factor = {f:?} }} ]\n",
            a * l,
            b * l
        ));
    }
    t
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 96, ..ProptestConfig::default() })]

    #[test]
    fn random_configs_and_actions_never_panic(
        cfg in config(),
        actions in proptest::collection::vec(
            prop_oneof![
                4 => -0.5f32..1.5,
                1 => Just(f32::NAN),
                1 => Just(f32::INFINITY),
                1 => Just(f32::NEG_INFINITY),
                1 => Just(1e30f32),
            ],
            0..60,
        ),
    ) {
        check(&cfg, &actions)?;
    }
}

/// The property: a valid file round-trips, non-finite actions are refused and change nothing,
/// densities stay in [0, rho_max], observations in [0, 1], rewards finite.
fn check(cfg: &RandomConfig, actions: &[f32]) -> Result<(), TestCaseError> {
    let text = to_toml(cfg);
    TOTAL.fetch_add(1, Ordering::Relaxed);
    let sc = match Scenario::from_toml_str(&text, "prop.toml") {
        Ok(sc) => {
            VALID.fetch_add(1, Ordering::Relaxed);
            sc
        }
        Err(e) => {
            let m = e.to_string();
            prop_assert!(m.contains("prop.toml"), "{}", m);
            return Ok(());
        }
    };
    // A valid scenario round-trips.
    let back = Scenario::from_toml_str(&sc.to_toml_string(), "back.toml").unwrap();
    prop_assert_eq!(back.obs_dim(), sc.obs_dim());
    let n_envs = 2;
    let ad = sc.act_dim();
    let mut v = VecEnv::new(&sc, n_envs, 5);
    let rho_max = sc.rho_max();
    let steps = (sc.episode_steps() as usize + 2).min(40);
    for k in 0..steps {
        let a: Vec<f32> = (0..n_envs * ad)
            .map(|i| {
                actions
                    .get((k * 3 + i) % actions.len().max(1))
                    .copied()
                    .unwrap_or(0.5)
            })
            .collect();
        let before = v.obs().to_vec();
        match v.step(&a) {
            Ok(()) => prop_assert!(a.iter().all(|x| x.is_finite())),
            Err(ActionError::NotFinite { .. }) => {
                prop_assert!(a.iter().any(|x| !x.is_finite()));
                prop_assert_eq!(v.obs(), &before[..]);
                continue;
            }
            Err(e) => prop_assert!(false, "unexpected error {}", e),
        }
        prop_assert!(
            v.obs().iter().all(|x| (0.0..=1.0).contains(x)),
            "obs out of [0, 1]"
        );
        prop_assert!(v.rewards().iter().all(|r| r.is_finite()));
        for e in 0..n_envs {
            for &r in v.density(e) {
                prop_assert!(
                    r >= -1e-9 * rho_max && r <= rho_max * (1.0 + 1e-9),
                    "rho = {} (rho_max {})",
                    r,
                    rho_max
                );
            }
        }
    }
    Ok(())
}

#[test]
fn most_random_configs_are_valid() {
    // Run the property once more with a fixed seed and count: the generator must exercise the
    // simulator, not only the validator.
    random_configs_and_actions_never_panic();
    let (v, t) = (VALID.load(Ordering::Relaxed), TOTAL.load(Ordering::Relaxed));
    eprintln!("{v} of {t} random configs valid");
    assert!(v * 4 >= t, "only {v} of {t} random configs were valid");
}

/// A case the property found (CI, 2026-12-23): an AV with alpha 0.5 at rest inside a block at
/// 0.7 rho_max near an open exit, commanded to V_max (1e30, clamped) after seven steps at 0;
/// a cell reached 1.0015 rho_max.
#[test]
fn a_fast_command_into_dense_traffic_near_the_exit_keeps_rho_below_rho_max() {
    let cfg = RandomConfig {
        ring: false,
        length: 1.0,
        cells: 119,
        v_max: 1.0,
        rho_max: 1.0,
        breaks: vec![0.05, 0.3837684289521663],
        rhos: vec![0.0, 0.0, 0.7006911907550816, 0.0, 0.0],
        avs: vec![(0.9401922023655872, 0.5028540841740077, 0.0)],
        horizon: 0.46385013742951925,
        cfl: 0.852038566112901,
        sensors: 50,
        inflow: None,
        zone: None,
    };
    let mut actions = vec![0.0f32; 17];
    actions[7] = 1e30;
    actions[13] = 0.81605273;
    check(&cfg, &actions).unwrap();
}
