//! Vehicle trajectories from cumulative counts: the per-vehicle side of the metrics.
//!
//! # The count curve (Newell 1993)
//! G. F. Newell, "A simplified theory of kinematic waves in highway traffic, part I: general
//! theory", Transportation Research B 27(4), 281-287, 1993: N(x, t), the number of vehicles that
//! passed x by time t counted from a reference vehicle, is a potential of the flow,
//! N_x = -rho and N_t = q, and vehicle k is the level curve N(x_k(t), t) = k. Here
//!
//!   N(x, t) = mass_in(t) - integral_0^x rho(x', t) dx'
//!
//! with `mass_in` the mass that crossed face 0 since the reset (on a ring the flux through
//! x = 0 = L). The scheme is conservative (every face has one flux), so N at every face is
//! exactly what the face fluxes counted: N_{j+1/2}^{n+1} = N_{j+1/2}^n + dt F_{j+1/2}^n (LWR,
//! and the rho component of ARZ). Inside a cell N is linear (the cell average is uniform),
//! except in an AV's cell, which the scheme keeps split at the AV (`av_ahead`): behind the
//! first AV of the cell the density is rho_B = (rho_m dx - sum of the ahead masses of the cell's
//! AVs) / (y_first - x_m), and each AV's ahead mass is spread uniformly up to the next AV in the
//! cell or the cell's right face. So N at an AV is N(right face) + its ahead mass + those of the
//! AVs ahead of it in the cell, and for an AV that cannot be passed (alpha = 0) its label is
//! constant in time. (A state whose ahead masses are negative or exceed the cell's mass, which
//! the scheme does not produce, is read with them clamped to [0, rho_m dx] so that N stays
//! monotone.) On a ring N is extended periodically in the unwrapped coordinate,
//! N(x + L) = N(x) - m with m the road's mass.
//!
//! A label's position is x_k = inf { x : N(x, t) <= k } (in a vacuum stretch, where N is flat,
//! the upstream end: the front of the platoon behind the gap).
//!
//! # The labels
//! A lattice k_j = k_0 + j Delta (j an integer; k grows upstream: the vehicles downstream
//! passed first).
//! - Ring: M = `[vehicles] count` labels over the road's mass, Delta = m / M, j in 0..M; k_0 is
//!   the first AV's label at reset (so that the AV is vehicle 0; without AVs N(0) at reset).
//! - Open road: Delta = m_nom / M with m_nom the road mass of the initial data at the middle of
//!   every range (no shift, no noise; one `[physical]` vehicle per label when it is 0), fixed
//!   per scenario so that the live labels are bounded once (`VehicleSpec`); k_0 as on a ring,
//!   with N(0) = 0 at reset. With A(t) = mass_in + queue the arrivals counted at the entrance
//!   and E(t) = N(L, t) = mass_out - m_0 the exits (m_0 the road mass at reset), label k is
//!   live while E < k <= A: on the road while k <= mass_in, queued (position 0, speed 0) while
//!   mass_in < k <= A; it has left once k <= E.
//! - Each AV replaces the lattice label nearest its current label (on a ring modulo M; on an
//!   open road among the labels on the road): that label's positions are the AV's own.
//!
//! # Speeds, accelerations, fuel
//! A vehicle's speed is its displacement over h = `[vehicles] speed_interval` (a whole number of
//! PDE steps, 2 h <= the control interval): with positions sampled at t - 2h, t - h and t (t the
//! end of a control step), v = (x(t) - x(t - h)) / h and a = (v - (x(t - h) - x(t - 2h)) / h) / h.
//! On an open road a label that was queued at an earlier sample stood at 0, and one that had not
//! arrived yet stood upstream of the road, as if the first cell's density went on upstream (so
//! that uniform flow gives every label the same speed). (When the control interval is a single
//! PDE step, the sample at t - 2h is the previous control step's, and the first step of an
//! episode has a = 0.) `speed_std` is the standard deviation of v / V_max across the live labels
//! (queued ones at 0); fuel is the Biggs & Akcelik model ([`crate::FuelModel`]; Biggs & Akcelik,
//! "An energy-related model of instantaneous fuel consumption", Traffic Engineering and Control
//! 27(6), 1986) on each label's own (v, a), queued labels idling, each label standing for Delta
//! vehicles of mass.
//!
//! # Travel times
//! For a label that arrives (A reaches k) and exits (E reaches k) during the episode, the
//! travel time is t_E(k) - t_A(k), both read from the boundary curves with linear interpolation
//! inside the PDE step: the fluxes are constant within a step, so A and E are linear there and
//! the times are exact for the scheme. The delay is the travel time minus L / V_max.
//!
//! Nothing here allocates after construction: every buffer is sized from the validated
//! configuration.
//!
//! # Layout
//! - `spec`: `[vehicles]` validated (`VehicleSpec`) and the bounds on the labels;
//! - `curve`: the count curve N(., t) of a state;
//! - `lattice`: the label lattice, the labels' positions and their samples (`Snapshot` for
//!   recordings);
//! - `trips`: the travel times ([`Trips`]);
//! - `labels`: [`Vehicles`], one environment's labels over an episode, and the per-vehicle
//!   speed spread and fuel of each control step.

pub(crate) mod curve;
pub(crate) mod labels;
pub(crate) mod lattice;
pub(crate) mod spec;
#[cfg(test)]
mod tests;
pub(crate) mod trips;

pub use labels::Vehicles;
pub use spec::{DEFAULT_SPEED_INTERVAL_S, MAX_LABELS, MAX_LIVE_LABELS, MIN_LABELS};
pub use trips::Trips;
