//! `learner fit-fd`: fits a Greenshields fundamental diagram to a measured NGSIM site, prints
//! its parameters and draws it.
//!
//! The fit is `ngsim`'s least squares of speed on density over every space-time bin (docs/ngsim.md,
//! "Fit method"): v = V_f (1 - rho / rho_jam), capacity V_f rho_jam / 4 at rho_c = rho_jam / 2,
//! residual = the speed RMSE. The figure (PNG) has two panels: measured (density, flow) with the
//! fitted parabola q = V_f rho (1 - rho / rho_jam), and measured (density, speed) with the fitted
//! line; every space-time bin is one point, in SI units (veh/km, veh/h, km/h, all lanes).

use std::path::{Path, PathBuf};

use ngsim::{GreenshieldsFit, Site, SiteSpec};
use plotters::prelude::*;

use crate::UsageError;
use run::plot::{self, PlotError};
use run::scenario::{BINNED_FIT_MIN_COUNT, BINNED_FIT_WIDTH};

/// Flags of `learner fit-fd`.
#[derive(clap::Args, Debug, Clone)]
pub struct FitFdArgs {
    /// A directory holding the site's three NGSIM files, or the three files themselves in the
    /// order density, velocity, flow (NGSIM units: veh/ft, ft/s, veh/s).
    #[arg(long, num_args = 1..=3, required = true)]
    pub data: Vec<PathBuf>,
    /// The site: `us101` or `i80` (file prefix in a directory, and the 20 ft x 5 s bins).
    #[arg(long, default_value = "us101")]
    pub site: String,
    /// `plain` (least squares on every bin, the default) or `binned` (density-bin means).
    #[arg(long, default_value = "plain")]
    pub method: String,
    /// Draw the fundamental diagram to this PNG.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// The site layout of a `--site` name.
pub fn site_spec(name: &str) -> Result<SiteSpec, UsageError> {
    match name {
        "us101" => Ok(ngsim::US101),
        "i80" => Ok(ngsim::I80),
        other => Err(UsageError(format!("--site {other}: expected us101 or i80"))),
    }
}

/// Loads the site named by `--data` and `--site`.
pub fn load_site(data: &[PathBuf], spec: &SiteSpec) -> anyhow::Result<Site> {
    match data {
        [dir] if dir.is_dir() => Ok(Site::load(dir, spec)?),
        [one] => Err(UsageError(format!(
            "--data {}: expected a directory holding {}_{{Density,Velocity,Flow}}_Data.txt, or three files (density, velocity, flow)",
            one.display(),
            spec.prefix
        ))
        .into()),
        [d, v, q] => Ok(Site::load_files(
            spec.name, d, v, q, spec.dx_m, spec.dt_s,
        )?),
        _ => Err(UsageError(format!(
            "--data: got {} paths, expected a directory or three files (density, velocity, flow)",
            data.len()
        ))
        .into()),
    }
}

/// Fits the site by `method` (`plain` or `binned`).
pub fn fit(site: &Site, method: &str) -> anyhow::Result<GreenshieldsFit> {
    match method {
        "plain" => Ok(site.fit_greenshields()?),
        "binned" => Ok(site.fit_greenshields_binned(BINNED_FIT_WIDTH, BINNED_FIT_MIN_COUNT)?),
        other => Err(UsageError(format!("--method {other}: expected plain or binned")).into()),
    }
}

/// The parameter lines `learner fit-fd` prints.
pub fn describe(site: &Site, method: &str, fit: &GreenshieldsFit) -> String {
    let (rows, cols) = site.shape();
    format!(
        "{}: {} points ({rows} space x {cols} time bins), Greenshields fit `{method}` (least squares of speed on density)\n\
         free speed V_f      {:.2} km/h\n\
         jam density rho_jam {:.2} veh/km\n\
         capacity            {:.0} veh/h at rho_c = {:.2} veh/km\n\
         residual (RMSE)     {:.3} km/h (R^2 {:.3})\n",
        site.name,
        fit.points,
        fit.free_speed,
        fit.jam_density,
        fit.capacity,
        fit.jam_density / 2.0,
        fit.rmse,
        fit.r_squared
    )
}

/// Runs `learner fit-fd`.
pub fn run(args: &FitFdArgs) -> anyhow::Result<()> {
    let spec = site_spec(&args.site)?;
    let site = load_site(&args.data, &spec)?;
    let fitted = fit(&site, &args.method)?;
    print!("{}", describe(&site, &args.method, &fitted));
    if let Some(out) = &args.out {
        if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent)?;
        }
        let title = format!("{}: fundamental diagram ({} fit)", site.name, args.method);
        fundamental_diagram_png(out, &title, &site, &fitted, (1100, 460))?;
        println!("wrote {}", out.display());
    }
    Ok(())
}

/// Draws the two panels (density-flow, density-speed) of the measured site with the fit.
pub fn fundamental_diagram_png(
    path: &Path,
    title: &str,
    site: &Site,
    fit: &GreenshieldsFit,
    size: (u32, u32),
) -> Result<(), PlotError> {
    let bad = |reason: String| PlotError::BadData {
        figure: "fundamental diagram",
        reason,
    };
    let si = |f: &ngsim::Field| f.to_si().map_err(|e| bad(e.to_string()));
    let (rho, v, q) = (si(&site.density)?, si(&site.velocity)?, si(&site.flow)?);
    if rho.values.is_empty() {
        return Err(bad("no bins".into()));
    }
    let max = |x: &[f64]| x.iter().copied().fold(0.0_f64, f64::max);
    let rho_hi = max(&rho.values).max(fit.jam_density) * 1.05;
    let q_hi = max(&q.values).max(fit.capacity) * 1.08;
    let v_hi = max(&v.values).max(fit.free_speed) * 1.08;
    plot::register_font();
    let draw_err = |e: &dyn std::fmt::Display| PlotError::Draw {
        path: path.display().to_string(),
        message: e.to_string(),
    };
    let root = BitMapBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE).map_err(|e| draw_err(&e))?;
    let root = root
        .titled(title, ("sans-serif", 20))
        .map_err(|e| draw_err(&e))?;
    let (left, right) = root.split_horizontally(size.0 / 2);
    let dots = plot::PALETTE[0].mix(0.12);
    let curve = plot::PALETTE[1];
    let n = fit.points;
    let fitted_q = |r: f64| fit.free_speed * r * (1.0 - r / fit.jam_density);
    let panels: [(&DrawingArea<_, _>, &str, f64, &[f64]); 2] = [
        (&left, "flow [veh/h]", q_hi, &q.values),
        (&right, "speed [km/h]", v_hi, &v.values),
    ];
    for (k, (area, y_desc, y_hi, ys)) in panels.into_iter().enumerate() {
        let mut chart = ChartBuilder::on(area)
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..rho_hi, 0.0..y_hi)
            .map_err(|e| draw_err(&e))?;
        chart
            .configure_mesh()
            .x_desc("density [veh/km]")
            .y_desc(y_desc)
            .label_style(("sans-serif", 14))
            .light_line_style(WHITE.mix(0.0))
            .draw()
            .map_err(|e| draw_err(&e))?;
        chart
            .draw_series(
                rho.values
                    .iter()
                    .zip(ys.iter())
                    .map(|(&x, &y)| Circle::new((x, y), 1, dots.filled())),
            )
            .map_err(|e| draw_err(&e))?
            .label(format!("measured ({n} bins)"))
            .legend(move |(x, y)| Circle::new((x + 10, y), 3, plot::PALETTE[0].filled()));
        let line: Vec<(f64, f64)> = (0..=200)
            .map(|i| {
                let r = fit.jam_density * i as f64 / 200.0;
                (r, if k == 0 { fitted_q(r) } else { fit.speed(r) })
            })
            .collect();
        let label = if k == 0 {
            format!(
                "q = V_f rho (1 - rho/rho_jam), capacity {:.0} veh/h",
                fit.capacity
            )
        } else {
            format!(
                "v = {:.1} (1 - rho/{:.1}), RMSE {:.2} km/h",
                fit.free_speed, fit.jam_density, fit.rmse
            )
        };
        chart
            .draw_series(LineSeries::new(line, curve.stroke_width(3)))
            .map_err(|e| draw_err(&e))?
            .label(label)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], curve.stroke_width(3))
            });
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 13))
            .position(SeriesLabelPosition::UpperRight)
            .draw()
            .map_err(|e| draw_err(&e))?;
    }
    root.present().map_err(|e| draw_err(&e))?;
    Ok(())
}
