//! Loading files written by the test, malformed files, the synthetic Greenshields field, and the
//! shipped NGSIM data.

use std::path::{Path, PathBuf};

use ngsim::{
    DataError, FT_TO_M, Field, Quantity, Reference, Site, US101, Units, fit_greenshields,
    load_matrix,
};

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

fn matrix_text(rows: usize, cols: usize, f: impl Fn(usize, usize) -> f64) -> String {
    let mut s = String::new();
    for r in 0..rows {
        for c in 0..cols {
            s.push_str(&format!("   {:.7e}", f(r, c)));
        }
        s.push('\n');
    }
    s
}

fn close(a: f64, b: f64, rel: f64) -> bool {
    (a - b).abs() <= rel * b.abs()
}

#[test]
fn a_small_site_round_trips_with_documented_units() {
    let dir = tempfile::tempdir().unwrap();
    let rho = write(dir.path(), "d.txt", "0.1 0.05 0\n0.2 0.025 0.0125\n");
    let v = write(dir.path(), "v.txt", "10 20 50\n5 40 60\n");
    let q = write(dir.path(), "q.txt", "1 1 0\n1 1 0.75\n");
    let site = Site::load_files("tiny", &rho, &v, &q, 20.0 * FT_TO_M, 5.0).unwrap();
    assert_eq!(site.shape(), (2, 3));
    assert_eq!(site.density.get(1, 1), 0.025);
    assert_eq!(site.velocity.row(0), &[10.0, 20.0, 50.0]);
    assert!((site.density.dx_m - 6.096).abs() < 1e-12);

    // veh/ft -> veh/km: x 1000/0.3048; ft/s -> km/h: x 1.09728; veh/s -> veh/h: x 3600.
    let rho_si = site.density.to_si().unwrap();
    assert_eq!(rho_si.units, Units::Si);
    assert!((rho_si.get(0, 0) - 328.083_989_501).abs() < 1e-6);
    assert!((rho_si.get(1, 2) - 41.010_498_688).abs() < 1e-6);
    let v_si = site.velocity.to_si().unwrap();
    assert!((v_si.get(0, 2) - 54.864).abs() < 1e-9);
    let q_si = site.flow.to_si().unwrap();
    assert!((q_si.get(1, 2) - 2700.0).abs() < 1e-9);

    // Normalized by V_f = 100 km/h, rho_jam = 400 veh/km.
    let r = Reference {
        free_speed_km_per_h: 100.0,
        jam_density_veh_per_km: 400.0,
    };
    let rho_n = site.density.to_normalized(&r).unwrap();
    assert!((rho_n.get(0, 0) - 328.083_989_501 / 400.0).abs() < 1e-9);
    let v_n = v_si.to_normalized(&r).unwrap();
    assert!((v_n.get(0, 2) - 0.548_64).abs() < 1e-12);
    let q_n = site.flow.to_normalized(&r).unwrap();
    assert!((q_n.get(1, 2) - 2700.0 / 40_000.0).abs() < 1e-12);
    let back = q_n.to_units(Units::Ngsim, Some(&r)).unwrap();
    assert!((back.get(1, 2) - 0.75).abs() < 1e-12);
}

#[test]
fn a_synthetic_greenshields_field_is_fitted_within_one_percent() {
    // Known law in SI, written in NGSIM units as the shipped files are.
    let (vf_kmh, jam_vpkm) = (100.0, 600.0);
    let vf = vf_kmh / ngsim::FT_PER_S_TO_KM_PER_H;
    let jam = jam_vpkm / ngsim::VEH_PER_FT_TO_VEH_PER_KM;
    let (rows, cols) = (40, 60);
    let rho_at = |r: usize, c: usize| jam * (0.03 + 0.9 * ((r * 31 + c * 17) % 97) as f64 / 96.0);
    // Zero-mean measurement noise of about 1 ft/s, deterministic and unrelated to density.
    let noise = |r: usize, c: usize| ((r * 7 + c * 13) as f64 * 0.618).sin();
    let dir = tempfile::tempdir().unwrap();
    let d = write(dir.path(), "d.txt", &matrix_text(rows, cols, rho_at));
    let v = write(
        dir.path(),
        "v.txt",
        &matrix_text(rows, cols, |r, c| {
            (vf * (1.0 - rho_at(r, c) / jam) + noise(r, c)).max(0.0)
        }),
    );
    let q = write(
        dir.path(),
        "q.txt",
        &matrix_text(rows, cols, |r, c| {
            rho_at(r, c) * vf * (1.0 - rho_at(r, c) / jam)
        }),
    );
    let site = Site::load_files("synthetic", &d, &v, &q, 6.096, 5.0).unwrap();
    let fit = site.fit_greenshields().unwrap();
    println!("synthetic fit: {fit:?}");
    assert!(close(fit.free_speed, vf_kmh, 0.01), "{fit:?}");
    assert!(close(fit.jam_density, jam_vpkm, 0.01), "{fit:?}");
    assert!(
        close(fit.capacity, vf_kmh * jam_vpkm / 4.0, 0.01),
        "{fit:?}"
    );
    assert_eq!(fit.points, rows * cols);
    assert!(
        fit.rmse > 0.3 && fit.rmse < 1.2,
        "noise is ~0.7 ft/s = 0.78 km/h rms: {fit:?}"
    );
    assert!(fit.r_squared > 0.99, "{fit:?}");
    let binned = site.fit_greenshields_binned(10.0, 20).unwrap();
    assert!(close(binned.free_speed, vf_kmh, 0.01), "{binned:?}");
    assert!(close(binned.jam_density, jam_vpkm, 0.01), "{binned:?}");
}

/// (line, column, text) of every positioned loading error.
fn position(e: &DataError) -> Option<(usize, usize, &str)> {
    match e {
        DataError::NotANumber {
            line, column, text, ..
        }
        | DataError::NotFinite {
            line, column, text, ..
        }
        | DataError::Negative {
            line, column, text, ..
        }
        | DataError::Ragged {
            line, column, text, ..
        } => Some((*line, *column, text)),
        _ => None,
    }
}

#[test]
fn malformed_files_name_file_line_and_column() {
    let dir = tempfile::tempdir().unwrap();
    let cases = [
        (
            "ragged_short.txt",
            "1 2 3\n4 5 6\n7 8\n",
            Quantity::Density,
            (3, 3, "<end of line>"),
        ),
        (
            "ragged_long.txt",
            "1 2\n3 4 5\n",
            Quantity::Velocity,
            (2, 3, "5"),
        ),
        (
            "word.txt",
            "1 2 3\n4 five 6\n",
            Quantity::Flow,
            (2, 2, "five"),
        ),
        (
            "comma.txt",
            "1,5 2\n3 4\n",
            Quantity::Density,
            (1, 1, "1,5"),
        ),
        (
            "nan.txt",
            "1 2\n3 4\nNaN 6\n",
            Quantity::Density,
            (3, 1, "NaN"),
        ),
        ("inf.txt", "1 -inf\n", Quantity::Velocity, (1, 2, "-inf")),
        (
            "neg_density.txt",
            "0.1 0.2\n0.3 -1e-3\n",
            Quantity::Density,
            (2, 2, "-1e-3"),
        ),
        ("neg_speed.txt", "10 -2\n", Quantity::Velocity, (1, 2, "-2")),
    ];
    for (name, text, quantity, (line, column, token)) in cases {
        let path = write(dir.path(), name, text);
        let e = load_matrix(&path, quantity, Units::Ngsim, 6.0, 5.0).unwrap_err();
        assert_eq!(position(&e), Some((line, column, token)), "{name}: {e}");
        let msg = e.to_string();
        println!("{msg}");
        assert!(msg.contains(&path.display().to_string()), "{msg}");
        assert!(
            msg.contains(&format!("line {line}, column {column}")),
            "{msg}"
        );
        assert!(msg.contains(token), "{msg}");
    }

    let empty = write(dir.path(), "empty.txt", "\n  \n");
    let e = load_matrix(&empty, Quantity::Density, Units::Ngsim, 6.0, 5.0).unwrap_err();
    assert!(matches!(e, DataError::Empty { .. }), "{e}");
    assert!(
        e.to_string()
            .contains("empty.txt: line 1, column 1: empty file"),
        "{e}"
    );

    let missing = dir.path().join("missing.txt");
    let e = load_matrix(&missing, Quantity::Density, Units::Ngsim, 6.0, 5.0).unwrap_err();
    assert!(matches!(e, DataError::Io { .. }) && e.to_string().contains("missing.txt"));

    let bytes = dir.path().join("binary.txt");
    std::fs::write(&bytes, [0xff, 0xfe, b'1', b'\n']).unwrap();
    let e = load_matrix(&bytes, Quantity::Density, Units::Ngsim, 6.0, 5.0).unwrap_err();
    assert!(matches!(e, DataError::Io { .. }) && e.to_string().contains("binary.txt"));
}

#[test]
fn a_shape_mismatch_between_the_three_files_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let d = write(dir.path(), "d.txt", "1 2 3\n4 5 6\n");
    let v = write(dir.path(), "v.txt", "1 2 3\n4 5 6\n");
    let q_rows = write(dir.path(), "q_rows.txt", "1 2 3\n");
    let q_cols = write(dir.path(), "q_cols.txt", "1 2\n3 4\n");
    let e = Site::load_files("x", &d, &v, &q_rows, 6.0, 5.0).unwrap_err();
    let msg = e.to_string();
    assert!(
        matches!(
            e,
            DataError::ShapeMismatch {
                line: 2,
                column: 1,
                found_rows: 1,
                ..
            }
        ),
        "{msg}"
    );
    assert!(
        msg.contains("q_rows.txt: line 2, column 1: shape 1 x 3 differs from 2 x 3"),
        "{msg}"
    );
    assert!(msg.contains("d.txt"), "{msg}");
    let e = Site::load_files("x", &d, &q_cols, &v, 6.0, 5.0).unwrap_err();
    assert!(
        e.to_string()
            .contains("q_cols.txt: line 1, column 3: shape 2 x 2 differs"),
        "{e}"
    );
    // A malformed member file is reported as itself, not as a shape mismatch.
    let bad = write(dir.path(), "bad.txt", "1 2 3\n4 x 6\n");
    let e = Site::load_files("x", &d, &bad, &v, 6.0, 5.0).unwrap_err();
    assert!(
        e.to_string().contains("bad.txt: line 2, column 2: `x`"),
        "{e}"
    );
}

#[test]
fn fits_reject_too_few_points_and_rising_speed() {
    assert!(matches!(
        fit_greenshields(&[0.1, 0.2], &[30.0, 20.0]),
        Err(DataError::TooFewPoints {
            found: 2,
            needed: 3
        })
    ));
    let e = fit_greenshields(&[0.1, 0.2, 0.3], &[10.0, 20.0, 30.0]).unwrap_err();
    assert!(e.to_string().contains("slope < 0"), "{e}");
}

/// The NGSIM data vendored into the repository (`data/ngsim/`, copied from the shared folder).
const SHIPPED_DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../data/ngsim");

fn shipped_site() -> Site {
    let dir = Path::new(SHIPPED_DATA);
    // The data are part of the repository: a missing file is a failure, never a skip.
    assert!(
        dir.join("NGSIM_US101_Density_Data.txt").is_file(),
        "NGSIM data not found: looked for NGSIM_US101_Density_Data.txt in {} \
         (data/ngsim/ is part of the repository)",
        dir.display()
    );
    Site::load(dir, &US101).unwrap_or_else(|e| panic!("loading US-101 from {}: {e}", dir.display()))
}

#[test]
fn shipped_us101_loads_with_its_documented_shape_and_a_plausible_fit() {
    let site = shipped_site();
    assert_eq!(site.shape(), US101.shape);
    assert_eq!(site.shape(), (104, 540));
    for field in [&site.density, &site.velocity, &site.flow] {
        assert_eq!(field.values.len(), 104 * 540);
        assert_eq!(field.units, Units::Ngsim);
    }
    // Flow is about density x velocity, bin by bin (the README's consistency claim).
    let ratio = |i: usize| site.flow.values[i] / (site.density.values[i] * site.velocity.values[i]);
    let mut ratios: Vec<f64> = (0..site.flow.values.len()).map(ratio).collect();
    ratios.sort_by(f64::total_cmp);
    let median = ratios[ratios.len() / 2];
    assert!((0.8..1.25).contains(&median), "median q/(rho v) = {median}");

    let fit = site.fit_greenshields().unwrap();
    println!(
        "US-101: V_f {:.1} km/h, rho_jam {:.1} veh/km, capacity {:.0} veh/h, RMSE {:.2} km/h, R^2 {:.3}",
        fit.free_speed, fit.jam_density, fit.capacity, fit.rmse, fit.r_squared
    );
    // A congested morning on five to six lanes: the fitted free speed is below the posted
    // 65 mph (105 km/h) since most bins are congested, jam density is 80-170 veh/km per lane,
    // and capacity 1300-2400 veh/h per lane.
    assert!((55.0..130.0).contains(&fit.free_speed), "{fit:?}");
    assert!((400.0..1000.0).contains(&fit.jam_density), "{fit:?}");
    assert!((6_500.0..14_000.0).contains(&fit.capacity), "{fit:?}");
    assert!(fit.r_squared > 0.5 && fit.rmse < 15.0, "{fit:?}");

    // Normalized by its own fit, densities sit below 1 but for a few percent of the bins (564 of
    // 56160 in the shipped file): the linear law puts rho_jam a little under the densest queues.
    let rho_n: Field = site.density.to_normalized(&fit.reference()).unwrap();
    let above = rho_n.values.iter().filter(|&&x| x > 1.0).count();
    assert!(
        above * 20 < rho_n.values.len(),
        "{above} bins above jam density"
    );
}
