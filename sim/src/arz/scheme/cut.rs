//! The AV cells: the road as [`crate::avcell`] sees it (`ArzRoad`), the AVs' cuts, the plan of
//! one step's AV cells, and the cut cells' relaxation part by part and their writing back.

use super::faces::{face, ghost};
use super::layout::{Av, Boundary, Ghost, Grid, VeqCache, cell_of};
use super::relax::target;
use crate::arz::bottleneck::f_alpha;
use crate::arz::params::ArzParams;
use crate::arz::riemann::{ArzRiemann, Prim, VACUUM};
use crate::avcell::{self, AvCells, AvIn, AvRoad, Geometry, Piece, U};

/// The ARZ road as the AV cells ([`crate::avcell`]) see it: the exact Godunov flux, the
/// y-conserving constrained flux through an AV ([`crate::arz::bottleneck`]) and the road's ghosts.
pub(super) struct ArzRoad<'a> {
    pub(super) p: &'a ArzParams,
    /// The ghosts beyond an open road's ends as (rho, w, v), or None for a copy of the edge
    /// region.
    pub(super) left: Option<(f64, f64, f64)>,
    pub(super) right: Option<(f64, f64, f64)>,
}

impl ArzRoad<'_> {
    /// (rho, w, v) of a density state (w = v = v_max on vacuum).
    #[inline]
    pub(super) fn prim(&self, u: U) -> (f64, f64, f64) {
        let vac = VACUUM * self.p.rho_max;
        if u[0] > vac {
            let w = u[1] / u[0];
            (u[0], w, w - self.p.kp * u[0])
        } else {
            (0.0, self.p.v_max, self.p.v_max)
        }
    }

    #[inline]
    pub(super) fn godunov(&self, l: (f64, f64, f64), r: (f64, f64, f64)) -> U {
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
    /// w_behind times it (the solver that conserves y across the AV, [`crate::arz::bottleneck`]).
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
pub(super) fn init_ahead(grid: &Grid, rho: &[f64], y: &[f64], avs: &mut [Av]) {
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

/// Plans the AV cells of one step ([`avcell::plan`]) from the state (rho, y); `exit_cell`:
/// `Scratch::leave_at_exit` ([`Geometry::leave_at_exit`]).
#[allow(clippy::too_many_arguments)]
pub(super) fn plan_avs(
    p: &ArzParams,
    grid: &Grid,
    exit_cell: bool,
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
            let right = match right {
                // `Geometry::leave_at_exit`: the cluster's exit is a free outflow, the road
                // beyond empty (vacuum, (rho, w, v) = (0, v_max, v_max)), so that the Godunov
                // flux is the last region's demand on its own w-curve (its flux when free).
                Ghost::Copy if exit_cell => Some((0.0, p.v_max, p.v_max)),
                gh => g(gh, n - 1),
            };
            (g(left, 0), right)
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
        leave_at_exit: exit_cell,
    };
    avcell::plan(&road, g, rho, y, &[], av_in, dt, cells);
}

/// A piece's y content after the exact relaxation with factor e at its own density:
/// e y + (1 - e) rho (V + p(rho)), with rho, y the content (linear in them for a fixed density).
#[inline]
pub(super) fn relax_piece(p: &ArzParams, e: f64, piece: &Piece, eta: Option<f64>) -> f64 {
    // A piece's density is at most the jam density (the AV cells keep every region below it);
    // a piece of almost no width (two AVs a round-off apart) could read as denser, and its
    // target speed must stay that of a physical state.
    let r = piece.state[0].min(p.rho_max);
    if r <= 0.0 {
        return piece.content[1];
    }
    e * piece.content[1] + (1.0 - e) * piece.content[0] * target(p.kp, p.w_max(), r, p.v_eq(r), eta)
}

/// Writes the planned AV cells, each relaxed part by part with factor `e` when relaxing, and
/// the AVs' new positions, speeds and cuts; keeps the V_eq cache valid for the written cells.
#[allow(clippy::too_many_arguments)]
pub(super) fn write_avs(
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
pub(super) fn relax_cut_cells(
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
