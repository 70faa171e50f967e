//! The Aw-Rascle-Zhang (ARZ) model with relaxation (Aw & Rascle, SIAM J. Appl. Math. 60, 2000;
//! Zhang, Transp. Res. B 36, 2002), in conservative variables (rho, y = rho w), w = v + p(rho):
//!     rho_t + (rho v)_x = 0,
//!     y_t + (y v)_x = rho (V_eq(rho) - v) / tau,
//! with p(rho) = beta v_max rho / rho_max and V_eq = Q / rho for the smooth equilibrium diagram
//! of Seibold, Flynn, Kasimov & Rosales (2013). Uniform flow is linearly unstable where the
//! sub-characteristic condition fails and grows into travelling waves, "jamitons" (Flynn,
//! Kasimov, Nave, Rosales & Seibold, Phys. Rev. E 79, 056113, 2009).
//!
//! # Layout
//! - [`params`]: validated [`ArzParams`] ([`ArzSpec`], [`ArzError`]), the diagram Q, V_eq,
//!   the unstable band and the linear growth rate.
//! - [`riemann`]: the exact ARZ Riemann solver (vacuum included) and the Godunov flux.
//! - [`bottleneck`]: AVs as moving bottlenecks (the constraint of Villa, Goatin & Chalons 2017),
//!   its exact Riemann solver and the AV-cell reconstruction.
//! - [`scheme`]: the state layout, [`step`] (Godunov / MUSCL-RK2, exact relaxation, AVs),
//!   boundaries, CFL.
//! - [`noise`]: the seeded persistent forcing of the relaxation target.
//! - `road`: the model as a scenario's road (reset, demand boundary with the entrance queue,
//!   the substep), what `Env` and `VecEnv` step; `state`: its per-env state (the noise).
//! - [`lwr`]: a Godunov solver of rho_t + Q(rho)_x = 0, the relaxation limit (test reference).

pub mod bottleneck;
pub mod lwr;
pub mod noise;
pub mod params;
pub mod riemann;
pub(crate) mod road;
pub mod scheme;
pub(crate) mod state;

pub use params::{ArzError, ArzParams, ArzSpec, Band};
pub use riemann::Prim;
pub use scheme::{Av, Boundary, BoundaryFlux, Ghost, Grid, Order, Scratch, step};
