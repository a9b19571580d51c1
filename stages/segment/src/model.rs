//! A model on disk: a directory holding `model.json` (a [`ModelDescription`]) and the weights file it
//! names (safetensors, nnU-Net tensor names; see [`crate::weights`]).

use crate::architecture::UNetConfig;
use crate::error::SegmentError;
use crate::network::UNet;
use burn::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The value of `model.json`'s `format` field.
pub const MODEL_FORMAT: &str = "surgforge-segment-model";
/// The `format_version` this crate writes and reads.
pub const MODEL_FORMAT_VERSION: u32 = 1;
/// The description's file name inside a model directory.
pub const DESCRIPTION_FILE: &str = "model.json";

/// nnU-Net's CT normalisation: clip to the training foreground's intensity percentiles, then subtract
/// the foreground mean and divide by its standard deviation (all in HU).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Normalization {
    /// HU range voxels are clipped to before normalising: the foreground's `percentiles`.
    pub clip_hu: [f32; 2],
    /// Which percentiles `clip_hu` are (nnU-Net: 0.5 and 99.5).
    pub percentiles: [f32; 2],
    /// Foreground mean (HU).
    pub mean: f32,
    /// Foreground standard deviation (HU).
    pub std: f32,
}

impl Normalization {
    /// The normalised value of `hu`.
    #[inline]
    pub fn apply(&self, hu: f32) -> f32 {
        (hu.clamp(self.clip_hu[0], self.clip_hu[1]) - self.mean) / self.std.max(1e-6)
    }
}

/// One output class: its name and the label value it is written as.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LabelSpec {
    pub name: String,
    pub value: u8,
}

/// How a CT is prepared for the network, and its output turned into labels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Preparation {
    /// surgforge's: the CT reoriented to RAS+ (axis permutations and flips), cropped to the body
    /// (HU > −500, +2 voxels); post-processing as the segment options say.
    #[default]
    Surgforge,
    /// nnU-Net's, for imported nnU-Net models: the file's own voxel order (nnU-Net's SimpleITK reader
    /// does not reorient), cropped to the box of nonzero voxels (`crop_to_nonzero`), no
    /// post-processing (nnU-Net's prediction applies none).
    Nnunet,
}

impl Preparation {
    fn is_surgforge(&self) -> bool {
        *self == Preparation::Surgforge
    }
}

/// One output channel of a region-based model (nnU-Net's `regions`, e.g. KiTS's kidney + masses,
/// masses, tumour): a sigmoid per channel, and where it exceeds 0.5 the region's `value` is written,
/// regions in order, later ones over earlier ones (nnU-Net's `regions_class_order`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Region {
    pub name: String,
    /// The label values the region covers.
    pub labels: Vec<u8>,
    /// The label value written where the region wins.
    pub value: u8,
}

/// What `model.json` says. Axis orders are `[D, H, W]` = `[k, j, i]` (see [`crate::architecture`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelDescription {
    /// Always [`MODEL_FORMAT`].
    pub format: String,
    /// [`MODEL_FORMAT_VERSION`].
    pub format_version: u32,
    /// A human name, e.g. "phantom-v1".
    pub name: String,
    pub architecture: UNetConfig,
    /// Sliding-window patch, `[D, H, W]` voxels at `spacing_mm`.
    pub patch_size: [usize; 3],
    /// The voxel size the network works at, `[D, H, W]` = `[k, j, i]` millimetres.
    pub spacing_mm: [f64; 3],
    pub normalization: Normalization,
    /// Class `c` of the network's output is `labels[c]`; `labels[0]` is background (value 0).
    pub labels: Vec<LabelSpec>,
    /// Tensor axes (of `[D, H, W]`: 0, 1, 2) that mirroring test-time augmentation may flip.
    pub mirror_axes: Vec<usize>,
    /// The weights file, relative to the model directory.
    pub weights: String,
    /// Further weights files of the same network (nnU-Net's folds): the logits of all of them,
    /// `weights` included, are averaged.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub ensemble: Vec<String>,
    /// Region-based outputs (see [`Region`]): one per network output channel. Empty: one softmax class
    /// per channel, `labels[c]` for channel `c`.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub regions: Vec<Region>,
    #[serde(default, skip_serializing_if = "Preparation::is_surgforge")]
    pub preparation: Preparation,
    /// How the model was made (training set, epochs, validation Dice): informative only.
    #[serde(default)]
    pub provenance: serde_json::Value,
}

impl ModelDescription {
    /// Checks the description on its own; the error names the field.
    pub fn validate(&self) -> Result<(), (String, String)> {
        let bad = |f: &str, p: String| Err((f.to_string(), p));
        if self.format != MODEL_FORMAT {
            return bad("format", format!("is {:?}, expected {MODEL_FORMAT:?}", self.format));
        }
        if self.format_version != MODEL_FORMAT_VERSION {
            return bad(
                "format_version",
                format!("is {}, this build reads {MODEL_FORMAT_VERSION}", self.format_version),
            );
        }
        self.architecture.validate().map_err(|(f, p)| (format!("architecture.{f}"), p))?;
        let channels = self.architecture.num_classes;
        if self.regions.is_empty() && self.labels.len() != channels {
            return bad("labels", format!("names {} classes, the network has {channels}", self.labels.len()));
        }
        if !self.regions.is_empty() {
            if self.regions.len() != channels {
                return bad(
                    "regions",
                    format!("names {} regions, the network has {channels} outputs", self.regions.len()),
                );
            }
            if self.labels.len() != channels + 1 {
                return bad(
                    "labels",
                    format!("names {} classes for {channels} regions and background", self.labels.len()),
                );
            }
            if let Some(r) = self.regions.iter().find(|r| !self.labels.iter().any(|l| l.value == r.value)) {
                return bad("regions", format!("region {:?} writes {}, which no label has", r.name, r.value));
            }
        }
        if self.labels[0].value != 0 {
            return bad("labels", "the first class must be background, value 0".into());
        }
        let mut values: Vec<u8> = self.labels.iter().map(|l| l.value).collect();
        values.sort_unstable();
        values.dedup();
        if values.len() != self.labels.len() {
            return bad("labels", "two classes share a value".into());
        }
        let t = self.architecture.total_stride();
        for a in 0..3 {
            if self.patch_size[a] == 0 || !self.patch_size[a].is_multiple_of(t[a]) {
                return bad(
                    "patch_size",
                    format!("{:?} is not a multiple of the network's total stride {t:?}", self.patch_size),
                );
            }
        }
        if self.spacing_mm.iter().any(|&s| !(s > 0.0 && s.is_finite())) {
            return bad("spacing_mm", format!("{:?} must be positive", self.spacing_mm));
        }
        let n = &self.normalization;
        if !(n.std > 0.0 && n.std.is_finite()) || n.clip_hu[0] > n.clip_hu[1] {
            return bad("normalization", format!("{n:?} has no positive std or an inverted clip range"));
        }
        if self.mirror_axes.iter().any(|&a| a > 2) {
            return bad("mirror_axes", format!("{:?}: axes are 0, 1, 2", self.mirror_axes));
        }
        Ok(())
    }

    /// The value a label name is written as, if the model has it.
    pub fn label_value(&self, name: &str) -> Option<u8> {
        self.labels.iter().find(|l| l.name == name).map(|l| l.value)
    }
}

/// A loaded model: its description and its network on a device.
#[derive(Debug)]
pub struct Model {
    pub description: ModelDescription,
    pub net: UNet,
    /// The networks of `description.ensemble`, in its order.
    pub ensemble: Vec<UNet>,
    pub device: Device,
}

impl Model {
    /// A model with freshly initialised weights.
    pub fn new(description: ModelDescription, device: Device) -> Result<Self, SegmentError> {
        description.validate().map_err(|(f, p)| SegmentError::invalid(format!("model description {f}"), p))?;
        let net = UNet::new(&description.architecture, &device);
        let ensemble = description.ensemble.iter().map(|_| UNet::new(&description.architecture, &device)).collect();
        Ok(Model { description, net, ensemble, device })
    }

    /// Loads `path`, a model directory or its `model.json`, onto `device`.
    pub fn load(path: &Path, device: &Device) -> Result<Self, SegmentError> {
        let json_path = if path.is_dir() { path.join(DESCRIPTION_FILE) } else { path.to_path_buf() };
        let dir = json_path.parent().map(Path::to_path_buf).unwrap_or_default();
        let text = std::fs::read_to_string(&json_path).map_err(|e| {
            let what =
                if e.kind() == std::io::ErrorKind::NotFound { "does not exist".to_string() } else { e.to_string() };
            SegmentError::model(&json_path, what)
        })?;
        let description: ModelDescription = serde_json::from_str(&text)
            .map_err(|e| SegmentError::model(&json_path, format!("not a model description: {e}")))?;
        description.validate().map_err(|(f, p)| SegmentError::model(&json_path, format!("field {f} {p}")))?;
        let load = |file: &String| {
            let weights_path = dir.join(file);
            let bytes = std::fs::read(&weights_path).map_err(|e| {
                let what =
                    if e.kind() == std::io::ErrorKind::NotFound { "does not exist".to_string() } else { e.to_string() };
                SegmentError::model(&weights_path, what)
            })?;
            let net = UNet::new(&description.architecture, device);
            crate::weights::load_bytes(net, bytes).map_err(|p| SegmentError::model(&weights_path, p))
        };
        let net = load(&description.weights)?;
        let ensemble = description.ensemble.iter().map(load).collect::<Result<Vec<_>, _>>()?;
        Ok(Model { description, net, ensemble, device: device.clone() })
    }

    /// Every network of the model: `net`, then the ensemble's.
    pub fn nets(&self) -> impl Iterator<Item = &UNet> {
        std::iter::once(&self.net).chain(&self.ensemble)
    }

    /// Writes `model.json` and the weights into `dir` (created if needed).
    pub fn save(&self, dir: &Path) -> Result<(), SegmentError> {
        std::fs::create_dir_all(dir).map_err(|e| SegmentError::io(dir, e))?;
        for (net, file) in self.nets().zip(std::iter::once(&self.description.weights).chain(&self.description.ensemble))
        {
            let weights_path = dir.join(file);
            crate::weights::save(net, &weights_path).map_err(|p| SegmentError::io(&weights_path, p))?;
        }
        let json = serde_json::to_string_pretty(&self.description).map_err(|e| SegmentError::io(dir, e))?;
        let json_path: PathBuf = dir.join(DESCRIPTION_FILE);
        std::fs::write(&json_path, json + "\n").map_err(|e| SegmentError::io(&json_path, e))
    }

    /// Checks that the model writes exactly the `expected` labels (name → value, background left out),
    /// as a manifest's `[labels]` table gives them.
    pub fn check_labels(&self, expected: &BTreeMap<String, u8>) -> Result<(), SegmentError> {
        let model: BTreeMap<String, u8> =
            self.description.labels.iter().skip(1).map(|l| (l.name.clone(), l.value)).collect();
        if &model == expected {
            return Ok(());
        }
        let show = |m: &BTreeMap<String, u8>| {
            let v: Vec<String> = m.iter().map(|(k, v)| format!("{k} = {v}")).collect();
            format!("{{{}}}", v.join(", "))
        };
        Err(SegmentError::LabelMismatch { model: show(&model), expected: show(expected) })
    }
}
