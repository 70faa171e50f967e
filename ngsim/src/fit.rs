//! The least-squares Greenshields fit.

use serde::{Deserialize, Serialize};

use crate::error::DataError;
use crate::field::Reference;

/// The fewest (density, velocity) pairs a fit accepts. Two points always fit a line exactly;
/// three is the least that leaves a residual to report.
pub const MIN_FIT_POINTS: usize = 3;

/// A Greenshields law v = V_f (1 - rho / rho_jam) fitted to measured pairs, in the units of the
/// pairs given (SI when it comes from [`crate::Site::fit_greenshields`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GreenshieldsFit {
    /// Free speed V_f, the regression's intercept.
    pub free_speed: f64,
    /// Jam density rho_jam = -intercept / slope.
    pub jam_density: f64,
    /// Capacity V_f rho_jam / 4, the flow at rho_jam / 2.
    pub capacity: f64,
    /// Root-mean-square speed residual, in speed units.
    pub rmse: f64,
    /// Coefficient of determination of the speed regression.
    pub r_squared: f64,
    /// Number of pairs fitted.
    pub points: usize,
}

impl GreenshieldsFit {
    /// The fit as the scales of normalized units. Meaningful only if the fit was done in SI.
    pub fn reference(&self) -> Reference {
        Reference {
            free_speed_km_per_h: self.free_speed,
            jam_density_veh_per_km: self.jam_density,
        }
    }

    /// The fitted speed at `density`, clamped at zero beyond the jam density.
    pub fn speed(&self, density: f64) -> f64 {
        (self.free_speed * (1.0 - density / self.jam_density)).max(0.0)
    }
}

/// Fits v = a + b rho by ordinary least squares over every pair, each weighted equally, and
/// reads the Greenshields parameters off it: V_f = a, rho_jam = -a / b.
///
/// Pairs with a non-finite member are skipped. Fails with fewer than [`MIN_FIT_POINTS`] usable
/// pairs, with all densities equal, or when the line is not a Greenshields law (b >= 0 or
/// a <= 0). Sums are taken about the means, so the fit is well conditioned for any units.
pub fn fit_greenshields(density: &[f64], velocity: &[f64]) -> Result<GreenshieldsFit, DataError> {
    let pairs = usable_pairs(density, velocity)?;
    let (intercept, slope) = regress(&pairs)?;
    Ok(summarize(intercept, slope, &pairs))
}

/// Like [`fit_greenshields`], but the line is fitted to the mean (density, speed) of each
/// density bin of width `bin_width` holding at least `min_count` pairs, every bin weighted
/// equally. This gives the sparse free-flow and jammed ends of the scatter as much say as the
/// crowded middle. The RMSE and R^2 are still those of the speed over every pair.
pub fn fit_greenshields_binned(
    density: &[f64],
    velocity: &[f64],
    bin_width: f64,
    min_count: usize,
) -> Result<GreenshieldsFit, DataError> {
    let pairs = usable_pairs(density, velocity)?;
    let width = if bin_width.is_finite() && bin_width > 0.0 {
        bin_width
    } else {
        f64::INFINITY
    };
    // bin index -> (count, sum of density, sum of speed)
    let mut bins = std::collections::BTreeMap::<u64, (usize, f64, f64)>::new();
    for &(r, v) in &pairs {
        let b = bins.entry((r / width) as u64).or_default();
        *b = (b.0 + 1, b.1 + r, b.2 + v);
    }
    let means: Vec<(f64, f64)> = bins
        .values()
        .filter(|b| b.0 >= min_count.max(1))
        .map(|&(n, r, v)| (r / n as f64, v / n as f64))
        .collect();
    if means.len() < MIN_FIT_POINTS {
        return Err(DataError::TooFewPoints {
            found: means.len(),
            needed: MIN_FIT_POINTS,
        });
    }
    let (intercept, slope) = regress(&means)?;
    Ok(summarize(intercept, slope, &pairs))
}

fn usable_pairs(density: &[f64], velocity: &[f64]) -> Result<Vec<(f64, f64)>, DataError> {
    if density.len() != velocity.len() {
        return Err(DataError::LengthMismatch {
            densities: density.len(),
            velocities: velocity.len(),
        });
    }
    let pairs: Vec<(f64, f64)> = density
        .iter()
        .zip(velocity)
        .filter(|(r, v)| r.is_finite() && v.is_finite())
        .map(|(&r, &v)| (r, v))
        .collect();
    if pairs.len() < MIN_FIT_POINTS {
        return Err(DataError::TooFewPoints {
            found: pairs.len(),
            needed: MIN_FIT_POINTS,
        });
    }
    Ok(pairs)
}

/// Ordinary least squares v = a + b rho; returns (a, b), checked to be a Greenshields law.
fn regress(pairs: &[(f64, f64)]) -> Result<(f64, f64), DataError> {
    let nf = pairs.len() as f64;
    let (sum_r, sum_v) = pairs
        .iter()
        .fold((0.0, 0.0), |(a, b), (r, v)| (a + r, b + v));
    let (mean_r, mean_v) = (sum_r / nf, sum_v / nf);
    let (mut sxx, mut sxy) = (0.0, 0.0);
    for (r, v) in pairs {
        let dr = r - mean_r;
        sxx += dr * dr;
        sxy += dr * (v - mean_v);
    }
    // Relative test: a spread of densities lost in rounding is as degenerate as none.
    if sxx <= f64::EPSILON * mean_r * mean_r * nf {
        return Err(DataError::DegenerateDensity { density: mean_r });
    }
    let slope = sxy / sxx;
    let intercept = mean_v - slope * mean_r;
    if !(slope < 0.0 && intercept > 0.0) {
        return Err(DataError::NotGreenshields { intercept, slope });
    }
    Ok((intercept, slope))
}

/// The fit of the line (a, b) with its speed residuals over `pairs`.
fn summarize(intercept: f64, slope: f64, pairs: &[(f64, f64)]) -> GreenshieldsFit {
    let nf = pairs.len() as f64;
    let mean_v = pairs.iter().map(|p| p.1).sum::<f64>() / nf;
    let ss_tot: f64 = pairs.iter().map(|p| (p.1 - mean_v).powi(2)).sum();
    let ss_res: f64 = pairs
        .iter()
        .map(|(r, v)| (v - intercept - slope * r).powi(2))
        .sum();
    let jam_density = -intercept / slope;
    GreenshieldsFit {
        free_speed: intercept,
        jam_density,
        capacity: intercept * jam_density / 4.0,
        rmse: (ss_res / nf).sqrt(),
        r_squared: if ss_tot > 0.0 {
            1.0 - ss_res / ss_tot
        } else {
            1.0
        },
        points: pairs.len(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_exact_law_comes_back_exactly() {
        let rho: Vec<f64> = (0..50).map(|i| i as f64 * 3.0).collect();
        let v: Vec<f64> = rho.iter().map(|r| 100.0 * (1.0 - r / 150.0)).collect();
        let fit = fit_greenshields(&rho, &v).unwrap();
        assert!((fit.free_speed - 100.0).abs() < 1e-9);
        assert!((fit.jam_density - 150.0).abs() < 1e-9);
        assert!((fit.capacity - 3750.0).abs() < 1e-6);
        assert!(fit.rmse < 1e-9 && (fit.r_squared - 1.0).abs() < 1e-12);
        assert_eq!(fit.speed(200.0), 0.0);
        let binned = fit_greenshields_binned(&rho, &v, 10.0, 1).unwrap();
        assert!((binned.free_speed - 100.0).abs() < 1e-9);
        assert!((binned.jam_density - 150.0).abs() < 1e-9);
        assert_eq!(binned.points, 50);
    }

    #[test]
    fn binning_weights_density_ranges_not_points() {
        // Many points on one law at low density, a few on another at high density: the binned
        // fit gives the sparse end as much weight as the crowded one.
        let mut rho: Vec<f64> = (0..1000).map(|i| 10.0 + (i % 10) as f64).collect();
        rho.extend([100.0, 101.0, 102.0]);
        let v: Vec<f64> = rho
            .iter()
            .map(|&r| if r < 50.0 { 90.0 - 0.5 * r } else { 10.0 })
            .collect();
        let plain = fit_greenshields(&rho, &v).unwrap();
        let binned = fit_greenshields_binned(&rho, &v, 5.0, 1).unwrap();
        assert!(
            binned.jam_density < plain.jam_density,
            "{binned:?} {plain:?}"
        );
        assert!(matches!(
            fit_greenshields_binned(&rho, &v, 1000.0, 1),
            Err(DataError::TooFewPoints { found: 1, .. })
        ));
    }

    #[test]
    fn bad_inputs_are_rejected_with_a_reason() {
        let e = fit_greenshields(&[1.0, 2.0], &[3.0, 2.0]).unwrap_err();
        assert!(
            matches!(
                e,
                DataError::TooFewPoints {
                    found: 2,
                    needed: 3
                }
            ),
            "{e}"
        );
        let e = fit_greenshields(&[1.0, f64::NAN, 2.0, 3.0], &[3.0, 1.0, f64::INFINITY, 2.0]);
        assert!(matches!(e, Err(DataError::TooFewPoints { found: 2, .. })));
        let e = fit_greenshields(&[1.0, 2.0, 3.0], &[1.0, 2.0, 3.0]).unwrap_err();
        assert!(matches!(e, DataError::NotGreenshields { .. }), "{e}");
        assert!(e.to_string().contains("slope < 0"));
        let e = fit_greenshields(&[1.0, 2.0, 3.0], &[5.0, 5.0, 5.0]).unwrap_err();
        assert!(matches!(e, DataError::NotGreenshields { .. }), "{e}");
        let e = fit_greenshields(&[2.0; 4], &[1.0, 2.0, 3.0, 4.0]).unwrap_err();
        assert!(matches!(e, DataError::DegenerateDensity { .. }), "{e}");
        let e = fit_greenshields(&[1.0; 4], &[1.0; 3]).unwrap_err();
        assert!(matches!(e, DataError::LengthMismatch { .. }), "{e}");
    }
}
