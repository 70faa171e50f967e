//! AVs as moving bottlenecks in ARZ: the point constraint of Villa, Goatin & Chalons, "Moving
//! bottlenecks for the Aw-Rascle-Zhang traffic flow model", DCDS-B 22(10), 3921-3952, 2017,
//! its exact Riemann solver (the test reference) and the conservative reconstruction of the AV
//! cell used by the scheme.
//!
//! # The constraint
//! An AV at y(t) drives at dy/dt = min(V_cmd, v(t, y+)). In its frame the flux of cars that pass
//! it is bounded (a fraction alpha of the road stays open):
//!     rho (v - V) <= F_alpha(V),   F_alpha(V) = alpha max_rho (Q(rho) - V rho),
//! the largest relative flux of the reduced road whose diagram is alpha Q(rho / alpha) (for
//! Greenshields this is alpha rho_max (v_max - V)^2 / (4 v_max), the LWR constraint of Delle
//! Monache & Goatin 2014). F_alpha is linear in alpha; alpha = 0 gives F = 0: an AV that cannot
//! be passed (a moving wall), with vacuum ahead of it when it is slower than the traffic ahead.
//! The maximizer solves Q'(rho) = V (closed form, [`ArzParams::density_of_slope`]).
//!
//! Only the paper's abstract could be consulted while this was written (two Riemann solvers,
//! conserving y across the AV or not, their invariant domains, finite volume schemes), so the
//! solver below is derived here from first principles, in the way Garavello & Goatin (J. Math.
//! Anal. Appl. 378, 2011) treat a fixed constraint in ARZ.
//!
//! # The Riemann solver: the one that conserves y (and why)
//! Data L, R at the AV's start, V = V_cmd.
//! - V >= v_R (R not vacuum): the AV catches the contact and follows it at v_R; the state behind
//!   it is M (v = v_R), whose relative flux is 0: the classical solution.
//! - Otherwise the AV drives at V < v_R, left of the contact. The classical state u* at xi = V is
//!   on the 1-wave (w = w_L). If rho* (v* - V) <= F_alpha(V): the classical solution.
//! - Else non-classical: across the AV both rho and y = rho w are conserved in its frame,
//!   rho (v - V) and rho w (v - V) continuous, hence w continuous (when F > 0): both sides lie on
//!   w = w_L, at the two roots of rho (w_L - p(rho) - V) = F_alpha(V), rho_hat and rho_check =
//!   ((w_L - V) +- sqrt((w_L - V)^2 - 4 kp F)) / (2 kp) (congested side upstream, free side
//!   downstream). The solution is the classical
//!   R(L, u_hat) for xi < V (a 1-wave, slower than V), the non-classical shock u_hat -> u_check
//!   at speed V, and R(u_check, R) for xi > V (a 1-wave faster than V, then the contact v_R).
//!   With F = 0 (alpha = 0): v_hat = V and rho_check = 0 (vacuum ahead).
//!
//! Along w = w_L this is exactly the LWR constrained solver of Delle Monache & Goatin with flux
//! f_L(rho) = rho (w_L - p(rho)) and data (rho_L, rho_M), followed by the contact. This is why
//! this solver is used rather than the second one (which keeps v_R downstream of the AV and
//! conserves only rho): it keeps the scheme conservative in both rho and y (so a ring conserves
//! y to round-off even with AVs, without relaxation), w stays a driver attribute that passing a
//! slow vehicle does not change, and the flux through the AV's cut in the scheme carries y =
//! w_L q with it.
//!
//! # The scheme
//! The finite volume scheme does not reconstruct the AV's cell from its average (the
//! reconstruction of Chalons, Delle Monache & Goatin 2017 placed the jump where the cell's mass
//! put it, not where the AV is, and let vehicles cross an AV that cannot be passed): it cuts the
//! cell at the AV and puts the constrained flux of this solver through the cut, clamp(rho*
//! (v* - V), 0, F_alpha(V)) with the y-flux w_L times it ([`crate::avcell`], docs/arz.md).

use super::params::ArzParams;
use super::riemann::{ArzRiemann, Prim, VACUUM};

/// F_alpha(V) = alpha max_rho (Q(rho) - V rho) (module docs).
pub fn f_alpha(p: &ArzParams, alpha: f64, v: f64) -> f64 {
    if alpha <= 0.0 {
        return 0.0;
    }
    let r = p.density_of_slope(v.clamp(0.0, p.v_max));
    (alpha * (p.q_eq(r) - v * r)).max(0.0)
}

/// The two states of the non-classical shock on the curve w = `w`, for relative flux `f` and AV
/// speed `v`: (rho_hat, rho_check), or `None` when the curve's largest relative flux is below `f`
/// (the constraint cannot bind there).
#[inline]
pub fn shock_states(p: &ArzParams, w: f64, v: f64, f: f64) -> Option<(f64, f64)> {
    let a = w - v;
    let disc = a * a - 4.0 * p.kp * f;
    if a <= 0.0 || disc < 0.0 {
        return None;
    }
    let r = disc.sqrt();
    let hat = (a + r) / (2.0 * p.kp);
    // The smaller root written without cancellation.
    let check = if f > 0.0 { 2.0 * f / (a + r) } else { 0.0 };
    Some((hat, check))
}

/// Which branch of the constrained Riemann problem applies.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AvBranch {
    /// V_cmd >= v_R: the AV follows the contact at v_R; classical.
    Follows,
    /// The constraint holds for the classical solution; the AV drives at V_cmd.
    Classical,
    /// Non-classical shock u_hat -> u_check travelling with the AV.
    NonClassical,
}

/// The exact solution of the Riemann problem with an AV at the initial jump (module docs).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ConstrainedArzRiemann {
    /// The classical solution R(L, R).
    pub classical: ArzRiemann,
    /// Which branch applies.
    pub branch: AvBranch,
    /// The AV's speed.
    pub av_speed: f64,
    /// u_hat (upstream of the AV) in the non-classical branch.
    pub hat: Prim,
    /// u_check (downstream of the AV) in the non-classical branch.
    pub check: Prim,
    left_part: ArzRiemann,
    right_part: ArzRiemann,
}

/// Decides the branch for left state (rho_l, w_l), right speed `v_r` (v_max on vacuum) and the
/// classical state at xi = V; returns the shock states when non-classical.
#[inline]
fn decide(
    p: &ArzParams,
    classical: &ArzRiemann,
    v_r: f64,
    right_vacuum: bool,
    v_cmd: f64,
    f: f64,
) -> (AvBranch, Option<(f64, f64)>) {
    if !right_vacuum && v_cmd >= v_r {
        return (AvBranch::Follows, None);
    }
    let s = classical.sample(v_cmd);
    if s.rho * (s.v - v_cmd) <= f {
        return (AvBranch::Classical, None);
    }
    match shock_states(p, classical.w_l, v_cmd, f) {
        Some(st) => (AvBranch::NonClassical, Some(st)),
        None => (AvBranch::Classical, None),
    }
}

impl ConstrainedArzRiemann {
    /// Solves the Riemann problem (left, right) with an AV of lane fraction `alpha` and command
    /// `v_cmd` starting at the jump.
    pub fn new(
        p: &ArzParams,
        left: Prim,
        right: Prim,
        alpha: f64,
        v_cmd: f64,
    ) -> ConstrainedArzRiemann {
        let classical = ArzRiemann::new(p, left, right);
        let f = f_alpha(p, alpha, v_cmd);
        let right_vacuum = right.rho <= VACUUM * p.rho_max;
        let (branch, st) = decide(p, &classical, right.v, right_vacuum, v_cmd, f);
        let av_speed = match branch {
            AvBranch::Follows => right.v,
            _ => v_cmd,
        };
        let w = classical.w_l;
        let (hat, check) = match st {
            Some((h, c)) => (
                Prim {
                    rho: h,
                    v: w - p.kp * h,
                },
                Prim {
                    rho: c,
                    v: if c > 0.0 { w - p.kp * c } else { w },
                },
            ),
            None => (left, right),
        };
        ConstrainedArzRiemann {
            classical,
            branch,
            av_speed,
            hat,
            check,
            left_part: ArzRiemann::new(p, left, hat),
            right_part: ArzRiemann::new(p, check, right),
        }
    }

    /// The state at xi = x / t (x from the AV's start).
    pub fn sample(&self, xi: f64) -> Prim {
        match self.branch {
            AvBranch::NonClassical => {
                if xi < self.av_speed {
                    self.left_part.sample(xi)
                } else {
                    self.right_part.sample(xi)
                }
            }
            _ => self.classical.sample(xi),
        }
    }

    /// Cell averages of (rho, y) at time `t` on cells of width `dx` from `x_left`, AV start `x0`.
    #[allow(clippy::too_many_arguments)]
    pub fn cell_averages(
        &self,
        p: &ArzParams,
        x0: f64,
        t: f64,
        x_left: f64,
        dx: f64,
        rho: &mut [f64],
        y: &mut [f64],
    ) {
        const SUB: usize = 64;
        for j in 0..rho.len() {
            let (mut ar, mut ay) = (0.0, 0.0);
            for k in 0..SUB {
                let x = x_left + (j as f64 + (k as f64 + 0.5) / SUB as f64) * dx;
                let s = self.sample((x - x0) / t);
                ar += s.rho;
                ay += s.rho * (s.v + p.kp * s.rho);
            }
            rho[j] = ar / SUB as f64;
            y[j] = ay / SUB as f64;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn greenshields_limit_and_alpha_zero() {
        let p = ArzParams::default();
        // F is linear in alpha, zero at alpha = 0 and at V = v_max.
        let f1 = f_alpha(&p, 1.0, 0.3);
        assert!((f_alpha(&p, 0.6, 0.3) - 0.6 * f1).abs() < 1e-15);
        assert_eq!(f_alpha(&p, 0.0, 0.3), 0.0);
        assert!(f_alpha(&p, 0.6, 1.0).abs() < 1e-12);
        // F_1(0) = Q_max.
        assert!((f_alpha(&p, 1.0, 0.0) - p.capacity().1).abs() < 1e-12);
        // The shock states lie on the line F + V rho in the (rho, rho v) plane of the w-curve.
        let (w, v, f) = (1.2, 0.3, f_alpha(&p, 0.5, 0.3));
        let (h, c) = shock_states(&p, w, v, f).unwrap();
        for r in [h, c] {
            assert!((r * (w - p.kp * r - v) - f).abs() < 1e-12);
        }
        assert!(h > c);
        let (h, c) = shock_states(&p, w, v, 0.0).unwrap();
        assert_eq!(c, 0.0);
        assert!(
            (w - p.kp * h - v).abs() < 1e-12,
            "alpha = 0: the AV's platoon drives at V"
        );
    }

    #[test]
    fn non_classical_solution_conserves_rho_and_y_across_the_av() {
        let p = ArzParams::default();
        let u = Prim { rho: 0.3, v: 0.7 };
        for alpha in [0.0, 0.25, 0.5] {
            let r = ConstrainedArzRiemann::new(&p, u, u, alpha, 0.3);
            assert_eq!(r.branch, AvBranch::NonClassical, "alpha {alpha}");
            let (h, c) = (r.hat, r.check);
            let rel = |s: Prim| s.rho * (s.v - 0.3);
            assert!((rel(h) - rel(c)).abs() < 1e-12);
            let wy = |s: Prim| s.rho * (s.v + p.kp * s.rho) * (s.v - 0.3);
            assert!((wy(h) - wy(c)).abs() < 1e-12);
            assert!((rel(h) - f_alpha(&p, alpha, 0.3)).abs() < 1e-12);
        }
        // An AV faster than the traffic ahead follows it.
        let r = ConstrainedArzRiemann::new(&p, u, Prim { rho: 0.5, v: 0.2 }, 0.5, 0.6);
        assert_eq!(r.branch, AvBranch::Follows);
        assert_eq!(r.av_speed, 0.2);
    }
}
