//! NGSIM data in the `learner` tool: `fit-fd`, the data-driven scenarios (`[data]`) resolved
//! wherever a scenario is loaded, their errors, their mass balance, and `replay` against the
//! shipped US-101 field.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use run::scenario as ngsim_scenario;
use sim::Simulation;

fn learner() -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_learner"));
    cmd.env_remove("WAVEBREAK_TOKEN");
    cmd
}

/// The NGSIM data vendored into the repository (a missing file is a failure, not a skip).
fn data_dir() -> PathBuf {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/ngsim");
    assert!(
        dir.join("NGSIM_US101_Density_Data.txt").is_file(),
        "NGSIM data missing from {} (data/ngsim/ is part of the repository)",
        dir.display()
    );
    dir
}

fn text(out: &Output) -> String {
    format!(
        "status {:?}\nstdout:\n{}\nstderr:\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

/// Checks the PNG signature and returns the IHDR width and height.
fn png_size(path: &Path) -> (u32, u32) {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert!(
        bytes.len() > 1000,
        "{} is only {} bytes",
        path.display(),
        bytes.len()
    );
    assert_eq!(
        &bytes[..8],
        b"\x89PNG\r\n\x1a\n",
        "{} is not a PNG",
        path.display()
    );
    assert_eq!(&bytes[12..16], b"IHDR");
    let be = |k: usize| u32::from_be_bytes([bytes[k], bytes[k + 1], bytes[k + 2], bytes[k + 3]]);
    (be(16), be(20))
}

/// The value printed after `label` on a line of `learner fit-fd`'s output.
fn printed(stdout: &str, label: &str) -> f64 {
    let line = stdout
        .lines()
        .find(|l| l.starts_with(label))
        .unwrap_or_else(|| panic!("no `{label}` line in\n{stdout}"));
    line[label.len()..]
        .split_whitespace()
        .next()
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no number after `{label}` in `{line}`"))
}

#[test]
fn fit_fd_prints_the_parameters_and_draws_a_png() {
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("fd.png");
    let out = learner()
        .args(["fit-fd", "--data"])
        .arg(data_dir())
        .args(["--site", "us101", "--out"])
        .arg(&png)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", text(&out));
    let stdout = String::from_utf8_lossy(&out.stdout);
    // The documented US-101 plain fit (docs/ngsim.md).
    let vf = printed(&stdout, "free speed V_f");
    let rj = printed(&stdout, "jam density rho_jam");
    let cap = printed(&stdout, "capacity");
    let rmse = printed(&stdout, "residual (RMSE)");
    assert!((vf - 71.3).abs() < 0.1, "{stdout}");
    assert!((rj - 489.1).abs() < 0.2, "{stdout}");
    assert!((cap - vf * rj / 4.0).abs() < 1.0, "{stdout}");
    assert!((rmse - 7.83).abs() < 0.01, "{stdout}");
    assert!(stdout.contains("56160 points"), "{stdout}");
    assert_eq!(png_size(&png), (1100, 460));

    // The three-file form, on I-80, gives its own fit.
    let d = data_dir();
    let file = |q: &str| d.join(format!("NGSIM_US80_4pm_{q}_Data.txt"));
    let png = dir.path().join("i80.png");
    let out = learner()
        .args(["fit-fd", "--site", "i80", "--data"])
        .args([file("Density"), file("Velocity"), file("Flow")])
        .arg("--out")
        .arg(&png)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", text(&out));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        (printed(&stdout, "free speed V_f") - 49.9).abs() < 0.1,
        "{stdout}"
    );
    assert!(stdout.contains("14580 points"), "{stdout}");
    png_size(&png);

    // A wrong site or a lone file is a usage error (exit 2).
    let out = learner()
        .args(["fit-fd", "--site", "m25", "--data"])
        .arg(data_dir())
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));
    assert!(text(&out).contains("--site m25"), "{}", text(&out));
    let out = learner()
        .args(["fit-fd", "--data"])
        .arg(file("Density"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));
    assert!(text(&out).contains("three files"), "{}", text(&out));
}

#[test]
fn replay_on_shipped_us101_beats_persistence_on_density_l1() {
    let dir = tempfile::tempdir().unwrap();
    let out = learner()
        .args(["replay", "--scenario", "ngsim-us101", "--out"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", text(&out));
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("replay.json")).unwrap()).unwrap();
    let get = |who: &str, key: &str| {
        json[who][key]
            .as_f64()
            .unwrap_or_else(|| panic!("{who}.{key} in {json}"))
    };
    let (model, frozen) = (get("model", "density_l1"), get("persistence", "density_l1"));
    println!("US-101 density L1: model {model:.2} veh/km, persistence {frozen:.2} veh/km");
    assert!(
        model < frozen,
        "the model ({model} veh/km) does not beat persistence ({frozen} veh/km)"
    );
    for who in ["model", "persistence"] {
        for key in ["density_l1", "density_rel_l1", "speed_l1", "speed_rel_l1"] {
            let v = get(who, key);
            assert!(v.is_finite() && v > 0.0, "{who}.{key} = {v}");
        }
    }
    // The whole recording (540 bins of 5 s), the 102 fully covered space bins.
    assert_eq!(json["bins_compared"].as_u64(), Some(539 * 102), "{json}");
    assert!(get("model", "density_rel_l1") < 1.0);
    for name in ["replay.png", "replay_speed.png"] {
        png_size(&dir.path().join(name));
    }
    let md = std::fs::read_to_string(dir.path().join("replay.md")).unwrap();
    assert!(
        md.contains("| model (LWR) |") && md.contains("| persistence |"),
        "{md}"
    );
}

#[test]
fn bad_data_tables_name_the_field() {
    let base = ngsim_scenario::BUILTINS[0].1;
    let abs = data_dir().display().to_string();
    let with = |from: &str, to: &str| {
        assert!(base.contains(from), "{from}");
        base.replacen(from, to, 1)
    };
    let err = |t: &str| match ngsim_scenario::resolve_str(t, "bad.toml") {
        Ok(_) => panic!("accepted:\n{t}"),
        Err(e) => e.to_string(),
    };
    let e = err(&with("site = \"us101\"", "site = \"m25\""));
    assert!(
        e.contains("bad.toml: field `data.site` = \"m25\"") && e.contains("\"us101\", \"i80\""),
        "{e}"
    );
    let e = err(&with("start = 1200.0", "start = 2700.0"));
    assert!(
        e.contains("field `data.start` = 2700") && e.contains("a time in [0, 2690] s"),
        "{e}"
    );
    let e = err(&with("horizon = 60.0", "horizon = 2000.0"));
    assert!(
        e.contains("field `data.horizon` = 2000") && e.contains("within the recording"),
        "{e}"
    );
    let e = err(&with("dir = \"data/ngsim\"", "dir = \"no/such/dir\""));
    assert!(
        e.contains("field `data.dir` = \"no/such/dir\"") && e.contains("not a directory"),
        "{e}"
    );
    let e = err(&with("rows = [1, 102]", "rows = [1, 104]"));
    assert!(e.contains("field `data.rows` = [1, 104]"), "{e}");
    let e = err(&with("fit = \"plain\"", "fit = \"cubic\""));
    assert!(e.contains("field `data.fit` = \"cubic\""), "{e}");
    let e = err(&with("speed = 1.0", "speed = 1.5"));
    assert!(e.contains("field `av[0].speed` = 1.5"), "{e}");
    let e = err(&base.replacen("[data]\n", "[data]\nsite_name = \"x\"\n", 1));
    assert!(e.contains("unknown field `site_name`"), "{e}");
    let missing: String = base
        .lines()
        .filter(|l| !l.starts_with("dir ="))
        .map(|l| format!("{l}\n"))
        .collect();
    let e = err(&missing);
    assert!(e.contains("missing field `dir`"), "{e}");
    // A data file that does not load is named with its line and column.
    let tmp = tempfile::tempdir().unwrap();
    for q in ["Density", "Velocity", "Flow"] {
        std::fs::write(
            tmp.path().join(format!("NGSIM_US101_{q}_Data.txt")),
            "0.1 0.2\n0.1 x\n",
        )
        .unwrap();
    }
    let e = err(&with(
        "dir = \"data/ngsim\"",
        &format!("dir = \"{}\"", tmp.path().display()),
    ));
    assert!(
        e.contains("field `data.dir`") && e.contains("line 2, column 2: `x` is not a number"),
        "{e}"
    );

    // Through the CLI: exit code 2 and the field named, for a file given by path.
    let path = tmp.path().join("bad.toml");
    std::fs::write(
        &path,
        with("site = \"us101\"", "site = \"m25\"").replace("data/ngsim", &abs),
    )
    .unwrap();
    let out = learner()
        .args(["simulate", "--scenario"])
        .arg(&path)
        .arg("--out")
        .arg(tmp.path().join("o"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));
    assert!(text(&out).contains("field `data.site`"), "{}", text(&out));
}

#[test]
fn a_resolved_data_scenario_keeps_mass_balance_against_its_boundary_fluxes() {
    for (name, text) in ngsim_scenario::BUILTINS {
        let r = ngsim_scenario::resolve_str(text, name).unwrap();
        let sc = &r.scenario;
        // The resolved scenario is an ordinary sim scenario (what the workers are sent).
        let back = sim::Scenario::from_toml_str(&sc.to_toml_string(), "round-trip").unwrap();
        assert_eq!(
            (back.cells(), back.obs_dim(), back.episode_steps()),
            (sc.cells(), sc.obs_dim(), sc.episode_steps())
        );
        assert_eq!(sc.n_avs(), 1, "{name}");
        assert_eq!(sc.reward_weights(), [0.2, 0.3, 0.5]);
        assert_eq!(sc.episode_steps(), 60, "{name}");
        let (r0, r1) = r.rows;
        assert!((sc.length() - (r1 - r0 + 1) as f64 * 20.0 * 0.3048).abs() < 1e-9);

        let mut s = Simulation::new(sc, 3);
        // The initial mass is the measured one (normalized by rho_jam, in m).
        let rho = r.site.density.to_si().unwrap();
        let measured: f64 = (r0..=r1)
            .map(|row| rho.get(row, r.cols.0).min(r.jam_density_veh_per_km()))
            .sum::<f64>()
            * 6.096
            / r.jam_density_veh_per_km();
        let m0 = s.mass();
        assert!(
            (m0 - measured).abs() < 1e-9 * measured,
            "{name}: {m0} vs {measured}"
        );
        let steps = sc.episode_steps() as usize * sc.substeps();
        for k in 0..steps {
            s.set_desired_speeds(&[if k % 400 < 200 { 0.3 } else { 1.0 }])
                .unwrap();
            s.substep();
            let balance = m0 + s.mass_in() - s.mass_out();
            assert!(
                (s.mass() - balance).abs() < 1e-10 * m0,
                "{name}, step {k}: mass {} but initial + in - out = {balance}",
                s.mass()
            );
        }
        // Both boundaries carried traffic over the 300 s.
        let cap = sc.v_max() / 4.0 * sc.horizon();
        assert!(
            s.mass_in() > 0.1 * cap && s.mass_in() <= cap * (1.0 + 1e-9),
            "{name}"
        );
        assert!(
            s.mass_out() > 0.1 * cap && s.mass_out() <= cap * (1.0 + 1e-9),
            "{name}"
        );
    }
}

#[test]
fn data_scenarios_load_by_name_in_simulate_and_train() {
    // The tools load them through `ngsim_scenario::load`, once, at the edge; the simulator's
    // own loader does not know them.
    let sc = ngsim_scenario::load("ngsim-us101").unwrap();
    assert_eq!(sc.name(), "ngsim-us101");
    assert_eq!(
        ngsim_scenario::load("ngsim-i80").unwrap().name(),
        "ngsim-i80"
    );
    assert!(sim::Scenario::load("ngsim-i80").is_err());

    let dir = tempfile::tempdir().unwrap();
    let out = learner()
        .args(["simulate", "--scenario", "ngsim-i80", "--out"])
        .arg(dir.path().join("sim"))
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", text(&out));
    png_size(&dir.path().join("sim/time_space.png"));

    // `learner train --local` goes through run::scenario::load_for_run, as the service does.
    let config = dir.path().join("tiny.toml");
    std::fs::write(
        &config,
        "scenario = \"ngsim-i80\"\nn_envs = 2\nrollout_steps = 10\ntotal_env_steps = 40\n\
         eval_episodes = 1\n[ppo]\nactor_hidden = [8]\ncritic_hidden = [8]\n\
         n_minibatches = 2\nupdate_epochs = 1\n",
    )
    .unwrap();
    let out = learner()
        .args([
            "train",
            "--local",
            "--no-eval",
            "--no-dashboard",
            "--config",
        ])
        .arg(&config)
        .arg("--run-dir")
        .arg(dir.path().join("run"))
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", text(&out));
}
