//! Errors of loading and fitting.

use std::path::PathBuf;

use crate::field::{Quantity, Units};

/// Everything that can go wrong reading a data file or fitting a diagram to it.
///
/// Lines and columns are 1-based: the line is the line of the file, the column the position of
/// the value on that line (which is also its matrix column, time bin + 1).
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// The file could not be read (missing, unreadable, not UTF-8).
    #[error("{}: cannot read: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The file holds no numbers at all.
    #[error("{}: line 1, column 1: empty file, expected a matrix of numbers", path.display())]
    Empty {
        /// The file.
        path: PathBuf,
    },
    /// A value is not a number.
    #[error("{}: line {line}, column {column}: `{text}` is not a number", path.display())]
    NotANumber {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// 1-based column (value position on the line).
        column: usize,
        /// The offending text.
        text: String,
    },
    /// A value parsed but is NaN or infinite.
    #[error("{}: line {line}, column {column}: `{text}` is not finite", path.display())]
    NotFinite {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// 1-based column.
        column: usize,
        /// The offending text.
        text: String,
    },
    /// A density, velocity or flow is negative.
    #[error("{}: line {line}, column {column}: `{text}` is a negative {quantity}", path.display())]
    Negative {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// 1-based column.
        column: usize,
        /// The offending text.
        text: String,
        /// What the file holds.
        quantity: Quantity,
    },
    /// A line has a different number of values from the first line.
    #[error(
        "{}: line {line}, column {column}: ragged row, {found} values where line 1 has {expected} (`{text}`)",
        path.display()
    )]
    Ragged {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// First column that is missing or extra (1-based).
        column: usize,
        /// Values on line 1.
        expected: usize,
        /// Values on this line.
        found: usize,
        /// The offending text: the first extra value, or `<end of line>` if values are missing.
        text: String,
    },
    /// The three files of a site do not have the same shape.
    #[error(
        "{}: line {line}, column {column}: shape {found_rows} x {found_cols} differs from {expected_rows} x {expected_cols} of {}",
        path.display(), reference.display()
    )]
    ShapeMismatch {
        /// The file whose shape differs.
        path: PathBuf,
        /// The file it is compared with (the density file).
        reference: PathBuf,
        /// First line present in one file and not the other (1 if only column counts differ).
        line: usize,
        /// First column present in one file and not the other (1 if only row counts differ).
        column: usize,
        /// Rows of the reference.
        expected_rows: usize,
        /// Columns of the reference.
        expected_cols: usize,
        /// Rows of this file.
        found_rows: usize,
        /// Columns of this file.
        found_cols: usize,
    },
    /// A conversion needs a quantity other than the field's, or normalized units lack a reference.
    #[error("cannot convert {quantity} from {from} to {to}: {reason}")]
    Conversion {
        /// The field's quantity.
        quantity: Quantity,
        /// Units of the field.
        from: Units,
        /// Requested units.
        to: Units,
        /// Why not.
        reason: &'static str,
    },
    /// The fit got too few usable (density, velocity) pairs.
    #[error("Greenshields fit: {found} usable (density, velocity) points, need at least {needed}")]
    TooFewPoints {
        /// Finite pairs given.
        found: usize,
        /// The minimum.
        needed: usize,
    },
    /// Density and velocity slices of a fit have different lengths.
    #[error("Greenshields fit: {densities} densities but {velocities} velocities")]
    LengthMismatch {
        /// Number of densities.
        densities: usize,
        /// Number of velocities.
        velocities: usize,
    },
    /// All densities are equal, so the slope is undetermined.
    #[error("Greenshields fit: all densities equal ({density}), the slope is undetermined")]
    DegenerateDensity {
        /// The one density value.
        density: f64,
    },
    /// The regression does not describe a Greenshields law (speed must fall with density, from a
    /// positive free speed).
    #[error(
        "Greenshields fit rejected: v = {intercept} + {slope} rho needs slope < 0 and intercept > 0"
    )]
    NotGreenshields {
        /// Fitted intercept a (the free speed if accepted).
        intercept: f64,
        /// Fitted slope b.
        slope: f64,
    },
}
