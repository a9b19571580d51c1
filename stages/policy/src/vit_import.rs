//! A pretrained ViT checkpoint (safetensors) as the policy's frame encoder, for users who have one
//! (ImageNet weights cannot be fetched here). Two naming schemes are read:
//!
//! * **timm** (`VisionTransformer.state_dict()`, e.g. `vit_base_patch16_224`): `patch_embed.proj`,
//!   `cls_token`, `pos_embed`, `blocks.{i}.{norm1, attn.qkv, attn.proj, norm2, mlp.fc1, mlp.fc2}`,
//!   `norm`;
//! * **Hugging Face transformers** (`ViTModel`, e.g. `google/vit-base-patch16-224-in21k`):
//!   `embeddings.{patch_embeddings.projection, cls_token, position_embeddings}`,
//!   `encoder.layer.{i}.{layernorm_before, attention.attention.{query, key, value},
//!   attention.output.dense, layernorm_after, intermediate.dense, output.dense}`, `layernorm` (the
//!   4.x names the Hub's files carry), or 5.x's `layers.{i}.{layernorm_before,
//!   attention.{q,k,v,o}_proj, layernorm_after, mlp.fc1, mlp.fc2}`;
//!
//! each under any prefix (`vit.`, `model.`, ...); classifier heads and other tensors are ignored.
//! The checkpoint must have the config's width, depth, patch size and MLP width (an error names the
//! tensor whose shape differs); heads cannot be read off the weights, so `network.vit_heads` must
//! be the checkpoint's. What may differ, adapted as timm adapts it:
//!
//! * **channels** — an RGB checkpoint for RGB-D frames: the depth channel's patch filters start as
//!   the mean of the RGB ones (a 4-channel checkpoint is taken as is);
//! * **image size** — position embeddings of another grid are resampled bilinearly (half-pixel
//!   centres, as `F.interpolate(..., align_corners=False)`), the class token's kept.
//!
//! F32, F16 and BF16 tensors are read. PyTorch's `Linear` is `[out, in]`, burn's `[in, out]`:
//! weights are transposed; timm's fused `qkv` is split into query, key and value in that order.

use std::path::{Path, PathBuf};

use burn::module::Param;
use burn::nn::{LayerNorm, Linear};
use burn::prelude::*;
use safetensors::{Dtype, SafeTensors};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::config::PolicyConfig;
use crate::error::{PolicyError, Result};
use crate::model::Vit;

/// What was imported, for the policy's provenance.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VitImport {
    pub source: PathBuf,
    pub sha256: String,
    /// `timm`, `transformers` (4.x names, the Hub's files) or `transformers 5`.
    pub naming: String,
    /// The prefix the names carried (`""` when none).
    pub prefix: String,
    /// How many tensors were used.
    pub tensors: usize,
    /// What had to be adapted (channels, position grid).
    pub adapted: Vec<String>,
}

/// The names of one scheme, relative to its prefix.
struct Naming {
    name: &'static str,
    patch_weight: &'static str,
    patch_bias: &'static str,
    cls: &'static str,
    pos: &'static str,
    final_norm: &'static str,
    block: fn(usize, Role) -> String,
}

#[derive(Clone, Copy)]
enum Role {
    AttnNorm,
    /// timm: one fused tensor; transformers: query, key and value apart.
    Qkv,
    Query,
    Key,
    Value,
    AttnOut,
    MlpNorm,
    Fc1,
    Fc2,
}

const TIMM: Naming = Naming {
    name: "timm",
    patch_weight: "patch_embed.proj.weight",
    patch_bias: "patch_embed.proj.bias",
    cls: "cls_token",
    pos: "pos_embed",
    final_norm: "norm",
    block: |i, r| {
        let part = match r {
            Role::AttnNorm => "norm1",
            Role::Qkv => "attn.qkv",
            Role::Query | Role::Key | Role::Value => unreachable!("timm fuses q, k and v"),
            Role::AttnOut => "attn.proj",
            Role::MlpNorm => "norm2",
            Role::Fc1 => "mlp.fc1",
            Role::Fc2 => "mlp.fc2",
        };
        format!("blocks.{i}.{part}")
    },
};

/// transformers 4.x's names, which the checkpoints on the Hugging Face Hub carry.
const TRANSFORMERS: Naming = Naming {
    name: "transformers",
    patch_weight: "embeddings.patch_embeddings.projection.weight",
    patch_bias: "embeddings.patch_embeddings.projection.bias",
    cls: "embeddings.cls_token",
    pos: "embeddings.position_embeddings",
    final_norm: "layernorm",
    block: |i, r| {
        let part = match r {
            Role::AttnNorm => "layernorm_before",
            Role::Qkv => unreachable!("transformers keeps q, k and v apart"),
            Role::Query => "attention.attention.query",
            Role::Key => "attention.attention.key",
            Role::Value => "attention.attention.value",
            Role::AttnOut => "attention.output.dense",
            Role::MlpNorm => "layernorm_after",
            Role::Fc1 => "intermediate.dense",
            Role::Fc2 => "output.dense",
        };
        format!("encoder.layer.{i}.{part}")
    },
};

/// transformers 5.x's names (what `save_pretrained` writes now; it reads the 4.x ones too).
const TRANSFORMERS_5: Naming = Naming {
    name: "transformers 5",
    block: |i, r| {
        let part = match r {
            Role::AttnNorm => "layernorm_before",
            Role::Qkv => unreachable!("transformers keeps q, k and v apart"),
            Role::Query => "attention.q_proj",
            Role::Key => "attention.k_proj",
            Role::Value => "attention.v_proj",
            Role::AttnOut => "attention.o_proj",
            Role::MlpNorm => "layernorm_after",
            Role::Fc1 => "mlp.fc1",
            Role::Fc2 => "mlp.fc2",
        };
        format!("layers.{i}.{part}")
    },
    ..TRANSFORMERS
};

/// The checkpoint's tensors by name, read as f32.
struct Checkpoint<'a> {
    path: &'a Path,
    st: SafeTensors<'a>,
    prefix: String,
    used: usize,
}

impl Checkpoint<'_> {
    fn err(&self, reason: impl ToString) -> PolicyError {
        PolicyError::Model { path: self.path.to_path_buf(), reason: reason.to_string() }
    }

    /// `name` (under the prefix) as f32 values, its shape checked against `shape`.
    fn get(&mut self, name: &str, shape: &[usize]) -> Result<Vec<f32>> {
        let (values, got) = self.get_any(name)?;
        if got != shape {
            return Err(self.err(format!("`{}{name}` is {got:?}, the config needs {shape:?}", self.prefix)));
        }
        Ok(values)
    }

    /// `name` (under the prefix) as f32 values and its shape.
    fn get_any(&mut self, name: &str) -> Result<(Vec<f32>, Vec<usize>)> {
        let full = format!("{}{name}", self.prefix);
        let view = self.st.tensor(&full).map_err(|_| self.err(format!("no tensor `{full}`")))?;
        let data = view.data();
        let values: Vec<f32> = match view.dtype() {
            Dtype::F32 => data.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect(),
            Dtype::F16 => data.chunks_exact(2).map(|b| half::f16::from_le_bytes([b[0], b[1]]).to_f32()).collect(),
            Dtype::BF16 => data.chunks_exact(2).map(|b| half::bf16::from_le_bytes([b[0], b[1]]).to_f32()).collect(),
            other => return Err(self.err(format!("`{full}` is {other:?}; F32, F16 or BF16 are read"))),
        };
        self.used += 1;
        Ok((values, view.shape().to_vec()))
    }
}

fn param<const D: usize>(values: Vec<f32>, shape: [usize; D], device: &Device) -> Param<Tensor<D>> {
    Param::from_tensor(Tensor::from_data(TensorData::new(values, shape), device))
}

/// PyTorch's `[out, in]` as burn's `[in, out]`.
fn transposed(values: &[f32], out: usize, inp: usize) -> Vec<f32> {
    let mut t = vec![0f32; values.len()];
    for o in 0..out {
        for i in 0..inp {
            t[i * out + o] = values[o * inp + i];
        }
    }
    t
}

fn set_linear(l: &mut Linear, w: &[f32], b: Vec<f32>, out: usize, inp: usize, device: &Device) {
    l.weight = param(transposed(w, out, inp), [inp, out], device);
    l.bias = Some(param(b, [out], device));
}

fn set_norm(n: &mut LayerNorm, ck: &mut Checkpoint, name: &str, d: usize, device: &Device) -> Result<()> {
    n.gamma = param(ck.get(&format!("{name}.weight"), &[d])?, [d], device);
    n.beta = Some(param(ck.get(&format!("{name}.bias"), &[d])?, [d], device));
    Ok(())
}

fn linear(l: &mut Linear, ck: &mut Checkpoint, name: &str, out: usize, inp: usize, device: &Device) -> Result<()> {
    let w = ck.get(&format!("{name}.weight"), &[out, inp])?;
    let b = ck.get(&format!("{name}.bias"), &[out])?;
    set_linear(l, &w, b, out, inp, device);
    Ok(())
}

/// Bilinear resampling of a `[g0, g0, d]` grid to `[g1, g1, d]`, half-pixel centres.
fn resample_grid(src: &[f32], g0: usize, g1: usize, d: usize) -> Vec<f32> {
    let mut out = vec![0f32; g1 * g1 * d];
    let coord = |o: usize| -> (usize, usize, f32) {
        let x = ((o as f64 + 0.5) * g0 as f64 / g1 as f64 - 0.5).clamp(0.0, (g0 - 1) as f64);
        let i = (x.floor() as usize).min(g0 - 1);
        let j = (i + 1).min(g0 - 1);
        (i, j, (x - i as f64) as f32)
    };
    for y in 0..g1 {
        let (y0, y1, fy) = coord(y);
        for x in 0..g1 {
            let (x0, x1, fx) = coord(x);
            for c in 0..d {
                let v = |yy: usize, xx: usize| src[(yy * g0 + xx) * d + c];
                out[(y * g1 + x) * d + c] = (v(y0, x0) * (1.0 - fx) + v(y0, x1) * fx) * (1.0 - fy)
                    + (v(y1, x0) * (1.0 - fx) + v(y1, x1) * fx) * fy;
            }
        }
    }
    out
}

/// The lower-case hex sha256 of `bytes` (what [`VitImport::sha256`] records).
pub(crate) fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes).iter().map(|b| format!("{b:02x}")).collect()
}

/// Replaces `vit`'s weights with the checkpoint at `path` (see the module's notes); `device` is
/// the network's (the autodiff one when training).
pub fn import_vit(vit: &mut Vit, path: &Path, cfg: &PolicyConfig, device: &Device) -> Result<VitImport> {
    let bytes = std::fs::read(path).map_err(|e| PolicyError::io(path, e))?;
    let sha256 = sha256_hex(&bytes);
    let st = SafeTensors::deserialize(&bytes)
        .map_err(|e| PolicyError::Model { path: path.to_path_buf(), reason: format!("not a safetensors file: {e}") })?;
    let names = st.names();
    // The scheme whose patch embedding and first block are there, under the shortest prefix.
    let found = [&TIMM, &TRANSFORMERS, &TRANSFORMERS_5].into_iter().find_map(|n| {
        let mut hits: Vec<&str> = names
            .iter()
            .filter_map(|k| k.strip_suffix(n.patch_weight))
            .filter(|p| p.is_empty() || p.ends_with('.'))
            .filter(|p| names.contains(&format!("{p}{}.weight", (n.block)(0, Role::AttnNorm)).as_str()))
            .collect();
        hits.sort_unstable_by_key(|p| (p.len(), p.to_string()));
        hits.first().map(|p| (n, p.to_string()))
    });
    let Some((naming, prefix)) = found else {
        return Err(PolicyError::Model {
            path: path.to_path_buf(),
            reason: format!(
                "no ViT (timm's `{}` and `{}`, or transformers' `{}` and `{}`) among its tensors",
                TIMM.patch_weight,
                (TIMM.block)(0, Role::AttnNorm),
                TRANSFORMERS.patch_weight,
                (TRANSFORMERS.block)(0, Role::AttnNorm)
            ),
        });
    };
    // What this encoder has no place for: timm's layer scale, query/key norms, a pre-norm (CLIP),
    // register tokens.
    let unsupported = ["ls1.gamma", "attn.q_norm.weight", "norm_pre.weight", "reg_token"];
    if let Some(k) = names
        .iter()
        .find(|k| k.strip_prefix(prefix.as_str()).is_some_and(|rest| unsupported.iter().any(|u| rest.ends_with(u))))
    {
        return Err(PolicyError::Model {
            path: path.to_path_buf(),
            reason: format!(
                "`{k}`: a ViT variant this encoder does not have (layer scale, q/k norms, pre-norm or registers)"
            ),
        });
    }
    let mut ck = Checkpoint { path, st, prefix: prefix.clone(), used: 0 };
    let n = &cfg.network;
    let (d, p, c, g) = (n.vit_dim, n.patch_size, cfg.channels(), n.image_size / n.patch_size);
    let hidden = d * n.vit_mlp_ratio;
    let mut adapted = Vec::new();

    // Patch embedding, channels adapted.
    let (w, shape) = ck.get_any(naming.patch_weight)?;
    if shape.len() != 4
        || shape[0] != d
        || shape[2] != p
        || shape[3] != p
        || !(shape[1] == c || (shape[1] == 3 && c == 4))
    {
        return Err(ck.err(format!(
            "`{prefix}{}` is {shape:?}, the config needs [{d}, {c}, {p}, {p}] (network.vit_dim, channels, network.patch_size{})",
            naming.patch_weight,
            if c == 4 { "; an RGB checkpoint is widened to RGB-D" } else { "" }
        )));
    }
    let w = if shape[1] == c {
        w
    } else {
        adapted.push("patch filters: RGB widened to RGB-D, the depth channel the mean of the colour channels".into());
        let k = p * p;
        let mut out = Vec::with_capacity(d * 4 * k);
        for f in w.chunks_exact(3 * k) {
            out.extend_from_slice(f);
            out.extend((0..k).map(|i| (f[i] + f[k + i] + f[2 * k + i]) / 3.0));
        }
        out
    };
    vit.patch_embed.weight = param(w, [d, c, p, p], device);
    vit.patch_embed.bias = Some(param(ck.get(naming.patch_bias, &[d])?, [d], device));
    vit.cls_token = param(ck.get(naming.cls, &[1, 1, d])?, [1, 1, d], device);

    // Position embeddings, the grid resampled.
    let (pos, shape) = ck.get_any(naming.pos)?;
    let tokens = shape.get(1).copied().unwrap_or(0);
    let g0 = ((tokens.saturating_sub(1)) as f64).sqrt().round() as usize;
    if shape.len() != 3 || shape[0] != 1 || shape[2] != d || g0 == 0 || g0 * g0 + 1 != tokens {
        return Err(ck.err(format!(
            "`{prefix}{}` is {shape:?}, not [1, 1 + a square grid, {d}] (a class token and the patches' positions)",
            naming.pos
        )));
    }
    let pos = if g0 == g {
        pos
    } else {
        adapted.push(format!("position embeddings: {g0} x {g0} grid resampled bilinearly to {g} x {g}"));
        let mut out = pos[..d].to_vec();
        out.extend(resample_grid(&pos[d..], g0, g, d));
        out
    };
    vit.pos_embed = param(pos, [1, g * g + 1, d], device);

    // Blocks.
    let depth = (0..).take_while(|&i| names_has_block(&ck, naming, i)).count();
    if depth != n.vit_depth {
        return Err(ck.err(format!("{depth} transformer blocks, the config (network.vit_depth) needs {}", n.vit_depth)));
    }
    for (i, layer) in vit.encoder.layers.iter_mut().enumerate() {
        let name = |r| (naming.block)(i, r);
        // burn's pre-norm layer: norm_2 before attention, norm_1 before the MLP.
        set_norm(&mut layer.norm_2, &mut ck, &name(Role::AttnNorm), d, device)?;
        if std::ptr::eq(naming, &TIMM) {
            let qkv = name(Role::Qkv);
            let w = ck.get(&format!("{qkv}.weight"), &[3 * d, d])?;
            let b = ck.get(&format!("{qkv}.bias"), &[3 * d])?;
            let m = &mut layer.mha;
            for (k, l) in [&mut m.query, &mut m.key, &mut m.value].into_iter().enumerate() {
                set_linear(l, &w[k * d * d..(k + 1) * d * d], b[k * d..(k + 1) * d].to_vec(), d, d, device);
            }
        } else {
            linear(&mut layer.mha.query, &mut ck, &name(Role::Query), d, d, device)?;
            linear(&mut layer.mha.key, &mut ck, &name(Role::Key), d, d, device)?;
            linear(&mut layer.mha.value, &mut ck, &name(Role::Value), d, d, device)?;
        }
        linear(&mut layer.mha.output, &mut ck, &name(Role::AttnOut), d, d, device)?;
        set_norm(&mut layer.norm_1, &mut ck, &name(Role::MlpNorm), d, device)?;
        linear(&mut layer.pwff.linear_inner, &mut ck, &name(Role::Fc1), hidden, d, device)?;
        linear(&mut layer.pwff.linear_outer, &mut ck, &name(Role::Fc2), d, hidden, device)?;
    }
    set_norm(&mut vit.norm, &mut ck, naming.final_norm, d, device)?;
    Ok(VitImport { source: path.to_path_buf(), sha256, naming: naming.name.into(), prefix, tensors: ck.used, adapted })
}

/// Whether block `i`'s attention norm is in the checkpoint.
fn names_has_block(ck: &Checkpoint, naming: &Naming, i: usize) -> bool {
    let name = format!("{}{}.weight", ck.prefix, (naming.block)(i, Role::AttnNorm));
    ck.st.tensor(&name).is_ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resampling_the_same_grid_is_the_identity_and_constant_stays_constant() {
        let src: Vec<f32> = (0..4 * 4 * 2).map(|v| v as f32).collect();
        assert_eq!(resample_grid(&src, 4, 4, 2), src);
        let flat = vec![2.5f32; 3 * 3 * 5];
        assert!(resample_grid(&flat, 3, 7, 5).iter().all(|v| (v - 2.5).abs() < 1e-6));
    }

    #[test]
    fn transposing_swaps_the_axes() {
        // [[1, 2, 3], [4, 5, 6]] (out 2, in 3) → [[1, 4], [2, 5], [3, 6]].
        assert_eq!(transposed(&[1., 2., 3., 4., 5., 6.], 2, 3), vec![1., 4., 2., 5., 3., 6.]);
    }
}
