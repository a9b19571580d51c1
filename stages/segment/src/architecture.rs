//! The network's description: what `model.json` holds under `"architecture"`.
//!
//! Axis order everywhere in a model description is the tensor's `[D, H, W]`, which for a surgforge
//! [`Volume`](surgforge_ct::Volume) is `[k, j, i]` (slowest voxel axis first) — the order nnU-Net's plans
//! and PyTorch's `Conv3d` use, so kernel sizes and strides can be copied from an nnU-Net plan as they are.

use serde::{Deserialize, Serialize};

/// nnU-Net's `PlainConvUNet`: per resolution stage `n_conv_per_stage[s]` blocks of
/// conv → instance norm → LeakyReLU, the first conv of stage `s > 0` strided by `strides[s]`
/// (down-sampling by strided convolution, no pooling); a decoder of transposed convolutions
/// (kernel = stride) followed by skip concatenation and `n_conv_per_stage_decoder[s]` blocks; a 1×1×1
/// segmentation head per decoder stage (all of them feed deep supervision in training, the last one
/// is the output).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UNetConfig {
    /// Image channels in (1 for CT).
    pub input_channels: usize,
    /// Output classes, background included.
    pub num_classes: usize,
    /// Feature maps per stage, highest resolution first.
    pub features_per_stage: Vec<usize>,
    /// Convolution kernel per stage, `[D, H, W]`; `[1, 3, 3]` makes a stage work slice by slice.
    pub kernel_sizes: Vec<[usize; 3]>,
    /// Stride of each stage's first convolution, `[D, H, W]`; `strides[0]` is usually `[1, 1, 1]`.
    pub strides: Vec<[usize; 3]>,
    /// Conv blocks per encoder stage.
    pub n_conv_per_stage: Vec<usize>,
    /// Conv blocks per decoder stage (one fewer entries than stages), lowest resolution first, as in
    /// nnU-Net.
    pub n_conv_per_stage_decoder: Vec<usize>,
    /// Whether convolutions carry a bias (nnU-Net: true).
    #[serde(default = "default_true")]
    pub conv_bias: bool,
    /// Instance norm epsilon (PyTorch's default, 1e-5).
    #[serde(default = "default_eps")]
    pub norm_eps: f64,
    /// LeakyReLU slope for negative inputs (nnU-Net: 0.01).
    #[serde(default = "default_slope")]
    pub negative_slope: f64,
    /// nnU-Net's `ResidualEncoderUNet` (the ResEnc M/L/XL presets) when given: a one-conv stem of
    /// `features_per_stage[0]` features, then per encoder stage this many residual blocks
    /// (`BasicBlockD`: conv → norm → LeakyReLU → conv → norm, plus the input — average-pooled by the
    /// stride and projected by a 1×1×1 conv + norm where the shape changes — then LeakyReLU), the
    /// first one strided; `n_conv_per_stage` is then unused. The decoder is the same as the plain
    /// network's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub n_blocks_per_stage: Option<Vec<usize>>,
}

fn default_true() -> bool {
    true
}
fn default_eps() -> f64 {
    1e-5
}
fn default_slope() -> f64 {
    0.01
}

impl UNetConfig {
    /// A 3D network with `features` per stage, 3×3×3 kernels and stride-2 down-sampling everywhere
    /// except the first stage, two convolutions per stage in encoder and decoder.
    pub fn plain_3d(input_channels: usize, num_classes: usize, features: &[usize]) -> Self {
        let n = features.len();
        UNetConfig {
            input_channels,
            num_classes,
            features_per_stage: features.to_vec(),
            kernel_sizes: vec![[3, 3, 3]; n],
            strides: (0..n).map(|s| if s == 0 { [1, 1, 1] } else { [2, 2, 2] }).collect(),
            n_conv_per_stage: vec![2; n],
            n_conv_per_stage_decoder: vec![2; n.saturating_sub(1)],
            conv_bias: true,
            norm_eps: 1e-5,
            negative_slope: 0.01,
            n_blocks_per_stage: None,
        }
    }

    /// The 2D slice-wise variant: the same network with `[1, 3, 3]` kernels and `[1, 2, 2]` strides, run
    /// on patches one slice thick. Each slice is segmented on its own, as nnU-Net's 2D configuration
    /// does, at a fraction of the 3D network's cost.
    pub fn plain_2d(input_channels: usize, num_classes: usize, features: &[usize]) -> Self {
        let mut c = Self::plain_3d(input_channels, num_classes, features);
        c.kernel_sizes = vec![[1, 3, 3]; features.len()];
        c.strides = (0..features.len()).map(|s| if s == 0 { [1, 1, 1] } else { [1, 2, 2] }).collect();
        c
    }

    /// The residual-encoder variant of [`UNetConfig::plain_3d`] (two blocks per stage after the first).
    pub fn residual_3d(input_channels: usize, num_classes: usize, features: &[usize]) -> Self {
        let mut c = Self::plain_3d(input_channels, num_classes, features);
        c.n_blocks_per_stage = Some((0..features.len()).map(|s| if s == 0 { 1 } else { 2 }).collect());
        c
    }

    /// Whether the encoder is residual (`ResidualEncoderUNet`).
    pub fn is_residual(&self) -> bool {
        self.n_blocks_per_stage.is_some()
    }

    /// The number of resolution stages.
    pub fn n_stages(&self) -> usize {
        self.features_per_stage.len()
    }

    /// Whether every kernel and stride is 1 along D: the network then treats slices independently.
    pub fn is_slice_wise(&self) -> bool {
        self.kernel_sizes.iter().all(|k| k[0] == 1) && self.strides.iter().all(|s| s[0] == 1)
    }

    /// The total down-sampling factor per axis: a patch's size must be a multiple of it.
    pub fn total_stride(&self) -> [usize; 3] {
        let mut t = [1usize; 3];
        for s in &self.strides {
            for a in 0..3 {
                t[a] *= s[a];
            }
        }
        t
    }

    /// The cumulative stride at the input of each stage (`[1, 1, 1]` for stage 0).
    pub fn stage_scales(&self) -> Vec<[usize; 3]> {
        let mut t = [1usize; 3];
        self.strides
            .iter()
            .map(|s| {
                for a in 0..3 {
                    t[a] *= s[a];
                }
                t
            })
            .collect()
    }

    /// Checks that the lists agree with each other; the error names the field.
    pub fn validate(&self) -> Result<(), (String, String)> {
        let n = self.n_stages();
        let bad = |field: &str, problem: String| Err((field.to_string(), problem));
        if n == 0 {
            return bad("features_per_stage", "must name at least one stage".into());
        }
        if self.input_channels == 0 {
            return bad("input_channels", "must be at least 1".into());
        }
        if self.num_classes < 2 {
            return bad(
                "num_classes",
                format!("must be at least 2 (background and one label), is {}", self.num_classes),
            );
        }
        for (field, len) in [
            ("kernel_sizes", self.kernel_sizes.len()),
            ("strides", self.strides.len()),
            ("n_conv_per_stage", self.n_conv_per_stage.len()),
        ] {
            if len != n {
                return bad(field, format!("has {len} entries for {n} stages"));
            }
        }
        if self.n_conv_per_stage_decoder.len() != n - 1 {
            return bad(
                "n_conv_per_stage_decoder",
                format!("has {} entries for {} decoder stages", self.n_conv_per_stage_decoder.len(), n - 1),
            );
        }
        if self.features_per_stage.contains(&0) {
            return bad("features_per_stage", "a stage has 0 features".into());
        }
        if self.kernel_sizes.iter().flatten().any(|&k| k == 0 || k % 2 == 0) {
            return bad("kernel_sizes", "kernels must be odd (padding keeps the size)".into());
        }
        if self.strides.iter().flatten().any(|&s| s == 0) {
            return bad("strides", "a stride is 0".into());
        }
        if self.n_conv_per_stage.iter().chain(&self.n_conv_per_stage_decoder).any(|&c| c == 0) {
            return bad("n_conv_per_stage", "every stage needs at least one convolution".into());
        }
        if let Some(blocks) = &self.n_blocks_per_stage {
            if blocks.len() != n {
                return bad("n_blocks_per_stage", format!("has {} entries for {n} stages", blocks.len()));
            }
            if blocks.contains(&0) {
                return bad("n_blocks_per_stage", "every stage needs at least one residual block".into());
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plain_configs_validate_and_report_strides() {
        let c = UNetConfig::plain_3d(1, 4, &[8, 16, 32]);
        assert!(c.validate().is_ok());
        assert_eq!(c.total_stride(), [4, 4, 4]);
        assert_eq!(c.stage_scales(), vec![[1, 1, 1], [2, 2, 2], [4, 4, 4]]);
        assert!(!c.is_slice_wise());
        let c2 = UNetConfig::plain_2d(1, 4, &[8, 16, 32]);
        assert!(c2.is_slice_wise());
        assert_eq!(c2.total_stride(), [1, 4, 4]);
    }

    #[test]
    fn inconsistent_lists_name_the_field() {
        let mut c = UNetConfig::plain_3d(1, 4, &[8, 16]);
        c.strides.pop();
        assert_eq!(c.validate().unwrap_err().0, "strides");
        let mut c = UNetConfig::plain_3d(1, 4, &[8, 16]);
        c.kernel_sizes[1] = [3, 2, 3];
        assert_eq!(c.validate().unwrap_err().0, "kernel_sizes");
    }

    #[test]
    fn json_rejects_unknown_fields() {
        let mut v = serde_json::to_value(UNetConfig::plain_3d(1, 2, &[4, 8])).unwrap();
        v["dropout"] = serde_json::json!(0.1);
        assert!(serde_json::from_value::<UNetConfig>(v).is_err());
    }
}
