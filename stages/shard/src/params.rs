//! [`ShardParams`]: the dataset stage's parameters, as the manifest's `[stages.shard]` holds them.

use serde::{Deserialize, Serialize};

/// How frames are stored in the parquet image columns.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, schemars::JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum ImageEncoding {
    /// The PNG bytes of the episode directory, passed through without re-encoding (8-bit RGB
    /// colour, 16-bit grey depth in millimetres).
    #[default]
    Png,
}

/// Parameters of the dataset stage. Every field has a default; unknown keys are errors.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct ShardParams {
    /// Rows (frames) per parquet row group. 128 frames of 224×224 RGB-D PNG are ~10–20 MB,
    /// near the Hugging Face `datasets` image default (100 rows).
    #[schemars(range(min = 1))]
    pub row_group_rows: usize,
    /// Fraction of patients in `train`; `train + validation + test` must be 1.
    #[schemars(range(min = 0, max = 1))]
    pub train_fraction: f64,
    /// Fraction of patients in `validation` (0 = no validation split).
    #[schemars(range(min = 0, max = 1))]
    pub validation_fraction: f64,
    /// Fraction of patients in `test`.
    #[schemars(range(min = 0, max = 1))]
    pub test_fraction: f64,
    /// Seed of the patient-level split (patients are ordered by sha256 of `seed:patient_id`).
    pub split_seed: u64,
    pub image_encoding: ImageEncoding,
    /// zstd level of the parquet columns.
    #[schemars(range(min = 1, max = 22))]
    pub zstd_level: i32,
    /// Also zstd the PNG bytes of the image columns. Off by default: PNG is deflate-compressed
    /// already (zstd gains ~0.02 % on it) and zstd over the blobs is most of the writer's CPU time.
    /// Every other column is zstd.
    pub compress_images: bool,
    /// Write one MCAP per episode (for Foxglove and Rerun).
    pub write_mcap: bool,
    /// MCAP chunk size before zstd, bytes.
    #[schemars(range(min = 1024))]
    pub mcap_chunk_bytes: u64,
    /// zstd level of MCAP chunks. Default 1: the chunks are almost all PNG bytes, which no level
    /// compresses (level 1 and 3 give the same size to 0.003 % on 224×224 RGB-D frames), and level
    /// 1 is ~1.5× faster than 3 over them.
    #[schemars(range(min = 1, max = 22))]
    pub mcap_zstd_level: u32,
}

impl Default for ShardParams {
    fn default() -> Self {
        ShardParams {
            row_group_rows: 128,
            train_fraction: 0.85,
            validation_fraction: 0.0,
            test_fraction: 0.15,
            split_seed: 0,
            image_encoding: ImageEncoding::Png,
            zstd_level: 3,
            compress_images: false,
            write_mcap: true,
            mcap_chunk_bytes: 4 << 20,
            mcap_zstd_level: 1,
        }
    }
}

impl ShardParams {
    /// Checks ranges; the message names the field.
    pub fn validate(&self) -> Result<(), String> {
        if self.row_group_rows == 0 {
            return Err("row_group_rows must be at least 1".into());
        }
        for (name, v) in [
            ("train_fraction", self.train_fraction),
            ("validation_fraction", self.validation_fraction),
            ("test_fraction", self.test_fraction),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return Err(format!("{name} = {v} is outside [0, 1]"));
            }
        }
        let sum = self.train_fraction + self.validation_fraction + self.test_fraction;
        if (sum - 1.0).abs() > 1e-9 {
            return Err(format!("train_fraction + validation_fraction + test_fraction = {sum}, not 1"));
        }
        if !(1..=22).contains(&self.zstd_level) {
            return Err(format!("zstd_level = {} is outside 1..=22", self.zstd_level));
        }
        if !(1..=22).contains(&self.mcap_zstd_level) {
            return Err(format!("mcap_zstd_level = {} is outside 1..=22", self.mcap_zstd_level));
        }
        if self.mcap_chunk_bytes < 1024 {
            return Err("mcap_chunk_bytes must be at least 1024".into());
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_validate_and_unknown_keys_are_errors() {
        ShardParams::default().validate().unwrap();
        let p: ShardParams = serde_json::from_str(r#"{"validation_fraction": 0.1, "train_fraction": 0.75}"#).unwrap();
        p.validate().unwrap();
        assert!(serde_json::from_str::<ShardParams>(r#"{"row_groups": 3}"#).is_err());
        let bad = ShardParams { test_fraction: 0.5, ..Default::default() };
        assert!(bad.validate().unwrap_err().contains("not 1"));
    }
}
