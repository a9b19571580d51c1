//! The `segment` stage: the ct stage's canonical CT (and the patient's provided labels, when there are
//! any) in, one label map `labels.nii.gz` on the CT's grid out — the map every later stage meshes.
//!
//! `method = "provided"` passes the provided labels on byte for byte; `method = "unet"` runs the model
//! and, when provided labels exist too, records Dice and HD95 of every label against them. An empty
//! kidney prediction, a model whose labels differ from the manifest's, or a missing model is an error
//! for that patient only.

use crate::error::SegmentError;
use crate::model::Model;
use crate::postprocess::PostProcess;
use crate::segment::{InferenceOptions, segment};
use crate::{cpu_device, dice, hd95};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;
use surgforge_contract::{Metrics, Patient, Stage, Upstream};
use surgforge_ct::{LabelMap, nifti};

/// The stage's name in manifests and the store.
pub const NAME: &str = "segment";

/// The `segment` stage's version: bump it when the same inputs would give different labels.
/// 2: CPU inference through [`crate::cpu::CpuUNet`] (logits within 1e-5 of burn's, not bit-identical).
pub const VERSION: u32 = 2;

/// Where the `segment` stage's label map comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, schemars::JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum SegmentMethod {
    /// Run the U-Net (`model` names it).
    Unet,
    /// Use the patient's provided label map: the default, because a model is a deliberate choice.
    #[default]
    Provided,
}

/// The `segment` stage's parameters (`[stages.segment]` in a manifest).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct SegmentParams {
    pub method: SegmentMethod,
    /// The model directory (or its model.json), relative to the manifest. Needed by `unet`; with
    /// `provided`, optional: the model then runs too, and the record compares it with the labels.
    pub model: Option<PathBuf>,
    /// Sliding-window overlap, 0 ≤ overlap < 1.
    #[schemars(range(min = 0), extend("exclusiveMaximum" = 1))]
    pub overlap: f64,
    /// Mirroring test-time augmentation.
    pub mirroring: bool,
    pub postprocess: PostProcess,
}

impl Default for SegmentParams {
    fn default() -> Self {
        let o = InferenceOptions::default();
        SegmentParams {
            method: SegmentMethod::Provided,
            model: None,
            overlap: o.overlap,
            mirroring: o.mirroring,
            postprocess: o.postprocess,
        }
    }
}

impl SegmentParams {
    /// The inference options these parameters ask for; checks their ranges.
    pub fn inference_options(&self) -> Result<InferenceOptions, SegmentError> {
        if !(0.0..1.0).contains(&self.overlap) {
            return Err(SegmentError::invalid("overlap", format!("{} is not in [0, 1)", self.overlap)));
        }
        Ok(InferenceOptions {
            overlap: self.overlap,
            mirroring: self.mirroring,
            postprocess: self.postprocess.clone(),
            ..InferenceOptions::default()
        })
    }
}

/// The label map the stage writes (and mesh and scene read).
pub const LABELS_FILE: &str = "labels.nii.gz";

/// What the stage reads besides its parameters.
pub struct SegmentInputs {
    /// The ct stage's result directory (`ct.nii.gz`, and `labels.nii.gz` when labels were provided).
    pub ct_dir: PathBuf,
    /// `params.model`, resolved against the manifest's directory.
    pub model: Option<PathBuf>,
    /// Organ name → label value, from the manifest's `[labels]`.
    pub label_names: BTreeMap<String, u8>,
}

/// The stage, for the pipeline's adapter.
pub struct SegmentStage;

impl Stage for SegmentStage {
    const NAME: &'static str = NAME;
    const VERSION: u32 = VERSION;
    const DEPS: &'static [&'static str] = &[surgforge_ct::stage::NAME];
    type Params = SegmentParams;
    type Inputs = SegmentInputs;
    type Error = SegmentError;

    fn check(params: &SegmentParams) -> Result<(), String> {
        params.inference_options().map_err(|e| e.to_string())?;
        model_path(params, Path::new("")).map_err(|e| e.to_string())?;
        Ok(())
    }

    fn key_params(params: &SegmentParams) -> serde_json::Value {
        let mut p = serde_json::to_value(params).unwrap_or(serde_json::Value::Null);
        if let Some(model) = p.get_mut("model")
            && !model.is_null()
        {
            // The model's files are inputs; where they live is not part of what is built.
            *model = serde_json::Value::Bool(true);
        }
        p
    }

    fn input_files(patient: &Patient, params: &SegmentParams) -> Vec<(String, PathBuf)> {
        let Ok(Some(model)) = model_path(params, patient.base_dir) else { return Vec::new() };
        model_files(&model)
            .into_iter()
            .enumerate()
            .map(|(n, p)| (if n == 0 { "model".to_string() } else { "model weights".to_string() }, p))
            .collect()
    }

    fn inputs(patient: &Patient, params: &SegmentParams, upstream: &Upstream) -> Result<SegmentInputs, SegmentError> {
        let ct_dir = upstream.dir(surgforge_ct::stage::NAME).map_err(|e| SegmentError::invalid("inputs", e))?;
        Ok(SegmentInputs {
            ct_dir: ct_dir.to_path_buf(),
            model: model_path(params, patient.base_dir)?,
            label_names: patient.organs.clone(),
        })
    }

    fn run(inputs: &SegmentInputs, params: &SegmentParams, out_dir: &Path) -> Result<Metrics, SegmentError> {
        run(inputs, params, out_dir)
    }
}

/// How a U-Net label agrees with the provided one.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LabelAgreement {
    pub value: u8,
    pub dice: f64,
    /// `None` when the label is missing from either map.
    pub hd95_mm: Option<f64>,
    pub predicted_voxels: usize,
    pub provided_voxels: usize,
}

/// Dice and HD95 of every manifest label of `predicted` against `provided` (same grid).
pub fn agreement(
    predicted: &LabelMap,
    provided: &LabelMap,
    label_names: &BTreeMap<String, u8>,
) -> BTreeMap<String, LabelAgreement> {
    label_names
        .iter()
        .map(|(name, &value)| {
            let count = |m: &LabelMap| m.data.iter().filter(|&&v| v == value).count();
            let a = LabelAgreement {
                value,
                dice: dice(predicted, provided, value),
                hd95_mm: hd95(predicted, provided, value),
                predicted_voxels: count(predicted),
                provided_voxels: count(provided),
            };
            (name.clone(), a)
        })
        .collect()
}

/// The model file `params` names, resolved against `base` (the manifest's directory): with `unet` it is
/// required, with `provided` it is optional and, when given, evaluated against the provided labels.
pub fn model_path(params: &SegmentParams, base: &Path) -> Result<Option<PathBuf>, SegmentError> {
    match (params.method, &params.model) {
        (_, Some(m)) => Ok(Some(base.join(m))),
        (SegmentMethod::Provided, None) => Ok(None),
        (SegmentMethod::Unet, None) => Err(SegmentError::invalid(
            "model",
            "method = \"unet\" needs `model = \"<model directory>\"` in [stages.segment]",
        )),
    }
}

/// The files of a model directory (or its model.json) whose bytes decide its output: the description
/// and the weights file it names. Missing files are left for [`Model::load`] to report.
pub fn model_files(model: &Path) -> Vec<PathBuf> {
    let json = if model.is_file() { model.to_path_buf() } else { model.join(crate::model::DESCRIPTION_FILE) };
    let weights = std::fs::read_to_string(&json)
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .and_then(|v| v["weights"].as_str().map(String::from))
        .and_then(|w| json.parent().map(|d| d.join(w)));
    std::iter::once(json).chain(weights).collect()
}

/// The U-Net's labels for the ct stage's CT; model-file and label-set problems name the model, CT
/// problems (all air, no kidney found) the CT.
fn predict(model_path: &Path, params: &SegmentParams, inputs: &SegmentInputs) -> Result<Prediction, SegmentError> {
    let opts = params.inference_options()?;
    let model = Model::load(model_path, &cpu_device())?;
    model.check_labels(&inputs.label_names).map_err(|e| SegmentError::model(model_path, e.to_string()))?;
    let ct_path = inputs.ct_dir.join(surgforge_ct::stage::CT_FILE);
    let ct = nifti::read_hu(&ct_path).map_err(|e| SegmentError::io(&e.path, e.problem))?;
    let started = Instant::now();
    let labels = segment(&ct, &model, &opts).map_err(|e| match e {
        e @ (SegmentError::EmptyVolume { .. } | SegmentError::NothingFound { .. }) => {
            SegmentError::io(&ct_path, e.to_string())
        }
        e => e,
    })?;
    let about = serde_json::json!({
        "model": model.description.name,
        "mirroring": opts.mirroring,
        "overlap": opts.overlap,
        "inference_seconds": started.elapsed().as_secs_f64(),
    });
    Ok(Prediction { labels, about })
}

struct Prediction {
    labels: LabelMap,
    about: serde_json::Value,
}

/// Runs the stage into `out_dir`; returns the record's metrics.
///
/// `unet`: the model's labels are the result (an error fails the patient). `provided`: the provided
/// labels are the result, byte for byte; a model, if one is named, is run only to evaluate it, and a
/// prediction that fails (no kidney found, say) is a warning in the record rather than a failure.
pub fn run(inputs: &SegmentInputs, params: &SegmentParams, out_dir: &Path) -> Result<serde_json::Value, SegmentError> {
    let provided_path = inputs.ct_dir.join(surgforge_ct::stage::LABELS_FILE);
    let out = out_dir.join(LABELS_FILE);
    let read_labels = |path: &Path| -> Result<LabelMap, SegmentError> {
        let image = nifti::read(path).map_err(|e| SegmentError::io(&e.path, e.problem))?;
        image.into_labels().map_err(|p| SegmentError::io(path, p))
    };
    let provided = if provided_path.exists() { Some(read_labels(&provided_path)?) } else { None };
    let mut warnings = Vec::new();
    // The record's per-label statistics of the result, taken where the result is at hand.
    let stats = |labels: &LabelMap| surgforge_ct::stage::label_stats(labels, &inputs.label_names);
    let (result_stats, prediction) = match params.method {
        SegmentMethod::Provided => {
            let Some(provided) = &provided else {
                return Err(SegmentError::invalid(
                    "method",
                    "\"provided\" but the patient has no `labels` in the manifest (give them, or set \
                     [stages.segment] method = \"unet\" and a model)",
                ));
            };
            std::fs::copy(&provided_path, &out).map_err(|e| SegmentError::io(&out, e))?;
            let prediction = match inputs.model.as_deref() {
                None => None,
                Some(m) => match predict(m, params, inputs) {
                    Ok(p) => Some(p),
                    Err(e @ (SegmentError::ModelFile { .. } | SegmentError::LabelMismatch { .. })) => return Err(e),
                    Err(e) => {
                        warnings.push(format!("the model was not evaluated: {e}"));
                        None
                    }
                },
            };
            (stats(provided), prediction)
        }
        SegmentMethod::Unet => {
            let model = inputs
                .model
                .as_deref()
                .ok_or_else(|| SegmentError::invalid("model", "method = \"unet\" needs `model` in [stages.segment]"))?;
            let p = predict(model, params, inputs)?;
            nifti::write(&out, &p.labels).map_err(|e| SegmentError::io(&e.path, e.problem))?;
            (stats(&p.labels), Some(p))
        }
    };
    let evaluation = match (&prediction, &provided) {
        (Some(p), Some(truth)) => serde_json::to_value(agreement(&p.labels, truth, &inputs.label_names))
            .map_err(|e| SegmentError::io(&provided_path, e))?,
        _ => serde_json::Value::Null,
    };
    Ok(serde_json::json!({
        "method": params.method,
        "labels": result_stats,
        "unet": prediction.map(|p| p.about),
        "evaluation": evaluation,
        "warnings": warnings,
    }))
}
