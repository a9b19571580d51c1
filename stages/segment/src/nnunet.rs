//! nnU-Net v2 result folders → surgforge models, without Python.
//!
//! A result folder (`nnUNet_results/DatasetXXX/Trainer__Plans__configuration/`) holds `plans.json`,
//! `dataset.json` and `fold_*/checkpoint_final.pth`. [`import_nnunet`] reads:
//! - `plans.json`: the configuration (following `inherits_from`), its patch size, spacing,
//!   normalisation scheme and the architecture (`network_class_name` + `arch_kwargs`, nnU-Net ≥ 2.4's
//!   format), the CT intensity properties (`foreground_intensity_properties_per_channel`), the axis
//!   transposition;
//! - `dataset.json`: labels or regions (with `regions_class_order`), channels;
//! - each fold's checkpoint (PyTorch's zip + pickle format) through burn's `PytorchStore`:
//!   `network_weights` into the network the plans describe (a missing tensor or a shape that differs
//!   is an error naming the checkpoint), and `trainer_name`, `init_args.configuration`,
//!   `inference_allowed_mirroring_axes` from the pickle;
//!
//! and writes a model directory: `model.json` ([`Preparation::Nnunet`], the folds as an ensemble,
//! regions where the dataset has them) and one safetensors file per fold.
//!
//! Covered: `PlainConvUNet` and `ResidualEncoderUNet` (`BasicBlockD`, the ResEnc M/L/XL presets) in 3D,
//! instance norm, LeakyReLU or ReLU, dropout (a no-op at inference), `CTNormalization`, one input
//! channel, labels and regions, any set of folds (`all` included). Refused with an error naming the
//! file: 2D configurations, cascades (`previous_stage`), other normalisation schemes, several input
//! channels, bottleneck blocks, a stem of other width, a transposition other than the identity, plans
//! older than nnU-Net 2.4.

use crate::architecture::UNetConfig;
use crate::error::SegmentError;
use crate::model::{
    LabelSpec, MODEL_FORMAT, MODEL_FORMAT_VERSION, Model, ModelDescription, Normalization, Preparation, Region,
};
use crate::network::UNet;
use burn::prelude::*;
use burn::store::pytorch_reader::{PickleValue, PytorchReader};
use burn::store::{ModuleSnapshot, PytorchStore};
use serde::Serialize;
use serde_json::Value;
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};

/// What to import.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ImportOptions {
    /// The plans' configuration, e.g. `3d_fullres`.
    pub configuration: String,
    /// Fold names (`0`…`4`, `all`); `None`: every `fold_*` folder that holds the checkpoint.
    pub folds: Option<Vec<String>>,
    /// The checkpoint file in each fold folder.
    pub checkpoint: String,
}

impl Default for ImportOptions {
    fn default() -> Self {
        ImportOptions { configuration: "3d_fullres".into(), folds: None, checkpoint: "checkpoint_final.pth".into() }
    }
}

/// What [`import_nnunet`] wrote.
#[derive(Debug, Clone, Serialize)]
pub struct Imported {
    pub model: PathBuf,
    pub network_class_name: String,
    pub trainer: String,
    pub configuration: String,
    pub folds: Vec<String>,
    pub labels: Vec<LabelSpec>,
    pub regions: Vec<Region>,
    pub parameters: usize,
}

/// A JSON file's text (kept for its hash and its order of keys) and value.
fn read_json(path: &Path) -> Result<(String, Value), SegmentError> {
    let text = std::fs::read_to_string(path).map_err(|e| {
        let what = if e.kind() == std::io::ErrorKind::NotFound { "does not exist".to_string() } else { e.to_string() };
        SegmentError::model(path, what)
    })?;
    let value = serde_json::from_str(&text).map_err(|e| SegmentError::model(path, format!("not JSON: {e}")))?;
    Ok((text, value))
}

/// A JSON object's entries in the file's order (nnU-Net's regions follow `dataset.json`'s order of
/// labels, which a sorted map would lose): the top-level object's `key`.
fn ordered_entries(text: &str, key: &str) -> Result<Vec<(String, Value)>, String> {
    use serde::de::{DeserializeSeed, Deserializer, IgnoredAny, MapAccess, Visitor};
    struct Entries;
    impl<'de> Visitor<'de> for Entries {
        type Value = Vec<(String, Value)>;
        fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
            f.write_str("an object")
        }
        fn visit_map<A: MapAccess<'de>>(self, mut m: A) -> Result<Self::Value, A::Error> {
            let mut v = Vec::new();
            while let Some((k, x)) = m.next_entry::<String, Value>()? {
                v.push((k, x));
            }
            Ok(v)
        }
    }
    impl<'de> DeserializeSeed<'de> for Entries {
        type Value = Vec<(String, Value)>;
        fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<Self::Value, D::Error> {
            d.deserialize_map(Entries)
        }
    }
    struct Top<'k>(&'k str);
    impl<'de> Visitor<'de> for Top<'_> {
        type Value = Option<Vec<(String, Value)>>;
        fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
            f.write_str("an object")
        }
        fn visit_map<A: MapAccess<'de>>(self, mut m: A) -> Result<Self::Value, A::Error> {
            let mut found = None;
            while let Some(k) = m.next_key::<String>()? {
                if k == self.0 {
                    found = Some(m.next_value_seed(Entries)?);
                } else {
                    m.next_value::<IgnoredAny>()?;
                }
            }
            Ok(found)
        }
    }
    let mut de = serde_json::Deserializer::from_str(text);
    de.deserialize_map(Top(key)).map_err(|e| e.to_string())?.ok_or_else(|| format!("has no {key:?}"))
}

/// The plans' configuration `name`, its `inherits_from` chain merged (the child's entries win).
fn configuration(plans: &Value, name: &str, path: &Path) -> Result<serde_json::Map<String, Value>, SegmentError> {
    let all = plans
        .get("configurations")
        .and_then(Value::as_object)
        .ok_or_else(|| SegmentError::model(path, "has no \"configurations\""))?;
    let mut chain = Vec::new();
    let mut at = name.to_string();
    loop {
        let c = all.get(&at).and_then(Value::as_object).ok_or_else(|| {
            let names: Vec<&String> = all.keys().collect();
            SegmentError::model(path, format!("has no configuration {at:?} (it has {names:?})"))
        })?;
        chain.push(c);
        match c.get("inherits_from").and_then(Value::as_str) {
            Some(parent) if chain.len() < 16 => at = parent.to_string(),
            Some(_) => return Err(SegmentError::model(path, "configurations inherit from each other in a loop")),
            None => break,
        }
    }
    let mut merged = serde_json::Map::new();
    for c in chain.iter().rev() {
        for (k, v) in c.iter() {
            merged.insert(k.clone(), v.clone());
        }
    }
    Ok(merged)
}

fn usize_list(v: Option<&Value>, n: Option<usize>, what: &str) -> Result<Vec<usize>, String> {
    match v {
        Some(Value::Number(x)) if n.is_some() => {
            let x = x.as_u64().ok_or_else(|| format!("{what} is not a whole number"))? as usize;
            Ok(vec![x; n.unwrap_or(1)])
        }
        Some(Value::Array(a)) => a
            .iter()
            .map(|x| x.as_u64().map(|x| x as usize).ok_or_else(|| format!("{what} holds {x}, not a whole number")))
            .collect(),
        _ => Err(format!("{what} is missing or not a list")),
    }
}

fn triples(v: Option<&Value>, n: usize, what: &str) -> Result<Vec<[usize; 3]>, String> {
    let a = v.and_then(Value::as_array).ok_or_else(|| format!("{what} is missing or not a list"))?;
    if a.len() != n {
        return Err(format!("{what} has {} entries for {n} stages", a.len()));
    }
    a.iter()
        .map(|e| match e {
            Value::Number(_) => usize_list(Some(e), Some(3), what).map(|l| [l[0], l[1], l[2]]),
            _ => {
                let l = usize_list(Some(e), None, what)?;
                match l.as_slice() {
                    [a, b, c] => Ok([*a, *b, *c]),
                    [_, _] => Err(format!("{what} are 2D ({l:?}): 2D configurations are not imported yet")),
                    _ => Err(format!("{what} entry {l:?} is not 3D")),
                }
            }
        })
        .collect()
}

/// The network `arch` (`architecture` of a configuration) describes, with `channels` outputs.
fn architecture(arch: &Value, outputs: usize) -> Result<(UNetConfig, String), String> {
    let class = arch.get("network_class_name").and_then(Value::as_str).ok_or("no architecture.network_class_name")?;
    let kw = arch.get("arch_kwargs").and_then(Value::as_object).ok_or("no architecture.arch_kwargs")?;
    let short = class.rsplit('.').next().unwrap_or(class);
    let residual = match short {
        "PlainConvUNet" => false,
        "ResidualEncoderUNet" => true,
        _ => {
            return Err(format!(
                "network class {class:?} is not one this importer builds (PlainConvUNet, ResidualEncoderUNet)"
            ));
        }
    };
    let s = |k: &str| kw.get(k).and_then(Value::as_str).unwrap_or("");
    if !s("conv_op").ends_with("Conv3d") {
        return Err(format!(
            "conv_op {:?}: only 3D convolutions are imported (2D configurations are not yet)",
            s("conv_op")
        ));
    }
    if !s("norm_op").ends_with("InstanceNorm3d") {
        return Err(format!("norm_op {:?}: only instance norm is imported", s("norm_op")));
    }
    let norm_kw = kw.get("norm_op_kwargs").and_then(Value::as_object);
    if norm_kw.and_then(|m| m.get("affine")).and_then(Value::as_bool) == Some(false) {
        return Err("norm_op_kwargs.affine is false: only affine instance norms are imported".into());
    }
    let eps = norm_kw.and_then(|m| m.get("eps")).and_then(Value::as_f64).unwrap_or(1e-5);
    let nonlin_kw = kw.get("nonlin_kwargs").and_then(Value::as_object);
    let negative_slope = match s("nonlin").rsplit('.').next().unwrap_or("") {
        "LeakyReLU" => nonlin_kw.and_then(|m| m.get("negative_slope")).and_then(Value::as_f64).unwrap_or(0.01),
        "ReLU" => 0.0,
        other => return Err(format!("nonlin {other:?}: only LeakyReLU and ReLU are imported")),
    };
    let n = kw
        .get("n_stages")
        .and_then(Value::as_u64)
        .map(|n| n as usize)
        .or_else(|| kw.get("features_per_stage").and_then(Value::as_array).map(Vec::len))
        .ok_or("arch_kwargs has no n_stages")?;
    let features = usize_list(kw.get("features_per_stage"), Some(n), "features_per_stage")?;
    let kernel_sizes = triples(kw.get("kernel_sizes"), n, "kernel_sizes")?;
    let strides = triples(kw.get("strides"), n, "strides")?;
    let decoder =
        usize_list(kw.get("n_conv_per_stage_decoder"), Some(n.saturating_sub(1)), "n_conv_per_stage_decoder")?;
    let (n_conv, blocks) = if residual {
        if let Some(b) = kw.get("block").and_then(Value::as_str)
            && !b.ends_with("BasicBlockD")
        {
            return Err(format!("block {b:?}: only BasicBlockD residual blocks are imported"));
        }
        if let Some(stem) = kw.get("stem_channels").and_then(Value::as_u64)
            && stem as usize != features.first().copied().unwrap_or(0)
        {
            return Err(format!("stem_channels {stem} differs from the first stage's features: not imported"));
        }
        let b = usize_list(kw.get("n_blocks_per_stage"), Some(n), "n_blocks_per_stage")?;
        (b.clone(), Some(b))
    } else {
        (usize_list(kw.get("n_conv_per_stage"), Some(n), "n_conv_per_stage")?, None)
    };
    let cfg = UNetConfig {
        input_channels: 1,
        num_classes: outputs,
        features_per_stage: features,
        kernel_sizes,
        strides,
        n_conv_per_stage: n_conv,
        n_conv_per_stage_decoder: decoder,
        conv_bias: kw.get("conv_bias").and_then(Value::as_bool).unwrap_or(false),
        norm_eps: eps,
        negative_slope,
        n_blocks_per_stage: blocks,
    };
    cfg.validate().map_err(|(f, p)| format!("arch_kwargs give an invalid network: {f} {p}"))?;
    Ok((cfg, class.to_string()))
}

/// Labels (softmax classes) or regions of `dataset.json`, as nnU-Net's `LabelManager` reads them.
fn labels_and_regions(text: &str) -> Result<(Vec<LabelSpec>, Vec<Region>), String> {
    let entries = ordered_entries(text, "labels")?;
    let dataset: Value = serde_json::from_str(text).map_err(|e| e.to_string())?;
    let value = |v: &Value, name: &str| -> Result<Vec<u8>, String> {
        let list: Vec<&Value> = match v {
            Value::Array(a) => a.iter().collect(),
            x => vec![x],
        };
        list.iter()
            .map(|x| {
                x.as_u64()
                    .filter(|&x| x <= 255)
                    .map(|x| x as u8)
                    .ok_or_else(|| format!("label {name:?} has value {x}, not one of 0…255"))
            })
            .collect()
    };
    let mut background = false;
    let mut fg = Vec::new();
    for (name, v) in &entries {
        let vals = value(v, name)?;
        if name == "background" {
            if vals != [0] {
                return Err(format!("background is {vals:?}, not 0"));
            }
            background = true;
        } else if name != "ignore" {
            fg.push((name.clone(), vals));
        }
    }
    if !background {
        return Err("labels have no background".into());
    }
    let has_regions = fg.iter().any(|(_, v)| v.len() > 1);
    if !has_regions {
        let mut labels: Vec<LabelSpec> = std::iter::once(LabelSpec { name: "background".into(), value: 0 })
            .chain(fg.iter().map(|(n, v)| LabelSpec { name: n.clone(), value: v[0] }))
            .collect();
        labels.sort_by_key(|l| l.value);
        if labels.iter().enumerate().any(|(i, l)| l.value as usize != i) {
            let v: Vec<u8> = labels.iter().map(|l| l.value).collect();
            return Err(format!("label values {v:?} are not 0, 1, 2, … in a row, as nnU-Net requires"));
        }
        return Ok((labels, Vec::new()));
    }
    let order = dataset
        .get("regions_class_order")
        .and_then(Value::as_array)
        .ok_or("labels are regions but there is no regions_class_order")?;
    if order.len() != fg.len() {
        return Err(format!("regions_class_order has {} entries for {} regions", order.len(), fg.len()));
    }
    let mut regions = Vec::new();
    for ((name, vals), o) in fg.iter().zip(order) {
        let v = value(o, "regions_class_order")?;
        regions.push(Region { name: name.clone(), labels: vals.clone(), value: v[0] });
    }
    let labels = std::iter::once(LabelSpec { name: "background".into(), value: 0 })
        .chain(regions.iter().map(|r| LabelSpec { name: r.name.clone(), value: r.value }))
        .collect();
    Ok((labels, regions))
}

fn pickle_str(v: &PickleValue) -> Option<String> {
    match v {
        PickleValue::String(s) => Some(s.clone()),
        PickleValue::Int(i) => Some(i.to_string()),
        _ => None,
    }
}

fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes).iter().map(|b| format!("{b:02x}")).collect()
}

/// Reads the nnU-Net v2 result folder `dir` and writes the model directory `out` (see the module
/// documentation). `out` appears whole or not at all: it is written beside itself and renamed.
pub fn import_nnunet(dir: &Path, opts: &ImportOptions, out: &Path) -> Result<Imported, SegmentError> {
    let plans_path = dir.join("plans.json");
    let dataset_path = dir.join("dataset.json");
    let (plans_text, plans) = read_json(&plans_path)?;
    let (dataset_text, dataset) = read_json(&dataset_path)?;
    let plans_err = |p: String| SegmentError::model(&plans_path, p);
    let config = configuration(&plans, &opts.configuration, &plans_path)?;
    if let Some(prev) = config.get("previous_stage").and_then(Value::as_str) {
        return Err(plans_err(format!(
            "configuration {:?} is a cascade stage (previous stage {prev:?}): cascades are not imported yet; import {prev:?} or 3d_fullres",
            opts.configuration
        )));
    }
    if let Some(t) = plans.get("transpose_forward")
        && t != &serde_json::json!([0, 1, 2])
    {
        return Err(plans_err(format!("transpose_forward {t}: only the identity is imported")));
    }
    let channels = dataset.get("channel_names").or_else(|| dataset.get("modality")).and_then(Value::as_object);
    if channels.map(|c| c.len()) != Some(1) {
        return Err(SegmentError::model(&dataset_path, "only models of one input channel (CT) are imported"));
    }
    let schemes = config.get("normalization_schemes").cloned().unwrap_or(Value::Null);
    if schemes != serde_json::json!(["CTNormalization"]) {
        return Err(plans_err(format!("normalization_schemes {schemes}: only [\"CTNormalization\"] is imported")));
    }
    let props = plans
        .pointer("/foreground_intensity_properties_per_channel/0")
        .ok_or_else(|| plans_err("has no foreground_intensity_properties_per_channel for channel 0".into()))?;
    let prop = |k: &str| -> Result<f32, SegmentError> {
        props
            .get(k)
            .and_then(Value::as_f64)
            .map(|v| v as f32)
            .ok_or_else(|| plans_err(format!("intensity property {k} is missing")))
    };
    let normalization = Normalization {
        clip_hu: [prop("percentile_00_5")?, prop("percentile_99_5")?],
        percentiles: [0.5, 99.5],
        mean: prop("mean")?,
        std: prop("std")?.max(1e-8),
    };
    let (labels, regions) = labels_and_regions(&dataset_text).map_err(|p| SegmentError::model(&dataset_path, p))?;
    let outputs = if regions.is_empty() { labels.len() } else { regions.len() };
    let arch_value = config.get("architecture").ok_or_else(|| {
        plans_err(if config.contains_key("UNet_class_name") {
            "plans from nnU-Net before 2.4 (UNet_class_name, no architecture entry): re-plan with nnU-Net ≥ 2.4".into()
        } else {
            format!("configuration {:?} has no architecture", opts.configuration)
        })
    })?;
    let (arch, class) = architecture(arch_value, outputs).map_err(plans_err)?;
    let patch = usize_list(config.get("patch_size"), None, "patch_size").map_err(plans_err)?;
    let spacing: Vec<f64> = config
        .get("spacing")
        .and_then(Value::as_array)
        .map(|a| a.iter().filter_map(Value::as_f64).collect())
        .unwrap_or_default();
    let ([pd, ph, pw], [sd, sh, sw]) = match (patch.as_slice(), spacing.as_slice()) {
        ([a, b, c], [x, y, z]) => ([*a, *b, *c], [*x, *y, *z]),
        _ => return Err(plans_err(format!("patch_size {patch:?} and spacing {spacing:?} are not 3D"))),
    };

    // Folds.
    let folds: Vec<String> = match &opts.folds {
        Some(f) => f.clone(),
        None => {
            let mut f: Vec<String> = std::fs::read_dir(dir)
                .map_err(|e| SegmentError::model(dir, format!("cannot list the folder: {e}")))?
                .filter_map(|e| e.ok())
                .filter_map(|e| e.file_name().to_str().and_then(|n| n.strip_prefix("fold_")).map(String::from))
                .filter(|f| dir.join(format!("fold_{f}")).join(&opts.checkpoint).is_file())
                .collect();
            f.sort();
            f
        }
    };
    if folds.is_empty() {
        return Err(SegmentError::model(dir, format!("no fold_*/{} in the folder", opts.checkpoint)));
    }
    let device = Device::flex();
    let mut nets: Vec<UNet> = Vec::new();
    let mut trainer = String::new();
    let mut mirror_axes: Vec<usize> = Vec::new();
    let mut checkpoints = Vec::new();
    for (i, fold) in folds.iter().enumerate() {
        let ckpt = dir.join(format!("fold_{fold}")).join(&opts.checkpoint);
        if !ckpt.is_file() {
            return Err(SegmentError::model(&ckpt, "does not exist (a fold named but not in the folder)"));
        }
        let bad = |p: String| SegmentError::model(&ckpt, p);
        // The pickle once (its tensors stay in the file): the entries nnU-Net's predictor reads.
        let root = match PytorchReader::read_pickle_data(&ckpt, None) {
            Ok(PickleValue::Dict(root)) => root,
            Ok(_) => return Err(bad("not a readable nnU-Net checkpoint: its pickle is no dict".into())),
            Err(e) => return Err(bad(format!("not a readable nnU-Net checkpoint: {e}"))),
        };
        let name =
            root.get("trainer_name").ok_or_else(|| bad("not a readable nnU-Net checkpoint: no trainer_name".into()))?;
        let name = pickle_str(name).ok_or_else(|| bad("trainer_name is not text".into()))?;
        if let Some(PickleValue::Dict(init)) = root.get("init_args")
            && let Some(c) = init.get("configuration").and_then(pickle_str)
            && c != opts.configuration
        {
            return Err(bad(format!("was trained as configuration {c:?}, not {:?}", opts.configuration)));
        }
        let axes = match root.get("inference_allowed_mirroring_axes") {
            Some(PickleValue::List(a)) => a
                .iter()
                .map(|v| match v {
                    PickleValue::Int(x) if (0..3).contains(x) => Ok(*x as usize),
                    other => Err(bad(format!("inference_allowed_mirroring_axes holds {other:?}"))),
                })
                .collect::<Result<Vec<_>, _>>()?,
            _ => Vec::new(),
        };
        if i == 0 {
            trainer = name;
            mirror_axes = axes;
        }
        let mut store = PytorchStore::from_file(&ckpt)
            .with_top_level_key("network_weights")
            .remap(crate::weights::from_pytorch_names())
            .map_indices_contiguous(false)
            .allow_partial(false)
            .validate(true);
        let mut net = UNet::new(&arch, &device);
        let result = net.load_from(&mut store).map_err(|e| {
            // burn's report is a table; its mismatch lines say what is wrong.
            let text = e.to_string();
            let lines: Vec<&str> = text
                .lines()
                .map(|l| l.trim_start_matches(['│', '├', '└', ' ']).trim_start_matches("⚠️").trim())
                .filter(|l| l.contains("mismatch") || l.starts_with("Missing") || l.contains("not found"))
                .take(3)
                .collect();
            let what = if lines.is_empty() { text.lines().next().unwrap_or("").to_string() } else { lines.join("; ") };
            bad(format!("network_weights do not fit the {class} the plans describe: {what}"))
        })?;
        crate::weights::check(&result).map_err(|p| bad(format!("{p} (the plans describe {class})")))?;
        nets.push(net);
        checkpoints.push(serde_json::json!({
            "fold": fold,
            "file": format!("fold_{fold}/{}", opts.checkpoint),
            "sha256": sha256_hex(&std::fs::read(&ckpt).map_err(|e| bad(e.to_string()))?),
        }));
    }
    let file_of = |f: &String| format!("fold_{f}.safetensors");
    let description = ModelDescription {
        format: MODEL_FORMAT.into(),
        format_version: MODEL_FORMAT_VERSION,
        name: format!(
            "{}/{}",
            plans.get("dataset_name").and_then(Value::as_str).unwrap_or("nnU-Net"),
            opts.configuration
        ),
        architecture: arch,
        patch_size: [pd, ph, pw],
        spacing_mm: [sd, sh, sw],
        normalization,
        labels: labels.clone(),
        mirror_axes,
        weights: file_of(&folds[0]),
        ensemble: folds[1..].iter().map(file_of).collect(),
        regions: regions.clone(),
        preparation: Preparation::Nnunet,
        provenance: serde_json::json!({
            "imported_from": "nnU-Net v2 result folder",
            "folder": dir.file_name().and_then(|n| n.to_str()).unwrap_or(""),
            "dataset_name": plans.get("dataset_name"),
            "plans_name": plans.get("plans_name"),
            "configuration": opts.configuration,
            "trainer": trainer,
            "network_class_name": class,
            "plans_sha256": sha256_hex(plans_text.as_bytes()),
            "dataset_sha256": sha256_hex(dataset_text.as_bytes()),
            "checkpoints": checkpoints,
        }),
    };
    description.validate().map_err(|(f, p)| plans_err(format!("the imported model is invalid: {f} {p}")))?;
    let parameters = nets[0].num_params();
    let mut nets = nets.into_iter();
    let model = Model { description, net: nets.next().expect("one fold"), ensemble: nets.collect(), device };
    // Written beside `out`, then renamed over it.
    let name = out.file_name().and_then(|n| n.to_str()).unwrap_or("model");
    let staging = out.with_file_name(format!(".{name}.importing"));
    if staging.exists() {
        std::fs::remove_dir_all(&staging).map_err(|e| SegmentError::io(&staging, e))?;
    }
    model.save(&staging)?;
    if out.exists() {
        std::fs::remove_dir_all(out).map_err(|e| SegmentError::io(out, e))?;
    }
    std::fs::rename(&staging, out).map_err(|e| SegmentError::io(out, e))?;
    Ok(Imported {
        model: out.to_path_buf(),
        network_class_name: class,
        trainer,
        configuration: opts.configuration.clone(),
        folds,
        labels,
        regions,
        parameters,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kits_regions_keep_the_files_order() {
        let text = r#"{"channel_names": {"0": "CT"}, "labels": {"background": 0, "kidney": [1, 2, 3],
            "masses": [2, 3], "tumor": 2}, "regions_class_order": [1, 3, 2]}"#;
        let (labels, regions) = labels_and_regions(text).unwrap();
        let names: Vec<(&str, u8)> = regions.iter().map(|r| (r.name.as_str(), r.value)).collect();
        assert_eq!(names, vec![("kidney", 1), ("masses", 3), ("tumor", 2)]);
        assert_eq!(regions[1].labels, vec![2, 3]);
        assert_eq!(labels.len(), 4);
        let text = r#"{"labels": {"background": 0, "tumor": 2, "kidney": 1}}"#;
        let (labels, regions) = labels_and_regions(text).unwrap();
        assert!(regions.is_empty());
        assert_eq!(labels.iter().map(|l| l.name.as_str()).collect::<Vec<_>>(), vec!["background", "kidney", "tumor"]);
        let gap = r#"{"labels": {"background": 0, "tumor": 2}}"#;
        assert!(labels_and_regions(gap).unwrap_err().contains("in a row"));
        let no_order = r#"{"labels": {"background": 0, "kidney": [1, 2], "tumor": 2}}"#;
        assert!(labels_and_regions(no_order).unwrap_err().contains("regions_class_order"));
    }

    #[test]
    fn architectures_outside_the_importer_are_named() {
        let arch = |class: &str, extra: Value| {
            let mut kw = serde_json::json!({"n_stages": 2, "features_per_stage": [4, 8],
                "conv_op": "torch.nn.modules.conv.Conv3d", "kernel_sizes": [[3, 3, 3], [3, 3, 3]],
                "strides": [[1, 1, 1], [2, 2, 2]], "n_conv_per_stage": [2, 2], "n_blocks_per_stage": [1, 2],
                "n_conv_per_stage_decoder": [2], "conv_bias": true,
                "norm_op": "torch.nn.modules.instancenorm.InstanceNorm3d", "norm_op_kwargs": {"eps": 1e-5, "affine": true},
                "nonlin": "torch.nn.LeakyReLU", "nonlin_kwargs": {"inplace": true}});
            for (k, v) in extra.as_object().unwrap() {
                kw[k] = v.clone();
            }
            architecture(&serde_json::json!({"network_class_name": class, "arch_kwargs": kw}), 3)
        };
        let (plain, _) =
            arch("dynamic_network_architectures.architectures.unet.PlainConvUNet", serde_json::json!({})).unwrap();
        assert!(!plain.is_residual());
        assert_eq!(plain.negative_slope, 0.01);
        let (res, _) =
            arch("dynamic_network_architectures.architectures.unet.ResidualEncoderUNet", serde_json::json!({}))
                .unwrap();
        assert_eq!(res.n_blocks_per_stage, Some(vec![1, 2]));
        let e = arch(
            "dynamic_network_architectures.architectures.unet.ResidualEncoderUNet",
            serde_json::json!({"block": "dynamic_network_architectures.building_blocks.residual.BottleneckD"}),
        )
        .unwrap_err();
        assert!(e.contains("BottleneckD"), "{e}");
        let e = arch("my.SwinUNETR", serde_json::json!({})).unwrap_err();
        assert!(e.contains("SwinUNETR"), "{e}");
        let e = arch("x.PlainConvUNet", serde_json::json!({"conv_op": "torch.nn.modules.conv.Conv2d"})).unwrap_err();
        assert!(e.contains("2D"), "{e}");
        let e = arch("x.PlainConvUNet", serde_json::json!({"norm_op": "torch.nn.BatchNorm3d"})).unwrap_err();
        assert!(e.contains("instance norm"), "{e}");
        let (relu, _) = arch("x.PlainConvUNet", serde_json::json!({"nonlin": "torch.nn.ReLU"})).unwrap();
        assert_eq!(relu.negative_slope, 0.0);
    }
}
