//! Exact Riemann solvers: the classical LWR one and the one constrained by an AV.
//!
//! The classical solver is the entropy solution of rho_t + f(rho)_x = 0 with Greenshields f and
//! data (rl, rr) at x = 0 (the Lax-Oleinik entropy solution; LeVeque, "Finite Volume Methods
//! for Hyperbolic Problems", 2002, ch. 11): a shock of speed V_max (1 - (rl + rr) / rho_max)
//! when rl < rr, a rarefaction rho(xi) = (rho_max / 2)(1 - xi / V_max) between f'(rl) and f'(rr)
//! when rl > rr.
//!
//! The constrained solver is the one of Delle Monache & Goatin (2014), "Scalar conservation laws
//! with moving constraints arising in traffic flow modeling: an existence result" (J. Differential
//! Equations 257, 2014): with the AV at x = 0 and desired speed V,
//! - if V >= v(rr) the AV just follows traffic: classical R(rl, rr), AV speed v(rr);
//! - else, with r* = R(rl, rr)(V), if rho_check < r* < rho_hat the solution is non-classical:
//!   R(rl, rho_hat) for xi < V, R(rho_check, rr) for xi > V, AV speed V;
//! - else classical R(rl, rr), AV speed V.
//!
//! Both are used by the tests as the exact reference and by the scheme to decide, at each step,
//! whether the local Riemann problem at the AV is non-classical.

use crate::flux::{Constraint, Greenshields};

/// Samples the classical entropy solution R(rl, rr) at xi = x / t.
#[inline]
pub fn classical(fd: &Greenshields, rl: f64, rr: f64, xi: f64) -> f64 {
    if rl < rr {
        // Shock, Rankine-Hugoniot speed (f(rr) - f(rl)) / (rr - rl) = V_max (1 - (rl + rr) / rho_max).
        let s = fd.v_max * (1.0 - (rl + rr) / fd.rho_max);
        if xi < s { rl } else { rr }
    } else {
        // Rarefaction between the characteristic speeds f'(rl) <= f'(rr).
        let (a, b) = (fd.char_speed(rl), fd.char_speed(rr));
        if xi <= a {
            rl
        } else if xi >= b {
            rr
        } else {
            0.5 * fd.rho_max * (1.0 - xi / fd.v_max)
        }
    }
}

/// Which branch of the constrained Riemann solver applies.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Branch {
    /// V >= v(rr): the AV follows traffic at v(rr); classical solution.
    Follows,
    /// The constraint holds for the classical solution; the AV drives at V.
    Classical,
    /// The constraint is active: non-classical shock rho_hat -> rho_check travelling with the AV.
    NonClassical,
}

/// The exact solution of the Riemann problem with an AV at the initial jump.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ConstrainedRiemann {
    /// The flux.
    pub fd: Greenshields,
    /// Left state.
    pub rl: f64,
    /// Right state.
    pub rr: f64,
    /// The constraint (alpha, V and the states on the line F_alpha + V r).
    pub constraint: Constraint,
    /// Which branch applies.
    pub branch: Branch,
    /// The AV's speed, constant in time.
    pub av_speed: f64,
}

/// Decides the branch of the constrained Riemann problem (rl, rr) for an AV at speed `v`.
#[inline]
pub fn branch(fd: &Greenshields, c: &Constraint, rl: f64, rr: f64) -> Branch {
    if c.v >= fd.speed(rr) {
        Branch::Follows
    } else if c.violated_by(classical(fd, rl, rr, c.v)) {
        Branch::NonClassical
    } else {
        Branch::Classical
    }
}

impl ConstrainedRiemann {
    /// Solves the Riemann problem (rl, rr) with an AV of lane fraction `alpha` and desired speed `v`
    /// starting at the jump.
    pub fn new(fd: Greenshields, alpha: f64, rl: f64, rr: f64, v: f64) -> ConstrainedRiemann {
        let constraint = Constraint::new(&fd, alpha, v);
        let branch = branch(&fd, &constraint, rl, rr);
        let av_speed = match branch {
            Branch::Follows => fd.speed(rr),
            Branch::Classical | Branch::NonClassical => v,
        };
        ConstrainedRiemann {
            fd,
            rl,
            rr,
            constraint,
            branch,
            av_speed,
        }
    }

    /// The density at xi = x / t (x measured from the AV's start).
    pub fn sample(&self, xi: f64) -> f64 {
        match self.branch {
            Branch::NonClassical => {
                if xi < self.constraint.v {
                    classical(&self.fd, self.rl, self.constraint.rho_hat, xi)
                } else {
                    classical(&self.fd, self.constraint.rho_check, self.rr, xi)
                }
            }
            Branch::Follows | Branch::Classical => classical(&self.fd, self.rl, self.rr, xi),
        }
    }

    /// Cell averages of the exact solution at time `t` on cells of width `dx` starting at `x_left`,
    /// with the jump at `x0`. Each average is a 64-point midpoint rule, exact for the piecewise
    /// constant parts and accurate to O(dx / 64) inside rarefactions.
    pub fn cell_averages(&self, x0: f64, t: f64, x_left: f64, dx: f64, out: &mut [f64]) {
        const SUB: usize = 64;
        for (j, o) in out.iter_mut().enumerate() {
            let mut acc = 0.0;
            for k in 0..SUB {
                let x = x_left + (j as f64 + (k as f64 + 0.5) / SUB as f64) * dx;
                acc += self.sample((x - x0) / t);
            }
            *o = acc / SUB as f64;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const FD: Greenshields = Greenshields::NORMALIZED;

    #[test]
    fn classical_waves() {
        // Shock 0.2 -> 0.6 moves at 1 - 0.8 = 0.2.
        assert_eq!(classical(&FD, 0.2, 0.6, 0.19), 0.2);
        assert_eq!(classical(&FD, 0.2, 0.6, 0.21), 0.6);
        // Rarefaction 0.8 -> 0.1 spans [-0.6, 0.8] and is transonic (contains xi = 0, rho = 1/2).
        assert_eq!(classical(&FD, 0.8, 0.1, 0.0), 0.5);
        assert_eq!(classical(&FD, 0.8, 0.1, -0.7), 0.8);
        assert_eq!(classical(&FD, 0.8, 0.1, 0.9), 0.1);
    }

    #[test]
    fn design_worked_case_is_non_classical_and_mass_closes() {
        let r = ConstrainedRiemann::new(FD, 0.6, 0.35, 0.35, 0.3);
        assert_eq!(r.branch, Branch::NonClassical);
        assert_eq!(r.av_speed, 0.3);
        // rho0 up to 0.078641 t, rho_hat up to 0.3 t, rho_check up to 0.521359 t, rho0 beyond.
        assert_eq!(r.sample(0.07), 0.35);
        assert!((r.sample(0.1) - 0.571359).abs() < 1e-6);
        assert!((r.sample(0.4) - 0.128641).abs() < 1e-6);
        assert_eq!(r.sample(0.53), 0.35);
        let c = r.constraint;
        let s1 = 1.0 - 0.35 - c.rho_hat;
        let s2 = 1.0 - 0.35 - c.rho_check;
        assert!((s1 - 0.078641).abs() < 1e-6 && (s2 - 0.521359).abs() < 1e-6);
        // Mass balance per unit time: the three jumps' contributions cancel.
        let m = (c.rho_hat - 0.35) * (0.3 - s1) + (c.rho_check - 0.35) * (s2 - 0.3);
        assert!(m.abs() < 1e-12, "{m}");
    }

    #[test]
    fn slowed_by_congestion_follows() {
        let r = ConstrainedRiemann::new(FD, 0.6, 0.9, 0.6, 0.7);
        assert_eq!(r.branch, Branch::Follows);
        assert!((r.av_speed - 0.4).abs() < 1e-15);
        let r = ConstrainedRiemann::new(FD, 0.6, 0.1, 0.2, 1.0);
        assert_eq!(r.branch, Branch::Follows, "an AV at V_max never constrains");
    }
}
