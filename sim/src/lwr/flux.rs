//! The Greenshields fundamental diagram, its demand/supply split, and the AV's flux constraint.
//!
//! Every formula here is the paper's model (its section 2, system (1)): f(r) = r V_max (1 - r /
//! rho_max), the Godunov flux G(u, w) = min(D(u), S(w)), and the moving-bottleneck quantities
//! F_alpha(V), rho_check(V), rho_hat(V) of Delle Monache & Goatin (2014).
//!
//! A reduced capacity (lane drop, incident) with factor `c` in (0, 1] is modelled as a *scaled
//! rho_max*: f_c(r) = r V_max (1 - r / (c rho_max)). This is the same form the paper uses for the
//! lanes an AV leaves open (f_alpha), it keeps the free-flow speed V_max and so the CFL condition,
//! and it lowers both the capacity (c V_max rho_max / 4) and the jam density (c rho_max).

/// Greenshields flux f(r) = r V_max (1 - r / rho_max) with its derived quantities.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Greenshields {
    /// Free-flow speed V_max (> 0).
    pub v_max: f64,
    /// Jam density rho_max (> 0).
    pub rho_max: f64,
}

impl Greenshields {
    /// The normalized diagram, V_max = rho_max = 1.
    pub const NORMALIZED: Greenshields = Greenshields {
        v_max: 1.0,
        rho_max: 1.0,
    };

    /// f(r) = r V_max (1 - r / rho_max).
    #[inline]
    pub fn flux(&self, r: f64) -> f64 {
        r * self.v_max * (1.0 - r / self.rho_max)
    }

    /// Bulk speed v(r) = V_max (1 - r / rho_max).
    #[inline]
    pub fn speed(&self, r: f64) -> f64 {
        self.v_max * (1.0 - r / self.rho_max)
    }

    /// Characteristic speed f'(r) = V_max (1 - 2 r / rho_max).
    #[inline]
    pub fn char_speed(&self, r: f64) -> f64 {
        self.v_max * (1.0 - 2.0 * r / self.rho_max)
    }

    /// Critical density rho_c = rho_max / 2 (argmax of f).
    #[inline]
    pub fn critical(&self) -> f64 {
        0.5 * self.rho_max
    }

    /// Capacity f(rho_c) = V_max rho_max / 4.
    #[inline]
    pub fn capacity(&self) -> f64 {
        0.25 * self.v_max * self.rho_max
    }

    /// Demand D(u) = f(min(u, rho_c)) (Lebacque 1996, supply/demand Godunov).
    #[inline]
    pub fn demand(&self, u: f64) -> f64 {
        self.flux(u.min(self.critical()))
    }

    /// Supply S(w) = f(max(w, rho_c)).
    #[inline]
    pub fn supply(&self, w: f64) -> f64 {
        self.flux(w.max(self.critical()))
    }

    /// Godunov flux G(u, w) = min(D(u), S(w)).
    #[inline]
    pub fn godunov(&self, u: f64, w: f64) -> f64 {
        self.demand(u).min(self.supply(w))
    }

    /// The same diagram with a capacity factor `c` in (0, 1]: rho_max scaled by `c`.
    #[inline]
    pub fn scaled(&self, c: f64) -> Greenshields {
        Greenshields {
            v_max: self.v_max,
            rho_max: self.rho_max * c,
        }
    }

    /// Demand of a cell whose capacity factor is `c` (scaled rho_max, see the module docs).
    /// A density above the reduced jam density (an incident that starts on a full road) keeps
    /// the reduced capacity as its demand, so the cell drains.
    #[inline]
    pub fn demand_scaled(&self, u: f64, c: f64) -> f64 {
        self.scaled(c).demand(u)
    }

    /// Supply of a cell whose capacity factor is `c`; zero at and above the reduced jam density.
    #[inline]
    pub fn supply_scaled(&self, w: f64, c: f64) -> f64 {
        self.scaled(c).supply(w).max(0.0)
    }
}

/// The flux constraint of one AV with lane fraction `alpha` and speed `v` (the flux
/// constraint of the paper's system (1); Delle Monache & Goatin 2014).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Constraint {
    /// F_alpha(V) = alpha rho_max (V_max - V)^2 / (4 V_max): the largest flux through the AV in its frame.
    pub f_alpha: f64,
    /// rho_check(V) = rho_max (1 - V/V_max)(1 - sqrt(1 - alpha)) / 2: the free-flow state downstream.
    pub rho_check: f64,
    /// rho_hat(V) = rho_max (1 - V/V_max)(1 + sqrt(1 - alpha)) / 2: the congested state upstream.
    pub rho_hat: f64,
    /// The AV speed V these were computed for.
    pub v: f64,
}

impl Constraint {
    /// Computes F_alpha, rho_check and rho_hat for an AV of lane fraction `alpha` at speed `v`.
    pub fn new(fd: &Greenshields, alpha: f64, v: f64) -> Constraint {
        Constraint::with_root(fd, alpha, (1.0 - alpha).sqrt(), v)
    }

    /// [`Constraint::new`] with `root` = sqrt(1 - alpha) precomputed (the solver's hot path).
    #[inline]
    pub fn with_root(fd: &Greenshields, alpha: f64, root: f64, v: f64) -> Constraint {
        let w = 1.0 - v / fd.v_max;
        let s = root;
        Constraint {
            f_alpha: alpha * fd.rho_max * (fd.v_max - v) * (fd.v_max - v) / (4.0 * fd.v_max),
            rho_check: 0.5 * fd.rho_max * w * (1.0 - s),
            rho_hat: 0.5 * fd.rho_max * w * (1.0 + s),
            v,
        }
    }

    /// True when a trace `r` violates f(r) - V r <= F_alpha, i.e. rho_check < r < rho_hat.
    #[inline]
    pub fn violated_by(&self, r: f64) -> bool {
        r > self.rho_check && r < self.rho_hat
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn design_worked_values() {
        // Worked by hand from the formulas above: V = 0.3, alpha = 0.6 gives F_alpha = 0.0735,
        // rho_check = 0.128641, rho_hat = 0.571359, and the chord between them has slope V.
        let fd = Greenshields::NORMALIZED;
        let c = Constraint::new(&fd, 0.6, 0.3);
        assert!((c.f_alpha - 0.0735).abs() < 1e-12);
        assert!((c.rho_check - 0.128641).abs() < 1e-6);
        assert!((c.rho_hat - 0.571359).abs() < 1e-6);
        let slope = (fd.flux(c.rho_hat) - fd.flux(c.rho_check)) / (c.rho_hat - c.rho_check);
        assert!((slope - 0.3).abs() < 1e-12);
        // Both states lie on the line F_alpha + V r.
        assert!((fd.flux(c.rho_check) - (c.f_alpha + 0.3 * c.rho_check)).abs() < 1e-12);
        assert!((fd.flux(c.rho_hat) - (c.f_alpha + 0.3 * c.rho_hat)).abs() < 1e-12);
    }

    #[test]
    fn physical_units_scale() {
        let fd = Greenshields {
            v_max: 120.0,
            rho_max: 150.0,
        };
        let c = Constraint::new(&fd, 0.6, 36.0);
        let n = Constraint::new(&Greenshields::NORMALIZED, 0.6, 0.3);
        assert!((c.rho_check / 150.0 - n.rho_check).abs() < 1e-12);
        assert!((c.f_alpha / (120.0 * 150.0) - n.f_alpha).abs() < 1e-12);
        assert!((fd.capacity() - 4500.0).abs() < 1e-9);
    }

    #[test]
    fn godunov_is_consistent_and_scaled_supply_vanishes() {
        let fd = Greenshields::NORMALIZED;
        for k in 0..=20 {
            let r = k as f64 / 20.0;
            assert!((fd.godunov(r, r) - fd.flux(r)).abs() < 1e-15);
        }
        assert_eq!(fd.supply_scaled(0.6, 0.5), 0.0);
        assert!((fd.demand_scaled(0.9, 0.5) - 0.125).abs() < 1e-15);
    }
}
