//! Loading a demonstration in the HSI2020 CSV layout.
//!
//! A demonstration is a pair of files whose rows pair by index (the authors pair them that
//! way although the two normalised time grids differ slightly):
//! `joint_angles_N.csv` (`timestamp` + 14 Baxter joint angles in radians) and
//! `whill_movement_N.csv` (`timestamp,movement`, the joystick's forward tilt).
//! The timestamps are checked for being numbers and otherwise ignored, as the authors do.
//! Every problem is reported with the file and the 1-based line, because these files are
//! edited by hand and exported from spreadsheets.
use std::path::{Path, PathBuf};

use thiserror::Error;

use crate::matrix::Matrix;

/// Number of joint-angle columns in the HSI2020 layout (both Baxter arms, 7 each).
pub const JOINTS: usize = 14;

/// What is wrong with a data file.
#[derive(Debug, Error)]
pub enum DataError {
    #[error("cannot read {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path} is empty; expected a header line and data rows")]
    Empty { path: PathBuf },
    #[error("{path}: header must be {expected}, found `{found}`")]
    Header {
        path: PathBuf,
        expected: String,
        found: String,
    },
    #[error("{path} line {line}: expected {expected} comma-separated values, found {found}")]
    ColumnCount {
        path: PathBuf,
        line: usize,
        expected: usize,
        found: usize,
    },
    #[error("{path} line {line}, column `{column}`: `{value}` is not a number")]
    NotNumeric {
        path: PathBuf,
        line: usize,
        column: String,
        value: String,
    },
    #[error("{path} line {line}, column `{column}`: {value} (NaN and infinities are not data)")]
    NonFinite {
        path: PathBuf,
        line: usize,
        column: String,
        value: f64,
    },
    #[error(
        "{joints} has {joint_rows} data rows but {whill} has {whill_rows}; \
         rows pair by index, so both files must have the same number"
    )]
    RowCountMismatch {
        joints: PathBuf,
        joint_rows: usize,
        whill: PathBuf,
        whill_rows: usize,
    },
    #[error("{path} has {rows} data rows, fewer than the {needed} inducing points the model uses")]
    TooFewRows {
        path: PathBuf,
        rows: usize,
        needed: usize,
    },
}

/// One demonstration: row i of `joints` happened with `whill[i]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Demonstration {
    /// N x 14 joint angles, in the file's column order.
    pub joints: Matrix,
    /// Joint column names from the header.
    pub joint_names: Vec<String>,
    /// N forward tilts.
    pub whill: Vec<f64>,
}

/// A parsed CSV: header names and numeric rows (without the header).
struct Table {
    header: Vec<String>,
    rows: Vec<Vec<f64>>,
}

/// Reads a numeric CSV whose first column is `timestamp` and which has `columns` columns.
fn read_table(path: &Path, columns: usize, expected_header: &str) -> Result<Table, DataError> {
    let text = std::fs::read_to_string(path).map_err(|source| DataError::Io {
        path: path.to_owned(),
        source,
    })?;
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty());
    let (_, head) = lines.next().ok_or_else(|| DataError::Empty {
        path: path.to_owned(),
    })?;
    let header: Vec<String> = head.split(',').map(|s| s.trim().to_owned()).collect();
    if header.len() != columns || header[0] != "timestamp" {
        return Err(DataError::Header {
            path: path.to_owned(),
            expected: expected_header.to_owned(),
            found: head.to_owned(),
        });
    }
    let mut rows = Vec::new();
    for (i, line) in lines {
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        if fields.len() != columns {
            return Err(DataError::ColumnCount {
                path: path.to_owned(),
                line: i + 1,
                expected: columns,
                found: fields.len(),
            });
        }
        let mut row = Vec::with_capacity(columns);
        for (field, name) in fields.iter().zip(&header) {
            let value: f64 = field.parse().map_err(|_| DataError::NotNumeric {
                path: path.to_owned(),
                line: i + 1,
                column: name.clone(),
                value: (*field).to_owned(),
            })?;
            if !value.is_finite() {
                return Err(DataError::NonFinite {
                    path: path.to_owned(),
                    line: i + 1,
                    column: name.clone(),
                    value,
                });
            }
            row.push(value);
        }
        rows.push(row);
    }
    Ok(Table { header, rows })
}

/// Reads a joint-angle CSV alone (what `infer` needs): N x 14 and the joint names.
pub fn load_joints(path: &Path) -> Result<(Matrix, Vec<String>), DataError> {
    let table = read_table(
        path,
        JOINTS + 1,
        "`timestamp` followed by 14 joint-angle columns",
    )?;
    if table.rows.is_empty() {
        return Err(DataError::Empty {
            path: path.to_owned(),
        });
    }
    let angles: Vec<Vec<f64>> = table.rows.into_iter().map(|r| r[1..].to_vec()).collect();
    let joints = Matrix::from_rows(&angles).expect("rows were checked to have 15 columns");
    Ok((joints, table.header[1..].to_vec()))
}

/// Reads a demonstration and checks it can train a model with `inducing` inducing points.
pub fn load_demonstration(
    joints_path: &Path,
    whill_path: &Path,
    inducing: usize,
) -> Result<Demonstration, DataError> {
    let (joints, joint_names) = load_joints(joints_path)?;
    let whill_table = read_table(whill_path, 2, "`timestamp,movement`")?;
    if whill_table.header[1] != "movement" {
        return Err(DataError::Header {
            path: whill_path.to_owned(),
            expected: "`timestamp,movement`".into(),
            found: whill_table.header.join(","),
        });
    }
    let whill: Vec<f64> = whill_table.rows.iter().map(|r| r[1]).collect();
    if joints.rows() != whill.len() {
        return Err(DataError::RowCountMismatch {
            joints: joints_path.to_owned(),
            joint_rows: joints.rows(),
            whill: whill_path.to_owned(),
            whill_rows: whill.len(),
        });
    }
    if joints.rows() < inducing {
        return Err(DataError::TooFewRows {
            path: joints_path.to_owned(),
            rows: joints.rows(),
            needed: inducing,
        });
    }
    Ok(Demonstration {
        joints,
        joint_names,
        whill,
    })
}
