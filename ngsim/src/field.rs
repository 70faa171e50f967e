//! Space-time fields: the matrix, its quantity and units, loading and unit conversion.

use std::fmt;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::DataError;

/// Metres in a foot (exact).
pub const FT_TO_M: f64 = 0.3048;
/// veh/ft to veh/km: 1000 / 0.3048.
pub const VEH_PER_FT_TO_VEH_PER_KM: f64 = 1000.0 / FT_TO_M;
/// ft/s to km/h: 0.3048 * 3.6.
pub const FT_PER_S_TO_KM_PER_H: f64 = FT_TO_M * 3.6;
/// veh/s to veh/h.
pub const FLOW_VEH_PER_S_TO_VEH_PER_H: f64 = 3600.0;

/// What a field measures.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Quantity {
    /// Vehicles per unit length, summed over all lanes.
    Density,
    /// Mean speed.
    Velocity,
    /// Vehicles per unit time, summed over all lanes.
    Flow,
}

impl fmt::Display for Quantity {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Quantity::Density => "density",
            Quantity::Velocity => "velocity",
            Quantity::Flow => "flow",
        })
    }
}

/// The unit system of a field's values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Units {
    /// As NGSIM stores them: veh/ft, ft/s, veh/s.
    Ngsim,
    /// veh/km, km/h, veh/h (the units traffic engineers quote; "SI" in the loose sense).
    Si,
    /// Dimensionless: rho / rho_jam, v / V_f, q / (V_f rho_jam), given a [`Reference`].
    Normalized,
}

impl fmt::Display for Units {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Units::Ngsim => "NGSIM units",
            Units::Si => "SI units",
            Units::Normalized => "normalized units",
        })
    }
}

impl Quantity {
    /// The factor that takes a value of this quantity in `units` to SI (veh/km, km/h, veh/h).
    fn to_si_factor(self, units: Units, reference: Option<&Reference>) -> Option<f64> {
        Some(match (self, units) {
            (_, Units::Si) => 1.0,
            (Quantity::Density, Units::Ngsim) => VEH_PER_FT_TO_VEH_PER_KM,
            (Quantity::Velocity, Units::Ngsim) => FT_PER_S_TO_KM_PER_H,
            (Quantity::Flow, Units::Ngsim) => FLOW_VEH_PER_S_TO_VEH_PER_H,
            (Quantity::Density, Units::Normalized) => reference?.jam_density_veh_per_km,
            (Quantity::Velocity, Units::Normalized) => reference?.free_speed_km_per_h,
            (Quantity::Flow, Units::Normalized) => {
                let r = reference?;
                r.free_speed_km_per_h * r.jam_density_veh_per_km
            }
        })
    }
}

/// The scales of normalized units: a fundamental diagram's free speed and jam density, in SI.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Reference {
    /// Free speed V_f in km/h; velocity is normalized by it.
    pub free_speed_km_per_h: f64,
    /// Jam density rho_jam in veh/km (all lanes); density is normalized by it, flow by
    /// V_f rho_jam.
    pub jam_density_veh_per_km: f64,
}

/// A measured space-time field.
///
/// `values` is row-major, `rows x cols`: `values[r * cols + c]` is space bin `r` (row 0 the most
/// upstream) at time bin `c`. Every value is finite, and non-negative as loaded.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Field {
    /// Space bins, along the direction of travel.
    pub rows: usize,
    /// Time bins.
    pub cols: usize,
    /// Row-major values, `rows * cols` of them.
    pub values: Vec<f64>,
    /// Length of a space bin in metres.
    pub dx_m: f64,
    /// Length of a time bin in seconds.
    pub dt_s: f64,
    /// What the values measure.
    pub quantity: Quantity,
    /// The units of `values`.
    pub units: Units,
}

impl Field {
    /// The value at space bin `row`, time bin `col`. Panics if either is out of range.
    pub fn get(&self, row: usize, col: usize) -> f64 {
        assert!(
            row < self.rows && col < self.cols,
            "({row}, {col}) out of range"
        );
        self.values[row * self.cols + col]
    }

    /// Space bin `row` over all time bins. Panics if out of range.
    pub fn row(&self, row: usize) -> &[f64] {
        &self.values[row * self.cols..(row + 1) * self.cols]
    }

    /// The profile over space at time bin `col`, upstream first. Panics if out of range.
    pub fn column(&self, col: usize) -> Vec<f64> {
        assert!(col < self.cols, "time bin {col} out of range");
        (0..self.rows).map(|r| self.get(r, col)).collect()
    }

    /// This field in other units. `reference` is needed whenever normalized units are involved.
    pub fn to_units(&self, to: Units, reference: Option<&Reference>) -> Result<Field, DataError> {
        let err = |reason| DataError::Conversion {
            quantity: self.quantity,
            from: self.units,
            to,
            reason,
        };
        let from_factor = self
            .quantity
            .to_si_factor(self.units, reference)
            .ok_or_else(|| err("normalized units need a reference (free speed, jam density)"))?;
        let to_factor = self
            .quantity
            .to_si_factor(to, reference)
            .ok_or_else(|| err("normalized units need a reference (free speed, jam density)"))?;
        if !(to_factor.is_finite() && to_factor > 0.0) {
            return Err(err(
                "the reference must have a positive free speed and jam density",
            ));
        }
        let k = from_factor / to_factor;
        Ok(Field {
            values: self.values.iter().map(|v| v * k).collect(),
            units: to,
            ..self.clone()
        })
    }

    /// This field in SI units (veh/km, km/h, veh/h). Fails only for a normalized field, which
    /// needs [`Field::to_units`] with its reference.
    pub fn to_si(&self) -> Result<Field, DataError> {
        self.to_units(Units::Si, None)
    }

    /// This field in normalized units: rho / rho_jam, v / V_f or q / (V_f rho_jam).
    pub fn to_normalized(&self, reference: &Reference) -> Result<Field, DataError> {
        self.to_units(Units::Normalized, Some(reference))
    }
}

/// Loads a matrix file holding `quantity` in `units`, with space bins of `dx_m` metres and time
/// bins of `dt_s` seconds.
///
/// Blank lines at the end of the file are ignored; any other line must hold as many values as
/// line 1. Values must parse as `f64`, be finite and be non-negative.
pub fn load_matrix(
    path: impl AsRef<Path>,
    quantity: Quantity,
    units: Units,
    dx_m: f64,
    dt_s: f64,
) -> Result<Field, DataError> {
    let path = path.as_ref();
    let text = std::fs::read_to_string(path).map_err(|source| DataError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse_matrix(path, &text, quantity, units, dx_m, dt_s)
}

fn parse_matrix(
    path: &Path,
    text: &str,
    quantity: Quantity,
    units: Units,
    dx_m: f64,
    dt_s: f64,
) -> Result<Field, DataError> {
    let mut lines: Vec<&str> = text.lines().collect();
    while lines.last().is_some_and(|l| l.trim().is_empty()) {
        lines.pop();
    }
    if lines.is_empty() {
        return Err(DataError::Empty {
            path: path.to_path_buf(),
        });
    }
    let mut values = Vec::new();
    let mut cols = 0;
    for (i, line) in lines.iter().enumerate() {
        let line_no = i + 1;
        let start = values.len();
        for (j, token) in line.split_whitespace().enumerate() {
            let column = j + 1;
            if line_no > 1 && column > cols {
                return Err(DataError::Ragged {
                    path: path.to_path_buf(),
                    line: line_no,
                    column,
                    expected: cols,
                    found: line.split_whitespace().count(),
                    text: token.to_string(),
                });
            }
            let at = |t: &str| (path.to_path_buf(), line_no, column, t.to_string());
            let value: f64 = token.parse().map_err(|_| {
                let (path, line, column, text) = at(token);
                DataError::NotANumber {
                    path,
                    line,
                    column,
                    text,
                }
            })?;
            if !value.is_finite() {
                let (path, line, column, text) = at(token);
                return Err(DataError::NotFinite {
                    path,
                    line,
                    column,
                    text,
                });
            }
            if value < 0.0 {
                let (path, line, column, text) = at(token);
                return Err(DataError::Negative {
                    path,
                    line,
                    column,
                    text,
                    quantity,
                });
            }
            values.push(value);
        }
        let found = values.len() - start;
        if line_no == 1 {
            if found == 0 {
                return Err(DataError::Empty {
                    path: path.to_path_buf(),
                });
            }
            cols = found;
        } else if found < cols {
            return Err(DataError::Ragged {
                path: path.to_path_buf(),
                line: line_no,
                column: found + 1,
                expected: cols,
                found,
                text: "<end of line>".to_string(),
            });
        }
    }
    Ok(Field {
        rows: lines.len(),
        cols,
        values,
        dx_m,
        dt_s,
        quantity,
        units,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Field, DataError> {
        parse_matrix(
            Path::new("m.txt"),
            text,
            Quantity::Density,
            Units::Ngsim,
            6.096,
            5.0,
        )
    }

    /// (line, column, text) of a positioned error, for assertions.
    fn position(e: &DataError) -> (usize, usize, String) {
        match e {
            DataError::NotANumber {
                line, column, text, ..
            }
            | DataError::NotFinite {
                line, column, text, ..
            }
            | DataError::Negative {
                line, column, text, ..
            }
            | DataError::Ragged {
                line, column, text, ..
            } => (*line, *column, text.clone()),
            DataError::Empty { .. } => (1, 1, String::new()),
            other => panic!("no position in {other:?}"),
        }
    }

    #[test]
    fn parses_a_matrix_with_trailing_blank_lines() {
        let f = parse("  1 2 3\n4\t5   6e-1 \n\n\n").unwrap();
        assert_eq!((f.rows, f.cols), (2, 3));
        assert_eq!(f.values, vec![1.0, 2.0, 3.0, 4.0, 5.0, 0.6]);
        assert_eq!(f.get(1, 2), 0.6);
        assert_eq!(f.row(1), &[4.0, 5.0, 0.6]);
        assert_eq!(f.column(0), vec![1.0, 4.0]);
    }

    #[test]
    fn malformed_text_is_located() {
        let cases = [
            ("1 2\n3 x4\n", (2, 2, "x4"), "not a number"),
            ("1 2\n3 NaN\n", (2, 2, "NaN"), "not finite"),
            ("1 inf\n3 4\n", (1, 2, "inf"), "not finite"),
            ("1 2\n3 -0.5\n", (2, 2, "-0.5"), "negative density"),
            ("1 2\n3\n", (2, 2, "<end of line>"), "ragged"),
            ("1 2\n3 4 5\n", (2, 3, "5"), "ragged"),
            ("1 2\n\n3 4\n", (2, 1, "<end of line>"), "ragged"),
        ];
        for (text, expected, words) in cases {
            let e = parse(text).unwrap_err();
            assert_eq!(
                position(&e),
                (expected.0, expected.1, expected.2.to_string())
            );
            let msg = e.to_string();
            assert!(msg.starts_with("m.txt: line "), "{msg}");
            assert!(msg.contains(words), "{msg}");
            assert!(msg.contains(expected.2), "{msg}");
        }
        for empty in ["", "\n\n", "   \n"] {
            assert!(
                matches!(parse(empty), Err(DataError::Empty { .. })),
                "{empty:?}"
            );
        }
    }

    #[test]
    fn conversions_round_trip_and_match_the_documented_factors() {
        let rho = Field {
            rows: 1,
            cols: 2,
            values: vec![0.1, 0.05],
            dx_m: 6.096,
            dt_s: 5.0,
            quantity: Quantity::Density,
            units: Units::Ngsim,
        };
        let si = rho.to_si().unwrap();
        assert!((si.values[0] - 328.083_989_5).abs() < 1e-6);
        let r = Reference {
            free_speed_km_per_h: 100.0,
            jam_density_veh_per_km: 656.167_979,
        };
        let n = rho.to_normalized(&r).unwrap();
        assert!((n.values[0] - 0.5).abs() < 1e-9);
        let back = n.to_units(Units::Ngsim, Some(&r)).unwrap();
        assert!((back.values[1] - 0.05).abs() < 1e-12);
        assert!(matches!(n.to_si(), Err(DataError::Conversion { .. })));
    }
}
