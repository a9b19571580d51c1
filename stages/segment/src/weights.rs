//! Weights on disk: safetensors with nnU-Net's (PyTorch) tensor names, so the file of a surgforge model
//! loads into `PlainConvUNet` and a `PlainConvUNet` state dict loads here.
//!
//! The only renames are structural: nnU-Net nests each encoder stage in one more `nn.Sequential`
//! (`encoder.stages.{s}.0.convs...`), and instance norms are `weight`/`bias` in PyTorch but
//! `gamma`/`beta` in burn. The duplicate paths a PyTorch state dict also carries (`...all_modules...`,
//! `decoder.encoder...`) are ignored.

use crate::network::UNet;
use burn::store::{
    ApplyResult, BurnToPyTorchAdapter, KeyRemapper, ModuleSnapshot, PyTorchToBurnAdapter, SafetensorsStore,
};
use std::path::Path;

/// Writes `net`'s weights to `path` under nnU-Net's names.
pub fn save(net: &UNet, path: &Path) -> Result<(), String> {
    let mut store = SafetensorsStore::from_bytes(None)
        .with_to_adapter(BurnToPyTorchAdapter)
        .with_key_remapping(r"^encoder\.stages\.(\d+)\.convs\.", "encoder.stages.$1.0.convs.");
    // A residual block's projection follows its pooling in PyTorch's `skip` sequence.
    for (s, stage) in net.encoder.stages.iter().enumerate() {
        for (b, block) in stage.blocks.iter().enumerate() {
            if block.pool != [1, 1, 1] && !block.skip.is_empty() {
                store = store.with_key_remapping(
                    format!(r"^encoder\.stages\.{s}\.blocks\.{b}\.skip\.0\."),
                    format!("encoder.stages.{s}.blocks.{b}.skip.1."),
                );
            }
        }
    }
    let mut store = store
        // burn 0.22's adapters rename BatchNorm/LayerNorm/GroupNorm parameters, not InstanceNorm's.
        .with_key_remapping(r"\.norm\.gamma$", ".norm.weight")
        .with_key_remapping(r"\.norm\.beta$", ".norm.bias")
        .metadata("format", "pt");
    net.save_into(&mut store).map_err(|e| e.to_string())?;
    let bytes = canonical_header(store.get_bytes().map_err(|e| e.to_string())?)?;
    let tmp = path.with_extension("safetensors.tmp");
    std::fs::write(&tmp, &bytes).map_err(|e| e.to_string())?;
    std::fs::rename(&tmp, path).map_err(|e| e.to_string())
}

/// The safetensors file `bytes` with its JSON header's keys sorted (burn writes its metadata in hash
/// order), so the same weights give the same bytes.
pub fn canonical_header(bytes: Vec<u8>) -> Result<Vec<u8>, String> {
    let n = bytes.get(..8).map(|b| u64::from_le_bytes(b.try_into().unwrap_or([0; 8])) as usize).unwrap_or(0);
    let header = bytes.get(8..8 + n).ok_or("a safetensors file shorter than its header")?;
    let value: serde_json::Value = serde_json::from_slice(header).map_err(|e| e.to_string())?;
    let mut text = serde_json::to_vec(&value).map_err(|e| e.to_string())?;
    // Padded with spaces to 8 bytes, as the safetensors crate pads.
    while !text.len().is_multiple_of(8) {
        text.push(b' ');
    }
    let mut out = Vec::with_capacity(8 + text.len() + bytes.len() - 8 - n);
    out.extend_from_slice(&(text.len() as u64).to_le_bytes());
    out.extend_from_slice(&text);
    out.extend_from_slice(&bytes[8 + n..]);
    Ok(out)
}

/// Loads weights saved by [`save`] or by PyTorch (`safetensors.torch.save_file(model.state_dict())`
/// with shared tensors dropped) into `net`, whose architecture must match the file's: a missing tensor
/// or a shape that differs is an error naming the tensor.
pub fn load(net: UNet, path: &Path) -> Result<UNet, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("cannot read weights: {e}"))?;
    load_bytes(net, bytes)
}

/// [`load`] from bytes held in memory.
pub fn load_bytes(mut net: UNet, bytes: Vec<u8>) -> Result<UNet, String> {
    let mut store = SafetensorsStore::from_bytes(Some(bytes))
        .with_from_adapter(PyTorchToBurnAdapter)
        .remap(from_pytorch_names())
        .allow_partial(false)
        .validate(true);
    let result = net.load_from(&mut store).map_err(|e| format!("not a readable safetensors file: {e}"))?;
    check(&result)?;
    Ok(net)
}

/// PyTorch's (nnU-Net's) tensor names → this network's: the encoder stages' extra `Sequential` level,
/// a residual block's projection after its pooling, instance norms' `weight`/`bias`.
pub(crate) fn from_pytorch_names() -> KeyRemapper {
    KeyRemapper::from_patterns(vec![
        (r"^encoder\.stages\.(\d+)\.0\.convs\.", "encoder.stages.$1.convs."),
        (r"\.skip\.1\.", ".skip.0."),
        (r"\.norm\.weight$", ".norm.gamma"),
        (r"\.norm\.bias$", ".norm.beta"),
    ])
    .expect("valid patterns")
}

/// A load's result: every tensor the network has came, with its shape.
pub fn check(result: &ApplyResult) -> Result<(), String> {
    if !result.errors.is_empty() {
        let first: Vec<String> = result.errors.iter().take(3).map(|e| e.to_string()).collect();
        return Err(format!("weights do not fit the architecture: {}", first.join("; ")));
    }
    if !result.missing.is_empty() {
        let first: Vec<String> = result.missing.iter().take(3).map(|m| m.0.clone()).collect();
        return Err(format!(
            "{} tensors missing from the weights file (first: {})",
            result.missing.len(),
            first.join(", ")
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::architecture::UNetConfig;
    use burn::prelude::*;

    #[test]
    fn saved_names_are_nnunet_names() {
        let net = UNet::new(&UNetConfig::plain_3d(1, 2, &[2, 4]), &Device::flex());
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("w.safetensors");
        save(&net, &path).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
        let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
        let keys: Vec<&String> = header.as_object().unwrap().keys().collect();
        for k in [
            "encoder.stages.0.0.convs.0.conv.weight",
            "encoder.stages.1.0.convs.1.norm.weight",
            "encoder.stages.1.0.convs.1.norm.bias",
            "decoder.transpconvs.0.weight",
            "decoder.stages.0.convs.0.norm.weight",
            "decoder.seg_layers.0.bias",
        ] {
            assert!(keys.iter().any(|x| *x == k), "{k} not in {keys:?}");
        }
        assert!(!keys.iter().any(|k| k.contains("gamma") || k.contains("beta")), "{keys:?}");
        load(UNet::new(&UNetConfig::plain_3d(1, 2, &[2, 4]), &Device::flex()), &path).unwrap();
    }
}
