//! Bad scenario input: every error names the file, the field and the value, and nothing panics.

use sim::{ConfigError, Scenario};

const GOOD: &str = include_str!("../../scenarios/examples/riemann-example.toml");

fn err(text: &str) -> String {
    match Scenario::from_toml_str(text, "bad.toml") {
        Ok(_) => panic!("accepted:\n{text}"),
        Err(e) => e.to_string(),
    }
}

fn assert_names(msg: &str, parts: &[&str]) {
    assert!(
        msg.contains("bad.toml"),
        "the message must name the file: {msg}"
    );
    for p in parts {
        assert!(msg.contains(p), "the message must mention `{p}`: {msg}");
    }
}

#[test]
fn the_issue_schema_is_accepted() {
    let s = Scenario::from_toml_str(GOOD, "good.toml").unwrap();
    assert_eq!(s.name(), "riemann-example");
    assert_eq!(s.cells(), 400);
    assert!((s.horizon() - 0.5).abs() < 1e-12);
}

#[test]
fn unknown_scenario() {
    let e = Scenario::load("no-such-scenario").unwrap_err();
    assert!(matches!(e, ConfigError::UnknownScenario { .. }));
    let m = e.to_string();
    assert!(
        m.contains("no-such-scenario") && m.contains("shockwave"),
        "{m}"
    );
    let e = Scenario::load("/nonexistent/dir/x.toml").unwrap_err();
    assert!(e.to_string().contains("/nonexistent/dir/x.toml"), "{e}");
}

#[test]
fn unknown_key() {
    let m = err(&GOOD.replace("cells = 400", "cells = 400\ncelss = 3"));
    assert_names(&m, &["celss", "[road]"]);
    let m = err(&GOOD.replace("alpha = 0.6", "alpha = 0.6\nlanes = 2"));
    assert_names(&m, &["lanes", "[[av]]"]);
}

#[test]
fn missing_key() {
    let m = err(&GOOD.replace("cells = 400\n", ""));
    assert_names(&m, &["cells", "[road]"]);
    let m = err(&GOOD.replace("cfl = 0.9\n", ""));
    assert_names(&m, &["cfl", "[time]"]);
}

#[test]
fn cells_not_positive() {
    for bad in ["0", "-5"] {
        let m = err(&GOOD.replace("cells = 400", &format!("cells = {bad}")));
        assert_names(&m, &["road.cells", bad]);
    }
}

#[test]
fn alpha_outside_its_interval() {
    for bad in ["1.0", "1.5", "-0.2"] {
        let m = err(&GOOD.replace("alpha = 0.6", &format!("alpha = {bad}")));
        assert_names(&m, &["av[0].alpha", bad.trim_end_matches(".0"), "[0, 1)"]);
    }
    // alpha = 0 (an AV that cannot be passed) is allowed in LWR as in ARZ.
    sim::Scenario::from_toml_str(&GOOD.replace("alpha = 0.6", "alpha = 0.0"), "t.toml")
        .expect("alpha = 0 loads");
}

#[test]
fn av_off_the_road() {
    for bad in ["1.0", "1.5", "-0.1"] {
        let m = err(&GOOD.replace("position = 0.5", &format!("position = {bad}")));
        assert_names(&m, &["av[0].position", bad.trim_end_matches(".0")]);
    }
}

#[test]
fn cfl_at_or_above_one() {
    for bad in ["1.0", "1.2", "0.0"] {
        let m = err(&GOOD.replace("cfl = 0.9", &format!("cfl = {bad}")));
        assert_names(&m, &["time.cfl", bad.trim_end_matches(".0"), "< 1"]);
    }
}

#[test]
fn overlapping_segments() {
    let m = err(&GOOD.replace("{ from = 0.5, to = 1.0", "{ from = 0.4, to = 1.0"));
    assert_names(&m, &["initial.segments[1].from", "0.4", "overlaps"]);
}

#[test]
fn gapped_segments() {
    let m = err(&GOOD.replace("{ from = 0.5, to = 1.0", "{ from = 0.6, to = 1.0"));
    assert_names(&m, &["initial.segments[1].from", "0.6", "gap"]);
    let m = err(&GOOD.replace("to = 1.0, rho", "to = 0.9, rho"));
    assert_names(&m, &["initial.segments[1].to", "0.9"]);
}

#[test]
fn other_bad_values() {
    let m = err(&GOOD.replace("rho = 0.35 }, {", "rho = 1.35 }, {"));
    assert_names(&m, &["initial.segments[0].rho", "1.35"]);
    let m = err(&GOOD.replace("speed = 0.3", "speed = 2.0"));
    assert_names(&m, &["av[0].speed", "2"]);
    let m = err(&GOOD.replace("boundary = \"open\"", "boundary = \"circle\""));
    assert_names(&m, &["circle"]);
    let m = err(&GOOD.replace("cells = 400", "cells = \"many\""));
    assert_names(&m, &["cells"]);
    let m = err(&format!(
        "{GOOD}[[av]]\nposition = 0.2\nalpha = 0.5\nspeed = 0.1\n"
    ));
    assert_names(&m, &["av[1].position", "0.2"]);
    let m = err(&GOOD.replace("horizon = 0.5", "horizon = nan"));
    assert_names(&m, &["time.horizon", "NaN"]);
    let m = err(&format!(
        "{GOOD}[capacity]\nzones = [ {{ from = 0.2, to = 0.4, factor = 0.0 }} ]\n"
    ));
    assert_names(&m, &["capacity.zones[0].factor", "0"]);
    let m = err(&(GOOD.replace("boundary = \"open\"", "boundary = \"ring\"")
        + "[inflow]\npoints = [ { t = 0.0, flux = 0.1 } ]\n"));
    assert_names(&m, &["inflow", "ring"]);
    let m = err("this is not toml");
    assert_names(&m, &["line 1"]);
}
