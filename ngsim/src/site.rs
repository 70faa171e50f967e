//! A site: the density, velocity and flow fields of one road, checked to have one shape.

use std::path::{Path, PathBuf};

use crate::error::DataError;
use crate::field::{FT_TO_M, Field, Quantity, Units, load_matrix};
use crate::fit::{GreenshieldsFit, fit_greenshields, fit_greenshields_binned};

/// How to find and read a site's three files in a directory.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SiteSpec {
    /// Short name, e.g. "us101".
    pub name: &'static str,
    /// File prefix: the files are `{prefix}_{Density,Velocity,Flow}_Data.txt`.
    pub prefix: &'static str,
    /// Space bin in metres.
    pub dx_m: f64,
    /// Time bin in seconds.
    pub dt_s: f64,
    /// The (rows, cols) the shipped files have, per the data README.
    pub shape: (usize, usize),
}

/// US-101 (Los Angeles), 07:50-08:35: 104 space bins of 20 ft by 540 time bins of 5 s.
pub const US101: SiteSpec = SiteSpec {
    name: "us101",
    prefix: "NGSIM_US101",
    dx_m: 20.0 * FT_TO_M,
    dt_s: 5.0,
    shape: (104, 540),
};

/// I-80 (Emeryville), 16:00-16:15 (files named US80): 81 space bins of 20 ft by 180 of 5 s.
pub const I80: SiteSpec = SiteSpec {
    name: "i80",
    prefix: "NGSIM_US80_4pm",
    dx_m: 20.0 * FT_TO_M,
    dt_s: 5.0,
    shape: (81, 180),
};

/// The three measured fields of one site, in NGSIM units as loaded, all of one shape.
#[derive(Debug, Clone, PartialEq)]
pub struct Site {
    /// Short name.
    pub name: String,
    /// Density, veh/ft over all lanes.
    pub density: Field,
    /// Velocity, ft/s.
    pub velocity: Field,
    /// Flow, veh/s over all lanes.
    pub flow: Field,
}

impl Site {
    /// Loads the site `spec` from `dir`.
    pub fn load(dir: impl AsRef<Path>, spec: &SiteSpec) -> Result<Site, DataError> {
        let dir = dir.as_ref();
        let file = |q: &str| dir.join(format!("{}_{q}_Data.txt", spec.prefix));
        Site::load_files(
            spec.name,
            &file("Density"),
            &file("Velocity"),
            &file("Flow"),
            spec.dx_m,
            spec.dt_s,
        )
    }

    /// Loads a site from three files in NGSIM units with the given bin sizes, and checks that
    /// velocity and flow have the shape of the density.
    pub fn load_files(
        name: &str,
        density: &Path,
        velocity: &Path,
        flow: &Path,
        dx_m: f64,
        dt_s: f64,
    ) -> Result<Site, DataError> {
        let load = |p, q| load_matrix(p, q, Units::Ngsim, dx_m, dt_s);
        let rho = load(density, Quantity::Density)?;
        let v = load(velocity, Quantity::Velocity)?;
        let q = load(flow, Quantity::Flow)?;
        same_shape(density, &rho, velocity, &v)?;
        same_shape(density, &rho, flow, &q)?;
        Ok(Site {
            name: name.to_string(),
            density: rho,
            velocity: v,
            flow: q,
        })
    }

    /// (rows, cols) of the site's fields.
    pub fn shape(&self) -> (usize, usize) {
        (self.density.rows, self.density.cols)
    }

    /// The Greenshields fit in SI (km/h, veh/km, veh/h) over every space-time bin, each bin one
    /// equally weighted (density, velocity) pair.
    pub fn fit_greenshields(&self) -> Result<GreenshieldsFit, DataError> {
        let rho = self.density.to_si()?;
        let v = self.velocity.to_si()?;
        fit_greenshields(&rho.values, &v.values)
    }

    /// The binned Greenshields fit in SI: mean (density, speed) per density bin of
    /// `bin_veh_per_km` veh/km holding at least `min_count` space-time bins, each density bin
    /// weighted equally (see [`fit_greenshields_binned`]).
    pub fn fit_greenshields_binned(
        &self,
        bin_veh_per_km: f64,
        min_count: usize,
    ) -> Result<GreenshieldsFit, DataError> {
        let rho = self.density.to_si()?;
        let v = self.velocity.to_si()?;
        fit_greenshields_binned(&rho.values, &v.values, bin_veh_per_km, min_count)
    }
}

fn same_shape(
    reference: &Path,
    expected: &Field,
    path: &Path,
    found: &Field,
) -> Result<(), DataError> {
    if (expected.rows, expected.cols) == (found.rows, found.cols) {
        return Ok(());
    }
    let (line, column) = if expected.rows != found.rows {
        (expected.rows.min(found.rows) + 1, 1)
    } else {
        (1, expected.cols.min(found.cols) + 1)
    };
    Err(DataError::ShapeMismatch {
        path: PathBuf::from(path),
        reference: PathBuf::from(reference),
        line,
        column,
        expected_rows: expected.rows,
        expected_cols: expected.cols,
        found_rows: found.rows,
        found_cols: found.cols,
    })
}
