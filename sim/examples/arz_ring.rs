//! `cargo run --release -p sim --example arz_ring [length] [t_end]`: the ARZ ring at mean
//! density 0.45, for sizing a stop-and-go ring scenario.
//!
//! Prints two observations, each as measured numbers:
//! 1. jamitons: from a 1% perturbation, travelling waves form and persist to `t_end`; their
//!    speed, amplitude and the cell-based, density-weighted speed standard deviation are printed for 200,
//!    400 and 800 cells, first and second order (they should not depend on the grid);
//! 2. control: one AV that cannot be passed (alpha = 0) commanding the equilibrium speed
//!    V_eq(0.45) (and 0.9 of it), without and with 1% persistent noise (sim::arz::noise, 4 modes, correlation
//!    time 5), against no AV: the cell-based, density-weighted speed standard deviation averaged over the
//!    second half of the horizon.

use std::f64::consts::PI;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sim::arz::noise::{NoiseSpec, PersistentNoise};
use sim::arz::scheme::{Av, Boundary, Grid, Order, Scratch, step, to_conservative};
use sim::arz::{ArzParams, riemann};

/// Vehicle-weighted speed standard deviation sqrt(sum rho (v - vbar)^2 / sum rho).
fn speed_std(p: &ArzParams, rho: &[f64], y: &[f64]) -> f64 {
    let (mut m, mut s1) = (0.0, 0.0);
    for (&r, &yy) in rho.iter().zip(y) {
        m += r;
        s1 += r * riemann::speed(p, r, yy);
    }
    let vbar = s1 / m;
    let mut s2 = 0.0;
    for (&r, &yy) in rho.iter().zip(y) {
        let d = riemann::speed(p, r, yy) - vbar;
        s2 += r * d * d;
    }
    (s2 / m).sqrt()
}

struct Outcome {
    /// Speed std averaged over the second half.
    std_half: f64,
    /// Speed std at t_end.
    std_end: f64,
    /// max - min of rho at t_end.
    amplitude: f64,
    /// Wave speed from the phase of Fourier mode 1 over the last 10% of the run.
    wave_speed: f64,
    /// min and max of rho at t_end.
    range: (f64, f64),
    /// The AV's mean speed over the second half (0 without AV).
    av_speed: f64,
}

fn simulate(
    length: f64,
    cells: usize,
    t_end: f64,
    order: Order,
    av: Option<f64>,
    noise: Option<f64>,
    seed: u64,
) -> Outcome {
    let p = ArzParams::default();
    let dx = length / cells as f64;
    let k = 2.0 * PI / length;
    let mut rho: Vec<f64> = (0..cells)
        .map(|j| 0.45 * (1.0 + 0.01 * (k * (j as f64 + 0.5) * dx).sin()))
        .collect();
    let mut y: Vec<f64> = rho
        .iter()
        .map(|&r| to_conservative(&p, r, p.v_eq(r)))
        .collect();
    let mut avs: Vec<Av> = if let Some(command) = av {
        vec![Av::new(0.5 * length, command, 0.0)]
    } else {
        Vec::new()
    };
    let grid = Grid {
        dx,
        boundary: Boundary::Ring,
        order,
    };
    let mut scr = Scratch::new(cells, avs.len());
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let spec = NoiseSpec {
        amplitude: noise.unwrap_or(0.0),
        modes: 4,
        corr_time: 5.0,
    };
    let mut forcing = PersistentNoise::new(spec, cells, length, &mut rng);
    let dt0 = p.fixed_dt(dx);
    let steps = (t_end / dt0).ceil() as usize;
    let dt = t_end / steps as f64;
    let (mut acc, mut cnt) = (0.0, 0.0);
    let mut av_acc = 0.0;
    let tail = steps - steps / 10;
    let (mut ts, mut ph) = (Vec::new(), Vec::new());
    let (mut last, mut unwrap) = (0.0f64, 0.0);
    for s in 0..steps {
        let f = if noise.is_some() {
            forcing.advance(dt, &mut rng);
            Some(forcing.field())
        } else {
            None
        };
        step(&p, &grid, dt, &mut rho, &mut y, &mut avs, f, &mut scr);
        if s >= steps / 2 && s % 10 == 0 {
            acc += speed_std(&p, &rho, &y);
            cnt += 1.0;
            av_acc += avs.first().map_or(0.0, |a| a.speed);
        }
        if s >= tail && s % 10 == 0 {
            let mean = rho.iter().sum::<f64>() / cells as f64;
            let (mut a, mut b) = (0.0, 0.0);
            for (j, &r) in rho.iter().enumerate() {
                let x = k * (j as f64 + 0.5) * dx;
                a += (r - mean) * x.cos();
                b -= (r - mean) * x.sin();
            }
            let phase = b.atan2(a);
            if !ts.is_empty() {
                let mut d = phase - last;
                while d > PI {
                    d -= 2.0 * PI;
                }
                while d < -PI {
                    d += 2.0 * PI;
                }
                unwrap += d;
            }
            last = phase;
            ts.push(s as f64 * dt);
            ph.push(unwrap);
        }
    }
    let n = ts.len() as f64;
    let (mt, mp) = (ts.iter().sum::<f64>() / n, ph.iter().sum::<f64>() / n);
    let num: f64 = ts.iter().zip(&ph).map(|(t, q)| (t - mt) * (q - mp)).sum();
    let den: f64 = ts.iter().map(|t| (t - mt) * (t - mt)).sum();
    let hi = rho.iter().cloned().fold(f64::MIN, f64::max);
    let lo = rho.iter().cloned().fold(f64::MAX, f64::min);
    Outcome {
        std_half: acc / cnt,
        std_end: speed_std(&p, &rho, &y),
        amplitude: hi - lo,
        wave_speed: -(num / den) / k,
        range: (lo, hi),
        av_speed: av_acc / cnt,
    }
}

fn main() {
    let args: Vec<f64> = std::env::args()
        .skip(1)
        .filter_map(|a| a.parse().ok())
        .collect();
    let length = args.first().copied().unwrap_or(1.0);
    let t_end = args.get(1).copied().unwrap_or(100.0);
    let p = ArzParams::default();
    let band = p.unstable_band().expect("unstable defaults");
    println!(
        "ARZ ring: length {length}, mean density 0.45, t_end {t_end}; band ({:.4}, {:.4}), \
         V_eq(0.45) = {:.4}, linear growth of mode 1 {:.4}",
        band.lo,
        band.hi,
        p.v_eq(0.45),
        p.growth_rate(0.45, 2.0 * PI / length)
    );
    println!();
    println!("1. Jamitons (no AV, no noise)");
    println!(
        "| cells | order | wave speed | max-min rho at t_end | speed std at t_end | speed std, 2nd half |"
    );
    println!("|---|---|---|---|---|---|");
    for cells in [200usize, 400, 800] {
        for order in [Order::First, Order::Second] {
            let o = simulate(length, cells, t_end, order, None, None, 0);
            println!(
                "| {cells} | {order:?} | {:.4} | {:.4} | {:.4} | {:.4} |",
                o.wave_speed, o.amplitude, o.std_end, o.std_half
            );
        }
    }
    println!();
    println!(
        "2. One AV, alpha = 0, with a constant command (V_eq(0.45) = {:.4} and 0.9 of it; 200 cells, \
         second order)",
        p.v_eq(0.45)
    );
    println!(
        "| noise | AV command | speed std, 2nd half (mean of 4 seeds) | rho range at t_end (seed 0) \
         | AV mean speed, 2nd half (seed 0) |"
    );
    println!("|---|---|---|---|---|");
    for noise in [None, Some(0.01)] {
        for av in [None, Some(p.v_eq(0.45)), Some(0.9 * p.v_eq(0.45))] {
            let seeds: &[u64] = if noise.is_some() { &[0, 1, 2, 3] } else { &[0] };
            let mut s = 0.0;
            let mut seed0 = None;
            for &seed in seeds {
                let o = simulate(length, 200, t_end, Order::Second, av, noise, seed);
                s += o.std_half;
                if seed == 0 {
                    seed0 = Some(o);
                }
            }
            let o = seed0.expect("seed 0 runs");
            println!(
                "| {} | {} | {:.4} | [{:.4}, {:.4}] | {:.4} |",
                noise.map_or("none".to_string(), |a| format!("{a}")),
                av.map_or("no AV".to_string(), |v| format!("{v:.4}")),
                s / seeds.len() as f64,
                o.range.0,
                o.range.1,
                o.av_speed
            );
        }
    }
}
