//! [`observe`]: one environment's observation row.

use super::observation::ObsFrame;
use crate::scenario::config::Config;

/// Writes one observation row: `sensors` density bins (mean of rho / rho_max over the bin's
/// cells), then for each fixed AV (`[[av]]`, id i at entries 2 i and 2 i + 1 after the bins)
/// its position / L (wrapped on a ring, at most 1 on an open road) and its speed / V_max; the
/// AVs that arrive with the traffic (ids from the number of fixed AVs on) are not observed
/// (`av_id`: the id of each AV of `av_y`). All entries are in [0, 1]. With `[control] frame =
/// "av"` (rings only) the bins are taken over the cells rotated so that bin 0 starts at the
/// first AV's cell.
pub(crate) fn observe(
    cfg: &Config,
    rho: &[f64],
    av_y: &[f64],
    av_speed: &[f64],
    av_id: &[u64],
    out: &mut [f32],
) {
    let n = cfg.cells;
    let b = cfg.sensors;
    let inv_rm = 1.0 / cfg.fd.rho_max;
    let l = cfg.length;
    let offset = match (cfg.frame, av_y.first()) {
        (ObsFrame::Av, Some(&y)) => {
            let j = (y.rem_euclid(l) / l * n as f64).floor() as usize;
            j.min(n - 1)
        }
        _ => 0,
    };
    for (k, o) in out[..b].iter_mut().enumerate() {
        let lo = k * n / b;
        let hi = ((k + 1) * n / b).max(lo + 1).min(n);
        let s: f64 = if offset == 0 {
            rho[lo..hi].iter().sum()
        } else {
            (lo..hi).map(|j| rho[(j + offset) % n]).sum()
        };
        *o = ((s / (hi - lo) as f64) * inv_rm).clamp(0.0, 1.0) as f32;
    }
    let nf = cfg.avs.len();
    for ((&y, &v), &id) in av_y.iter().zip(av_speed).zip(av_id) {
        let i = id as usize;
        if i >= nf {
            continue;
        }
        let p = if cfg.ring {
            y.rem_euclid(l) / l
        } else {
            (y / l).min(1.0)
        };
        out[b + 2 * i] = p.clamp(0.0, 1.0) as f32;
        out[b + 2 * i + 1] = (v / cfg.fd.v_max).clamp(0.0, 1.0) as f32;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Scenario;

    /// `[control] frame = "av"` rotates the ring so that bin 0 starts at the first AV's cell: the
    /// same traffic ahead of the AV reads the same wherever the AV is, and the road frame is the
    /// unrotated one. An open road refuses the AV frame, naming the field.
    #[test]
    fn av_frame_rotates_the_ring_to_the_av() {
        let text = |frame: &str| {
            format!(
                r#"
name = "frame"
[road]
cells = 8
boundary = "ring"
[initial]
segments = [ {{ from = 0.0, to = 1.0, rho = 0.5 }} ]
[[av]]
position = 0.3
alpha = 0.5
speed = 1.0
[time]
horizon = 1.0
cfl = 0.9
[control]
interval = 0.25
sensors = 4
frame = "{frame}"
"#
            )
        };
        let av = Scenario::from_toml_str(&text("av"), "frame").unwrap();
        let road = Scenario::from_toml_str(&text("road"), "frame").unwrap();
        assert_eq!(av.config().frame, ObsFrame::Av);
        let rho: Vec<f64> = (0..8).map(|j| j as f64 / 10.0).collect();
        let mut out = [0f32; 6];
        // The AV at x = 0.3 is in cell 2 (dx = 1/8): bins (2,3) (4,5) (6,7) (0,1).
        observe(av.config(), &rho, &[0.3], &[0.5], &[0], &mut out);
        let want = [0.25f32, 0.45, 0.65, 0.05, 0.3, 0.5];
        for (o, w) in out.iter().zip(want) {
            assert!((o - w).abs() < 1e-6, "{out:?}");
        }
        // Shift the field and the AV by the same three cells: the same bins.
        let shifted: Vec<f64> = (0..8).map(|j| rho[(j + 5) % 8]).collect();
        let mut out2 = [0f32; 6];
        observe(
            av.config(),
            &shifted,
            &[0.3 + 3.0 / 8.0],
            &[0.5],
            &[0],
            &mut out2,
        );
        assert_eq!(out[..4], out2[..4]);
        // The road frame does not rotate.
        observe(road.config(), &rho, &[0.3], &[0.5], &[0], &mut out);
        assert!((out[0] - 0.05).abs() < 1e-6, "{out:?}");
        let open = text("av").replace("boundary = \"ring\"", "boundary = \"open\"");
        let err = Scenario::from_toml_str(&open, "frame")
            .unwrap_err()
            .to_string();
        assert!(err.contains("control.frame"), "{err}");
    }
}
