//! `ngsim`: measured traffic as space-time fields. It loads matrices in the NGSIM layout (rows
//! are space bins along the direction of travel, row 0 upstream; columns are time bins;
//! whitespace-separated numbers, one matrix row per line), converts them between NGSIM units,
//! SI and normalized units, and fits a Greenshields fundamental diagram to the (density,
//! velocity) pairs by least squares.
//!
//! This crate knows nothing of the simulator, PPO or the network: it reads text files and does
//! arithmetic. Malformed data never panics; every error is a [`DataError`] that names the file,
//! the 1-based line and column, and the offending text.
//!
//! # Units
//! | quantity | NGSIM (as stored) | SI | normalized |
//! |---|---|---|---|
//! | density | veh/ft, all lanes | veh/km (x 3280.84) | rho / rho_jam |
//! | velocity | ft/s | km/h (x 1.09728) | v / V_f |
//! | flow | veh/s, all lanes | veh/h (x 3600) | q / (V_f rho_jam) |
//!
//! Normalized units need a [`Reference`] (free speed in km/h, jam density in veh/km), usually
//! the one fitted by [`fit_greenshields`].
//!
//! # Layout
//! - `error`: [`DataError`], every way loading or fitting can fail.
//! - `field`: [`Field`], [`Quantity`], [`Units`], [`Reference`], [`load_matrix`], conversions.
//! - `site`: [`Site`], the density, velocity and flow fields of one site, of equal shape, and
//!   the shipped sites [`US101`] and [`I80`].
//! - `fit`: [`fit_greenshields`] (every bin one pair, equally weighted: the default),
//!   [`fit_greenshields_binned`] (density-binned means, equally weighted) and [`GreenshieldsFit`].

mod error;
mod field;
mod fit;
mod site;

pub use error::DataError;
pub use field::{
    FLOW_VEH_PER_S_TO_VEH_PER_H, FT_PER_S_TO_KM_PER_H, FT_TO_M, Field, Quantity, Reference, Units,
    VEH_PER_FT_TO_VEH_PER_KM, load_matrix,
};
pub use fit::{GreenshieldsFit, MIN_FIT_POINTS, fit_greenshields, fit_greenshields_binned};
pub use site::{I80, Site, SiteSpec, US101};
