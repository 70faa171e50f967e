//! The `highway-waves` built-ins: they load, and their variants differ only where they say. The
//! measurements of docs/arz.md are `cargo bench -p sim --bench highway_waves`.

use sim::Scenario;

fn text_of(name: &str) -> String {
    Scenario::load(name).unwrap().to_toml_string()
}

#[test]
fn the_highway_waves_builtins_are_one_road_with_their_av_share_and_alpha() {
    let base = Scenario::load("highway-waves").unwrap();
    assert_eq!((base.length(), base.cells()), (20.0, 2000));
    assert_eq!((base.n_avs(), base.act_dim(), base.obs_dim()), (0, 0, 50));
    assert_eq!((base.episode_steps(), base.control_interval()), (140, 0.5));
    assert!((base.warmup_steps() as f64 * base.dt() - 50.0).abs() < base.dt());
    assert_eq!(base.model_kind(), sim::ModelKind::Arz);
    assert_eq!((base.av_share(), base.arrival_alpha()), (0.05, Some(0.6)));
    assert_eq!(base.arrival_speed(), Some(0.9));
    assert_eq!(base.av_mode(), sim::AvMode::Random);
    // max_avs: the default, ceil(p C) + 2 with C = ceil(L / Delta) + 2.
    assert!(
        base.max_avs() > 100 && base.max_avs() < 200,
        "{}",
        base.max_avs()
    );
    for (name, share, alpha) in [
        ("highway-waves-2", 0.02, 0.6),
        ("highway-waves-10", 0.10, 0.6),
        ("highway-waves-2-single", 0.02, 0.0),
        ("highway-waves-5-single", 0.05, 0.0),
        ("highway-waves-10-single", 0.10, 0.0),
        ("highway-waves-smooth", 0.05, 0.6),
    ] {
        let v = Scenario::load(name).unwrap();
        assert_eq!(
            (v.av_share(), v.arrival_alpha()),
            (share, Some(alpha)),
            "{name}"
        );
        // The same road otherwise: the base with the variant's keys changed is the variant.
        let description = |t: &str| {
            t.lines()
                .find(|l| l.starts_with("description"))
                .unwrap()
                .to_string()
        };
        let mut want = text_of("highway-waves")
            .replace("name = \"highway-waves\"", &format!("name = \"{name}\""))
            .replace("av_share = 0.05", &format!("av_share = {share}"))
            .replace("av_alpha = 0.6", &format!("av_alpha = {alpha:?}"));
        want = want.replace(&description(&want), &description(&text_of(name)));
        if name.ends_with("smooth") {
            want = want
                .replace(
                    "[inflow.random]\nevery = 1000000.0\nmin = 0.275\nmax = 0.282\n",
                    "[[inflow.points]]\nt = 0.0\nflux = 0.27\n",
                )
                .replace("rho = 0.33\n", "rho = 0.31\n");
        }
        let want = Scenario::from_toml_str(&want, "want")
            .unwrap()
            .to_toml_string();
        assert_eq!(want, text_of(name), "{name}");
    }
}
