//! PNG figures drawn on the server with plotters: no browser, no Python, no network.
//!
//! Text is rendered with DejaVu Sans, embedded in the binary (`assets/DejaVuSans.ttf`, Bitstream
//! Vera licence, `assets/DejaVuSans-LICENSE.txt`), so figures look the same on a bare container.

use std::path::Path;
use std::sync::Once;

use plotters::prelude::*;
use plotters::style::FontStyle;

static FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");
static REGISTER: Once = Once::new();

/// Errors while drawing a figure.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// The data cannot be drawn (empty, ragged, or not finite).
    #[error("cannot draw {figure}: {reason}")]
    BadData {
        /// Which figure.
        figure: &'static str,
        /// What is wrong with the data.
        reason: String,
    },
    /// plotters failed (usually writing the file).
    #[error("drawing {path}: {message}")]
    Draw {
        /// The output file.
        path: String,
        /// plotters' message.
        message: String,
    },
}

/// Registers the embedded font (once); every figure calls it before drawing (this crate's, and
/// those drawn with plotters elsewhere, such as `learner fit-fd`'s).
pub fn register_font() {
    REGISTER.call_once(|| {
        // The font is compiled in, so failing to parse it is a build defect, not a user error;
        // plotters then falls back to drawing no text, which keeps the figure usable.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

/// A space-time field to draw: `values[i][j]` is the value at time `times[i]` in cell `j`.
pub struct TimeSpace<'a> {
    /// Sample times (strictly increasing).
    pub times: &'a [f64],
    /// Cell centres along the road.
    pub positions: &'a [f64],
    /// `[time][cell]` values.
    pub values: &'a [Vec<f64>],
    /// Colour scale: values at or below `lo` get the first colour, at or above `hi` the last.
    pub range: (f64, f64),
    /// Road length (the y axis runs from 0 to this).
    pub length: f64,
    /// Label of the colour bar (for example "density [veh/km]").
    pub value_label: &'a str,
    /// The entrance queue at each saved time (vehicles, the values' density x length units), if
    /// the road has one: drawn below x = 0 as the length it would occupy at the jam density
    /// `range.1`, in the jam colour.
    pub queue: Option<&'a [f64]>,
}

/// One trajectory to draw over the field: (t, position) samples.
pub struct Trajectory<'a> {
    /// Label in the legend, e.g. "AV 0" (the first vehicle trajectory's label stands for all of
    /// them; an empty label has no entry).
    pub label: String,
    /// Samples in time order.
    pub points: &'a [(f64, f64)],
    /// An AV (a thick white or black line) or a human-driven vehicle (a thin grey line, drawn
    /// under the AVs: the picture of Stern et al. 2018 and Flow).
    pub vehicle: bool,
}

/// Maps u in [0, 1] to a perceptually ordered colour (the "turbo"-like ramp traffic engineers
/// read as free flow = blue/green, jam = red), by linear interpolation of a short table.
pub fn colormap(u: f64) -> RGBColor {
    const STOPS: [(f64, (u8, u8, u8)); 6] = [
        (0.0, (48, 18, 59)),
        (0.2, (40, 120, 240)),
        (0.4, (30, 210, 160)),
        (0.6, (200, 230, 40)),
        (0.8, (250, 130, 20)),
        (1.0, (122, 4, 3)),
    ];
    let u = if u.is_finite() {
        u.clamp(0.0, 1.0)
    } else {
        0.0
    };
    for w in STOPS.windows(2) {
        let (u0, c0) = w[0];
        let (u1, c1) = w[1];
        if u <= u1 {
            let s = (u - u0) / (u1 - u0);
            let lerp = |a: u8, b: u8| (a as f64 + s * (b as f64 - a as f64)).round() as u8;
            return RGBColor(lerp(c0.0, c1.0), lerp(c0.1, c1.1), lerp(c0.2, c1.2));
        }
    }
    let c = STOPS[STOPS.len() - 1].1;
    RGBColor(c.0, c.1, c.2)
}

fn check(field: &TimeSpace<'_>, figure: &'static str) -> Result<(), PlotError> {
    let bad = |reason: String| PlotError::BadData { figure, reason };
    if field.times.len() < 2 {
        return Err(bad(format!(
            "need at least 2 saved times, got {}",
            field.times.len()
        )));
    }
    if field.positions.is_empty() {
        return Err(bad("no cells".into()));
    }
    if field.values.len() != field.times.len() {
        return Err(bad(format!(
            "{} rows of values for {} times",
            field.values.len(),
            field.times.len()
        )));
    }
    if let Some((i, row)) = field
        .values
        .iter()
        .enumerate()
        .find(|(_, r)| r.len() != field.positions.len())
    {
        return Err(bad(format!(
            "row {i} has {} values, expected {}",
            row.len(),
            field.positions.len()
        )));
    }
    let (lo, hi) = field.range;
    if !(lo.is_finite() && hi.is_finite() && hi > lo) {
        return Err(bad(format!(
            "colour range [{lo}, {hi}] is empty or not finite"
        )));
    }
    Ok(())
}

/// Draws a time-space diagram (time on x, position on y, labelled colour bar) with the given
/// trajectories over it, to a PNG of `width` x `height` pixels.
pub fn time_space_png(
    path: &Path,
    title: &str,
    field: &TimeSpace<'_>,
    trajectories: &[Trajectory<'_>],
    size: (u32, u32),
) -> Result<(), PlotError> {
    check(field, "time-space diagram")?;
    register_font();
    let draw_err = |e: &dyn std::fmt::Display| PlotError::Draw {
        path: path.display().to_string(),
        message: e.to_string(),
    };
    let root = BitMapBackend::new(path, size).into_drawing_area();
    draw_time_space(&root, title, field, trajectories, size).map_err(|e| draw_err(&e))
}

/// [`time_space_png`] into memory: the same picture as `height x width x 3` RGB bytes (row-major,
/// top row first), e.g. for a Gymnasium `render()`.
pub fn time_space_rgb(
    title: &str,
    field: &TimeSpace<'_>,
    trajectories: &[Trajectory<'_>],
    size: (u32, u32),
) -> Result<Vec<u8>, PlotError> {
    check(field, "time-space diagram")?;
    register_font();
    let mut buf = vec![0u8; size.0 as usize * size.1 as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut buf, size).into_drawing_area();
        draw_time_space(&root, title, field, trajectories, size).map_err(|e| PlotError::Draw {
            path: "(memory)".into(),
            message: e,
        })?;
    }
    Ok(buf)
}

fn draw_time_space(
    root: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    title: &str,
    field: &TimeSpace<'_>,
    trajectories: &[Trajectory<'_>],
    size: (u32, u32),
) -> Result<(), String> {
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let (main, bar) = root.split_horizontally(size.0.saturating_sub(110));
    draw_field(&main, title, field, trajectories, ("time", "position"))?;
    draw_colour_bar(&bar, field.range, field.value_label)?;
    root.present().map_err(|e| e.to_string())?;
    Ok(())
}

/// Draws two time-space diagrams side by side with one colour scale (both panels' `range` must
/// be equal), e.g. a measured and a simulated field; `axes` labels time and position.
pub fn time_space_pair_png(
    path: &Path,
    panels: [(&str, &TimeSpace<'_>); 2],
    axes: (&str, &str),
    size: (u32, u32),
) -> Result<(), PlotError> {
    for (_, f) in &panels {
        check(f, "time-space pair")?;
    }
    if panels[0].1.range != panels[1].1.range {
        return Err(PlotError::BadData {
            figure: "time-space pair",
            reason: format!(
                "colour ranges differ: {:?} and {:?}",
                panels[0].1.range, panels[1].1.range
            ),
        });
    }
    register_font();
    let draw_err = |e: &dyn std::fmt::Display| PlotError::Draw {
        path: path.display().to_string(),
        message: e.to_string(),
    };
    let root = BitMapBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE).map_err(|e| draw_err(&e))?;
    let (main, bar) = root.split_horizontally(size.0.saturating_sub(110));
    let (left, right) = main.split_horizontally(size.0.saturating_sub(110) / 2);
    for ((title, field), area) in panels.iter().zip([&left, &right]) {
        draw_field(area, title, field, &[], axes).map_err(|e| draw_err(&e))?;
    }
    let f = panels[0].1;
    draw_colour_bar(&bar, f.range, f.value_label).map_err(|e| draw_err(&e))?;
    root.present().map_err(|e| draw_err(&e))?;
    Ok(())
}

/// The heatmap of one field (time on x, position on y) with trajectories over it.
fn draw_field<DB: DrawingBackend>(
    main: &DrawingArea<DB, plotters::coord::Shift>,
    title: &str,
    field: &TimeSpace<'_>,
    trajectories: &[Trajectory<'_>],
    axes: (&str, &str),
) -> Result<(), String> {
    let draw_err = |e: &dyn std::fmt::Display| e.to_string();
    let t0 = field.times[0];
    let t1 = *field.times.last().unwrap_or(&t0);
    // The queue strip: a queue of q vehicles is drawn as the length q / rho_jam below x = 0.
    let jam = field.range.1;
    let queue = field
        .queue
        .filter(|q| q.len() == field.times.len() && q.iter().any(|&v| v > 0.0));
    let q_len = queue.map_or(0.0, |q| {
        q.iter().fold(0.0f64, |m, &v| m.max(v)) / jam.max(f64::MIN_POSITIVE)
    });
    let y0 = if queue.is_some() {
        -q_len.max(0.03 * field.length)
    } else {
        0.0
    };
    let mut chart = ChartBuilder::on(main)
        .caption(title, ("sans-serif", 20))
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(55)
        .build_cartesian_2d(t0..t1, y0..field.length)
        .map_err(|e| draw_err(&e))?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc(axes.0)
        .y_desc(axes.1)
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(|e| draw_err(&e))?;

    // Each sample is a rectangle spanning half-way to its neighbours in time and space, so
    // uneven saving intervals and cell sizes are drawn as they are.
    let (lo, hi) = field.range;
    let nt = field.times.len();
    let nx = field.positions.len();
    let edge = |v: &[f64], i: usize, lower: f64, upper: f64| -> (f64, f64) {
        let a = if i == 0 {
            lower
        } else {
            0.5 * (v[i - 1] + v[i])
        };
        let b = if i + 1 == v.len() {
            upper
        } else {
            0.5 * (v[i] + v[i + 1])
        };
        (a, b)
    };
    chart
        .draw_series((0..nt).flat_map(|i| {
            let (ta, tb) = edge(field.times, i, t0, t1);
            (0..nx).map(move |j| {
                let (xa, xb) = edge(field.positions, j, 0.0, field.length);
                let u = (field.values[i][j] - lo) / (hi - lo);
                Rectangle::new([(ta, xa), (tb, xb)], colormap(u).filled())
            })
        }))
        .map_err(|e| draw_err(&e))?;

    let mut labelled = !trajectories.is_empty();
    if let Some(q) = queue {
        let jam_colour = colormap(1.0);
        chart
            .draw_series((0..nt).map(|i| {
                let (ta, tb) = edge(field.times, i, t0, t1);
                Rectangle::new([(ta, -q[i] / jam), (tb, 0.0)], jam_colour.filled())
            }))
            .map_err(|e| draw_err(&e))?
            .label("entrance queue (below x = 0, at jam density)")
            .legend(move |(x, y)| {
                Rectangle::new([(x, y - 5), (x + 20, y + 5)], jam_colour.filled())
            });
        chart
            .draw_series(LineSeries::new(
                [(t0, 0.0), (t1, 0.0)],
                BLACK.stroke_width(1),
            ))
            .map_err(|e| draw_err(&e))?;
        labelled = true;
    }

    // Vehicles first (thin, grey, one legend entry), the AVs over them.
    let mut vehicle_labelled = false;
    let mut order: Vec<&Trajectory<'_>> = trajectories.iter().filter(|t| t.vehicle).collect();
    order.extend(trajectories.iter().filter(|t| !t.vehicle));
    let mut av = 0;
    for traj in order {
        let (colour, width) = if traj.vehicle {
            (RGBColor(60, 60, 60).mix(0.55), 1)
        } else {
            av += 1;
            (if av % 2 == 1 { WHITE } else { BLACK }.mix(1.0), 2)
        };
        // A trajectory on a ring wraps around; break the line where it jumps back.
        let mut segments: Vec<Vec<(f64, f64)>> = vec![Vec::new()];
        for w in traj.points.windows(2) {
            if segments.last().is_some_and(|s| s.is_empty()) {
                segments.last_mut().unwrap().push(w[0]);
            }
            if (w[1].1 - w[0].1).abs() > 0.5 * field.length {
                segments.push(Vec::new());
            } else {
                segments.last_mut().unwrap().push(w[1]);
            }
        }
        for (s, seg) in segments.into_iter().enumerate() {
            let series = chart
                .draw_series(LineSeries::new(seg, colour.stroke_width(width)))
                .map_err(|e| draw_err(&e))?;
            let first_of_kind = if traj.vehicle {
                !std::mem::replace(&mut vehicle_labelled, true)
            } else {
                true
            };
            if s == 0 && first_of_kind && !traj.label.is_empty() {
                series.label(traj.label.clone()).legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(width))
                });
            }
        }
    }
    if labelled {
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.7))
            .border_style(BLACK)
            .label_font(("sans-serif", 13))
            .position(SeriesLabelPosition::UpperLeft)
            .draw()
            .map_err(|e| draw_err(&e))?;
    }

    Ok(())
}

/// The colour bar of a time-space diagram: 100 bands from lo to hi with a labelled axis.
fn draw_colour_bar<DB: DrawingBackend>(
    bar: &DrawingArea<DB, plotters::coord::Shift>,
    (lo, hi): (f64, f64),
    value_label: &str,
) -> Result<(), String> {
    let draw_err = |e: &dyn std::fmt::Display| e.to_string();
    let mut cb = ChartBuilder::on(bar)
        .margin_top(40)
        .margin_bottom(50)
        .margin_right(10)
        .y_label_area_size(45)
        .build_cartesian_2d(0.0..1.0, lo..hi)
        .map_err(|e| draw_err(&e))?;
    cb.configure_mesh()
        .disable_mesh()
        .disable_x_axis()
        .y_desc(value_label)
        .label_style(("sans-serif", 13))
        .draw()
        .map_err(|e| draw_err(&e))?;
    let bands = 100;
    cb.draw_series((0..bands).map(|b| {
        let a = lo + (hi - lo) * b as f64 / bands as f64;
        let c = lo + (hi - lo) * (b + 1) as f64 / bands as f64;
        Rectangle::new(
            [(0.0, a), (1.0, c)],
            colormap((b as f64 + 0.5) / bands as f64).filled(),
        )
    }))
    .map_err(|e| draw_err(&e))?;
    Ok(())
}

/// One line of a [`line_chart_png`]: (x, y) points and, optionally, a shaded band (x, lo, hi)
/// drawn under it (for example the spread over training seeds).
pub struct Line<'a> {
    /// Legend label.
    pub label: String,
    /// Points in x order.
    pub points: &'a [(f64, f64)],
    /// Optional band around the line, in x order.
    pub band: Option<&'a [(f64, f64, f64)]>,
}

/// A few distinguishable colours for lines.
pub const PALETTE: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
];

/// Axis tick text: `250k`, `1.5M` for large values, else at most three decimals.
fn tick_label(x: f64) -> String {
    let a = x.abs();
    if a >= 1e6 {
        format!("{}M", (x / 1e6 * 100.0).round() / 100.0)
    } else if a >= 1e4 {
        format!("{}k", (x / 1e3 * 10.0).round() / 10.0)
    } else {
        format!("{}", (x * 1000.0).round() / 1000.0)
    }
}

/// Draws line series (with optional bands) on common axes, with a legend, to a PNG.
pub fn line_chart_png(
    path: &Path,
    title: &str,
    axes: (&str, &str),
    lines: &[Line<'_>],
    size: (u32, u32),
) -> Result<(), PlotError> {
    let bad = |reason: String| PlotError::BadData {
        figure: "line chart",
        reason,
    };
    let all = lines
        .iter()
        .flat_map(|l| {
            l.points.iter().copied().chain(
                l.band
                    .unwrap_or(&[])
                    .iter()
                    .flat_map(|&(x, lo, hi)| [(x, lo), (x, hi)]),
            )
        })
        .filter(|(x, y)| x.is_finite() && y.is_finite());
    let (mut x0, mut x1, mut y0, mut y1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for (x, y) in all {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if !(x0.is_finite() && y0.is_finite()) {
        return Err(bad("no finite points".into()));
    }
    if x1 <= x0 {
        x1 = x0 + 1.0;
    }
    let pad = if y1 > y0 { 0.05 * (y1 - y0) } else { 0.5 };
    let (y0, y1) = (y0 - pad, y1 + pad);
    register_font();
    let draw_err = |e: &dyn std::fmt::Display| PlotError::Draw {
        path: path.display().to_string(),
        message: e.to_string(),
    };
    let root = BitMapBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE).map_err(|e| draw_err(&e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(|e| draw_err(&e))?;
    chart
        .configure_mesh()
        .x_desc(axes.0)
        .y_desc(axes.1)
        .x_label_formatter(&|x| tick_label(*x))
        .label_style(("sans-serif", 14))
        .light_line_style(WHITE.mix(0.0))
        .draw()
        .map_err(|e| draw_err(&e))?;
    for (k, line) in lines.iter().enumerate() {
        let colour = PALETTE[k % PALETTE.len()];
        if let Some(band) = line.band.filter(|b| b.len() >= 2) {
            let mut poly: Vec<(f64, f64)> = band.iter().map(|&(x, _, hi)| (x, hi)).collect();
            poly.extend(band.iter().rev().map(|&(x, lo, _)| (x, lo)));
            chart
                .draw_series(std::iter::once(Polygon::new(
                    poly,
                    colour.mix(0.2).filled(),
                )))
                .map_err(|e| draw_err(&e))?;
        }
        let pts: Vec<(f64, f64)> = line
            .points
            .iter()
            .copied()
            .filter(|(x, y)| x.is_finite() && y.is_finite())
            .collect();
        chart
            .draw_series(LineSeries::new(pts, colour.stroke_width(2)))
            .map_err(|e| draw_err(&e))?
            .label(line.label.clone())
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
            });
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font(("sans-serif", 13))
        .position(SeriesLabelPosition::LowerRight)
        .draw()
        .map_err(|e| draw_err(&e))?;
    root.present().map_err(|e| draw_err(&e))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn colormap_is_clamped_and_ordered_at_the_ends() {
        assert_eq!(colormap(-1.0), colormap(0.0));
        assert_eq!(colormap(2.0), colormap(1.0));
        assert_eq!(colormap(f64::NAN), colormap(0.0));
        assert_ne!(colormap(0.0), colormap(1.0));
    }

    #[test]
    fn line_chart_draws_bands_and_rejects_empty_data() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("lines.png");
        let pts = [(0.0, 1.0), (50_000.0, 2.0), (100_000.0, 1.5)];
        let band = [(0.0, 0.5, 1.5), (50_000.0, 1.5, 2.5), (100_000.0, 1.0, 2.0)];
        let lines = [Line {
            label: "a".into(),
            points: &pts,
            band: Some(&band),
        }];
        line_chart_png(&path, "t", ("x", "y"), &lines, (400, 300)).unwrap();
        assert_eq!(&std::fs::read(&path).unwrap()[1..4], b"PNG");
        let empty = [Line {
            label: "e".into(),
            points: &[],
            band: None,
        }];
        let err = line_chart_png(&path, "t", ("x", "y"), &empty, (400, 300)).unwrap_err();
        assert!(err.to_string().contains("no finite points"), "{err}");
        assert_eq!(tick_label(250_000.0), "250k");
        assert_eq!(tick_label(0.25), "0.25");
    }

    #[test]
    fn draws_a_png_and_rejects_ragged_data() {
        let dir = tempfile::tempdir().unwrap();
        let times = [0.0, 0.5, 1.0];
        let positions = [0.25, 0.75];
        let values = vec![vec![0.1, 0.9], vec![0.5, 0.5], vec![0.9, 0.1]];
        let field = TimeSpace {
            times: &times,
            positions: &positions,
            values: &values,
            range: (0.0, 1.0),
            length: 1.0,
            value_label: "density",
            queue: None,
        };
        let traj = [(0.0, 0.1), (0.5, 0.3), (1.0, 0.6)];
        let path = dir.path().join("ts.png");
        time_space_png(
            &path,
            "test",
            &field,
            &[Trajectory {
                label: "AV 0".into(),
                points: &traj,
                vehicle: false,
            }],
            (500, 300),
        )
        .unwrap();
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(&bytes[1..4], b"PNG");

        let ragged = vec![vec![0.1, 0.9], vec![0.5], vec![0.9, 0.1]];
        let bad = TimeSpace {
            values: &ragged,
            ..field
        };
        let err = time_space_png(&path, "t", &bad, &[], (500, 300)).unwrap_err();
        assert!(err.to_string().contains("row 1 has 1 values"), "{err}");
    }
}
