//! AVs that enter with the traffic (`[inflow] av_share`), and AVs that leave at the exit: the
//! bookkeeping of which AVs are present in an environment ([`crate::state::AvSlots`]), run by
//! `crate::solver` after every PDE step of an open road. Model-agnostic: the models step the
//! AVs present and never see one enter or leave.
//!
//! # Which vehicles are AVs
//! Vehicles are counted in labels of Newell's cumulative count N(x, t) (`crate::vehicles`): on
//! an open road label k crosses the entrance face when the mass that entered, `mass_in`,
//! reaches `arr_base + k Delta` (Delta = `open_spacing`, `arr_base` = Delta at the reset of a
//! warm-up or an episode), so the labels are admitted one by one, through the counted entrance
//! queue, in queue order (the queue is first in, first out: a label queues when the arrivals
//! A = mass_in + queue reach it and enters when mass_in does). Admission k (k = 0, 1, ..., from
//! the start of the warm-up, so that the episode starts with AVs spread along the road) is an
//! AV
//! - `random`: when u_k < p, u_k = the top 53 bits of SplitMix64_mix(z + (k + 1) gamma) / 2^53
//!   with z = episode seed xor [`ARRIVAL_STREAM`] (the k-th output of a SplitMix64 generator
//!   seeded with z, Steele, Lea & Flood 2014): independent with probability p, stateless, so
//!   the same seed gives the same AVs;
//! - `regular`: when floor((k + 1) p) > floor(k p): exactly floor(K p) of the first K
//!   admissions (the differences telescope), every 1/p-th vehicle.
//!
//! # Entering
//! An AV is its own label: it is inserted behind every AV present (slot 0) where its label is,
//! inside cell 0 behind the first AV of that cell (if any): there the count is linear, N(x) =
//! mass_in - rho_B x with rho_B = (rho_0 dx - the ahead masses of the cell's AVs) / x_end, so
//! x = (mass_in - k) / rho_B, clamped to [0, x_end) (x_end: the first AV of cell 0, or the cell's
//! right face). Its cut (`av_ahead`, `av_ahead_y`) is the uniform reading of the part it splits,
//! rho_B (x_end - x) (and y_B (x_end - x)), so cell 0's mass and y are unchanged: entering moves
//! no mass. Its speed is min(V, v just downstream), as at a reset (`crate::solver::start_avs`).
//! More than `max_avs` arriving AVs present is an error (`Overflow`), never a silent drop.
//!
//! # Leaving
//! An AV whose position reaches the exit of an open road (y >= L) has left; its exit time is
//! interpolated in the step, t0 + dt (L - y_prev) / (y - y_prev) with y_prev = y - dt s (the AV
//! moves at the constant speed s within a step). An arriving AV is then removed from the slots
//! (it constrains nothing beyond the exit); a fixed AV stays in its slot (its action and
//! observation entries are the scenario's), driving on beyond the exit as before.

use crate::arz::road::downstream_speed;
use crate::lwr::step::downstream_density;
use crate::scenario::config::{Arrivals, Config, Model, cell_of};
use crate::scenario::schema::AvMode;
use crate::state::{AvExit, EnvMut, NewAv};
use crate::vec_env::{SPLITMIX64_GAMMA, splitmix64_mix};

/// Stream of the arrival draws, so that they share nothing with the road's other seeded draws.
pub const ARRIVAL_STREAM: u64 = 0x6176_5f61_7272_6976;

/// More arriving AVs would be on the road at once than `[inflow] max_avs`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Overflow {
    /// When the AV that found no slot entered (episode time; negative during the warm-up).
    pub time: f64,
}

/// Whether admission `k` of the episode drawn from `seed` is an AV (module docs).
#[inline]
pub(crate) fn is_av(arr: &Arrivals, seed: u64, k: u64) -> bool {
    match arr.mode {
        AvMode::Random => {
            let z = seed ^ ARRIVAL_STREAM;
            let u =
                splitmix64_mix(z.wrapping_add(k.wrapping_add(1).wrapping_mul(SPLITMIX64_GAMMA)));
            // u_k in [0, 1) from the top 53 bits.
            ((u >> 11) as f64) * (1.0 / (1u64 << 53) as f64) < arr.share
        }
        AvMode::Regular => {
            let p = arr.share;
            ((k + 1) as f64 * p).floor() > (k as f64 * p).floor()
        }
    }
}

/// The speed just downstream of position `x`, whatever the model: v(rho_{m+1}) for LWR
/// (Greenshields), y / rho - p(rho) of the next cell for ARZ (the ghost copies the last cell).
#[inline]
pub(crate) fn speed_downstream(cfg: &Config, rho: &[f64], y: &[f64], x: f64) -> f64 {
    match &cfg.model {
        Model::Lwr => cfg.fd.speed(downstream_density(cfg, rho, x)),
        Model::Arz(m) => downstream_speed(cfg, m, rho, y, x),
    }
}

/// Starts the arrival counters of an episode (or of its warm-up) drawn from `seed`: admission
/// 0's label is the first lattice label above N(0) = 0, at Delta; no overflow.
pub(crate) fn reset(cfg: &Config, s: &mut EnvMut<'_>, seed: u64) {
    *s.av.arr_base = cfg.vehicles.open_spacing;
    *s.av.arr_next = 0;
    *s.av.arr_seed = seed;
    *s.av.overflow = f64::NAN;
}

/// The end of a warm-up of duration `t_end` after which the boundary counters restart at 0:
/// the labels keep their count (`arr_base` moves with mass_in, which was `mass_in_end`) and
/// the AVs present keep their entry times, now before t = 0.
pub(crate) fn end_warmup(s: &mut EnvMut<'_>, t_end: f64, mass_in_end: f64) {
    *s.av.arr_base -= mass_in_end;
    if s.av.overflow.is_finite() {
        *s.av.overflow -= t_end;
    }
    let nf = s.av.n_fixed() as u64;
    let av = s.av.live();
    // Only the arriving AVs entered during the warm-up (the fixed ones enter at t = 0).
    for i in 0..av.y.len() {
        if av.id[i] >= nf {
            av.entry[i] -= t_end;
        }
    }
}

/// After a PDE step of an open road that started at time `t0` with `mass_in_prev` entered:
/// the AVs that passed the exit, then the labels that crossed the entrance (module docs).
pub(crate) fn after_substep(
    cfg: &Config,
    s: &mut EnvMut<'_>,
    t0: f64,
    mass_in_prev: f64,
) -> Result<(), Overflow> {
    s.av.clear_exits();
    if s.av.len() > 0 {
        leave(cfg, s, t0);
    }
    match &cfg.arrivals {
        Some(arr) => admit(cfg, arr, s, t0, mass_in_prev),
        None => Ok(()),
    }
}

/// The AVs that passed the exit during the step from `t0`: their exit times; the arriving ones
/// leave their slots.
fn leave(cfg: &Config, s: &mut EnvMut<'_>, t0: f64) {
    let (l, dt) = (cfg.length, cfg.dt);
    let nf = s.av.n_fixed() as u64;
    let mut i = s.av.len();
    while i > 0 {
        i -= 1;
        let av = s.av.live();
        let y = av.y[i];
        if y < l || !av.exit[i].is_nan() {
            continue;
        }
        // y moved at the step's constant speed s: y(t) = y_prev + s (t - t0), y_prev = y - dt s.
        let y_prev = y - dt * av.speed[i];
        let frac = if y > y_prev {
            ((l - y_prev) / (y - y_prev)).clamp(0.0, 1.0)
        } else {
            1.0
        };
        let exit = t0 + dt * frac;
        av.exit[i] = exit;
        let (id, entry) = (av.id[i], av.entry[i]);
        s.av.log_exit(AvExit { id, entry, exit });
        if id >= nf {
            s.av.remove(i);
        }
    }
}

/// The labels that crossed the entrance face during the step from `t0` (mass_in went from
/// `m_prev` to its current value): each is an AV or not ([`is_av`]); an AV enters where its
/// label is.
fn admit(
    cfg: &Config,
    arr: &Arrivals,
    s: &mut EnvMut<'_>,
    t0: f64,
    m_prev: f64,
) -> Result<(), Overflow> {
    let delta = cfg.vehicles.open_spacing;
    let m_now = *s.mass_in;
    loop {
        let k = *s.av.arr_next;
        // Label k's count, k_j = base + j Delta (the lattice of `crate::vehicles`).
        let label = *s.av.arr_base + k as f64 * delta;
        if label > m_now {
            return Ok(());
        }
        *s.av.arr_next = k + 1;
        if !is_av(arr, *s.av.arr_seed, k) {
            continue;
        }
        // mass_in is linear in t within the step (the face flux is constant over it).
        let frac = if m_now > m_prev {
            ((label - m_prev) / (m_now - m_prev)).clamp(0.0, 1.0)
        } else {
            1.0
        };
        let entry = t0 + cfg.dt * frac;
        let arriving = s.av.len() - s.av.n_fixed();
        if arriving >= arr.max_avs {
            *s.av.overflow = entry;
            return Err(Overflow { time: entry });
        }
        let (x, ahead, ahead_y) = entry_cut(cfg, s, label);
        let speed = arr.speed.min(speed_downstream(cfg, s.rho, s.y, x)).max(0.0);
        let ok = s.av.insert_front(NewAv {
            y: x,
            speed,
            v: arr.speed,
            ahead,
            ahead_y,
            alpha: arr.alpha,
            entry,
        });
        if !ok {
            *s.av.overflow = entry;
            return Err(Overflow { time: entry });
        }
    }
}

/// Where label `label` is inside cell 0 (behind its first AV, if any), and the cut of the part
/// of the cell it splits: (x, mass ahead, y ahead) (module docs, "Entering").
fn entry_cut(cfg: &Config, s: &EnvMut<'_>, label: f64) -> (f64, f64, f64) {
    let dx = cfg.dx;
    let ys = s.av.ys();
    let aheads = s.av.aheads();
    let ahead_ys = s.av.ahead_ys();
    let arz = !s.y.is_empty();
    // Region B: [0, x_end), cell 0 minus the ahead parts of the AVs in cell 0 (slots 0..m,
    // the most upstream AVs, in road order).
    let in_cell0 = |y: f64| (0.0..cfg.length).contains(&y) && cell_of(cfg, y) == 0;
    let mut m_b = s.rho[0] * dx;
    let mut y_b = if arz { s.y[0] * dx } else { 0.0 };
    let mut m = 0;
    while m < ys.len() && in_cell0(ys[m]) {
        m_b -= aheads[m];
        y_b -= ahead_ys[m];
        m += 1;
    }
    let (x_end, x_max) = if m > 0 {
        (ys[0], ys[0])
    } else {
        // Inside cell 0: the largest position whose cell is 0.
        (dx, dx * (1.0 - 1e-12))
    };
    let m_b = m_b.max(0.0);
    // Uniform densities of region B: rho_B = m_B / x_end, y_B likewise.
    let (rho_b, yd_b) = if x_end > 0.0 && m_b > 0.0 {
        (m_b / x_end, y_b / x_end)
    } else {
        (0.0, 0.0)
    };
    // N(x) = mass_in - rho_B x = label  =>  x = (mass_in - label) / rho_B.
    let x = if rho_b > 0.0 {
        ((*s.mass_in - label) / rho_b).clamp(0.0, x_max)
    } else {
        0.0
    };
    let w = (x_end - x).max(0.0);
    (x, rho_b * w, if arz { yd_b * w } else { 0.0 })
}
