//! Time profiles of the road's boundaries: [`Profile`], an upstream demand or a downstream supply
//! over time (`[inflow]`, `[outflow]`).

/// A boundary flux profile (upstream demand or downstream supply), in flux units.
#[derive(Clone, Debug, PartialEq)]
pub(crate) enum Profile {
    /// Piecewise linear through (t, flux), constant before the first and after the last point.
    Points(Vec<(f64, f64)>),
    /// Piecewise linear through knots every `every`, each knot uniform in [lo, hi] from the seed.
    Random {
        every: f64,
        lo: f64,
        hi: f64,
        knots: usize,
    },
    /// A constant demand fixed at reset: the demand D(rho_1(0)) of the first cell's initial
    /// density, kept in the one knot (upstream profiles only).
    Initial,
}

impl Profile {
    /// Number of per-episode random knots this profile needs.
    pub fn knots(&self) -> usize {
        match self {
            Profile::Points(_) => 0,
            Profile::Random { knots, .. } => *knots,
            Profile::Initial => 1,
        }
    }

    /// The profile value at time `t`; `knots` are this episode's random knot values.
    #[inline]
    pub fn value(&self, t: f64, knots: &[f64]) -> f64 {
        match self {
            Profile::Points(p) => {
                if t <= p[0].0 {
                    return p[0].1;
                }
                for w in p.windows(2) {
                    let ((t0, q0), (t1, q1)) = (w[0], w[1]);
                    if t < t1 {
                        return q0 + (q1 - q0) * (t - t0) / (t1 - t0);
                    }
                }
                p[p.len() - 1].1
            }
            Profile::Random { every, .. } => {
                let s = (t / every).max(0.0);
                let k = (s.floor() as usize).min(knots.len() - 1);
                if k + 1 >= knots.len() {
                    return knots[knots.len() - 1];
                }
                let w = s - k as f64;
                knots[k] + (knots[k + 1] - knots[k]) * w
            }
            Profile::Initial => knots[0],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn profile_interpolates() {
        let p = Profile::Points(vec![(0.0, 1.0), (1.0, 3.0)]);
        assert_eq!(p.value(-1.0, &[]), 1.0);
        assert_eq!(p.value(0.5, &[]), 2.0);
        assert_eq!(p.value(2.0, &[]), 3.0);
        let r = Profile::Random {
            every: 1.0,
            lo: 0.0,
            hi: 1.0,
            knots: 3,
        };
        assert_eq!(r.value(0.5, &[0.0, 1.0, 1.0]), 0.5);
        assert_eq!(r.value(10.0, &[0.0, 1.0, 0.25]), 0.25);
    }
}
