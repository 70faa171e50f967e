//! The shockwave benchmark's no-control calibration (docs/scenarios.md): with the AV at V_max
//! (it just follows traffic) the episode averages over evaluation seeds 0..16 sit within 15% of
//! the paper's no-control row, avg speed 0.3318 and avg flux 0.2055.

use sim::{Scenario, run_episode};

#[test]
fn shockwave_no_control_matches_the_paper_row() {
    let sc = Scenario::load("shockwave").unwrap();
    let n = 16;
    let (mut flux, mut speed) = (0.0, 0.0);
    for seed in 0..n {
        let s = run_episode(&sc, seed, &mut |_, _| {}).unwrap().summary;
        flux += s.avg_flux / n as f64;
        speed += s.avg_speed / n as f64;
    }
    assert!((speed - 0.3318).abs() <= 0.15 * 0.3318, "avg speed {speed}");
    assert!((flux - 0.2055).abs() <= 0.15 * 0.2055, "avg flux {flux}");
}
