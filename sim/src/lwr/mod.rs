//! The first-order LWR model with AVs as moving bottlenecks: rho_t + f(rho)_x = 0 with the
//! Greenshields flux f(rho) = rho V_max (1 - rho / rho_max), each AV an ODE
//! dy/dt = min(V, v(rho(y+))) whose flux constraint f(rho) - y' rho <= F_alpha(y') holds at its
//! position (the paper's system (1); Delle Monache & Goatin, J. Differential Equations 257, 2014).
//!
//! # Layout
//! - [`flux`]: the Greenshields diagram, demand/supply, capacity scaling, the AV constraint
//!   (F_alpha, rho_check, rho_hat).
//! - [`riemann`]: exact Riemann solvers, classical and constrained by an AV (the test reference).
//! - `speed`: the LWR speed field v_j = V_max (1 - rho_j / (c_j rho_max)) of a state.
//! - `step`: the PDE step of one environment, Godunov (supply/demand) with capacity zones and the
//!   AV's cell cut at the AV ([`crate::avcell`]: the constrained flux through the cut).
//!
//! `crate::solver` holds what both models share (the state, reset, the dispatch per model);
//! [`crate::arz`] is the second-order model beside this one.

pub mod flux;
pub mod riemann;
pub(crate) mod speed;
pub(crate) mod step;
