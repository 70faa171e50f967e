//! The scheme's inputs, outputs and buffers: the spatial [`Order`], the road's [`Boundary`]
//! and [`Ghost`] states, the [`Grid`], the [`Av`]s, the [`BoundaryFlux`] a step returns, and
//! the [`Scratch`] that holds every buffer (with the per-stage `Work` and the V_eq cache); and
//! the small helpers on a state ([`max_char_speed`], [`to_conservative`], [`cell_of`]).

use crate::arz::params::ArzParams;
use crate::arz::riemann::{Prim, VACUUM};
use crate::avcell::{AvCells, AvIn};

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

/// Reusable buffers of [`step`](fn@super::step).
#[derive(Clone, Debug)]
pub struct Scratch {
    /// The buffers of one stage of the hyperbolic part.
    pub(super) work: Work,
    /// U1 = (rho, y) after the first Heun stage (second order).
    pub(super) rho1: Vec<f64>,
    pub(super) y1: Vec<f64>,
    /// V_eq of the density of the last relaxation (second order).
    pub(super) veq: VeqCache,
    /// The AV cells' buffers.
    pub(super) cells: AvCells,
    /// The AVs as the AV cells read them.
    pub(super) av_in: Vec<AvIn>,
    /// (cell, y) of the AV cells after a per-part relaxation (second order's leading half).
    pub(super) relaxed_y: Vec<(usize, f64)>,
    /// AVs leave at the exit of an open road (`crate::avcell::Geometry::leave_at_exit`: in an
    /// AV cluster at the exit the AVs drive on past it). Set by `crate::arz::road` with AV
    /// arrivals; false (the default) keeps the fixed-AV scenarios' results bit for bit.
    pub(super) leave_at_exit: bool,
}

/// The buffers of one forward Euler stage: primitives, face states, face fluxes, AV faces.
#[derive(Clone, Debug)]
pub(super) struct Work {
    pub(super) w: Vec<f64>,
    pub(super) v: Vec<f64>,
    pub(super) inv: Vec<f64>,
    pub(super) rp: Vec<f64>,
    pub(super) wp: Vec<f64>,
    pub(super) rmn: Vec<f64>,
    pub(super) vmn: Vec<f64>,
    pub(super) q: Vec<f64>,
    pub(super) fy: Vec<f64>,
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
pub(super) struct VeqCache {
    /// The parameter bits of the values; `None`: nothing cached.
    pub(super) key: Option<[u64; 8]>,
    /// Cells cached.
    pub(super) len: usize,
    /// rho_j of each value.
    pub(super) rho: Vec<f64>,
    /// V_eq(rho_j).
    pub(super) v: Vec<f64>,
}

impl VeqCache {
    /// V_eq(rho_j) for every cell: the cached values when every rho_j and the parameter bits
    /// match those they were computed for, else computed anew and kept.
    #[inline(always)]
    pub(super) fn get(&mut self, p: &ArzParams, rho: &[f64]) -> &[f64] {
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
    pub(super) fn slots(&mut self, p: &ArzParams, n: usize) -> (&mut [f64], &mut [f64]) {
        self.key = Some(p.v_eq_key());
        self.len = n;
        (&mut self.rho[..n], &mut self.v[..n])
    }

    /// Replaces one cell's value (a cell written after the fused pass, e.g. an AV cell), so that
    /// the cache stays valid for the state as written.
    #[inline]
    pub(super) fn set(&mut self, j: usize, rho: f64, v: f64) {
        self.rho[j] = rho;
        self.v[j] = v;
    }

    /// Computes V_eq(rho_j) for every cell and keeps it.
    #[inline(always)]
    pub(super) fn fill(&mut self, p: &ArzParams, rho: &[f64], key: [u64; 8]) {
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
pub(super) fn same_bits(a: &[f64], b: &[f64]) -> bool {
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
            leave_at_exit: false,
        }
    }

    /// Sets whether AVs leave at the exit of an open road (see the field `leave_at_exit`).
    pub(crate) fn set_leave_at_exit(&mut self, leave: bool) {
        self.leave_at_exit = leave;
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
