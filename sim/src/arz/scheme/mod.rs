//! The finite volume scheme for ARZ with relaxation and moving bottlenecks.
//!
//! State: struct-of-arrays `rho`, `y = rho w` over the cells of one road (ring or open with
//! ghost states). One call of [`step`](fn@step) advances it by dt and allocates nothing (all buffers live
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
//! x86-64 build (SSE2, two f64 lanes) and, in the AVX2 and AVX-512 versions of [`step`](fn@step) that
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
//!
//! # Layout
//! - `layout`: the state layout, the grid and boundaries, the AVs, the scratch buffers;
//! - `step`: [`step`](fn@step), the time step (the splitting, the stages, the fused passes);
//! - `faces`: the reconstruction and flux pieces (limiters, primitives, ghosts, the Godunov flux
//!   of a face, MUSCL, the face fluxes of a stage);
//! - `relax`: the exact relaxation of a cell;
//! - `cut`: the AV cells (cut at each AV), their plan and their relaxation part by part.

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

mod cut;
mod faces;
mod layout;
mod relax;
mod step;

pub use layout::{
    Av, Boundary, BoundaryFlux, Ghost, Grid, Order, Scratch, cell_of, max_char_speed,
    to_conservative,
};
pub use step::step;

#[cfg(test)]
#[path = "../scheme_reference.rs"]
mod reference;

#[cfg(test)]
mod tests;
