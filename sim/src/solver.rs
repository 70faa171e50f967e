//! The model-agnostic side of the simulator: the reset of a batch's state ([`crate::state`])
//! from a scenario's initial data, the speed field of any model, and [`substep`], which
//! advances one environment by one PDE time step through a borrowed [`EnvMut`] view with the
//! scenario's model: [`crate::lwr::step`] (Godunov, each AV's cell cut at the AV,
//! `crate::avcell`) or [`crate::arz::road`] (Aw-Rascle-Zhang with relaxation). A third model
//! is a new module folder and one arm of each `match` here. Nothing here allocates per step.

use rand::Rng;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::arrivals::Overflow;
use crate::arz::road::{ArzStep, cell_speed};
use crate::lwr::speed::lwr_speed_field;
use crate::scenario::config::{ArzModel, Config, Model, cell_of, local};
use crate::scenario::profile::Profile;
use crate::state::{EnvMut, update_capacity};

/// Integral of the piecewise-constant initial density over [a, b] (0 <= a <= b <= L), with the
/// episode's segment densities and breakpoint shift.
fn initial_integral(cfg: &Config, seg_rho: &[f64], shift: f64, a: f64, b: f64) -> f64 {
    let l = cfg.length;
    let last = cfg.segments.len() - 1;
    let mut acc = 0.0;
    for (k, s) in cfg.segments.iter().enumerate() {
        let r = seg_rho[k];
        if cfg.ring {
            // The whole pattern is rotated by `shift`; sum over the periodic images.
            for img in [-l, 0.0, l] {
                let lo = (s.from + shift + img).max(a);
                let hi = (s.to + shift + img).min(b);
                if hi > lo {
                    acc += r * (hi - lo);
                }
            }
        } else {
            // Interior breakpoints move by `shift`; the road's ends stay.
            let from = if k == 0 { 0.0 } else { s.from + shift };
            let to = if k == last { l } else { s.to + shift };
            let lo = from.max(a);
            let hi = to.min(b);
            if hi > lo {
                acc += r * (hi - lo);
            }
        }
    }
    acc
}

/// Draws a new episode from `seed` and writes its initial state. Allocates nothing.
///
/// Draw order (fixed, so a seed always gives the same episode): breakpoint shift, segment
/// densities, per-cell noise, inflow knots, outflow knots, AV positions.
pub(crate) fn reset(cfg: &Config, s: &mut EnvMut<'_>, seed: u64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    *s.shift = cfg.shift.draw(&mut rng);
    for (k, seg) in cfg.segments.iter().enumerate() {
        s.seg_rho[k] = seg.rho.draw(&mut rng);
    }
    let dx = cfg.dx;
    for (j, r) in s.rho.iter_mut().enumerate() {
        let a = j as f64 * dx;
        let b = if j + 1 == cfg.cells {
            cfg.length
        } else {
            (j + 1) as f64 * dx
        };
        // The cell average of the initial data (exact for piecewise-constant data).
        *r = initial_integral(cfg, s.seg_rho, *s.shift, a, b) / (b - a);
    }
    if cfg.noise > 0.0 {
        for r in s.rho.iter_mut() {
            let u: f64 = rng.random_range(-1.0..1.0);
            *r = (*r + cfg.noise * u).clamp(0.0, cfg.fd.rho_max);
        }
    }
    if let Some(Profile::Random { lo, hi, .. }) = &cfg.inflow {
        for k in s.knots_in.iter_mut() {
            *k = if hi > lo {
                rng.random_range(*lo..*hi)
            } else {
                *lo
            };
        }
    }
    if let Some(Profile::Random { lo, hi, .. }) = &cfg.outflow {
        for k in s.knots_out.iter_mut() {
            *k = if hi > lo {
                rng.random_range(*lo..*hi)
            } else {
                *lo
            };
        }
    }
    // AV positions last, so that removing the AVs leaves the road's draws unchanged.
    s.av.reset_fixed(cfg.avs.iter().map(|a| a.alpha));
    {
        let av = s.av.live();
        for (i, a) in cfg.avs.iter().enumerate() {
            av.y[i] = a.position.draw(&mut rng);
            av.v[i] = a.speed;
        }
    }
    crate::arrivals::reset(cfg, s, seed);
    *s.t = 0.0;
    *s.mass_in = 0.0;
    *s.mass_out = 0.0;
    *s.queue = 0.0;
    *s.mass_demand = 0.0;
    *s.cap_mask = u64::MAX;
    update_capacity(cfg, s);
    // Clip the initial data to the reduced jam density where a zone is active at t = 0.
    if !s.cap.is_empty() {
        for (r, c) in s.rho.iter_mut().zip(s.cap.iter()) {
            *r = r.min(c * cfg.fd.rho_max);
        }
    }
    if let Some(Profile::Initial) = &cfg.inflow {
        // The arriving traffic keeps arriving at the demand of the first cell's initial state.
        s.knots_in[0] = if s.cap.is_empty() {
            cfg.fd.demand(s.rho[0])
        } else {
            cfg.fd.demand_scaled(s.rho[0], s.cap[0])
        };
    }
    if let (Model::Arz(m), Some(a)) = (&cfg.model, s.arz.as_mut()) {
        crate::arz::road::reset(m, s.rho, s.y, a, seed);
    }
    start_avs(cfg, s);
    if cfg.warmup_steps > 0 {
        warm_up(cfg, s);
    }
    speed_field(cfg, s.rho, s.cap, s.y, s.vel);
}

/// `[time] warmup`: the road evolves, then the episode starts from that state at t = 0 with
/// fresh boundary counters (the entrance queue, part of the state, is kept). On a ring the AVs
/// ride through the warm-up at their configured speeds. On an open road it would carry the
/// fixed AVs off the road before the episode began: they wait beyond the exit, where an AV
/// constrains nothing, and enter at their drawn positions when it ends. AVs arrive with the
/// traffic during the warm-up (`[inflow] av_share`), so that the episode starts with them
/// spread along the road; they keep their state (and their entry times, now before t = 0).
/// An overflow of `max_avs` during the warm-up ends it and is reported by the first step.
fn warm_up(cfg: &Config, s: &mut EnvMut<'_>) {
    if !cfg.ring {
        s.av.live().y.fill(cfg.length);
    }
    for _ in 0..cfg.warmup_steps {
        if substep(cfg, s).is_err() {
            break;
        }
    }
    let (t_end, mass_in_end) = (*s.t, *s.mass_in);
    *s.t = 0.0;
    *s.mass_in = 0.0;
    *s.mass_out = 0.0;
    *s.mass_demand = 0.0;
    if cfg.ring {
        let av = s.av.live();
        av.y0.copy_from_slice(av.y);
        return;
    }
    crate::arrivals::end_warmup(s, t_end, mass_in_end);
    let nf = s.av.n_fixed();
    let arrived = s.av.len() > nf;
    {
        // The fixed AVs back at their drawn positions (kept in y0), on the road again.
        let av = s.av.live();
        for i in 0..av.y.len() {
            if (av.id[i] as usize) < nf {
                av.y[i] = av.y0[i];
                av.exit[i] = f64::NAN;
            }
        }
    }
    if !arrived {
        start_avs(cfg, s);
    } else if nf > 0 {
        // Among the arriving AVs: road order again, and every AV's cut read afresh from its
        // cell (the cells' masses are unchanged).
        s.av.sort_by_position();
        start_avs(cfg, s);
    } else {
        // Only arriving AVs: their state is the warm-up's; the episode counts from here.
        let av = s.av.live();
        av.y0.copy_from_slice(av.y);
    }
}

/// Each AV's speed at the start of an episode, min(V, v just downstream), and its start
/// position (from which its distance travelled is counted).
fn start_avs(cfg: &Config, s: &mut EnvMut<'_>) {
    let av = s.av.live();
    for i in 0..av.y.len() {
        let v_down = crate::arrivals::speed_downstream(cfg, s.rho, s.y, av.y[i]);
        av.speed[i] = av.v[i].min(v_down).max(0.0);
        av.y0[i] = av.y[i];
    }
    init_av_ahead(cfg, s.rho, av.y, av.ahead);
    if !s.y.is_empty() {
        // The ahead part carries its cell's w (uniform reading).
        for i in 0..av.y.len() {
            let m = cell_of(cfg, av.y[i]);
            av.ahead_y[i] = if s.rho[m] > 0.0 {
                av.ahead[i] * s.y[m] / s.rho[m]
            } else {
                0.0
            };
        }
    }
}

/// The mass ahead of each AV in its cell ([`crate::state::Batch::av_ahead`]) when the AVs are placed on a
/// road of cell averages: the cell is read as uniform, so AV i holds rho_m times the distance
/// to the nearer of its cell's downstream face and the next AV in the same cell. An AV beyond
/// the exit of an open road holds nothing.
pub(crate) fn init_av_ahead(cfg: &Config, rho: &[f64], av_y: &[f64], ahead: &mut [f64]) {
    let na = av_y.len();
    for i in 0..na {
        let y = av_y[i];
        if !cfg.ring && (y >= cfg.length || y < 0.0) {
            ahead[i] = 0.0;
            continue;
        }
        let m = cell_of(cfg, y);
        let xl = local(cfg, y);
        let mut end = (m + 1) as f64 * cfg.dx;
        if i + 1 < na && cell_of(cfg, av_y[i + 1]) == m && (cfg.ring || av_y[i + 1] < cfg.length) {
            end = end.min(xl + (av_y[i + 1] - y)).max(xl);
        } else if cfg.ring && i + 1 == na && na > 1 && cell_of(cfg, av_y[0]) == m {
            let d = av_y[0] + cfg.length - y;
            end = end.min(xl + d).max(xl);
        }
        ahead[i] = rho[m] * (end - xl).max(0.0);
    }
}

/// The speed field / V_max of one environment's state, whatever the model: v_j = V_max (1 -
/// rho_j / (c_j rho_max)) for LWR, v_j = y_j / rho_j - p(rho_j) for ARZ (V_max on vacuum).
pub(crate) fn speed_field(cfg: &Config, rho: &[f64], cap: &[f64], y: &[f64], out: &mut [f64]) {
    match &cfg.model {
        Model::Lwr => lwr_speed_field(cfg, rho, cap, out),
        Model::Arz(m) => {
            let inv = 1.0 / cfg.fd.v_max;
            for ((o, &r), &yy) in out.iter_mut().zip(rho).zip(y) {
                *o = (cell_speed(m, r, yy) * inv).clamp(0.0, 1.0);
            }
        }
    }
}

/// Advances one environment by one PDE step dt with its scenario's model, then, on an open
/// road, lets the AVs that passed the exit leave and the arriving AVs enter
/// (`crate::arrivals`). Allocates nothing. Fails when more than `[inflow] max_avs` arriving AVs
/// would be on the road at once.
pub(crate) fn substep(cfg: &Config, s: &mut EnvMut<'_>) -> Result<(), Overflow> {
    let (t0, m0) = (*s.t, *s.mass_in);
    match &cfg.model {
        Model::Lwr => crate::lwr::step::substep(cfg, s),
        Model::Arz(m) => arz_substep(cfg, m, s),
    }
    if cfg.ring {
        return Ok(());
    }
    crate::arrivals::after_substep(cfg, s, t0, m0)
}

/// One ARZ substep of one environment (`arz::road::substep`), with the boundary counters.
fn arz_substep(cfg: &Config, m: &ArzModel, s: &mut EnvMut<'_>) {
    let Some(arz) = s.arz.as_mut() else {
        return;
    };
    let av = s.av.live();
    let moved = crate::arz::road::substep(
        cfg,
        m,
        ArzStep {
            rho: s.rho,
            y: s.y,
            av_y: av.y,
            av_v: av.v,
            av_alpha: av.alpha,
            av_speed: av.speed,
            av_ahead: av.ahead,
            av_ahead_y: av.ahead_y,
            queue: s.queue,
            knots_in: s.knots_in,
            t: *s.t,
            arz,
        },
    );
    *s.mass_in += moved.mass_in;
    *s.mass_out += moved.mass_out;
    if cfg.inflow.is_some() {
        *s.mass_demand += moved.arrived;
    } else if !cfg.ring {
        *s.mass_demand += moved.mass_in;
    }
    *s.t += cfg.dt;
}

/// Total mass sum rho_j dx of one environment.
pub(crate) fn mass(cfg: &Config, rho: &[f64]) -> f64 {
    rho.iter().sum::<f64>() * cfg.dx
}
