//! Recording folders:
//!
//! ```text
//! <dir>/color/<t_ns>.png|.jpg   colour frames, named by their timestamp in nanoseconds
//! <dir>/depth/<t_ns>.png|.tif   depth, optional: 16-bit grey PNG or TIFF (× mapping.depth_mm_per_unit
//!                               → mm), or 32-bit float grey TIFF in metres (as `32FC1`)
//! <dir>/tools.csv               a header, then one row per tool sample: a time column
//!                               (`timestamp_ns` integer ns, or `time` seconds) and the 16 state
//!                               columns named as in STATE_NAMES (positions × position_mm_per_unit)
//! <dir>/camera_info.json        CameraInfo fields as episode directories write them, optional
//! ```
//!
//! [`parse_tools_csv`] is pure; [`read_recording_folder`] lists and reads the files and decodes
//! the images over rayon's threads.

use std::path::{Path, PathBuf};

use crate::episode::STATE_NAMES;
use crate::error::{DemoError, Result, io_err};
use crate::mapping::DemoMapping;
use crate::messages::Pose;
use rayon::prelude::*;
use surgforge_contract::CameraIntrinsics;

use crate::pixels;
use crate::series::{Recording, Track};

pub const TOOLS_CSV: &str = "tools.csv";

/// Rows of `tools.csv`: `(time ns, the 16 state values)`. Errors name the line and column.
pub fn parse_tools_csv(text: &str) -> std::result::Result<Vec<(i64, [f64; 16])>, String> {
    let mut lines = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty());
    let (_, header) = lines.next().ok_or("empty file (no header)")?;
    let cols: Vec<&str> = header.split(',').map(str::trim).collect();
    let find = |name: &str| cols.iter().position(|c| *c == name);
    let (time_col, seconds) = match (find("timestamp_ns"), find("time")) {
        (Some(i), _) => (i, false),
        (None, Some(i)) => (i, true),
        _ => return Err("no time column (timestamp_ns or time) in the header".into()),
    };
    let mut value_cols = [0usize; 16];
    for (k, name) in STATE_NAMES.iter().enumerate() {
        value_cols[k] = find(name).ok_or_else(|| format!("no column {name} in the header"))?;
    }
    let mut rows = Vec::new();
    for (i, line) in lines {
        let cells: Vec<&str> = line.split(',').map(str::trim).collect();
        let cell = |c: usize| {
            cells
                .get(c)
                .copied()
                .ok_or_else(|| format!("line {}: {} cells, column {} missing", i + 1, cells.len(), cols[c]))
        };
        let num = |c: usize| -> std::result::Result<f64, String> {
            let s = cell(c)?;
            s.parse::<f64>().map_err(|_| format!("line {}, column {}: {s:?} is not a number", i + 1, cols[c]))
        };
        let t = if seconds {
            (num(time_col)? * 1e9).round() as i64
        } else {
            let s = cell(time_col)?;
            s.parse::<i64>().map_err(|_| format!("line {}, column timestamp_ns: {s:?} is not an integer", i + 1))?
        };
        let mut v = [0.0; 16];
        for k in 0..16 {
            v[k] = num(value_cols[k])?;
        }
        rows.push((t, v));
    }
    Ok(rows)
}

/// Image files of `dir` named `<t_ns>.<ext>` with one of `exts` (lower case), sorted by time.
fn timed_files(dir: &Path, exts: &[&str]) -> Result<Vec<(i64, PathBuf)>> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).map_err(io_err(dir))? {
        let p = e.map_err(io_err(dir))?.path();
        let ext = p.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
        if !exts.contains(&ext.as_str()) {
            continue;
        }
        let stem = p.file_stem().and_then(|s| s.to_str()).unwrap_or("");
        let t = stem.parse::<i64>().map_err(|_| DemoError::Container {
            path: p.clone(),
            reason: "frame file names must be their timestamp in nanoseconds".into(),
        })?;
        out.push((t, p));
    }
    out.sort();
    Ok(out)
}

/// A pose recorded as `x y z qx qy qz qw` (positions in units of `mm_per_unit` mm) in the scene
/// frame: the unit change, then the mapping's `to_scene`.
pub(crate) fn scene_pose(m: &DemoMapping, mm_per_unit: f64, v: &[f64]) -> Pose {
    let pos = [v[0], v[1], v[2]].map(|x| x * mm_per_unit);
    let (position, orientation) = m.to_scene.apply(&pos, &[v[3], v[4], v[5], v[6]]);
    Pose { position, orientation }
}

/// Reads `files` and decodes them in parallel; the first failure in `files`' order is the error.
fn decode_files<T: Send>(
    files: Vec<(i64, PathBuf)>,
    decode: &(dyn Fn(&[u8]) -> std::result::Result<T, crate::error::DecodeError> + Sync),
) -> Result<Vec<(i64, T)>> {
    let decoded: Vec<Result<(i64, T)>> = files
        .into_par_iter()
        .map(|(t, p)| {
            let bytes = std::fs::read(&p).map_err(io_err(&p))?;
            let img = decode(&bytes).map_err(|e| DemoError::Image { path: p.clone(), reason: e.to_string() })?;
            Ok((t, img))
        })
        .collect();
    decoded.into_iter().collect()
}

/// Reads a recording folder (layout in the module doc).
pub fn read_recording_folder(dir: &Path, m: &DemoMapping) -> Result<Recording> {
    let csv_path = dir.join(TOOLS_CSV);
    let text = std::fs::read_to_string(&csv_path).map_err(io_err(&csv_path))?;
    let rows = parse_tools_csv(&text).map_err(|reason| DemoError::Container { path: csv_path.clone(), reason })?;
    let topic = |c: &str| format!("{}:{c}", csv_path.display());
    let mut rec = Recording {
        source: dir.to_path_buf(),
        color: Track::new(dir.join("color").display().to_string()),
        depth: None,
        camera_info: None,
        cauter: Track::new(topic("cauter")),
        grasper: Track::new(topic("grasper")),
        jaw: Some(Track::new(topic("grasper_jaw_rad"))),
        cutting: Some(Track::new(topic("cauter_cutting"))),

        camera_pose: None,
        buttons: Vec::new(),
        kinematic_only: false,
    };
    for (t, v) in &rows {
        rec.cauter.samples.push((*t, scene_pose(m, m.position_mm_per_unit, &v[0..7])));
        rec.grasper.samples.push((*t, scene_pose(m, m.position_mm_per_unit, &v[7..14])));
        if let Some(c) = rec.cutting.as_mut() {
            c.samples.push((*t, v[14] > 0.5));
        }
        if let Some(j) = rec.jaw.as_mut() {
            j.samples.push((*t, v[15]));
        }
    }
    rec.color.samples =
        decode_files(timed_files(&dir.join("color"), &["png", "jpg", "jpeg"])?, &|b| pixels::decode_rgb_file(b))?;
    if rec.color.samples.is_empty() {
        return Err(DemoError::MissingTopic {
            path: dir.to_path_buf(),
            topic: "color/".into(),
            role: "color",
            present: "no colour frames".into(),
        });
    }
    let depth_dir = dir.join("depth");
    if depth_dir.is_dir() {
        let mut d = Track::new(depth_dir.display().to_string());
        let k = m.depth_mm_per_unit;
        d.samples =
            decode_files(timed_files(&depth_dir, &["png", "tif", "tiff"])?, &|b| pixels::decode_depth_file(b, k))?;
        rec.depth = Some(d);
    }
    let ci = dir.join("camera_info.json");
    if ci.exists() {
        let text = std::fs::read_to_string(&ci).map_err(io_err(&ci))?;
        let info: CameraIntrinsics = serde_json::from_str(&text)
            .map_err(|e| DemoError::Container { path: ci.clone(), reason: e.to_string() })?;
        rec.camera_info = Some(info);
    }
    Ok(rec)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header(time: &str) -> String {
        let mut h = time.to_string();
        for n in STATE_NAMES {
            h.push(',');
            h.push_str(n);
        }
        h
    }

    #[test]
    fn parses_csv_with_ns_or_seconds() {
        let row = "0.1,0.2,0.3,0,0,0,1,0.4,0.5,0.6,0,0,0,1,1,0.25";
        let text = format!("{}\n100,{row}\n200,{row}\n", header("timestamp_ns"));
        let rows = parse_tools_csv(&text).unwrap();
        assert_eq!(rows.len(), 2);
        assert_eq!(rows[1].0, 200);
        assert_eq!(rows[0].1[15], 0.25);
        let rows = parse_tools_csv(&format!("{}\n1.5,{row}\n", header("time"))).unwrap();
        assert_eq!(rows[0].0, 1_500_000_000);
        let e = parse_tools_csv(&format!("{}\n1,{row},\n2,0.1,x\n", header("timestamp_ns"))).unwrap_err();
        assert!(e.contains("line 3"), "{e}");
        assert!(parse_tools_csv("a,b\n").unwrap_err().contains("time column"));
    }

    #[test]
    fn reads_a_folder() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        std::fs::create_dir_all(d.join("color")).unwrap();
        std::fs::create_dir_all(d.join("depth")).unwrap();
        let row = "1,2,3,0,0,0,1,4,5,6,0,0,0,1,0,0.5";
        std::fs::write(d.join(TOOLS_CSV), format!("{}\n0,{row}\n100000000,{row}\n", header("timestamp_ns"))).unwrap();
        let rgb = pixels::RgbImage { width: 2, height: 2, data: (0..12).collect() };
        let depth = pixels::DepthImage { width: 2, height: 2, data: vec![1, 2, 3, 4] };
        for t in [0, 50_000_000] {
            std::fs::write(d.join(format!("color/{t}.png")), pixels::encode_png_rgb(&rgb).unwrap()).unwrap();
            std::fs::write(d.join(format!("depth/{t}.png")), pixels::encode_png_depth(&depth).unwrap()).unwrap();
        }
        let m = DemoMapping { position_mm_per_unit: 1.0, ..Default::default() };
        let rec = read_recording_folder(d, &m).unwrap();
        assert_eq!(rec.color.samples.len(), 2);
        assert_eq!(rec.color.samples[1].1, rgb);
        assert_eq!(rec.depth.as_ref().unwrap().samples[0].1, depth);
        assert_eq!(rec.grasper.samples[0].1.position, [4.0, 5.0, 6.0]);
        let eps = crate::ingest::ingest_path(d, &crate::DemoParams { mapping: Some(m), ..Default::default() }).unwrap();
        assert_eq!(eps.len(), 1);
        assert_eq!(eps[0].frames.len(), 2);
        assert_eq!(eps[0].states[1][15], 0.5);
    }

    fn tiff<C: tiff::encoder::colortype::ColorType>(w: u32, h: u32, data: &[C::Inner]) -> Vec<u8>
    where
        [C::Inner]: tiff::encoder::TiffValue,
    {
        let mut out = std::io::Cursor::new(Vec::new());
        tiff::encoder::TiffEncoder::new(&mut out).unwrap().write_image::<C>(w, h, data).unwrap();
        out.into_inner()
    }

    #[test]
    fn reads_tiff_depth_16_bit_and_float_metres() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        std::fs::create_dir_all(d.join("color")).unwrap();
        std::fs::create_dir_all(d.join("depth")).unwrap();
        let row = "1,2,3,0,0,0,1,4,5,6,0,0,0,1,0,0.5";
        std::fs::write(d.join(TOOLS_CSV), format!("{}\n0,{row}\n100000000,{row}\n", header("timestamp_ns"))).unwrap();
        let rgb = pixels::RgbImage { width: 2, height: 2, data: (0..12).collect() };
        for t in [0, 50_000_000] {
            std::fs::write(d.join(format!("color/{t}.png")), pixels::encode_png_rgb(&rgb).unwrap()).unwrap();
        }
        use tiff::encoder::colortype::{Gray16, Gray32Float, RGB8};
        std::fs::write(d.join("depth/0.tif"), tiff::<Gray16>(2, 2, &[0, 1, 1000, 65535])).unwrap();
        let metres = [0.25f32, f32::NAN, -1.0, 70.0];
        std::fs::write(d.join("depth/50000000.TIFF"), tiff::<Gray32Float>(2, 2, &metres)).unwrap();
        let rec = read_recording_folder(d, &DemoMapping::default()).unwrap();
        let depth = &rec.depth.as_ref().unwrap().samples;
        assert_eq!(depth[0], (0, pixels::DepthImage { width: 2, height: 2, data: vec![0, 1, 1000, 65535] }));
        assert_eq!(depth[1].1.data, vec![250, 0, 0, 65535]);
        // The 16-bit scale applies to TIFF as to PNG; float TIFF is metres whatever it is.
        let m = DemoMapping { depth_mm_per_unit: 0.5, ..Default::default() };
        let rec = read_recording_folder(d, &m).unwrap();
        assert_eq!(rec.depth.as_ref().unwrap().samples[0].1.data, vec![0, 1, 500, 32768]);
        assert_eq!(rec.depth.as_ref().unwrap().samples[1].1.data, vec![250, 0, 0, 65535]);
        // A colour TIFF is not depth; the error names the file.
        std::fs::write(d.join("depth/0.tif"), tiff::<RGB8>(1, 1, &[1, 2, 3])).unwrap();
        let e = read_recording_folder(d, &m).unwrap_err().to_string();
        assert!(e.contains("depth/0.tif") && e.contains("grey"), "{e}");
    }
}
