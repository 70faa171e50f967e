//! `[initial] profile`: an explicit density profile over equal bins, resampled conservatively
//! onto the cells, and its validation errors.

use sim::{ConfigError, Scenario, Simulation};

fn with_profile(cells: usize, length: f64, rho_max: f64, profile: &[f64], extra: &str) -> String {
    let values: Vec<String> = profile.iter().map(|v| format!("{v}")).collect();
    format!(
        "name = \"profile\"\n[road]\nlength = {length}\ncells = {cells}\nrho_max = {rho_max}\n\
         [initial]\nprofile = [{}]\n{extra}[time]\nhorizon = 0.1\ncfl = 0.9\n",
        values.join(", ")
    )
}

fn load(text: &str) -> Result<Scenario, ConfigError> {
    Scenario::from_toml_str(text, "p.toml")
}

#[test]
fn a_profile_is_resampled_onto_any_grid_conserving_mass() {
    // 7 uneven bins on a road of length 2.5: onto coarser, non-aligned and finer grids.
    let profile = [0.1, 0.9, 0.35, 0.0, 0.72, 0.5, 0.2];
    let length = 2.5;
    let exact: f64 = profile.iter().sum::<f64>() * length / profile.len() as f64;
    for cells in [1, 3, 7, 10, 13, 700, 1001] {
        let sc = load(&with_profile(cells, length, 1.0, &profile, "")).unwrap();
        let sim = Simulation::new(&sc, 0);
        let mass = sim.mass();
        assert!(
            (mass - exact).abs() <= 1e-12 * exact,
            "{cells} cells: mass {mass} != {exact}"
        );
        for &r in sim.density() {
            assert!((0.0..=0.9 + 1e-12).contains(&r), "{cells} cells: rho {r}");
        }
    }
    // Aligned grids reproduce the bins; a cell straddling two bins gets their overlap average.
    let sc = load(&with_profile(4, 1.0, 1.0, &[0.2, 0.6], "")).unwrap();
    assert_eq!(Simulation::new(&sc, 0).density(), &[0.2, 0.2, 0.6, 0.6]);
    let sc = load(&with_profile(3, 1.0, 1.0, &[0.2, 0.6], "")).unwrap();
    let rho = Simulation::new(&sc, 0).density().to_vec();
    assert!((rho[0] - 0.2).abs() < 1e-12 && (rho[2] - 0.6).abs() < 1e-12);
    assert!((rho[1] - 0.4).abs() < 1e-12, "{rho:?}");
}

#[test]
fn a_profile_round_trips_through_toml() {
    let sc = load(&with_profile(9, 1.0, 150.0, &[12.5, 140.0, 0.0], "")).unwrap();
    let back = load(&sc.to_toml_string()).unwrap();
    assert_eq!(
        Simulation::new(&back, 0).density(),
        Simulation::new(&sc, 0).density()
    );
}

#[test]
fn bad_profiles_name_the_field_the_value_and_what_was_expected() {
    let msg = |text: &str| load(text).unwrap_err().to_string();
    let e = msg(&with_profile(4, 1.0, 1.0, &[0.2, 1.5], ""));
    assert!(
        e.contains("field `initial.profile[1]` = 1.5") && e.contains("[0, 1]"),
        "{e}"
    );
    let e = msg(&with_profile(4, 1.0, 1.0, &[], ""));
    assert!(
        e.contains("`initial.profile` = (0 values)") && e.contains("between 1 and"),
        "{e}"
    );
    let both = "name = \"b\"\n[road]\ncells = 4\n[initial]\nprofile = [0.1]\n\
                segments = [{ from = 0.0, to = 1.0, rho = 0.2 }]\n[time]\nhorizon = 0.1\ncfl = 0.9\n";
    let e = msg(both);
    assert!(
        e.contains("either `segments` or `profile`, not both"),
        "{e}"
    );
    let neither = "name = \"n\"\n[road]\ncells = 4\n[initial]\n[time]\nhorizon = 0.1\ncfl = 0.9\n";
    let e = msg(neither);
    assert!(
        e.contains("initial.segments") && e.contains("initial.profile"),
        "{e}"
    );
    let e = msg(&with_profile(4, 1.0, 1.0, &[f64::NAN], "").replace("NaN", "nan"));
    assert!(e.contains("initial.profile[0]"), "{e}");
}
