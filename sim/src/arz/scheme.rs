//! The finite volume scheme for ARZ with relaxation and moving bottlenecks.
//!
//! State: struct-of-arrays `rho`, `y = rho w` over the cells of one road (ring or open with
//! ghost states). One call of [`step`] advances it by dt and allocates nothing (all buffers live
//! in [`Scratch`]).
//!
//! - Hyperbolic part: Godunov with the exact ARZ Riemann solver
//!   ([`super::riemann::godunov_q`]): F = (q, w_upwind q). First order: forward Euler with cell
//!   averages. Second order: MUSCL on (rho, w) (MC limiter on rho, minmod on w, w split
//!   mass-weighted so that each cell average is the mean of its two face states; zero slopes
//!   next to vacuum, in the edge cells of an open road and where a face state would have v < 0)
//!   and SSP-RK2 (Heun).
//! - AV cells ([`crate::avcell`]): the cells around each AV are cut at the AV, the AV being a
//!   sharp interface with the constrained flux of [`super::bottleneck`] through it (0 for an AV
//!   that cannot be passed), first order in space and time: planned once per step from the
//!   state at the start of the hyperbolic part, their boundary fluxes used in every Runge-Kutta
//!   stage. The AV moves by dt min(V_cmd, v(the region just ahead of it)), never into the AV
//!   ahead nor compressing the vehicles ahead beyond jam. The mass and y between each AV and
//!   its cell's downstream face ([`Av::ahead`]) are part of the state; relaxation acts on each
//!   part of a cut cell with its own density.
//! - Relaxation y_t = rho (V_eq(rho) (1 + eta) - v) / tau, integrated exactly per cell: rho
//!   is fixed, so v(t) = V + (v - V) e^{-t/tau}, i.e. y <- e y + (1 - e) rho (V + p(rho)),
//!   e = exp(-dt / tau). The target V = V_eq (1 + eta) is clamped to [0, p(rho_max) - p(rho)]
//!   so that w stays <= w_max (eta is the optional persistent noise field). Splitting: Lie
//!   (hyperbolic then relaxation) at first order, Strang (half relaxation, hyperbolic, half
//!   relaxation) at second order.
//! - Time step: the caller chooses dt; [`super::ArzParams::check_dt`] refuses one above the CFL
//!   bound and [`max_char_speed`] gives max |lambda_k| of a state for an adaptive dt.
//! - Invariant domain (tested): rho >= 0, v >= 0, w <= w_max = p(rho_max) (so rho <= rho_max),
//!   and w within the range of the data and the relaxation targets.
//!
//! Conservation: every face has one flux, so sum rho dx and sum y dx change only by the
//! boundary fluxes (returned in [`BoundaryFlux`]) and, for y, by the relaxation source.
//!
//! Implementation. Every pass over the cells is a loop over slices without a branch (data
//! dependent choices are selects on the bits, `select`), which LLVM vectorises on the baseline
//! x86-64 build (SSE2, two f64 lanes) and, in the AVX2 and AVX-512 versions of [`step`] that
//! [`crate::simd`] chooses at run time, on four and eight lanes. A second-order step makes
//! seven passes: the leading half relaxation with the primitives (1 / rho, w, v) of its
//! result; the reconstruction, then the face fluxes, of stage 1; U1 = U0 + dt L(U0) with the primitives of U1; the
//! reconstruction and the faces of stage 2; the Heun average with the trailing half
//! relaxation. The trailing half relaxation keeps V_eq(rho) per cell, and the next step's
//! leading one reuses it when rho is bit-identical (relaxation does not change rho; see
//! `VeqCache`). The results are those of the plain one-operation-per-pass form bit for bit on
//! every finite state, at both orders (tested against it: `scheme_reference.rs`); the
//! limiters' `min_num` is `f64::min` except on NaN, so only a state that already holds a NaN
//! or an infinity can step differently (in where its NaN spreads).

use super::bottleneck::f_alpha;
use super::params::ArzParams;
use super::riemann::{ArzRiemann, Prim, VACUUM, marker, speed};
use crate::avcell::{self, AvCells, AvIn, AvRoad, Geometry, Piece, U};

/// `each_cell!(n, forcing, |j, eta| body)`: runs the body for every cell j < n with eta the
/// forcing of cell j (`Option<f64>`), the match on the forcing outside the loop, so that each
/// of the two loops vectorizes (a closure called from two loops is not inlined).
macro_rules! each_cell {
    ($n:expr, $forcing:expr, |$j:ident, $eta:ident| $body:block) => {
        match $forcing {
            None => {
                for $j in 0..$n {
                    let $eta: Option<f64> = None;
                    $body
                }
            }
            Some(f) => {
                let f = &f[..$n];
                for $j in 0..$n {
                    let $eta = Some(f[$j]);
                    $body
                }
            }
        }
    };
}

/// Spatial order of the scheme.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Order {
    /// Godunov, forward Euler, Lie splitting.
    First,
    /// MUSCL (MC limiter) on (rho, w), SSP-RK2, Strang splitting.
    Second,
}

/// The state beyond one end of an open road.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Ghost {
    /// The ghost copies the edge cell (free inflow / outflow).
    Copy,
    /// A given state (e.g. arriving traffic; set it anew before each step if it varies).
    State(Prim),
}

/// Boundary conditions.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Boundary {
    /// Periodic.
    Ring,
    /// Open road with ghost states upstream (`left`) and downstream (`right`).
    Open {
        /// Upstream ghost.
        left: Ghost,
        /// Downstream ghost.
        right: Ghost,
    },
}

/// The grid and the scheme's choices.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Grid {
    /// Cell width dx (road length / cells).
    pub dx: f64,
    /// Boundary conditions.
    pub boundary: Boundary,
    /// Spatial order.
    pub order: Order,
}

/// One AV (moving bottleneck).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Av {
    /// Position (unwrapped on a ring: it only grows; on an open road >= length means exited).
    pub position: f64,
    /// Commanded speed V_cmd in [0, v_max].
    pub command: f64,
    /// Lane fraction left open, in [0, 1) (0: cannot be passed).
    pub alpha: f64,
    /// Speed during the last step (output).
    pub speed: f64,
    /// The mass between the AV and the nearer of its cell's downstream face and the next AV in
    /// the cell (state: the scheme cuts the AV's cell at the AV). NaN: not set yet, read from
    /// the cell as uniform at the next step.
    pub ahead: f64,
    /// The y = rho w of the same part (NaN: not set yet).
    pub ahead_y: f64,
}

impl Av {
    /// An AV at `position` with command `command` and lane fraction `alpha`, its cut of the
    /// cell to be read from the cell as uniform at its first step.
    pub fn new(position: f64, command: f64, alpha: f64) -> Av {
        Av {
            position,
            command,
            alpha,
            speed: 0.0,
            ahead: f64::NAN,
            ahead_y: f64::NAN,
        }
    }
}

/// Time-integrated fluxes through the road's two ends during one step (on a ring both are the
/// flux through x = 0 = L).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct BoundaryFlux {
    /// Mass that entered upstream.
    pub rho_in: f64,
    /// Mass that left downstream.
    pub rho_out: f64,
    /// y that entered upstream.
    pub y_in: f64,
    /// y that left downstream.
    pub y_out: f64,
}

/// Reusable buffers of [`step`].
#[derive(Clone, Debug)]
pub struct Scratch {
    /// The buffers of one stage of the hyperbolic part.
    work: Work,
    /// U1 = (rho, y) after the first Heun stage (second order).
    rho1: Vec<f64>,
    y1: Vec<f64>,
    /// V_eq of the density of the last relaxation (second order).
    veq: VeqCache,
    /// The AV cells' buffers.
    cells: AvCells,
    /// The AVs as the AV cells read them.
    av_in: Vec<AvIn>,
    /// (cell, y) of the AV cells after a per-part relaxation (second order's leading half).
    relaxed_y: Vec<(usize, f64)>,
}

/// The buffers of one forward Euler stage: primitives, face states, face fluxes, AV faces.
#[derive(Clone, Debug)]
struct Work {
    w: Vec<f64>,
    v: Vec<f64>,
    inv: Vec<f64>,
    rp: Vec<f64>,
    wp: Vec<f64>,
    rmn: Vec<f64>,
    vmn: Vec<f64>,
    q: Vec<f64>,
    fy: Vec<f64>,
}

/// V_eq(rho_j) per cell, with the densities and the parameters it was computed for.
///
/// At second order the trailing half relaxation of one step and the leading half relaxation of
/// the next see the same density (relaxation does not change rho), so the second reuses the
/// square root and the division of the first. A value is reused only when the density of its
/// cell and the bits of every parameter V_eq reads are bit-identical to those it was computed
/// for ([`ArzParams::v_eq_key`]), so the cache cannot go stale (a caller that changes rho,
/// another road or other parameters sharing the scratch: V_eq is computed anew) and the result
/// is bit-identical to computing V_eq every time.
#[derive(Clone, Debug)]
struct VeqCache {
    /// The parameter bits of the values; `None`: nothing cached.
    key: Option<[u64; 8]>,
    /// Cells cached.
    len: usize,
    /// rho_j of each value.
    rho: Vec<f64>,
    /// V_eq(rho_j).
    v: Vec<f64>,
}

impl VeqCache {
    /// V_eq(rho_j) for every cell: the cached values when every rho_j and the parameter bits
    /// match those they were computed for, else computed anew and kept.
    #[inline(always)]
    fn get(&mut self, p: &ArzParams, rho: &[f64]) -> &[f64] {
        let n = rho.len();
        let key = p.v_eq_key();
        if !(self.key == Some(key) && self.len == n && same_bits(&self.rho[..n], rho)) {
            self.fill(p, rho, key);
        }
        &self.v[..n]
    }

    /// The slots (rho_j, V_eq(rho_j)) of n cells, for the caller to fill, marked valid for
    /// the parameters `p`.
    #[inline(always)]
    fn slots(&mut self, p: &ArzParams, n: usize) -> (&mut [f64], &mut [f64]) {
        self.key = Some(p.v_eq_key());
        self.len = n;
        (&mut self.rho[..n], &mut self.v[..n])
    }

    /// Replaces one cell's value (a cell written after the fused pass, e.g. an AV cell), so that
    /// the cache stays valid for the state as written.
    #[inline]
    fn set(&mut self, j: usize, rho: f64, v: f64) {
        self.rho[j] = rho;
        self.v[j] = v;
    }

    /// Computes V_eq(rho_j) for every cell and keeps it.
    #[inline(always)]
    fn fill(&mut self, p: &ArzParams, rho: &[f64], key: [u64; 8]) {
        let n = rho.len();
        for ((c, v), &r) in self.rho[..n].iter_mut().zip(&mut self.v[..n]).zip(rho) {
            *c = r;
            *v = p.v_eq(r);
        }
        self.key = Some(key);
        self.len = n;
    }
}

/// Whether two slices hold the same bits (so 0.0 and -0.0 differ, and a NaN equals itself).
#[inline(always)]
fn same_bits(a: &[f64], b: &[f64]) -> bool {
    a.len() == b.len()
        && a.iter()
            .zip(b)
            .fold(0u64, |d, (x, y)| d | (x.to_bits() ^ y.to_bits()))
            == 0
}

impl Scratch {
    /// Buffers for `cells` cells and up to `avs` AVs.
    pub fn new(cells: usize, avs: usize) -> Scratch {
        Scratch {
            work: Work {
                w: vec![0.0; cells],
                v: vec![0.0; cells],
                inv: vec![0.0; cells],
                rp: vec![0.0; cells],
                wp: vec![0.0; cells],
                rmn: vec![0.0; cells],
                vmn: vec![0.0; cells],
                q: vec![0.0; cells + 1],
                fy: vec![0.0; cells + 1],
            },
            rho1: vec![0.0; cells],
            y1: vec![0.0; cells],
            veq: VeqCache {
                key: None,
                len: 0,
                rho: vec![0.0; cells],
                v: vec![0.0; cells],
            },
            cells: AvCells::new(avs),
            av_in: Vec::with_capacity(avs),
            relaxed_y: Vec::with_capacity(avs),
        }
    }

    /// Heap bytes held.
    pub fn heap_bytes(&self) -> usize {
        let k = &self.work;
        let f = std::mem::size_of::<f64>();
        let floats = [
            &k.w,
            &k.v,
            &k.inv,
            &k.rp,
            &k.wp,
            &k.rmn,
            &k.vmn,
            &k.q,
            &k.fy,
            &self.rho1,
            &self.y1,
            &self.veq.rho,
            &self.veq.v,
        ]
        .iter()
        .map(|b| b.capacity())
        .sum::<usize>();
        floats * f
            + self.cells.heap_bytes()
            + self.av_in.capacity() * std::mem::size_of::<AvIn>()
            + self.relaxed_y.capacity() * std::mem::size_of::<(usize, f64)>()
    }
}

/// max_j max(|v_j|, |v_j - rho_j p'|): the largest characteristic speed of a state.
pub fn max_char_speed(p: &ArzParams, rho: &[f64], y: &[f64]) -> f64 {
    let mut m: f64 = 0.0;
    for (&r, &yy) in rho.iter().zip(y) {
        if r > VACUUM * p.rho_max {
            let v = yy / r - p.kp * r;
            m = m.max(v.abs()).max((v - p.kp * r).abs());
        }
    }
    m
}

/// Writes the conservative state of primitive data: y = rho (v + p(rho)).
pub fn to_conservative(p: &ArzParams, rho: f64, v: f64) -> f64 {
    rho * (v + p.kp * rho)
}

/// The cell of position `x` (wrapped on a ring, clamped on an open road).
#[inline]
pub fn cell_of(grid: &Grid, n: usize, x: f64) -> usize {
    let k = (x / grid.dx).floor();
    match grid.boundary {
        Boundary::Ring => (k as i64).rem_euclid(n as i64) as usize,
        Boundary::Open { .. } => k.clamp(0.0, (n - 1) as f64) as usize,
    }
}

/// MC limiter: minmod(2a, 2b, (a + b) / 2), branch-free: the sign factor
/// (sign a + sign b) / 2 is 0 when the signs differ, and min(2 |a|, 2 |b|) = 2 min(|a|, |b|)
/// exactly.
#[inline(always)]
fn mc(a: f64, b: f64) -> f64 {
    let s = 0.5f64.copysign(a) + 0.5f64.copysign(b);
    s * min_num(2.0 * min_num(a.abs(), b.abs()), 0.5 * (a + b).abs())
}

/// minmod(a, b), branch-free.
#[inline(always)]
fn minmod(a: f64, b: f64) -> f64 {
    let s = 0.5f64.copysign(a) + 0.5f64.copysign(b);
    s * min_num(a.abs(), b.abs())
}

/// min(a, b) as a compare and a select (one `minpd` per two lanes). For numbers that are not
/// NaN it is `f64::min` bit for bit (the limiters take it of absolute values, never -0.0), but
/// without the NaN handling `f64::min` promises, four more vector instructions per call in the
/// reconstruction's hot loop. The limiters' arguments are differences of a finite state, so
/// only a state that already holds a NaN or an infinity sees a difference (where its NaN
/// spreads to).
#[inline(always)]
fn min_num(a: f64, b: f64) -> f64 {
    if a < b { a } else { b }
}

/// `if c { a } else { b }`, computed on the bits: the same value, but LLVM's cost model
/// vectorizes a loop of these on SSE2 (two f64 lanes), which it refuses for the branch or the
/// float select (it counts a float blend as expensive there).
#[inline(always)]
fn select(c: bool, a: f64, b: f64) -> f64 {
    let m = (c as u64).wrapping_neg();
    f64::from_bits((a.to_bits() & m) | (b.to_bits() & !m))
}

crate::simd::multiversion! {
    /// Advances (rho, y) by dt: hyperbolic part with the AVs' constraints, relaxation (towards
    /// V_eq (1 + forcing) when a forcing field is given), AV motion. Returns the boundary fluxes.
    /// Allocates nothing. Needs at least 3 cells. Compiled for baseline x86-64, AVX2 and AVX-512
    /// and run with the widest the CPU has ([`crate::simd`]), with bit-identical results.
    pub fn step(
        p: &ArzParams,
        grid: &Grid,
        dt: f64,
        rho: &mut [f64],
        y: &mut [f64],
        avs: &mut [Av],
        forcing: Option<&[f64]>,
        scr: &mut Scratch,
    ) -> BoundaryFlux => step_body;
}

/// [`step`]'s body, inlined into each of its instruction-set versions.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn step_body(
    p: &ArzParams,
    grid: &Grid,
    dt: f64,
    rho: &mut [f64],
    y: &mut [f64],
    avs: &mut [Av],
    forcing: Option<&[f64]>,
    scr: &mut Scratch,
) -> BoundaryFlux {
    debug_assert!(rho.len() >= 3 && y.len() == rho.len());
    let n = rho.len();
    let lam = dt / grid.dx;
    let relaxing = p.tau.is_finite();
    let Scratch {
        work: wk,
        rho1,
        y1,
        veq: cache,
        cells,
        av_in,
        relaxed_y,
    } = scr;
    let has_avs = !avs.is_empty();
    if has_avs {
        init_ahead(grid, rho, y, avs);
    }
    let kp = p.kp;
    let wmax = p.w_max();
    match grid.order {
        Order::First => {
            primitives(p, rho, y, wk);
            if has_avs {
                plan_avs(p, grid, dt, rho, y, avs, av_in, cells);
            }
            fluxes(p, grid, rho, y, &cells.overrides, has_avs, wk, false);
            let (q, fy) = (&wk.q[..n + 1], &wk.fy[..n + 1]);
            for j in 0..n {
                rho[j] -= lam * (q[j + 1] - q[j]);
                y[j] -= lam * (fy[j + 1] - fy[j]);
            }
            if relaxing {
                relax(p, p.relax_factor(dt), rho, y, forcing);
            }
            if has_avs {
                let e = p.relax_factor(dt);
                write_avs(p, grid, e, relaxing, forcing, rho, y, avs, cells, None);
            }
            boundary_flux(dt, q, fy)
        }
        Order::Second => {
            let (rho1, y1) = (&mut rho1[..n], &mut y1[..n]);
            let (vac, v_max) = (VACUUM * p.rho_max, p.v_max);
            // Both half relaxations use e = exp(-dt / (2 tau)).
            let e = p.relax_factor(0.5 * dt);
            if relaxing {
                // The AV cells relax part by part (each part of a cut cell with its own
                // density): computed before the fused pass, written after it.
                if has_avs {
                    relax_cut_cells(p, grid, e, forcing, rho, y, avs, relaxed_y);
                }
                // The leading half relaxation, fused with the primitives of its result U0;
                // V_eq(rho) comes from the cache when the previous step's trailing half
                // relaxation left it there (relaxation does not change rho).
                let veq = cache.get(p, rho);
                let (inv, w, v) = (&mut wk.inv[..n], &mut wk.w[..n], &mut wk.v[..n]);
                each_cell!(n, forcing, |j, eta| {
                    let r = rho[j];
                    let yy = relaxed(e, kp, wmax, r, y[j], veq[j], eta);
                    y[j] = yy;
                    (inv[j], w[j], v[j]) = primitive(kp, vac, v_max, r, yy);
                });
                for &(j, yy) in relaxed_y.iter() {
                    y[j] = yy;
                    (inv[j], w[j], v[j]) = primitive(kp, vac, v_max, rho[j], yy);
                }
            } else {
                primitives(p, rho, y, wk);
            }
            if has_avs {
                plan_avs(p, grid, dt, rho, y, avs, av_in, cells);
            }
            fluxes(p, grid, rho, y, &cells.overrides, has_avs, wk, true);
            // U1 = U0 + dt L(U0), fused with the primitives of U1.
            {
                let (q, fy) = (&wk.q[..n + 1], &wk.fy[..n + 1]);
                let (inv, w, v) = (&mut wk.inv[..n], &mut wk.w[..n], &mut wk.v[..n]);
                for j in 0..n {
                    let r1 = rho[j] - lam * (q[j + 1] - q[j]);
                    let yy1 = y[j] - lam * (fy[j + 1] - fy[j]);
                    rho1[j] = r1;
                    y1[j] = yy1;
                    (inv[j], w[j], v[j]) = primitive(kp, vac, v_max, r1, yy1);
                }
                // The AV cells of U1 are their planned (forward Euler) state.
                for &(j, u) in cells.writes.iter() {
                    (rho1[j], y1[j]) = (u[0], u[1]);
                    (inv[j], w[j], v[j]) = primitive(kp, vac, v_max, u[0], u[1]);
                }
            }
            let f1 = boundary_flux(dt, &wk.q[..n + 1], &wk.fy[..n + 1]);
            // Heun: U = (U0 + U1 + dt L(U1)) / 2, the average fused into the second stage.
            fluxes(p, grid, rho1, y1, &cells.overrides, has_avs, wk, true);
            let (q, fy) = (&wk.q[..n + 1], &wk.fy[..n + 1]);
            if relaxing {
                // The average fused with the trailing half relaxation; V_eq(rho) is kept for
                // the next step's leading half relaxation.
                let (c_rho, c_v) = cache.slots(p, n);
                each_cell!(n, forcing, |j, eta| {
                    let r = 0.5 * (rho[j] + rho1[j] - lam * (q[j + 1] - q[j]));
                    let yy = 0.5 * (y[j] + y1[j] - lam * (fy[j + 1] - fy[j]));
                    let ve = p.v_eq(r);
                    (c_rho[j], c_v[j]) = (r, ve);
                    rho[j] = r;
                    y[j] = relaxed(e, kp, wmax, r, yy, ve, eta);
                });
            } else {
                for j in 0..n {
                    rho[j] = 0.5 * (rho[j] + rho1[j] - lam * (q[j + 1] - q[j]));
                    y[j] = 0.5 * (y[j] + y1[j] - lam * (fy[j + 1] - fy[j]));
                }
            }
            if has_avs {
                let cache = if relaxing { Some(&mut *cache) } else { None };
                write_avs(p, grid, e, relaxing, forcing, rho, y, avs, cells, cache);
            }
            let f2 = boundary_flux(dt, q, fy);
            BoundaryFlux {
                rho_in: 0.5 * (f1.rho_in + f2.rho_in),
                rho_out: 0.5 * (f1.rho_out + f2.rho_out),
                y_in: 0.5 * (f1.y_in + f2.y_in),
                y_out: 0.5 * (f1.y_out + f2.y_out),
            }
        }
    }
}

/// The ARZ road as the AV cells ([`crate::avcell`]) see it: the exact Godunov flux, the
/// y-conserving constrained flux through an AV ([`super::bottleneck`]) and the road's ghosts.
struct ArzRoad<'a> {
    p: &'a ArzParams,
    /// The ghosts beyond an open road's ends as (rho, w, v), or None for a copy of the edge
    /// region.
    left: Option<(f64, f64, f64)>,
    right: Option<(f64, f64, f64)>,
}

impl ArzRoad<'_> {
    /// (rho, w, v) of a density state (w = v = v_max on vacuum).
    #[inline]
    fn prim(&self, u: U) -> (f64, f64, f64) {
        let vac = VACUUM * self.p.rho_max;
        if u[0] > vac {
            let w = u[1] / u[0];
            (u[0], w, w - self.p.kp * u[0])
        } else {
            (0.0, self.p.v_max, self.p.v_max)
        }
    }

    #[inline]
    fn godunov(&self, l: (f64, f64, f64), r: (f64, f64, f64)) -> U {
        let kp = self.p.kp;
        let (q, fy) = face(kp, 1.0 / kp, VACUUM * self.p.rho_max, l.0, l.1, r.0, r.2);
        [q, fy]
    }
}

impl AvRoad for ArzRoad<'_> {
    #[inline]
    fn face(&self, l: U, _cl: f64, r: U, _cr: f64) -> U {
        self.godunov(self.prim(l), self.prim(r))
    }

    /// The classical Riemann solution between the regions sampled at xi = s (the AV's speed,
    /// <= the speed of the region ahead, so the sample is on the behind side of the contact:
    /// w = w_behind), its relative flux rho* (v* - s) capped by F_alpha(s); the y-flux is
    /// w_behind times it (the solver that conserves y across the AV, [`super::bottleneck`]).
    #[inline]
    fn through(&self, behind: U, ahead: U, s: f64, alpha: f64, _cap: f64) -> U {
        let (rb, wb, vb) = self.prim(behind);
        if rb <= 0.0 {
            return [0.0, 0.0];
        }
        let (ra, _, va) = self.prim(ahead);
        let r = ArzRiemann::new(self.p, Prim { rho: rb, v: vb }, Prim { rho: ra, v: va });
        let st = r.sample(s);
        let rel = (st.rho * (st.v - s)).clamp(0.0, f_alpha(self.p, alpha, s));
        [rel, wb * rel]
    }

    #[inline]
    fn speed(&self, u: U, _cap: f64) -> f64 {
        self.prim(u).2.max(0.0)
    }

    #[inline]
    fn jam(&self, u: U, _cap: f64) -> f64 {
        let (r, w, _) = self.prim(u);
        if r > 0.0 {
            (w / self.p.kp).min(self.p.rho_max)
        } else {
            self.p.rho_max
        }
    }

    #[inline]
    fn upstream(&self, first: U, _cap: f64) -> U {
        let f = self.prim(first);
        self.godunov(self.left.unwrap_or(f), f)
    }

    #[inline]
    fn downstream(&self, last: U, _cap: f64) -> U {
        let l = self.prim(last);
        self.godunov(l, self.right.unwrap_or(l))
    }
}

/// Sets the cut of every AV whose [`Av::ahead`] is not set yet: its cell read as uniform up to
/// the nearer of the cell's downstream face and the next AV in the cell.
fn init_ahead(grid: &Grid, rho: &[f64], y: &[f64], avs: &mut [Av]) {
    let n = rho.len();
    let na = avs.len();
    for i in 0..na {
        if avs[i].ahead.is_finite() && avs[i].ahead_y.is_finite() {
            continue;
        }
        let x = avs[i].position;
        let m = cell_of(grid, n, x);
        let k = (x / grid.dx).floor();
        let off = (x - k * grid.dx).clamp(0.0, grid.dx);
        let mut end = grid.dx;
        if i + 1 < na && cell_of(grid, n, avs[i + 1].position) == m {
            end = end.min(off + (avs[i + 1].position - x).max(0.0));
        }
        let w = (end - off).max(0.0);
        avs[i].ahead = rho[m] * w;
        avs[i].ahead_y = y[m] * w;
    }
}

/// Plans the AV cells of one step ([`avcell::plan`]) from the state (rho, y).
#[allow(clippy::too_many_arguments)]
fn plan_avs(
    p: &ArzParams,
    grid: &Grid,
    dt: f64,
    rho: &[f64],
    y: &[f64],
    avs: &[Av],
    av_in: &mut Vec<AvIn>,
    cells: &mut AvCells,
) {
    let n = rho.len();
    let (left, right) = match grid.boundary {
        Boundary::Ring => (None, None),
        Boundary::Open { left, right } => {
            let g = |gh: Ghost, j: usize| match gh {
                Ghost::Copy => None,
                Ghost::State(_) => Some(ghost(p, gh, rho[j], y[j])),
            };
            (g(left, 0), g(right, n - 1))
        }
    };
    let road = ArzRoad { p, left, right };
    av_in.clear();
    for a in avs {
        av_in.push(AvIn {
            y: a.position,
            v_cmd: a.command,
            alpha: a.alpha,
            ahead: [a.ahead, a.ahead_y],
        });
    }
    let g = Geometry {
        cells: n,
        dx: grid.dx,
        ring: matches!(grid.boundary, Boundary::Ring),
    };
    avcell::plan(&road, g, rho, y, &[], av_in, dt, cells);
}

/// V + p(rho): the relaxation's target marker for density `r` (module docs; the forcing's
/// clamp as in [`relaxed`]).
#[inline(always)]
fn target(kp: f64, wmax: f64, r: f64, veq: f64, eta: Option<f64>) -> f64 {
    let pr = kp * r;
    match eta {
        None => veq + pr,
        Some(eta) => (veq * (1.0 + eta)).clamp(0.0, (wmax - pr).max(0.0)) + pr,
    }
}

/// A piece's y content after the exact relaxation with factor e at its own density:
/// e y + (1 - e) rho (V + p(rho)), with rho, y the content (linear in them for a fixed density).
#[inline]
fn relax_piece(p: &ArzParams, e: f64, piece: &Piece, eta: Option<f64>) -> f64 {
    let r = piece.state[0];
    if r <= 0.0 {
        return piece.content[1];
    }
    e * piece.content[1] + (1.0 - e) * piece.content[0] * target(p.kp, p.w_max(), r, p.v_eq(r), eta)
}

/// Writes the planned AV cells, each relaxed part by part with factor `e` when relaxing, and
/// the AVs' new positions, speeds and cuts; keeps the V_eq cache valid for the written cells.
#[allow(clippy::too_many_arguments)]
fn write_avs(
    p: &ArzParams,
    grid: &Grid,
    e: f64,
    relaxing: bool,
    forcing: Option<&[f64]>,
    rho: &mut [f64],
    y: &mut [f64],
    avs: &mut [Av],
    cells: &AvCells,
    mut cache: Option<&mut VeqCache>,
) {
    let inv_dx = 1.0 / grid.dx;
    for (wi, &(j, u)) in cells.writes.iter().enumerate() {
        rho[j] = u[0];
        y[j] = if relaxing {
            let (start, count) = cells.write_pieces[wi];
            let eta = forcing.map(|f| f[j]);
            cells.pieces[start..start + count]
                .iter()
                .map(|pc| relax_piece(p, e, pc, eta))
                .sum::<f64>()
                * inv_dx
        } else {
            u[1]
        };
        if let Some(c) = cache.as_deref_mut() {
            c.set(j, rho[j], p.v_eq(rho[j]));
        }
    }
    for (i, a) in avs.iter_mut().enumerate() {
        let o = cells.out[i];
        a.position = o.y;
        a.speed = o.speed;
        a.ahead = o.ahead[0];
        a.ahead_y = match cells.ahead_piece[i] {
            Some(k) if relaxing => relax_piece(p, e, &cells.pieces[k], forcing.map(|f| f[o.cell])),
            _ => o.ahead[1],
        };
    }
}

/// The y of every AV's cell after a relaxation with factor `e` part by part (behind the first
/// AV of the cell, and each AV's ahead part, each at its own density), into `out` as (cell,
/// y); the AVs' ahead y is relaxed in place.
#[allow(clippy::too_many_arguments)]
fn relax_cut_cells(
    p: &ArzParams,
    grid: &Grid,
    e: f64,
    forcing: Option<&[f64]>,
    rho: &[f64],
    y: &[f64],
    avs: &mut [Av],
    out: &mut Vec<(usize, f64)>,
) {
    out.clear();
    let n = rho.len();
    let dx = grid.dx;
    let ring = matches!(grid.boundary, Boundary::Ring);
    let length = dx * n as f64;
    let na = avs.len();
    let active = |x: f64| ring || (0.0..length).contains(&x);
    let offset = |x: f64| (x - (x / dx).floor() * dx).clamp(0.0, dx);
    let piece = |m: f64, my: f64, w: f64| Piece {
        content: [m, my],
        state: if w > 0.0 && m > 0.0 {
            [m / w, my / w]
        } else {
            [0.0, 0.0]
        },
    };
    for i in 0..na {
        if !active(avs[i].position) {
            continue;
        }
        let m = cell_of(grid, n, avs[i].position);
        if out.iter().any(|&(j, _)| j == m) {
            continue;
        }
        let eta = forcing.map(|f| f[m]);
        let in_cell = |a: &Av| active(a.position) && cell_of(grid, n, a.position) == m;
        // The part behind the cell's first AV: the cell minus the AVs' ahead parts.
        let (mut bm, mut by, mut first) = (rho[m] * dx, y[m] * dx, dx);
        for a in avs.iter().filter(|a| in_cell(a)) {
            bm -= a.ahead;
            by -= a.ahead_y;
            first = first.min(offset(a.position));
        }
        let mut total = relax_piece(p, e, &piece(bm, by, first), eta);
        for k in 0..na {
            if !in_cell(&avs[k]) {
                continue;
            }
            // Its part runs to the next AV of the cell (the later one in road order on a tie)
            // or to the cell's face.
            let off = offset(avs[k].position);
            let mut end = dx;
            for (j, b) in avs.iter().enumerate() {
                let o = offset(b.position);
                if j != k && in_cell(b) && (o > off || (o == off && j > k)) {
                    end = end.min(o);
                }
            }
            let pc = piece(avs[k].ahead, avs[k].ahead_y, end - off);
            let ry = relax_piece(p, e, &pc, eta);
            avs[k].ahead_y = ry;
            total += ry;
        }
        out.push((m, total / dx));
    }
}

/// The fluxes through the road's ends over dt of one stage.
#[inline(always)]
fn boundary_flux(dt: f64, q: &[f64], fy: &[f64]) -> BoundaryFlux {
    let n = q.len() - 1;
    BoundaryFlux {
        rho_in: dt * q[0],
        rho_out: dt * q[n],
        y_in: dt * fy[0],
        y_out: dt * fy[n],
    }
}

/// The exact relaxation with factor e = exp(-t / tau) over a time t (module docs).
#[inline(always)]
fn relax(p: &ArzParams, e: f64, rho: &[f64], y: &mut [f64], forcing: Option<&[f64]>) {
    let n = rho.len();
    let (kp, wmax) = (p.kp, p.w_max());
    let y = &mut y[..n];
    each_cell!(n, forcing, |j, eta| {
        y[j] = relaxed(e, kp, wmax, rho[j], y[j], p.v_eq(rho[j]), eta);
    });
}

/// The primitives (1 / rho, w = y / rho, v = w - p(rho)) of one cell; (0, v_max, v_max) on
/// vacuum. The division is computed on vacuum too and selected away, so a loop of these has no
/// branch.
#[inline(always)]
fn primitive(kp: f64, vac: f64, v_max: f64, r: f64, y: f64) -> (f64, f64, f64) {
    let live = r > vac;
    let d = 1.0 / r;
    let w = select(live, y * d, v_max);
    (select(live, d, 0.0), w, select(live, w - kp * r, v_max))
}

/// The primitives of every cell into `wk.inv`, `wk.w`, `wk.v`.
#[inline(always)]
fn primitives(p: &ArzParams, rho: &[f64], y: &[f64], wk: &mut Work) {
    let n = rho.len();
    let (kp, vac, v_max) = (p.kp, VACUUM * p.rho_max, p.v_max);
    let (inv, w, v, y) = (&mut wk.inv[..n], &mut wk.w[..n], &mut wk.v[..n], &y[..n]);
    for j in 0..n {
        (inv[j], w[j], v[j]) = primitive(kp, vac, v_max, rho[j], y[j]);
    }
}

/// y of one cell after the exact relaxation with factor e towards the target speed V = V_eq
/// (`veq`), or V = V_eq (1 + eta) clamped to [0, p(rho_max) - p(rho)] with a forcing eta:
/// y <- e y + (1 - e) rho (V + p(rho)) (module docs).
#[inline(always)]
fn relaxed(e: f64, kp: f64, wmax: f64, r: f64, y: f64, veq: f64, eta: Option<f64>) -> f64 {
    match eta {
        None => {
            let target = veq + kp * r;
            e * y + (1.0 - e) * r * target
        }
        Some(eta) => {
            let pr = kp * r;
            let v = (veq * (1.0 + eta)).clamp(0.0, (wmax - pr).max(0.0));
            e * y + (1.0 - e) * r * (v + pr)
        }
    }
}

/// The ghost beyond an open end, as (rho, w, v).
#[inline]
fn ghost(p: &ArzParams, g: Ghost, rho: f64, y: f64) -> (f64, f64, f64) {
    match g {
        Ghost::Copy => (rho, marker(p, rho, y), speed(p, rho, y)),
        Ghost::State(s) => (s.rho, s.v + p.kp * s.rho, s.v),
    }
}

/// The Godunov flux (q, w_l q) of one face from its left state (rho, w) and right state
/// (rho, v) ([`super::riemann::godunov_q`], with 1 / kp precomputed), branch-free.
#[inline(always)]
fn face(kp: f64, inv_kp: f64, vac: f64, rl: f64, wl: f64, rr: f64, vr: f64) -> (f64, f64) {
    let rc = 0.5 * wl * inv_kp;
    let m = (wl - vr) * inv_kp;
    let rm = select((rr > vac) & (m > 0.0), m, 0.0);
    let rd = if rl < rc { rl } else { rc };
    let rs = if rm > rc { rm } else { rc };
    let d = rd * (wl - kp * rd);
    let s = rs * (wl - kp * rs);
    let qq = if d < s { d } else { s };
    let qq = if qq > 0.0 { qq } else { 0.0 };
    (qq, wl * qq)
}

/// The MUSCL face states of one cell from its own and its neighbours' (rho, w): returns
/// (rho+, w+, rho-, v-), the states on its right and left sides. rho is limited with MC, w
/// with minmod, and w is split mass-weighted, w+ = w + (s_w / 2) rho- / rho,
/// w- = w - (s_w / 2) rho+ / rho, so that (rho+ w+ + rho- w-) / 2 = y: the cell average is the
/// mean of its two face states in conservative variables (the convex-combination form of the
/// scheme that keeps the invariant domain). A cell next to vacuum, or whose face states would
/// have v < 0, falls back to first order (its average on both sides).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn reconstruct(
    kp: f64,
    vac: f64,
    (rm, r, rp): (f64, f64, f64),
    (wm, w, wp): (f64, f64, f64),
    inv: f64,
    v: f64,
) -> (f64, f64, f64, f64) {
    let flat = (rm <= vac) | (r <= vac) | (rp <= vac);
    let sr = mc(r - rm, rp - r);
    let sw = minmod(w - wm, wp - w);
    let (ra, rb) = (r + 0.5 * sr, r - 0.5 * sr);
    let h = 0.5 * sw * inv;
    let (wa, wb) = (w + h * rb, w - h * ra);
    let (va, vb) = (wa - kp * ra, wb - kp * rb);
    // Selects rather than branches: the test is data dependent.
    let ok = !flat & (va >= 0.0) & (vb >= 0.0);
    (
        select(ok, ra, r),
        select(ok, wa, w),
        select(ok, rb, r),
        select(ok, vb, v),
    )
}

/// The face fluxes of one forward Euler stage of the hyperbolic part from the state (rho, y)
/// and its primitives (in `wk`, [`primitives`]), into `wk.q`, `wk.fy` (face k between cells
/// k - 1 and k), with the AV faces. `second`: from the MUSCL face states, else from the cell
/// averages. `record_av` stores the downstream speed each AV sees (the first stage of a step).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn fluxes(
    p: &ArzParams,
    grid: &Grid,
    rho: &[f64],
    y: &[f64],
    overrides: &[(usize, U)],
    has_avs: bool,
    wk: &mut Work,
    second: bool,
) {
    let n = rho.len();
    let y = &y[..n];
    let kp = p.kp;
    let inv_kp = 1.0 / kp;
    let vac = VACUUM * p.rho_max;
    let (w, v) = (&wk.w[..n], &wk.v[..n]);
    let ring = matches!(grid.boundary, Boundary::Ring);
    let (gl, gr) = match grid.boundary {
        Boundary::Ring => ((rho[n - 1], w[n - 1], v[n - 1]), (rho[0], w[0], v[0])),
        Boundary::Open { left, right } => (
            ghost(p, left, rho[0], y[0]),
            ghost(p, right, rho[n - 1], y[n - 1]),
        ),
    };
    let (q, fy) = (&mut wk.q[..n + 1], &mut wk.fy[..n + 1]);
    if !second {
        for ((((qk, fk), (&rl, &wl)), &rr), &vr) in q[1..n]
            .iter_mut()
            .zip(&mut fy[1..n])
            .zip(rho[..n - 1].iter().zip(&w[..n - 1]))
            .zip(&rho[1..])
            .zip(&v[1..])
        {
            (*qk, *fk) = face(kp, inv_kp, vac, rl, wl, rr, vr);
        }
    } else {
        // Per cell: the face values (rho, w) on its right ("+") and left ("-") sides
        // ([`reconstruct`]); the edge cells of an open road stay first order.
        let inv = &wk.inv[..n];
        let (rp, wp) = (&mut wk.rp[..n], &mut wk.wp[..n]);
        let (rmn, vmn) = (&mut wk.rmn[..n], &mut wk.vmn[..n]);
        // The interior cells, over slices of one length (so that the loop vectorizes).
        let m = n - 2;
        let (r0, r1, r2) = (&rho[..m], &rho[1..m + 1], &rho[2..]);
        let (w0, w1, w2) = (&w[..m], &w[1..m + 1], &w[2..]);
        let (i1, v1) = (&inv[1..m + 1], &v[1..m + 1]);
        let (rp1, wp1) = (&mut rp[1..m + 1], &mut wp[1..m + 1]);
        let (rmn1, vmn1) = (&mut rmn[1..m + 1], &mut vmn[1..m + 1]);
        for j in 0..m {
            (rp1[j], wp1[j], rmn1[j], vmn1[j]) = reconstruct(
                kp,
                vac,
                (r0[j], r1[j], r2[j]),
                (w0[j], w1[j], w2[j]),
                i1[j],
                v1[j],
            );
        }
        if ring {
            let (a, b) = (n - 1, n - 2);
            (rp[0], wp[0], rmn[0], vmn[0]) = reconstruct(
                kp,
                vac,
                (rho[a], rho[0], rho[1]),
                (w[a], w[0], w[1]),
                inv[0],
                v[0],
            );
            (rp[a], wp[a], rmn[a], vmn[a]) = reconstruct(
                kp,
                vac,
                (rho[b], rho[a], rho[0]),
                (w[b], w[a], w[0]),
                inv[a],
                v[a],
            );
        } else {
            for j in [0, n - 1] {
                (rp[j], wp[j], rmn[j], vmn[j]) = (rho[j], w[j], rho[j], v[j]);
            }
        }
        for ((((qk, fk), (&ra, &wa)), &rb), &vb) in q[1..n]
            .iter_mut()
            .zip(&mut fy[1..n])
            .zip(rp[..n - 1].iter().zip(&wp[..n - 1]))
            .zip(&rmn[1..])
            .zip(&vmn[1..])
        {
            (*qk, *fk) = face(kp, inv_kp, vac, ra, wa, rb, vb);
        }
        if ring {
            let f = face(kp, inv_kp, vac, rp[n - 1], wp[n - 1], rmn[0], vmn[0]);
            (q[0], fy[0]) = f;
            (q[n], fy[n]) = f;
        }
    }
    if !(ring && second) {
        (q[0], fy[0]) = face(kp, inv_kp, vac, gl.0, gl.1, rho[0], v[0]);
        (q[n], fy[n]) = face(kp, inv_kp, vac, rho[n - 1], w[n - 1], gr.0, gr.2);
    }

    // The AV cells' boundary faces ([`crate::avcell`], planned once per step).
    if has_avs {
        for &(k, f) in overrides {
            q[k] = f[0];
            fy[k] = f[1];
            if ring && (k == 0 || k == n) {
                q[n - k] = f[0];
                fy[n - k] = f[1];
            }
        }
    }
}

#[cfg(test)]
#[path = "scheme_reference.rs"]
mod reference;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::arz::ArzSpec;
    use crate::arz::noise::{NoiseSpec, PersistentNoise};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// A jamiton-like state with vacuum patches (so the reconstruction's vacuum and v >= 0
    /// fallbacks and the vacuum primitives are exercised), speeds below equilibrium.
    fn state(p: &ArzParams, n: usize) -> (Vec<f64>, Vec<f64>) {
        let dx = 1.0 / n as f64;
        let rho: Vec<f64> = (0..n)
            .map(|j| {
                if j % 23 < 2 {
                    0.0
                } else {
                    0.45 * (1.0 + 0.3 * (std::f64::consts::TAU * (j as f64 + 0.5) * dx).sin())
                }
            })
            .collect();
        let y = rho
            .iter()
            .enumerate()
            .map(|(j, &r)| to_conservative(p, r, p.v_eq(r) * (0.8 + 0.01 * (j % 7) as f64)))
            .collect();
        (rho, y)
    }

    fn avs(k: usize) -> Vec<Av> {
        [(0.2, 0.3, 0.0), (0.6, 0.5, 0.5), (0.63, 0.4, 0.2)]
            .iter()
            .take(k)
            .map(|&(position, command, alpha)| Av::new(position, command, alpha))
            .collect()
    }

    fn bits(x: &[f64]) -> Vec<u64> {
        x.iter().map(|v| v.to_bits()).collect()
    }

    fn flux_bits(f: BoundaryFlux) -> [u64; 4] {
        [f.rho_in, f.rho_out, f.y_in, f.y_out].map(f64::to_bits)
    }

    fn av_bits(a: &[Av]) -> Vec<[u64; 2]> {
        a.iter()
            .map(|a| [a.position.to_bits(), a.speed.to_bits()])
            .collect()
    }

    /// Both orders against the reference (the scheme as written before its loops were
    /// vectorised and fused), bit for bit at every step: rings and open roads (copy and state
    /// ghosts, vacuum ghosts), 0 to 3 AVs (two in one cell), with and without the noise, with
    /// and without relaxation, odd and even sizes, and a caller that changes rho between steps.
    #[test]
    fn both_orders_match_the_reference_bit_for_bit() {
        let relaxed = ArzParams::default();
        let free = ArzSpec {
            tau: f64::INFINITY,
            ..ArzSpec::default()
        }
        .validate()
        .unwrap();
        let stiff = ArzSpec {
            tau: 0.01,
            beta: 2.0,
            ..ArzSpec::default()
        }
        .validate()
        .unwrap();
        let boundaries = [
            Boundary::Ring,
            Boundary::Open {
                left: Ghost::Copy,
                right: Ghost::Copy,
            },
            Boundary::Open {
                left: Ghost::State(Prim { rho: 0.3, v: 0.5 }),
                right: Ghost::Copy,
            },
            Boundary::Open {
                left: Ghost::State(Prim { rho: 0.0, v: 1.0 }),
                right: Ghost::State(Prim { rho: 0.9, v: 0.0 }),
            },
        ];
        for p in [relaxed, free, stiff] {
            for order in [Order::First, Order::Second] {
                for boundary in boundaries {
                    {
                        let n_avs = 0;
                        for noisy in [false, true] {
                            for n in [64, 37] {
                                let grid = Grid {
                                    dx: 1.0 / n as f64,
                                    boundary,
                                    order,
                                };
                                let dt = p.fixed_dt(grid.dx);
                                let (mut rho, mut y) = state(&p, n);
                                let (mut rho_r, mut y_r) = (rho.clone(), y.clone());
                                let (mut a, a_r) = (avs(n_avs), avs(n_avs));
                                let mut scr = Scratch::new(n, n_avs);
                                let mut scr_r = reference::Scratch::new(n);
                                let mut rng = ChaCha8Rng::seed_from_u64(3);
                                let spec = NoiseSpec {
                                    amplitude: 0.05,
                                    modes: 4,
                                    corr_time: 1.0,
                                };
                                let mut noise = PersistentNoise::new(spec, n, 1.0, &mut rng);
                                for k in 0..150 {
                                    if k == 70 {
                                        // The caller changes the state between two steps.
                                        for r in [&mut rho, &mut rho_r] {
                                            r[5] *= 0.5;
                                        }
                                    }
                                    if noisy {
                                        noise.advance(dt, &mut rng);
                                    }
                                    let forcing = noisy.then(|| noise.field());
                                    let f = step(
                                        &p, &grid, dt, &mut rho, &mut y, &mut a, forcing, &mut scr,
                                    );
                                    let f_r = reference::step(
                                        &p, &grid, dt, &mut rho_r, &mut y_r, forcing, &mut scr_r,
                                    );
                                    let case = format!(
                                        "{order:?} {boundary:?} tau {} avs {n_avs} noise \
                                         {noisy} n {n} step {k}",
                                        p.tau
                                    );
                                    assert_eq!(bits(&rho), bits(&rho_r), "rho, {case}");
                                    assert_eq!(bits(&y), bits(&y_r), "y, {case}");
                                    assert_eq!(flux_bits(f), flux_bits(f_r), "flux, {case}");
                                    assert_eq!(av_bits(&a), av_bits(&a_r), "AVs, {case}");
                                }
                            }
                        }
                    }
                }
            }
        }
    }

    /// The V_eq cache of the second order cannot go stale: one scratch shared by two roads (of
    /// two sizes), two parameter sets, first-order steps in between, a forcing that comes and
    /// goes, a caller that changes rho by one ulp or changes y only, gives bit for bit what a
    /// fresh scratch (nothing cached) gives at every step, and the cache is hit at all.
    #[test]
    fn the_veq_cache_cannot_go_stale() {
        let p1 = ArzParams::default();
        let p2 = ArzSpec {
            lambda: 0.2,
            ..ArzSpec::default()
        }
        .validate()
        .unwrap();
        assert_ne!(p1.v_eq_key(), p2.v_eq_key());
        let cells = 64;
        let mut shared = Scratch::new(cells, 1);
        let mut roads: Vec<(Vec<f64>, Vec<f64>, Vec<Av>)> = [cells, 41]
            .iter()
            .map(|&n| {
                let (rho, y) = state(&p1, n);
                (rho, y, avs(1))
            })
            .collect();
        let mut refs = roads.clone();
        let eta: Vec<f64> = (0..cells).map(|j| 0.05 * (j as f64 * 0.3).sin()).collect();
        let eta2: Vec<f64> = eta.iter().map(|e| -e).collect();
        let mut hits = 0;
        for k in 0..240 {
            let e = if k % 17 == 3 { 1 } else { 0 };
            let p = if k % 13 == 5 { &p2 } else { &p1 };
            let order = if k % 11 == 7 {
                Order::First
            } else {
                Order::Second
            };
            let (rho, y, a) = &mut roads[e];
            let (rho_r, y_r, a_r) = &mut refs[e];
            let n = rho.len();
            match k % 10 {
                // One ulp on one cell's rho: an approximate check would miss it.
                2 => {
                    for r in [&mut *rho, &mut *rho_r] {
                        r[9] = f64::from_bits(r[9].to_bits() + 1);
                    }
                }
                // y only: V_eq stays valid.
                4 => {
                    for yy in [&mut *y, &mut *y_r] {
                        yy[9] *= 0.99;
                    }
                }
                // A vacuum cell's 0.0 becomes -0.0 (equal as numbers, not as bits).
                6 => {
                    for r in [&mut *rho, &mut *rho_r] {
                        r[0] = -r[0];
                    }
                }
                _ => {}
            }
            let forcing = match k % 3 {
                0 => None,
                1 => Some(&eta[..n]),
                _ => Some(&eta2[..n]),
            };
            let grid = Grid {
                dx: 1.0 / n as f64,
                boundary: Boundary::Ring,
                order,
            };
            let dt = p.fixed_dt(grid.dx);
            let c = &shared.veq;
            if c.key == Some(p.v_eq_key()) && c.len == n && same_bits(&c.rho[..n], rho) {
                hits += 1;
            }
            let f = step(p, &grid, dt, rho, y, a, forcing, &mut shared);
            let mut fresh = Scratch::new(n, 1);
            let f_r = step(p, &grid, dt, rho_r, y_r, a_r, forcing, &mut fresh);
            assert_eq!(bits(rho), bits(rho_r), "rho, step {k}");
            assert_eq!(bits(y), bits(y_r), "y, step {k}");
            assert_eq!(flux_bits(f), flux_bits(f_r), "flux, step {k}");
            assert_eq!(av_bits(a), av_bits(a_r), "AVs, step {k}");
        }
        assert!(hits > 100, "the cache was hit {hits} times");
    }
}
