//! The camera-guidance study's MAT-files as recordings: one 9×3 cell array `data` per file, row 1 a
//! header (`Variable`, `Data`, `Description`), rows 2–9 the variables below by name in column 1,
//! their data in column 2 and a description in column 3.
//!
//! | variable | data | becomes |
//! |---|---|---|
//! | `leftTool position`, `rightTool position`, `camera position` | N×3 double, metres (3×N accepted) | mm, minus [`TASK_ORIGIN_MM`] |
//! | `leftTool velocity`, `rightTool velocity` | 1×N double | kept as recorded |
//! | `leftTool button`, `rightTool button` | 1×N uint8 (or logical/double 0/1) | `u8` |
//! | `haptic pose` | any numeric | kept raw (dims + column-major values) |
//!
//! Samples are at [`RATE_HZ`] (125 Hz), `t = i / 125` s. Pure: [`decode_study`] over bytes,
//! [`read_study`] reads the file.

use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::mat::{self, MatArray, MatError, MatFile, MatValue, NumericClass};
pub use crate::synthetic::RATE_HZ;

/// The study's task origin, subtracted from every position after m → mm (mm).
pub const TASK_ORIGIN_MM: [f64; 3] = [784.0, 102.0, -436.0];

/// The names of the 9-D tuple's dimensions (the model file's `dimensions`).
pub const TUPLE_NAMES: [&str; 9] =
    ["left_x", "left_y", "left_z", "right_x", "right_y", "right_z", "camera_x", "camera_y", "camera_z"];

/// Column 1 of rows 2–9, in the study's order.
pub const VARIABLES: [&str; 8] = [
    "leftTool position",
    "leftTool velocity",
    "leftTool button",
    "rightTool position",
    "rightTool velocity",
    "rightTool button",
    "camera position",
    "haptic pose",
];

/// Why a MAT-file is not a study recording.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StudyError {
    #[error(transparent)]
    Mat(#[from] MatError),
    #[error("{0}")]
    Layout(String),
    #[error("{file}: {problem}")]
    File { file: PathBuf, problem: String },
}

/// One recording.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StudyRecording {
    /// `n × 9` row-major: left xyz, right xyz, camera xyz (mm, task frame).
    pub tuples: Vec<f64>,
    pub left_velocity: Vec<f64>,
    pub right_velocity: Vec<f64>,
    pub left_button: Vec<u8>,
    pub right_button: Vec<u8>,
    /// `haptic pose` as recorded: dimensions and column-major values (absent if the file lacks it).
    pub haptic_pose: Option<(Vec<usize>, Vec<f64>)>,
    /// Variable name → its description (column 3).
    pub descriptions: Vec<(String, String)>,
}

impl StudyRecording {
    pub fn len(&self) -> usize {
        self.tuples.len() / 9
    }

    pub fn is_empty(&self) -> bool {
        self.tuples.is_empty()
    }

    /// Sample times (s from the first sample).
    pub fn times_s(&self) -> Vec<f64> {
        (0..self.len()).map(|i| i as f64 / RATE_HZ).collect()
    }
}

fn text(a: Option<&MatArray>) -> Option<&str> {
    match a.map(|a| &a.value) {
        Some(MatValue::Char(s)) => Some(s.trim()),
        _ => None,
    }
}

fn numeric<'a>(a: &'a MatArray, what: &str) -> Result<&'a [f64], StudyError> {
    match &a.value {
        MatValue::Numeric { real, .. } => Ok(real),
        MatValue::Empty => Ok(&[]),
        _ => Err(StudyError::Layout(format!("'{what}': data is not numeric"))),
    }
}

/// N×3 (or 3×N) metres → N rows of mm in the task frame.
fn positions(a: &MatArray, what: &str) -> Result<Vec<[f64; 3]>, StudyError> {
    let v = numeric(a, what)?;
    let (rows, cols) = match a.dims.as_slice() {
        [r, c] => (*r, *c),
        d => return Err(StudyError::Layout(format!("'{what}': dimensions {d:?}, expected N×3"))),
    };
    let at = match (rows, cols) {
        (_, 3) => |v: &[f64], i: usize, j: usize, n: usize| v[i + j * n],
        (3, _) => |v: &[f64], i: usize, j: usize, _n: usize| v[j + i * 3],
        _ => return Err(StudyError::Layout(format!("'{what}': dimensions {rows}×{cols}, expected N×3"))),
    };
    let n = if cols == 3 { rows } else { cols };
    if let Some(bad) = v.iter().position(|x| !x.is_finite()) {
        return Err(StudyError::Layout(format!("'{what}': value {bad} is not finite")));
    }
    Ok((0..n).map(|i| [0, 1, 2].map(|j| at(v, i, j, n) * 1000.0 - TASK_ORIGIN_MM[j])).collect())
}

fn vector(a: &MatArray, what: &str) -> Result<Vec<f64>, StudyError> {
    let v = numeric(a, what)?;
    if a.dims.iter().filter(|&&d| d != 1).count() > 1 {
        return Err(StudyError::Layout(format!("'{what}': dimensions {:?}, expected 1×N", a.dims)));
    }
    Ok(v.to_vec())
}

fn buttons(a: &MatArray, what: &str) -> Result<Vec<u8>, StudyError> {
    vector(a, what)?
        .iter()
        .enumerate()
        .map(|(i, &b)| {
            if (0.0..=255.0).contains(&b) && b.fract() == 0.0 {
                Ok(b as u8)
            } else {
                Err(StudyError::Layout(format!("'{what}': sample {i} is {b}, not a button state")))
            }
        })
        .collect()
}

/// The recording in a parsed file.
pub fn from_mat(file: &MatFile) -> Result<StudyRecording, StudyError> {
    let data = file.variable("data").ok_or_else(|| {
        let names: Vec<&str> = file.variables.iter().map(|v| v.name.as_str()).collect();
        StudyError::Layout(format!("no variable 'data' (variables: {names:?})"))
    })?;
    if !matches!(data.value, MatValue::Cell(_)) || data.dims.len() != 2 || data.dims[1] < 2 {
        return Err(StudyError::Layout(format!(
            "'data' is not a cell array of ≥ 2 columns (dimensions {:?})",
            data.dims
        )));
    }
    let find =
        |name: &str| (1..data.dims[0]).find(|&r| text(data.cell(r, 0)).is_some_and(|t| t.eq_ignore_ascii_case(name)));
    let get = |name: &str| -> Result<&MatArray, StudyError> {
        let r =
            find(name).ok_or_else(|| StudyError::Layout(format!("'data' has no row named '{name}' in column 1")))?;
        data.cell(r, 1).ok_or_else(|| StudyError::Layout(format!("'{name}': no data cell")))
    };
    let left = positions(get(VARIABLES[0])?, VARIABLES[0])?;
    let right = positions(get(VARIABLES[3])?, VARIABLES[3])?;
    let camera = positions(get(VARIABLES[6])?, VARIABLES[6])?;
    let n = left.len();
    if right.len() != n || camera.len() != n {
        return Err(StudyError::Layout(format!(
            "positions differ in length: left {n}, right {}, camera {}",
            right.len(),
            camera.len()
        )));
    }
    let check = |what: &str, len: usize| {
        if len == n || len == 0 {
            Ok(())
        } else {
            Err(StudyError::Layout(format!("'{what}' has {len} samples, the positions {n}")))
        }
    };
    let left_velocity = vector(get(VARIABLES[1])?, VARIABLES[1])?;
    let right_velocity = vector(get(VARIABLES[4])?, VARIABLES[4])?;
    let left_button = buttons(get(VARIABLES[2])?, VARIABLES[2])?;
    let right_button = buttons(get(VARIABLES[5])?, VARIABLES[5])?;
    check(VARIABLES[1], left_velocity.len())?;
    check(VARIABLES[4], right_velocity.len())?;
    check(VARIABLES[2], left_button.len())?;
    check(VARIABLES[5], right_button.len())?;
    let haptic_pose = match find(VARIABLES[7]).and_then(|r| data.cell(r, 1)) {
        Some(a) => Some((a.dims.clone(), numeric(a, VARIABLES[7])?.to_vec())),
        None => None,
    };
    let descriptions = (1..data.dims[0])
        .filter_map(|r| {
            let name = text(data.cell(r, 0))?;
            Some((name.to_string(), text(data.cell(r, 2)).unwrap_or("").to_string()))
        })
        .collect();
    let mut tuples = Vec::with_capacity(n * 9);
    for i in 0..n {
        tuples.extend_from_slice(&left[i]);
        tuples.extend_from_slice(&right[i]);
        tuples.extend_from_slice(&camera[i]);
    }
    Ok(StudyRecording { tuples, left_velocity, right_velocity, left_button, right_button, haptic_pose, descriptions })
}

/// Parses a study MAT-file's bytes.
pub fn decode_study(bytes: &[u8]) -> Result<StudyRecording, StudyError> {
    from_mat(&mat::parse(bytes)?)
}

/// Reads a study MAT-file.
pub fn read_study(path: &Path) -> Result<StudyRecording, StudyError> {
    let err = |problem: String| StudyError::File { file: path.to_path_buf(), problem };
    let bytes = std::fs::read(path).map_err(|e| err(e.to_string()))?;
    decode_study(&bytes).map_err(|e| err(e.to_string()))
}

/// A MAT-file in the study's layout from `n × 9` tuples (mm, task frame; converted back to metres
/// in the recording frame), velocities and buttons: what synthetic demonstrations are written as.
pub fn to_mat(tuples: &[f64], velocities: [&[f64]; 2], buttons: [&[u8]; 2]) -> MatFile {
    let n = tuples.len() / 9;
    let chr =
        |s: &str| MatArray { name: String::new(), dims: vec![1, s.chars().count()], value: MatValue::Char(s.into()) };
    let num = |class, dims: Vec<usize>, real: Vec<f64>| MatArray {
        name: String::new(),
        dims,
        value: MatValue::Numeric { class, logical: false, real },
    };
    let pos = |off: usize| {
        let mut v = vec![0.0; n * 3];
        for i in 0..n {
            for j in 0..3 {
                v[i + j * n] = (tuples[i * 9 + off + j] + TASK_ORIGIN_MM[j]) / 1000.0;
            }
        }
        num(NumericClass::Double, vec![n, 3], v)
    };
    let data_cells: Vec<MatArray> = vec![
        pos(0),
        num(NumericClass::Double, vec![1, velocities[0].len()], velocities[0].to_vec()),
        num(NumericClass::Uint8, vec![1, buttons[0].len()], buttons[0].iter().map(|&b| b as f64).collect()),
        pos(3),
        num(NumericClass::Double, vec![1, velocities[1].len()], velocities[1].to_vec()),
        num(NumericClass::Uint8, vec![1, buttons[1].len()], buttons[1].iter().map(|&b| b as f64).collect()),
        pos(6),
        num(NumericClass::Double, vec![0, 0], vec![]),
    ];
    // Column-major 9×3: column 1 names, column 2 data, column 3 descriptions.
    let mut cells = vec![chr("Variable")];
    cells.extend(VARIABLES.iter().map(|v| chr(v)));
    cells.push(chr("Data"));
    cells.extend(data_cells);
    cells.push(chr("Description"));
    cells.extend(VARIABLES.iter().map(|v| chr(&format!("{v} (synthetic)"))));
    MatFile {
        header: "MATLAB 5.0 MAT-file, written by surgforge-guidance".into(),
        variables: vec![MatArray { name: "data".into(), dims: vec![9, 3], value: MatValue::Cell(cells) }],
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mat_write::encode;
    use crate::synthetic::{GuidanceRule, guided_demonstration};

    #[test]
    fn synthetic_recording_round_trips_through_mat_bytes() {
        let n = 50;
        let t = guided_demonstration(n, &GuidanceRule::default(), 4);
        let vel: Vec<f64> = (0..n).map(|i| i as f64 * 0.01).collect();
        let but: Vec<u8> = (0..n).map(|i| (i % 7 == 0) as u8).collect();
        for compress in [false, true] {
            let rec = decode_study(&encode(&to_mat(&t, [&vel, &vel], [&but, &but]), compress)).expect("decode");
            assert_eq!(rec.len(), n);
            for (a, b) in rec.tuples.iter().zip(&t) {
                assert!((a - b).abs() < 1e-9, "{a} vs {b}");
            }
            assert_eq!(rec.left_button, but);
            assert_eq!(rec.right_velocity, vel);
            assert_eq!(rec.descriptions.len(), 8);
            assert_eq!(rec.times_s()[1], 0.008);
        }
    }

    #[test]
    fn names_what_is_missing() {
        let n = 4;
        let t = vec![0.0; n * 9];
        let mut f = to_mat(&t, [&[0.0; 4], &[0.0; 4]], [&[0; 4], &[0; 3]]);
        let e = from_mat(&f).unwrap_err().to_string();
        assert!(e.contains("rightTool button") && e.contains("3 samples"), "{e}");
        f.variables[0].name = "other".into();
        assert!(from_mat(&f).unwrap_err().to_string().contains("no variable 'data'"));
    }
}
