//! Tests of the vehicle labels: the count curve, the lattice, the AVs' labels, the spread and
//! fuel by hand.

use super::curve::{Curve, State};
use super::labels::{VehicleStep, Vehicles};
use super::lattice::Lattice;
use crate::Scenario;
use crate::metrics::fuel::FuelModel;

fn four_cells(ring: bool) -> Scenario {
    let boundary = if ring { "ring" } else { "open" };
    let text = format!(
        r#"
name = "four"
[road]
cells = 4
boundary = "{boundary}"
[initial]
segments = [ {{ from = 0.0, to = 1.0, rho = 0.5 }} ]
[time]
horizon = 1.0
cfl = 0.9
[control]
interval = 0.25
"#
    );
    Scenario::from_toml_str(&text, "four").unwrap()
}

fn state<'a>(rho: &'a [f64], av_y: &'a [f64], ahead: &'a [f64], mass_in: f64) -> State<'a> {
    State {
        rho,
        av_y,
        av_ahead: ahead,
        av_id: &[0, 1, 2, 3][..av_y.len()],
        label_base: 0.0,
        mass_in,
        mass_out: 0.0,
        queue: 0.0,
        t: 0.0,
    }
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-12
}

/// The AV's cell is read split at the AV: rho_B behind it, its ahead mass spread up to the
/// next AV or the cell's right face (dx = 1/4 below).
#[test]
fn the_count_curve_splits_the_av_cell_at_the_av() {
    let sc = four_cells(false);
    let cfg = sc.config();
    let rho = [0.4, 0.8, 0.2, 0.0];
    let mut c = Curve::new(4, 2);
    // One AV at 0.3 with 0.15 ahead of it: N(0) = 1, N(1/4) = 0.9, N(1/2) = 0.7, so
    // N(0.3) = 0.7 + 0.15 = 0.85 (behind it rho_B = 0.05 / 0.05 = 1).
    c.build(cfg, &state(&rho, &[0.3], &[0.15], 1.0));
    let want = [
        (0.0, 1.0),
        (0.25, 0.9),
        (0.3, 0.85),
        (0.5, 0.7),
        (0.75, 0.65),
        (1.0, 0.65),
    ];
    assert_eq!(c.knots.len(), want.len());
    for (k, (x, n)) in c.knots.iter().zip(want) {
        assert!(close(k.x, x) && close(k.n, n), "{:?}", c.knots);
    }
    assert!(close(c.av_n[0], 0.85));
    // Positions: inside the part behind the AV, ahead of it, and the vacuum's upstream end.
    let mut b = 0;
    assert!(close(c.locate(&mut b, 0.875), 0.275));
    assert!(close(c.locate(&mut b, 0.8), 0.3 + 0.2 / 3.0));
    assert!(close(c.locate(&mut b, 0.65), 0.75));
    assert!(close(c.locate(&mut b, 0.6), 1.0));
    // Two AVs in the cell: N(0.4) = N(1/2) + 0.1, N(0.3) = N(0.4) + 0.05.
    c.build(cfg, &state(&rho, &[0.3, 0.4], &[0.05, 0.1], 1.0));
    assert!(
        close(c.av_n[0], 0.85) && close(c.av_n[1], 0.8),
        "{:?}",
        c.av_n
    );
    // An ahead mass above the cell's mass is read clamped: N stays monotone.
    c.build(cfg, &state(&rho, &[0.3], &[0.5], 1.0));
    assert!(close(c.av_n[0], 0.9));
    assert!(
        c.knots
            .windows(2)
            .all(|w| w[1].n <= w[0].n && w[1].x >= w[0].x)
    );
    // An AV beyond the exit of an open road is no knot.
    c.build(cfg, &state(&rho, &[1.2], &[0.0], 1.0));
    assert_eq!(c.knots.len(), 5);
    assert!(c.av_n[0].is_nan());
}

/// On a ring the labels are placed in the unwrapped coordinate: x_k = (N(0) - k) / rho on
/// a uniform road, whatever lap k falls in.
#[test]
fn ring_labels_are_placed_in_their_own_lap() {
    let sc = four_cells(true);
    let cfg = sc.config();
    let rho = [0.5; 4];
    let mut c = Curve::new(4, 0);
    c.build(cfg, &state(&rho, &[], &[], 1.3));
    let lat = Lattice {
        ring: true,
        anchor: 0.0,
        spacing: 0.125,
        count: 4,
        length: 1.0,
    };
    let mut out = Vec::new();
    assert_eq!(lat.positions(&c, &mut out), 0);
    let want = [2.6, 2.35, 2.1, 1.85];
    for (x, w) in out.iter().zip(want) {
        assert!(close(*x, w), "{out:?}");
    }
    // An open road: the labels with N(L) < k <= N(0), downstream first.
    let sc = four_cells(false);
    c.build(sc.config(), &state(&rho, &[], &[], 1.3));
    let lat = Lattice { ring: false, ..lat };
    let first = lat.positions(&c, &mut out);
    // k in (0.8, 1.3]: j = 7..=10 (k = 0.875 .. 1.25).
    assert_eq!((first, out.len()), (7, 4));
    for (q, x) in out.iter().enumerate() {
        let k = lat.label(first + q as i64);
        assert!(close(*x, (1.3 - k) / 0.5), "{out:?}");
    }
}

/// Each AV replaces the lattice label nearest its own; two AVs that share the nearest one
/// take the next nearest free one.
#[test]
fn avs_replace_the_nearest_free_labels() {
    let sc = four_cells(false);
    let cfg = sc.config();
    let rho = [0.5; 4];
    let mut c = Curve::new(4, 2);
    // N(0) = 1.3, N(1/4) = 1.175, N(1/2) = 1.05; AVs at 0.3 and 0.32 with 0.02 and 0.03
    // ahead of them: their labels are 1.05 + 0.05 = 1.10 and 1.05 + 0.03 = 1.08.
    c.build(cfg, &state(&rho, &[0.3, 0.32], &[0.02, 0.03], 1.3));
    assert!(
        close(c.av_n[0], 1.1) && close(c.av_n[1], 1.08),
        "{:?}",
        c.av_n
    );
    let lat = Lattice {
        ring: false,
        anchor: 0.0,
        spacing: 0.25,
        count: 0,
        length: 1.0,
    };
    let mut out = Vec::new();
    let first = lat.positions(&c, &mut out);
    // On the road (N(L) = 0.8 < k <= 1.3): k = 1.0 and 1.25, j = 4 and 5.
    assert_eq!((first, out.len()), (4, 2));
    let mut av = [None; 2];
    lat.av_labels(&c, &[0.3, 0.32], first, out.len(), &mut av);
    // 1.10 -> label 4 (1.0); 1.08 -> its nearest, label 4, is taken: label 5.
    assert_eq!(av, [Some(4), Some(5)]);
    // Off the road's labels: none.
    lat.av_labels(&c, &[0.3, 0.32], first, 1, &mut av);
    assert_eq!(av, [Some(4), None]);
}

/// The spread and the fuel of given speeds and accelerations, by hand.
#[test]
fn spread_and_fuel_by_hand() {
    let sc = four_cells(false);
    let cfg = sc.config();
    let mut v = Vehicles::new(cfg);
    v.lat.spacing = 0.1;
    v.speed = vec![0.5, 1.0];
    v.accel = vec![0.0, 0.9];
    v.queued = 2;
    let m = v.measure(cfg);
    // Speeds 0.5, 1, 0, 0: mean 0.375, variance (0.125^2 + 0.625^2 + 2 0.375^2) / 4.
    let var: f64 = (0.125f64.powi(2) + 0.625f64.powi(2) + 2.0 * 0.375f64.powi(2)) / 4.0;
    assert!(close(m.speed_std, var.sqrt()), "{m:?}");
    // Fuel: V_max = 30 m/s, 1 km per length unit (33.3 s per time unit), so a = 0.9 is
    // 0.9 * 1000 / 33.3^2 = 0.81 m/s^2; each label stands for 0.1 of rho_max L = 1.
    let fm = FuelModel::LIGHT_VEHICLE;
    let secs = 1000.0 / 30.0;
    let f = fm.rate(15.0, 0.0) + fm.rate(30.0, 0.9 * 1000.0 / (secs * secs)) + 2.0 * fm.alpha;
    assert!(close(m.fuel, 0.1 * f / fm.rate(30.0, 0.0)), "{m:?}");
    // Nobody on the road: nothing to measure.
    v.speed.clear();
    v.accel.clear();
    v.queued = 0;
    assert_eq!(v.measure(cfg), VehicleStep::default());
}
