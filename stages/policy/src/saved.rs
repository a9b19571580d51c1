//! A trained policy on disk: `policy.json` (what it is: the config, the normaliser, where it came
//! from) and `weights.safetensors` (the network's tensors, header sorted so the same weights give the
//! same bytes). Written into a temporary directory and renamed into place.

use std::path::{Path, PathBuf};

use burn::prelude::*;
use burn::store::{ModuleSnapshot, SafetensorsStore};
use serde::{Deserialize, Serialize};

use crate::config::PolicyConfig;
use crate::data::Normalizer;
use crate::error::{PolicyError, Result};
use crate::model::Policy;

pub const FORMAT: &str = "surgforge-policy";
/// 2: action inputs of 32 values and residual outputs in per-frame-change units; 3: the cutting
/// flag predicted as is, not as a change; 4: the frame's time in the episode as a 33rd input; 5:
/// the previous cutting flag not an input.
pub const FORMAT_VERSION: u32 = 5;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicyDescription {
    pub format: String,
    pub format_version: u32,
    pub config: PolicyConfig,
    pub normalizer: Normalizer,
    /// Dataset, epoch, validation figures.
    pub provenance: serde_json::Value,
}

pub struct SavedPolicy {
    pub description: PolicyDescription,
    pub net: Policy,
    pub device: Device,
}

fn model_err(path: &Path, reason: impl ToString) -> PolicyError {
    PolicyError::Model { path: path.to_path_buf(), reason: reason.to_string() }
}

impl SavedPolicy {
    /// Writes `dir/` (replacing what is there only once everything is written).
    pub fn save(&self, dir: &Path) -> Result<()> {
        let tmp = dir.with_extension("tmp");
        if tmp.exists() {
            std::fs::remove_dir_all(&tmp).map_err(|e| PolicyError::io(&tmp, e))?;
        }
        std::fs::create_dir_all(&tmp).map_err(|e| PolicyError::io(&tmp, e))?;
        let mut store = SafetensorsStore::from_bytes(None);
        self.net.save_into(&mut store).map_err(|e| model_err(dir, e))?;
        let bytes = store.get_bytes().map_err(|e| model_err(dir, e))?;
        let bytes = surgforge_segment::weights::canonical_header(bytes).map_err(|e| model_err(dir, e))?;
        let w = tmp.join("weights.safetensors");
        std::fs::write(&w, bytes).map_err(|e| PolicyError::io(&w, e))?;
        let j = tmp.join("policy.json");
        let text = serde_json::to_string_pretty(&self.description).map_err(|e| PolicyError::io(&j, e))?;
        std::fs::write(&j, text + "\n").map_err(|e| PolicyError::io(&j, e))?;
        if dir.exists() {
            std::fs::remove_dir_all(dir).map_err(|e| PolicyError::io(dir, e))?;
        }
        std::fs::rename(&tmp, dir).map_err(|e| PolicyError::io(dir, e))
    }

    /// Reads `dir/`: the description, then the weights into a network of its config.
    pub fn load(dir: &Path, device: &Device) -> Result<Self> {
        let j = dir.join("policy.json");
        let text = std::fs::read_to_string(&j).map_err(|e| PolicyError::io(&j, e))?;
        let description: PolicyDescription =
            serde_json::from_str(&text).map_err(|e| model_err(&j, format!("not a policy description: {e}")))?;
        if description.format != FORMAT || description.format_version != FORMAT_VERSION {
            return Err(model_err(
                &j,
                format!(
                    "format {} v{}, not {FORMAT} v{FORMAT_VERSION}",
                    description.format, description.format_version
                ),
            ));
        }
        description.config.validate()?;
        let w: PathBuf = dir.join("weights.safetensors");
        let bytes = std::fs::read(&w).map_err(|e| PolicyError::io(&w, e))?;
        let mut net = Policy::new(&description.config, device);
        let mut store = SafetensorsStore::from_bytes(Some(bytes)).allow_partial(false).validate(true);
        let result =
            net.load_from(&mut store).map_err(|e| model_err(&w, format!("not a readable safetensors file: {e}")))?;
        surgforge_segment::weights::check(&result).map_err(|e| model_err(&w, e))?;
        Ok(SavedPolicy { description, net, device: device.clone() })
    }
}
