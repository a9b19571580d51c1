//! The model file: a fitted mixture as JSON (format `surgforge-guidance-gmm`, version 1; the table
//! in the crate README lists every field). Pure functions over bytes ([`ModelFile::to_json`],
//! [`ModelFile::from_json`]) and a thin file layer ([`read_model`], [`write_model`]).
//!
//! Deterministic bytes: fields in a fixed order, numbers as the shortest text that reads back to the
//! same `f64` (so a loaded model equals the fitted one bit for bit), no times or host names.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::gmm::{Fit, FitParams, FitStats, Gmm};

/// The `format` field's value.
pub const FORMAT: &str = "surgforge-guidance-gmm";
/// The `version` field's value; bump on any change of fields or meaning.
pub const FORMAT_VERSION: u32 = 1;

/// Why a model file could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("{file}: {problem}")]
    Invalid { file: PathBuf, problem: String },
    #[error("{file}: {source}")]
    Io { file: PathBuf, source: std::io::Error },
}

/// The file's contents.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelFile {
    /// Always [`FORMAT`].
    pub format: String,
    /// Always [`FORMAT_VERSION`].
    pub version: u32,
    /// One name per dimension, e.g. `left_x` … `camera_z`.
    pub dimensions: Vec<String>,
    /// Units of the samples (`mm` for the study's tuples).
    pub units: String,
    /// Mixture weights, `k`, summing to 1.
    pub priors: Vec<f64>,
    /// `k` means of `d` values each.
    pub means: Vec<Vec<f64>>,
    /// `k` covariances of `d × d` values each, row-major.
    pub covariances: Vec<Vec<f64>>,
    /// The parameters of the fit that made the model (absent for a model built by hand).
    pub fit: Option<FitParams>,
    /// How the fit went (absent for a model built by hand).
    pub stats: Option<FitStats>,
}

impl ModelFile {
    /// A model file of a mixture over the named dimensions.
    pub fn new(gmm: &Gmm, dimensions: &[&str], units: &str) -> ModelFile {
        let d = gmm.dim;
        ModelFile {
            format: FORMAT.to_string(),
            version: FORMAT_VERSION,
            dimensions: dimensions.iter().map(|s| s.to_string()).collect(),
            units: units.to_string(),
            priors: gmm.weights.clone(),
            means: gmm.means.chunks_exact(d).map(<[f64]>::to_vec).collect(),
            covariances: gmm.covariances.chunks_exact(d * d).map(<[f64]>::to_vec).collect(),
            fit: None,
            stats: None,
        }
    }

    /// A model file of a fit, with its parameters and statistics.
    pub fn from_fit(fit: &Fit, params: &FitParams, dimensions: &[&str], units: &str) -> ModelFile {
        ModelFile {
            fit: Some(params.clone()),
            stats: Some(fit.stats.clone()),
            ..ModelFile::new(&fit.gmm, dimensions, units)
        }
    }

    /// The JSON bytes (pretty-printed, trailing newline).
    pub fn to_json(&self) -> Vec<u8> {
        // Serialising plain structs of numbers and strings cannot fail; non-finite numbers become null
        // and are refused on reading.
        let mut v = serde_json::to_vec_pretty(self).unwrap_or_default();
        v.push(b'\n');
        v
    }

    /// Parses and checks JSON bytes: format, version, shapes, and a positive-definite covariance for
    /// every component.
    pub fn from_json(bytes: &[u8]) -> Result<ModelFile, String> {
        let m: ModelFile = serde_json::from_slice(bytes).map_err(|e| e.to_string())?;
        if m.format != FORMAT {
            return Err(format!("format is {:?}, not {FORMAT:?}", m.format));
        }
        if m.version != FORMAT_VERSION {
            return Err(format!("version {} is not {FORMAT_VERSION}", m.version));
        }
        m.gmm()?;
        Ok(m)
    }

    /// The mixture.
    pub fn gmm(&self) -> Result<Gmm, String> {
        let d = self.dimensions.len();
        if self.means.len() != self.priors.len() || self.covariances.len() != self.priors.len() {
            return Err(format!(
                "{} priors, {} means and {} covariances: need one of each per component",
                self.priors.len(),
                self.means.len(),
                self.covariances.len()
            ));
        }
        if let Some(c) = self.means.iter().position(|m| m.len() != d) {
            return Err(format!("mean {c} has {} values, not {d} (one per dimension)", self.means[c].len()));
        }
        if let Some(c) = self.covariances.iter().position(|m| m.len() != d * d) {
            return Err(format!("covariance {c} has {} values, not {}", self.covariances[c].len(), d * d));
        }
        Gmm::new(d, self.priors.clone(), self.means.concat(), self.covariances.concat()).map_err(|e| e.to_string())
    }

    /// The indices of dimensions given by name or by index (`"camera_x"` or `"6"`).
    pub fn indices(&self, names: &[&str]) -> Result<Vec<usize>, String> {
        names
            .iter()
            .map(|n| {
                self.dimensions
                    .iter()
                    .position(|d| d == n)
                    .or_else(|| n.parse::<usize>().ok().filter(|&i| i < self.dimensions.len()))
                    .ok_or_else(|| format!("no dimension {n:?} (have {})", self.dimensions.join(", ")))
            })
            .collect()
    }
}

/// Reads and checks a model file.
pub fn read_model(path: &Path) -> Result<ModelFile, ModelError> {
    let bytes = std::fs::read(path).map_err(|source| ModelError::Io { file: path.to_path_buf(), source })?;
    ModelFile::from_json(&bytes).map_err(|problem| ModelError::Invalid { file: path.to_path_buf(), problem })
}

/// Writes a model file (to a temporary name, then renamed into place).
pub fn write_model(path: &Path, model: &ModelFile) -> Result<(), ModelError> {
    let io = |source| ModelError::Io { file: path.to_path_buf(), source };
    let tmp = path.with_extension("json.tmp");
    std::fs::write(&tmp, model.to_json()).map_err(io)?;
    std::fs::rename(&tmp, path).map_err(io)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::study::TUPLE_NAMES;
    use crate::synthetic::{GuidanceRule, guided_demonstration};

    #[test]
    fn two_fits_give_the_same_bytes_and_read_back_exactly() {
        let x = guided_demonstration(3000, &GuidanceRule::default(), 2);
        let p = FitParams { n_components: 3, ..FitParams::default() };
        let a = ModelFile::from_fit(&crate::fit(&x, 9, &p).expect("fit"), &p, &TUPLE_NAMES, "mm").to_json();
        let b = ModelFile::from_fit(&crate::fit(&x, 9, &p).expect("fit"), &p, &TUPLE_NAMES, "mm").to_json();
        assert!(a == b, "two fits gave different bytes");
        let back = ModelFile::from_json(&a).expect("parse");
        assert!(back.to_json() == a, "a model file does not read back to the same bytes");
        assert_eq!(back.indices(&["camera_x", "7", "camera_z"]).expect("names"), vec![6, 7, 8]);
        assert!(back.indices(&["nose"]).is_err());
    }

    #[test]
    fn refuses_wrong_format_and_shapes() {
        let g = Gmm::new(2, vec![1.0], vec![0.0, 0.0], vec![1.0, 0.0, 0.0, 1.0]).expect("gmm");
        let m = ModelFile::new(&g, &["a", "b"], "mm");
        let mut bad = m.clone();
        bad.format = "other".into();
        assert!(ModelFile::from_json(&bad.to_json()).unwrap_err().contains("format"));
        let mut bad = m.clone();
        bad.covariances[0].pop();
        assert!(ModelFile::from_json(&bad.to_json()).unwrap_err().contains("covariance 0"));
        let mut bad = m;
        bad.covariances[0] = vec![1.0, 2.0, 2.0, 1.0];
        assert!(ModelFile::from_json(&bad.to_json()).unwrap_err().contains("positive definite"));
        assert!(ModelFile::from_json(b"{").is_err());
    }
}
