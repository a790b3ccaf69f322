//! The f1tenth_racetracks CSV files: centerlines (`x, y, w_tr_right, w_tr_left`, comma-separated,
//! `#` header) and racelines (`s; x; y; psi; kappa; vx; ax`, semicolon-separated, `#` headers,
//! last row repeating the first). Units: m, rad, 1/m, m/s, m/s².

use std::path::{Path, PathBuf};

use nalgebra::Point2;

/// An error reading a track CSV: names the file, line and column.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CsvError {
    /// The file could not be read.
    #[error("{}: cannot read: {source}", file.display())]
    Io {
        /// The file.
        file: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// A row has the wrong number of fields.
    #[error("{}: line {line}: expected {expected} fields, found {found}", file.display())]
    FieldCount {
        /// The file.
        file: PathBuf,
        /// Line (1-based).
        line: usize,
        /// Fields expected.
        expected: usize,
        /// Fields found.
        found: usize,
    },
    /// A field is not a finite number (or a width is negative).
    #[error("{}: line {line}: `{column}`: not a valid value: `{text}`", file.display())]
    BadValue {
        /// The file.
        file: PathBuf,
        /// Line (1-based).
        line: usize,
        /// Column name.
        column: &'static str,
        /// The text found.
        text: String,
    },
    /// No data rows (or fewer than 3).
    #[error("{}: {rows} data rows, at least 3 are needed", file.display())]
    TooFewRows {
        /// The file.
        file: PathBuf,
        /// Rows found.
        rows: usize,
    },
}

/// One centerline row.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct CenterlinePoint {
    /// Position, m.
    pub position: Point2<f64>,
    /// Track width to the right of the centerline, m.
    pub width_right: f64,
    /// Track width to the left of the centerline, m.
    pub width_left: f64,
}

/// One raceline row.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct RacelinePoint {
    /// Arc length, m.
    pub s: f64,
    /// Position, m.
    pub position: Point2<f64>,
    /// Heading, rad (0 = +x).
    pub heading: f64,
    /// Curvature, 1/m (positive = left).
    pub curvature: f64,
    /// Speed, m/s.
    pub speed: f64,
    /// Longitudinal acceleration, m/s².
    pub acceleration: f64,
}

fn parse_rows<const N: usize>(
    text: &str,
    file: &Path,
    separator: char,
    columns: [&'static str; N],
) -> Result<Vec<(usize, [f64; N])>, CsvError> {
    let mut rows = Vec::new();
    for (index, raw) in text.lines().enumerate() {
        let line = index + 1;
        let t = raw.trim();
        if t.is_empty() || t.starts_with('#') {
            continue;
        }
        let fields: Vec<&str> = t.split(separator).map(str::trim).collect();
        if fields.len() != N {
            return Err(CsvError::FieldCount {
                file: file.to_path_buf(),
                line,
                expected: N,
                found: fields.len(),
            });
        }
        let mut row = [0.0; N];
        for (k, f) in fields.iter().enumerate() {
            row[k] = f
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| CsvError::BadValue {
                    file: file.to_path_buf(),
                    line,
                    column: columns[k],
                    text: (*f).to_string(),
                })?;
        }
        rows.push((line, row));
    }
    if rows.len() < 3 {
        return Err(CsvError::TooFewRows {
            file: file.to_path_buf(),
            rows: rows.len(),
        });
    }
    Ok(rows)
}

/// Parses a centerline CSV; `file` only names the file in errors.
pub fn parse_centerline_csv(text: &str, file: &Path) -> Result<Vec<CenterlinePoint>, CsvError> {
    let rows = parse_rows(
        text,
        file,
        ',',
        ["x_m", "y_m", "w_tr_right_m", "w_tr_left_m"],
    )?;
    let mut out = Vec::with_capacity(rows.len());
    for (line, r) in &rows {
        for (k, column) in [(2, "w_tr_right_m"), (3, "w_tr_left_m")] {
            if r[k] < 0.0 {
                return Err(CsvError::BadValue {
                    file: file.to_path_buf(),
                    line: *line,
                    column,
                    text: r[k].to_string(),
                });
            }
        }
        out.push(CenterlinePoint {
            position: Point2::new(r[0], r[1]),
            width_right: r[2],
            width_left: r[3],
        });
    }
    Ok(out)
}

/// Parses a raceline CSV; `file` only names the file in errors.
pub fn parse_raceline_csv(text: &str, file: &Path) -> Result<Vec<RacelinePoint>, CsvError> {
    let rows = parse_rows(
        text,
        file,
        ';',
        [
            "s_m",
            "x_m",
            "y_m",
            "psi_rad",
            "kappa_radpm",
            "vx_mps",
            "ax_mps2",
        ],
    )?;
    Ok(rows
        .iter()
        .map(|(_, r)| RacelinePoint {
            s: r[0],
            position: Point2::new(r[1], r[2]),
            heading: r[3],
            curvature: r[4],
            speed: r[5],
            acceleration: r[6],
        })
        .collect())
}

fn read(file: &Path) -> Result<String, CsvError> {
    std::fs::read_to_string(file).map_err(|source| CsvError::Io {
        file: file.to_path_buf(),
        source,
    })
}

/// Reads a centerline CSV file.
pub fn read_centerline_csv(file: impl AsRef<Path>) -> Result<Vec<CenterlinePoint>, CsvError> {
    let file = file.as_ref();
    parse_centerline_csv(&read(file)?, file)
}

/// Reads a raceline CSV file.
pub fn read_raceline_csv(file: impl AsRef<Path>) -> Result<Vec<RacelinePoint>, CsvError> {
    let file = file.as_ref();
    parse_raceline_csv(&read(file)?, file)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn centerline_and_raceline() {
        let c = parse_centerline_csv(
            "# x_m, y_m, w_tr_right_m, w_tr_left_m\n0.0, 0.0, 1.1, 1.1\n1,0,1,1\n1,1,1,1\n",
            Path::new("c.csv"),
        )
        .unwrap();
        assert_eq!(c.len(), 3);
        assert_eq!(c[1].position, Point2::new(1.0, 0.0));
        let r = parse_raceline_csv(
            "# a\n# b\n# s_m; x_m; y_m; psi_rad; kappa_radpm; vx_mps; ax_mps2\n0;0;0;0;0;8;0\n1;1;0;0;0;8;0\n2;1;1;0;0;8;0\n",
            Path::new("r.csv"),
        )
        .unwrap();
        assert_eq!(r[2].position, Point2::new(1.0, 1.0));
    }

    #[test]
    fn errors_name_line_and_column() {
        let e =
            parse_centerline_csv("0,0,1,1\n1,0,x,1\n1,1,1,1\n", Path::new("c.csv")).unwrap_err();
        assert!(
            matches!(
                e,
                CsvError::BadValue {
                    line: 2,
                    column: "w_tr_right_m",
                    ..
                }
            ),
            "{e}"
        );
        let e = parse_centerline_csv("0,0,1\n", Path::new("c.csv")).unwrap_err();
        assert!(matches!(
            e,
            CsvError::FieldCount {
                line: 1,
                expected: 4,
                found: 3,
                ..
            }
        ));
        let e = parse_centerline_csv("0,0,1,1\n", Path::new("c.csv")).unwrap_err();
        assert!(matches!(e, CsvError::TooFewRows { rows: 1, .. }));
        let e = parse_raceline_csv("0;0;0;0;0;8\n", Path::new("r.csv")).unwrap_err();
        assert!(matches!(e, CsvError::FieldCount { expected: 7, .. }));
    }
}
