//! rosbag2 directories: `metadata.yaml` names the storage plugin and the files, in order.
//!
//! The YAML is parsed minimally (the few keys we need, as rosbag2 and rosbags write them); a
//! directory without it is read as its `*.mcap` files in name order.

use std::path::{Path, PathBuf};

use crate::error::{DemoError, Result, io_err};

/// The parts of `metadata.yaml` that decide how to read the bag.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Rosbag2Metadata {
    pub storage_identifier: String,
    pub relative_file_paths: Vec<String>,
    /// `""`, `FILE`, `MESSAGE` (rosbag2 compression outside the storage; not supported).
    pub compression_mode: String,
    pub compression_format: String,
}

fn unquote(v: &str) -> String {
    let v = v.trim();
    let v = v
        .strip_prefix('"')
        .and_then(|v| v.strip_suffix('"'))
        .or_else(|| v.strip_prefix('\'').and_then(|v| v.strip_suffix('\'')))
        .unwrap_or(v);
    v.to_string()
}

/// Reads the keys of [`Rosbag2Metadata`] from the text of a `metadata.yaml`.
pub fn parse_metadata_yaml(text: &str) -> Rosbag2Metadata {
    let mut m = Rosbag2Metadata::default();
    let mut in_files: Option<usize> = None;
    for line in text.lines() {
        let indent = line.len() - line.trim_start().len();
        let t = line.trim();
        if let Some(files_indent) = in_files {
            if let Some(item) = t.strip_prefix("- ")
                && indent >= files_indent
            {
                m.relative_file_paths.push(unquote(item));
                continue;
            }
            if !t.is_empty() {
                in_files = None;
            }
        }
        let Some((key, value)) = t.split_once(':') else {
            continue;
        };
        match key {
            "storage_identifier" => m.storage_identifier = unquote(value),
            "compression_mode" => m.compression_mode = unquote(value),
            "compression_format" => m.compression_format = unquote(value),
            "relative_file_paths" => {
                let v = value.trim();
                if let Some(list) = v.strip_prefix('[').and_then(|v| v.strip_suffix(']')) {
                    m.relative_file_paths.extend(list.split(',').map(unquote).filter(|s| !s.is_empty()));
                } else {
                    in_files = Some(indent);
                }
            }
            _ => {}
        }
    }
    m
}

/// The MCAP files of the rosbag2 directory `dir`, in reading order.
pub(super) fn files(dir: &Path) -> Result<Vec<PathBuf>> {
    let err = |reason: String| DemoError::Container { path: dir.to_path_buf(), reason };
    let meta_path = dir.join("metadata.yaml");
    if !meta_path.exists() {
        let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
            .map_err(io_err(dir))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
            .collect();
        files.sort();
        if files.is_empty() {
            return Err(err("a directory with neither metadata.yaml nor .mcap files".into()));
        }
        return Ok(files);
    }
    let text = std::fs::read_to_string(&meta_path).map_err(io_err(&meta_path))?;
    let m = parse_metadata_yaml(&text);
    if m.storage_identifier != "mcap" {
        return Err(err(format!(
            "storage {:?} is not supported, only mcap (convert with `ros2 bag convert`)",
            m.storage_identifier
        )));
    }
    if !m.compression_mode.is_empty() && !m.compression_mode.eq_ignore_ascii_case("none") {
        return Err(err(format!(
            "rosbag2 {} compression ({}) is not supported; record with MCAP chunk compression instead",
            m.compression_mode, m.compression_format
        )));
    }
    if m.relative_file_paths.is_empty() {
        return Err(err("metadata.yaml lists no relative_file_paths".into()));
    }
    Ok(m.relative_file_paths.iter().map(|f| dir.join(f)).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_rosbag2_metadata() {
        let text = "rosbag2_bagfile_information:\n  version: 9\n  storage_identifier: mcap\n  duration:\n    nanoseconds: 5\n  relative_file_paths:\n  - demo_0.mcap\n  - 'demo_1.mcap'\n  starting_time:\n    nanoseconds_since_epoch: 1\n  compression_format: ''\n  compression_mode: ''\n";
        let m = parse_metadata_yaml(text);
        assert_eq!(m.storage_identifier, "mcap");
        assert_eq!(m.relative_file_paths, vec!["demo_0.mcap", "demo_1.mcap"]);
        assert_eq!(m.compression_mode, "");
        let inline = parse_metadata_yaml("  storage_identifier: \"sqlite3\"\n  relative_file_paths: [a.db3, b.db3]\n");
        assert_eq!(inline.storage_identifier, "sqlite3");
        assert_eq!(inline.relative_file_paths, vec!["a.db3", "b.db3"]);
    }
}
