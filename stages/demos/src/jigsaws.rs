//! JIGSAWS trials: kinematics as 76 whitespace-separated columns per line at 30 Hz, documented
//! as four 19-column blocks — master left, master right, slave (PSM) left, slave right — each
//! tool-tip position xyz (metres), rotation matrix (9 values, row-major), linear velocity xyz,
//! angular velocity xyz, gripper angle (radians).
//!
//! A trial folder holds `kinematics.txt` (or the only `*.txt`) and `frames/`: the video's frames
//! extracted as PNG/JPEG (e.g. `ffmpeg -i video.avi frames/%06d.png`), sorted by name; frame `i`
//! and kinematics row `i` are both at `i / 30` s.

use std::path::{Path, PathBuf};

use crate::error::{DemoError, Result, io_err};
use crate::geometry::Quat;
use crate::mapping::DemoMapping;
use crate::messages::Pose;
use crate::pixels;
use crate::series::{Recording, Track};

pub const COLUMNS: usize = 76;
/// The frame and kinematics rate of JIGSAWS.
pub const RATE_HZ: i64 = 30;

/// The four arms' blocks of 19 columns.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Arm {
    MasterLeft = 0,
    MasterRight = 1,
    SlaveLeft = 2,
    SlaveRight = 3,
}

impl Arm {
    pub fn from_name(s: &str) -> Option<Self> {
        Some(match s {
            "master_left" => Arm::MasterLeft,
            "master_right" => Arm::MasterRight,
            "slave_left" => Arm::SlaveLeft,
            "slave_right" => Arm::SlaveRight,
            _ => return None,
        })
    }

    fn base(self) -> usize {
        self as usize * 19
    }
}

/// Parses the kinematics text: one row of 76 numbers per non-empty line.
pub fn parse_kinematics(text: &str) -> std::result::Result<Vec<[f64; COLUMNS]>, String> {
    let mut rows = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let mut row = [0.0; COLUMNS];
        let mut n = 0;
        for tok in line.split_whitespace() {
            if n == COLUMNS {
                return Err(format!("line {}: more than {COLUMNS} columns", i + 1));
            }
            row[n] = tok.parse().map_err(|_| format!("line {}, column {}: {tok:?} is not a number", i + 1, n + 1))?;
            n += 1;
        }
        if n != COLUMNS {
            return Err(format!("line {}: {n} columns, expected {COLUMNS}", i + 1));
        }
        rows.push(row);
    }
    Ok(rows)
}

/// The unit quaternion (x, y, z, w) of a row-major rotation matrix (Shepperd's method).
pub fn matrix_to_quat(m: &[f64]) -> Quat {
    let (m00, m01, m02, m10, m11, m12, m20, m21, m22) = (m[0], m[1], m[2], m[3], m[4], m[5], m[6], m[7], m[8]);
    let tr = m00 + m11 + m22;
    let q = if tr > 0.0 {
        let s = (tr + 1.0).sqrt() * 2.0;
        [(m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s, 0.25 * s]
    } else if m00 > m11 && m00 > m22 {
        let s = (1.0 + m00 - m11 - m22).sqrt() * 2.0;
        [0.25 * s, (m01 + m10) / s, (m02 + m20) / s, (m21 - m12) / s]
    } else if m11 > m22 {
        let s = (1.0 + m11 - m00 - m22).sqrt() * 2.0;
        [(m01 + m10) / s, 0.25 * s, (m12 + m21) / s, (m02 - m20) / s]
    } else {
        let s = (1.0 + m22 - m00 - m11).sqrt() * 2.0;
        [(m02 + m20) / s, (m12 + m21) / s, 0.25 * s, (m10 - m01) / s]
    };
    let n = crate::geometry::quat_norm(&q);
    let q = q.map(|v| v / n);
    // One sign convention: w ≥ 0.
    if q[3] < 0.0 { q.map(|v| -v) } else { q }
}

/// Time of row/frame `i`, ns.
pub fn row_time_ns(i: usize) -> i64 {
    (i as i64 * 1_000_000_000 + RATE_HZ / 2) / RATE_HZ
}

fn arm_of(path: &Path, spec: &str) -> Result<(Arm, bool)> {
    let name = spec.strip_prefix("kinematics:").unwrap_or(spec);
    let (name, gripper) = match name.strip_suffix("_gripper") {
        Some(n) => (n, true),
        None => (name, false),
    };
    Arm::from_name(name).map(|a| (a, gripper)).ok_or_else(|| DemoError::Container {
        path: path.to_path_buf(),
        reason: format!("JIGSAWS mapping {spec:?}: expected kinematics:<master|slave>_<left|right>[_gripper]"),
    })
}

fn kinematics_file(dir: &Path) -> Result<PathBuf> {
    let k = dir.join("kinematics.txt");
    if k.exists() {
        return Ok(k);
    }
    let txt: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(io_err(dir))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "txt"))
        .collect();
    match txt.as_slice() {
        [one] => Ok(one.clone()),
        _ => Err(DemoError::Container {
            path: dir.to_path_buf(),
            reason: format!("expected kinematics.txt or exactly one .txt file, found {}", txt.len()),
        }),
    }
}

/// Reads a JIGSAWS trial folder (layout in the module doc) with the arms the mapping names.
pub fn read_jigsaws_trial(dir: &Path, m: &DemoMapping) -> Result<Recording> {
    let kin = kinematics_file(dir)?;
    let text = std::fs::read_to_string(&kin).map_err(io_err(&kin))?;
    let rows = parse_kinematics(&text).map_err(|reason| DemoError::Container { path: kin.clone(), reason })?;
    let (cauter_arm, _) = arm_of(dir, &m.cauter_pose.topic)?;
    let (grasper_arm, _) = arm_of(dir, &m.grasper_pose.topic)?;
    let jaw_arm = match &m.grasper_jaw {
        Some(j) => Some(arm_of(dir, j.topic())?.0),
        None => None,
    };
    let pose = |row: &[f64; COLUMNS], arm: Arm| {
        let b = arm.base();
        let pos = [row[b], row[b + 1], row[b + 2]].map(|v| v * m.position_mm_per_unit);
        let q = matrix_to_quat(&row[b + 3..b + 12]);
        let (position, orientation) = m.to_scene.apply(&pos, &q);
        Pose { position, orientation }
    };
    let label = |a: &str| format!("{}:{a}", kin.display());
    let mut rec = Recording {
        source: dir.to_path_buf(),
        color: Track::new(dir.join("frames").display().to_string()),
        depth: None,
        camera_info: None,
        cauter: Track::new(label(&m.cauter_pose.topic)),
        grasper: Track::new(label(&m.grasper_pose.topic)),
        jaw: jaw_arm.map(|_| Track::new(label("gripper"))),
        cutting: None,

        camera_pose: None,
        buttons: Vec::new(),
        kinematic_only: false,
    };
    for (i, row) in rows.iter().enumerate() {
        let t = row_time_ns(i);
        rec.cauter.samples.push((t, pose(row, cauter_arm)));
        rec.grasper.samples.push((t, pose(row, grasper_arm)));
        if let (Some(j), Some(a)) = (rec.jaw.as_mut(), jaw_arm) {
            j.samples.push((t, row[a.base() + 18]));
        }
    }
    let frames_dir = dir.join("frames");
    let mut frames: Vec<PathBuf> = std::fs::read_dir(&frames_dir)
        .map_err(io_err(&frames_dir))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| matches!(e.to_ascii_lowercase().as_str(), "png" | "jpg" | "jpeg"))
        })
        .collect();
    frames.sort();
    for (i, p) in frames.iter().enumerate() {
        let bytes = std::fs::read(p).map_err(io_err(p))?;
        let img =
            pixels::decode_rgb_file(&bytes).map_err(|e| DemoError::Image { path: p.clone(), reason: e.to_string() })?;
        rec.color.samples.push((row_time_ns(i), img));
    }
    Ok(rec)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(x: f64) -> String {
        let mut v = vec![0.0; COLUMNS];
        for arm in 0..4 {
            let b = arm * 19;
            v[b] = x + arm as f64;
            // Rotation of 90° about z, row-major.
            v[b + 3..b + 12].copy_from_slice(&[0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
            v[b + 18] = 0.1 * arm as f64;
        }
        v.iter().map(|f| format!("{f:e}")).collect::<Vec<_>>().join("   ")
    }

    #[test]
    fn parses_rows_and_rotations() {
        let text = format!("{}\n{}\n", row(0.0), row(0.01));
        let rows = parse_kinematics(&text).unwrap();
        assert_eq!(rows.len(), 2);
        let q = matrix_to_quat(&rows[0][41..50]);
        let h = std::f64::consts::FRAC_1_SQRT_2;
        assert!((q[2] - h).abs() < 1e-12 && (q[3] - h).abs() < 1e-12);
        assert!(parse_kinematics("1 2 3\n").unwrap_err().contains("3 columns"));
        assert_eq!(row_time_ns(3), 100_000_000);
        assert_eq!(row_time_ns(1), 33_333_333);
    }

    #[test]
    fn reads_a_trial() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        std::fs::create_dir_all(d.join("frames")).unwrap();
        let text: Vec<String> = (0..4).map(|i| row(f64::from(i) * 0.001)).collect();
        std::fs::write(d.join("Suturing_B001.txt"), text.join("\n")).unwrap();
        let rgb = pixels::RgbImage { width: 1, height: 1, data: vec![1, 2, 3] };
        for i in 0..4 {
            std::fs::write(d.join(format!("frames/{i:04}.png")), pixels::encode_png_rgb(&rgb).unwrap()).unwrap();
        }
        let params = crate::DemoParams { preset: "jigsaws".into(), ..Default::default() };
        let eps = crate::ingest_path(d, &params).unwrap();
        assert_eq!(eps[0].frames.len(), 4);
        // Cauter = slave right (block 3): x = 3 m + i mm, in mm.
        assert!((eps[0].states[2][0] - 3002.0).abs() < 1e-3);
        // Grasper jaw = slave left gripper (0.2 rad).
        assert!((eps[0].states[0][15] - 0.2).abs() < 1e-6);
    }
}
