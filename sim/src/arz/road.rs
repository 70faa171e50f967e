//! The ARZ model as the road of a scenario: the reset of the per-environment state the LWR path
//! does not have (`super::state`: the noise field and its RNG; y = rho w itself lives in the
//! batch beside rho; the validated `[model]` configuration is `crate::scenario::config::ArzModel`),
//! and the PDE substep that `solver::substep` dispatches to for `[model] kind = "arz"`.
//!
//! Boundaries: a ring is periodic; an open road has downstream a transparent end (the ghost
//! copies the last cell: a free state leaves freely, but a congested state that reaches the exit
//! passes only its own flux and stays, a standing jam that grows upstream) or, with `[model]
//! exit = "free"`, an empty road beyond (the ghost is vacuum, so the exit passes the last cell's
//! demand on its own w-curve: the same flux for a free state, and a congested one discharges at
//! its curve's capacity w^2 / (4 p')), and upstream either a transparent end (the ghost copies
//! the first cell) or, with an `[inflow]` demand D(t), a demand boundary with the entrance point queue q of the LWR
//! path: the ghost is the equilibrium state on the free branch whose flux is
//! min(D(t) + q / dt, Q_max), so the Godunov flux through the first face is
//! min(D(t) + q / dt, Q_max, supply of the first cell along the ghost's w-curve), and q changes
//! by dt D(t) minus what entered. (For the ghost's own curve, the demand of the ghost is its
//! equilibrium flux: rho_g is below the curve's critical density w_g / (2 p') because
//! V_eq(rho) >= p' rho on the free branch, checked in the tests.)

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::params::ArzParams;
use super::riemann::{Prim, speed};
use super::scheme::{self, Av, Boundary, Ghost, Grid};
use super::state::ArzEnvMut;
use crate::scenario::config::{ArzModel, Config, cell_of};

/// Stream of the noise RNG, so that the noise never shares draws with the road's initial data.
const NOISE_STREAM: u64 = 0x6e6f_6973_6521_a22a;

/// Starts an episode: y at equilibrium speed (v = V_eq(rho), so y = rho (V_eq(rho) + p(rho))),
/// the noise reseeded from `seed` (its own stream) and drawn from its stationary law.
pub(crate) fn reset(m: &ArzModel, rho: &[f64], y: &mut [f64], a: &mut ArzEnvMut<'_>, seed: u64) {
    let p = &m.params;
    for (yy, &r) in y.iter_mut().zip(rho) {
        *yy = scheme::to_conservative(p, r, p.v_eq(r));
    }
    *a.rng = ChaCha8Rng::seed_from_u64(seed ^ NOISE_STREAM);
    if let Some(n) = a.noise.as_deref_mut() {
        n.reseed(a.rng);
    }
}

/// The free-branch density of the equilibrium diagram carrying flux `q` (clamped to the
/// capacity): Q is increasing on [0, rho_c], so bisection converges; 60 halvings reach round-off.
fn free_branch_density(p: &ArzParams, q: f64) -> f64 {
    let (rho_c, q_max) = p.capacity();
    if q >= q_max {
        return rho_c;
    }
    if q <= 0.0 {
        return 0.0;
    }
    let (mut lo, mut hi) = (0.0, rho_c);
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        if p.q_eq(mid) < q {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// The speed of a cell (physical units; v_max on vacuum, the convention of `arz::riemann`).
#[inline]
pub(crate) fn cell_speed(m: &ArzModel, rho: f64, y: f64) -> f64 {
    speed(&m.params, rho, y).max(0.0)
}

/// The speed just downstream of position `x` (the next cell; on an open road the ghost copies
/// the last cell), which bounds the AV's speed.
pub(crate) fn downstream_speed(cfg: &Config, m: &ArzModel, rho: &[f64], y: &[f64], x: f64) -> f64 {
    let k = cell_of(cfg, x);
    let j = if k + 1 < cfg.cells {
        k + 1
    } else if cfg.ring {
        0
    } else {
        cfg.cells - 1
    };
    cell_speed(m, rho[j], y[j])
}

/// What one ARZ substep moved through the road's ends (mass units).
pub(crate) struct Moved {
    /// Mass that entered upstream (on a ring: crossed x = 0 = L).
    pub mass_in: f64,
    /// Mass that left downstream (on a ring: the same face).
    pub mass_out: f64,
    /// Demand that arrived upstream during the substep (dt D(t); 0 without `[inflow]`).
    pub arrived: f64,
}

/// The state of one environment that an ARZ substep advances.
pub(crate) struct ArzStep<'a, 'b> {
    pub rho: &'a mut [f64],
    pub y: &'a mut [f64],
    pub av_y: &'a mut [f64],
    pub av_v: &'a [f64],
    pub av_alpha: &'a [f64],
    pub av_speed: &'a mut [f64],
    pub av_ahead: &'a mut [f64],
    pub av_ahead_y: &'a mut [f64],
    pub queue: &'a mut f64,
    pub knots_in: &'a [f64],
    pub t: f64,
    pub arz: &'a mut ArzEnvMut<'b>,
}

/// Advances one environment by one PDE step dt (`arz::scheme::step`: Godunov or MUSCL-RK2 with
/// the exact ARZ Riemann solver, exact relaxation, the AVs' moving constraints), with the
/// persistent noise advanced over the step and the boundaries of the module docs. Allocates
/// nothing.
pub(crate) fn substep(cfg: &Config, m: &ArzModel, s: ArzStep<'_, '_>) -> Moved {
    let p = &m.params;
    let dt = cfg.dt;
    let mut arrived = 0.0;
    let boundary = if cfg.ring {
        Boundary::Ring
    } else {
        let left = match &cfg.inflow {
            None => Ghost::Copy,
            Some(profile) => {
                let d = profile.value(s.t, s.knots_in).max(0.0);
                arrived = dt * d;
                let rho_g = free_branch_density(p, d + *s.queue / dt);
                Ghost::State(Prim {
                    rho: rho_g,
                    v: p.v_eq(rho_g),
                })
            }
        };
        // Downstream: the ghost copies the last cell, or with `[model] exit = "free"` the road
        // beyond is empty (vacuum: the exit passes the last cell's demand on its w-curve).
        let right = if m.free_exit {
            Ghost::State(Prim {
                rho: 0.0,
                v: p.v_max,
            })
        } else {
            Ghost::Copy
        };
        Boundary::Open { left, right }
    };
    let grid = Grid {
        dx: cfg.dx,
        boundary,
        order: m.order,
    };
    let a = s.arz;
    // With AV arrivals, AVs follow each other out of the road (`Geometry::leave_at_exit`).
    a.scratch.set_leave_at_exit(cfg.arrivals.is_some());
    a.avs.clear();
    // The AVs present (fixed and arriving), in road order.
    for i in 0..s.av_y.len() {
        a.avs.push(Av {
            position: s.av_y[i],
            command: s.av_v[i],
            alpha: s.av_alpha[i],
            speed: s.av_speed[i],
            ahead: s.av_ahead[i],
            ahead_y: s.av_ahead_y[i],
        });
    }
    let forcing = match a.noise.as_deref_mut() {
        Some(n) => {
            n.advance(dt, a.rng);
            Some(n.field())
        }
        None => None,
    };
    let f = scheme::step(p, &grid, dt, s.rho, s.y, a.avs, forcing, a.scratch);
    for (i, av) in a.avs.iter().enumerate() {
        s.av_y[i] = av.position;
        s.av_speed[i] = av.speed;
        s.av_ahead[i] = av.ahead;
        s.av_ahead_y[i] = av.ahead_y;
    }
    if cfg.inflow.is_some() && !cfg.ring {
        // The queue takes the arriving demand and gives what entered (<= D dt + q).
        *s.queue = (*s.queue + arrived - f.rho_in).max(0.0);
    }
    Moved {
        mass_in: f.rho_in,
        mass_out: f.rho_out,
        arrived,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_demand_ghost_carries_its_flux_on_the_free_branch() {
        let p = ArzParams::default();
        let (rho_c, q_max) = p.capacity();
        for &q in &[0.0, 0.05, 0.15, 0.25, 0.28, q_max, 0.5] {
            let r = free_branch_density(&p, q);
            assert!((0.0..=rho_c).contains(&r));
            assert!(
                (p.q_eq(r) - q.min(q_max)).abs() < 1e-9,
                "q {q}: Q(rho_g) {}",
                p.q_eq(r)
            );
            // Below the w-curve's critical density: the ghost's Godunov demand is Q(rho_g).
            let w = p.v_eq(r) + p.kp * r;
            assert!(r <= w / (2.0 * p.kp) + 1e-12, "q {q}: rho_g {r}");
        }
    }
}
