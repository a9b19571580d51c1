//! The U-Net itself, as burn modules laid out like nnU-Net's `PlainConvUNet`, so that a PyTorch
//! state dict maps onto it by name (see [`crate::weights`]).
//!
//! Parameter paths: `encoder.stages.{s}.convs.{c}.{conv,norm}.*`, `decoder.transpconvs.{s}.*`,
//! `decoder.stages.{s}.convs.{c}.{conv,norm}.*`, `decoder.seg_layers.{s}.*` — nnU-Net's, except that its
//! encoder stages hold one more `nn.Sequential` level (`encoder.stages.{s}.0.convs...`).

use crate::architecture::UNetConfig;
use burn::nn::PaddingConfig3d;
use burn::nn::conv::{Conv3d, Conv3dConfig, ConvTranspose3d, ConvTranspose3dConfig};
use burn::nn::{InstanceNorm, InstanceNormConfig};
use burn::prelude::*;
use burn::tensor::activation::leaky_relu;

/// conv → instance norm → LeakyReLU (nnU-Net's `ConvDropoutNormReLU` without dropout).
#[derive(Module, Debug)]
pub struct ConvNormAct {
    pub conv: Conv3d,
    pub norm: InstanceNorm,
    pub negative_slope: f64,
}

impl ConvNormAct {
    fn new(cfg: &UNetConfig, channels: [usize; 2], kernel: [usize; 3], stride: [usize; 3], device: &Device) -> Self {
        let conv = Conv3dConfig::new(channels, kernel)
            .with_stride(stride)
            .with_padding(PaddingConfig3d::Explicit((kernel[0] - 1) / 2, (kernel[1] - 1) / 2, (kernel[2] - 1) / 2))
            .with_bias(cfg.conv_bias)
            .init(device);
        let norm = InstanceNormConfig::new(channels[1]).with_epsilon(cfg.norm_eps).init(device);
        ConvNormAct { conv, norm, negative_slope: cfg.negative_slope }
    }

    pub fn forward(&self, x: Tensor<5>) -> Tensor<5> {
        leaky_relu(self.norm.forward(self.conv.forward(x)), self.negative_slope)
    }
}

/// `n` conv blocks, the first one strided (nnU-Net's `StackedConvBlocks`).
#[derive(Module, Debug)]
pub struct StackedConvBlocks {
    pub convs: Vec<ConvNormAct>,
}

impl StackedConvBlocks {
    fn new(
        cfg: &UNetConfig,
        n: usize,
        channels: [usize; 2],
        kernel: [usize; 3],
        stride: [usize; 3],
        device: &Device,
    ) -> Self {
        let convs = (0..n)
            .map(|c| {
                let (cin, s) = if c == 0 { (channels[0], stride) } else { (channels[1], [1, 1, 1]) };
                ConvNormAct::new(cfg, [cin, channels[1]], kernel, s, device)
            })
            .collect();
        StackedConvBlocks { convs }
    }

    pub fn forward(&self, mut x: Tensor<5>) -> Tensor<5> {
        for c in &self.convs {
            x = c.forward(x);
        }
        x
    }
}

#[derive(Module, Debug)]
pub struct Encoder {
    pub stages: Vec<StackedConvBlocks>,
}

#[derive(Module, Debug)]
pub struct Decoder {
    /// Lowest resolution first.
    pub transpconvs: Vec<ConvTranspose3d>,
    pub stages: Vec<StackedConvBlocks>,
    pub seg_layers: Vec<Conv3d>,
}

/// The whole network. Input `[batch, input_channels, D, H, W]`, with D, H, W multiples of
/// [`UNetConfig::total_stride`]; output logits `[batch, num_classes, D, H, W]`.
#[derive(Module, Debug)]
pub struct UNet {
    pub encoder: Encoder,
    pub decoder: Decoder,
}

impl UNet {
    /// A network with freshly initialised weights (burn's Kaiming-uniform defaults, as PyTorch's).
    /// `cfg` must have passed [`UNetConfig::validate`].
    pub fn new(cfg: &UNetConfig, device: &Device) -> Self {
        let n = cfg.n_stages();
        let f = &cfg.features_per_stage;
        let stages = (0..n)
            .map(|s| {
                let cin = if s == 0 { cfg.input_channels } else { f[s - 1] };
                StackedConvBlocks::new(
                    cfg,
                    cfg.n_conv_per_stage[s],
                    [cin, f[s]],
                    cfg.kernel_sizes[s],
                    cfg.strides[s],
                    device,
                )
            })
            .collect();
        let mut transpconvs = Vec::new();
        let mut dstages = Vec::new();
        let mut seg_layers = Vec::new();
        // Decoder stage d works at encoder resolution s = n - 2 - d.
        for d in 0..n - 1 {
            let below = f[n - 1 - d];
            let skip = f[n - 2 - d];
            let stride = cfg.strides[n - 1 - d];
            transpconvs.push(
                ConvTranspose3dConfig::new([below, skip], stride)
                    .with_stride(stride)
                    .with_bias(cfg.conv_bias)
                    .init(device),
            );
            dstages.push(StackedConvBlocks::new(
                cfg,
                cfg.n_conv_per_stage_decoder[d],
                [2 * skip, skip],
                cfg.kernel_sizes[n - 2 - d],
                [1, 1, 1],
                device,
            ));
            seg_layers.push(Conv3dConfig::new([skip, cfg.num_classes], [1, 1, 1]).init(device));
        }
        if n == 1 {
            // A single stage has no decoder; its head sits on the encoder output.
            seg_layers.push(Conv3dConfig::new([f[0], cfg.num_classes], [1, 1, 1]).init(device));
        }
        UNet { encoder: Encoder { stages }, decoder: Decoder { transpconvs, stages: dstages, seg_layers } }
    }

    fn run(&self, x: Tensor<5>, all_heads: bool) -> Vec<Tensor<5>> {
        let mut skips = Vec::with_capacity(self.encoder.stages.len());
        let mut x = x;
        for stage in &self.encoder.stages {
            x = stage.forward(x);
            skips.push(x.clone());
        }
        let n_dec = self.decoder.stages.len();
        if n_dec == 0 {
            return vec![self.decoder.seg_layers[0].forward(x)];
        }
        let mut outputs = Vec::new();
        let mut low = skips.pop().expect("at least one encoder stage");
        for d in 0..n_dec {
            let up = self.decoder.transpconvs[d].forward(low);
            let skip = skips.pop().expect("one skip per decoder stage");
            let y = self.decoder.stages[d].forward(Tensor::cat(vec![up, skip], 1));
            if all_heads || d == n_dec - 1 {
                outputs.push(self.decoder.seg_layers[d].forward(y.clone()));
            }
            low = y;
        }
        outputs.reverse();
        outputs
    }

    /// Logits at full resolution.
    pub fn forward(&self, x: Tensor<5>) -> Tensor<5> {
        self.run(x, false).remove(0)
    }

    /// Deep-supervision logits, full resolution first, then each coarser decoder stage.
    pub fn forward_deep(&self, x: Tensor<5>) -> Vec<Tensor<5>> {
        self.run(x, true)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shapes_follow_the_strides_anisotropic_too() {
        let device = Device::flex();
        let mut cfg = UNetConfig::plain_3d(1, 3, &[4, 8, 8]);
        cfg.strides = vec![[1, 1, 1], [1, 2, 2], [2, 2, 2]];
        cfg.kernel_sizes = vec![[1, 3, 3], [3, 3, 3], [3, 3, 3]];
        let net = UNet::new(&cfg, &device);
        let x = Tensor::<5>::zeros([1, 1, 4, 8, 12], &device);
        let outs = net.forward_deep(x.clone());
        assert_eq!(outs.len(), 2);
        assert_eq!(outs[0].dims(), [1, 3, 4, 8, 12]);
        assert_eq!(outs[1].dims(), [1, 3, 4, 4, 6]);
        assert_eq!(net.forward(x).dims(), [1, 3, 4, 8, 12]);
    }

    #[test]
    fn slice_wise_variant_keeps_one_slice_patches() {
        let device = Device::flex();
        let net = UNet::new(&UNetConfig::plain_2d(1, 2, &[4, 8, 16]), &device);
        let x = Tensor::<5>::zeros([2, 1, 1, 16, 8], &device);
        let outs = net.forward_deep(x);
        assert_eq!(outs[0].dims(), [2, 2, 1, 16, 8]);
        assert_eq!(outs.len(), 2);
        assert_eq!(outs[1].dims(), [2, 2, 1, 8, 4]);
    }
}
