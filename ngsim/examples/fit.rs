//! Loads every known NGSIM site in a directory and prints its shape and Greenshields fits (SI):
//! the plain fit (every space-time bin one equally weighted pair) and the binned one (mean speed
//! per 10 veh/km density bin holding at least 20 space-time bins, each density bin weighted
//! equally).
//!
//! `cargo run -p ngsim --example fit [-- DIR]` (default: the repository's `data/ngsim/`)

use std::process::ExitCode;

use ngsim::{DataError, GreenshieldsFit, I80, Site, US101};

/// Width of a density bin of the binned fit, veh/km (all lanes).
const BIN_VEH_PER_KM: f64 = 10.0;
/// Fewest space-time bins a density bin needs to enter the binned fit.
const MIN_COUNT: usize = 20;

fn line(kind: &str, fit: &GreenshieldsFit) -> String {
    format!(
        "  {kind:7} V_f {:6.1} km/h  rho_jam {:6.1} veh/km  capacity {:5.0} veh/h  \
         RMSE {:5.2} km/h  R^2 {:.3}",
        fit.free_speed, fit.jam_density, fit.capacity, fit.rmse, fit.r_squared
    )
}

fn report(site: &Site) -> Result<(), DataError> {
    let (rows, cols) = site.shape();
    let plain = site.fit_greenshields()?;
    let binned = site.fit_greenshields_binned(BIN_VEH_PER_KM, MIN_COUNT)?;
    println!("{}: {rows} x {cols} ({} bins)", site.name, plain.points);
    println!("{}", line("plain", &plain));
    println!("{}", line("binned", &binned));
    Ok(())
}

fn main() -> ExitCode {
    // The data vendored into the repository, unless a directory is given.
    let dir = std::env::args()
        .nth(1)
        .unwrap_or_else(|| concat!(env!("CARGO_MANIFEST_DIR"), "/../data/ngsim").to_string());
    let mut failed = false;
    for spec in [US101, I80] {
        if let Err(e) = Site::load(&dir, &spec).and_then(|site| report(&site)) {
            eprintln!("{}: {e}", spec.name);
            failed = true;
        }
    }
    if failed {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    }
}
