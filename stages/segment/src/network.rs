//! The U-Net itself, as burn modules laid out like nnU-Net's `PlainConvUNet`, so that a PyTorch
//! state dict maps onto it by name (see [`crate::weights`]).
//!
//! Parameter paths: `encoder.stages.{s}.convs.{c}.{conv,norm}.*`, `decoder.transpconvs.{s}.*`,
//! `decoder.stages.{s}.convs.{c}.{conv,norm}.*`, `decoder.seg_layers.{s}.*` — nnU-Net's, except that its
//! encoder stages hold one more `nn.Sequential` level (`encoder.stages.{s}.0.convs...`). The residual
//! encoder (`ResidualEncoderUNet`): `encoder.stem.convs.0.*`, `encoder.stages.{s}.blocks.{b}.{conv1,
//! conv2}.{conv,norm}.*` and `...skip.0.{conv,norm}.*` (PyTorch's `skip.1` after a pooling).

use crate::architecture::UNetConfig;
use burn::nn::PaddingConfig3d;
use burn::nn::conv::{Conv3d, Conv3dConfig, ConvTranspose3d, ConvTranspose3dConfig};
use burn::nn::{InstanceNorm, InstanceNormConfig};
use burn::prelude::*;
use burn::tensor::activation::leaky_relu;

/// conv → instance norm → LeakyReLU (nnU-Net's `ConvDropoutNormReLU` without dropout); without the
/// LeakyReLU where `activation` is false (the second conv of a residual block, its projection).
#[derive(Module, Debug)]
pub struct ConvNormAct {
    pub conv: Conv3d,
    pub norm: InstanceNorm,
    pub negative_slope: f64,
    pub activation: bool,
}

impl ConvNormAct {
    fn new(cfg: &UNetConfig, channels: [usize; 2], kernel: [usize; 3], stride: [usize; 3], device: &Device) -> Self {
        Self::with(cfg, channels, kernel, stride, cfg.conv_bias, true, device)
    }

    fn with(
        cfg: &UNetConfig,
        channels: [usize; 2],
        kernel: [usize; 3],
        stride: [usize; 3],
        bias: bool,
        activation: bool,
        device: &Device,
    ) -> Self {
        let conv = Conv3dConfig::new(channels, kernel)
            .with_stride(stride)
            .with_padding(PaddingConfig3d::Explicit((kernel[0] - 1) / 2, (kernel[1] - 1) / 2, (kernel[2] - 1) / 2))
            .with_bias(bias)
            .init(device);
        let norm = InstanceNormConfig::new(channels[1]).with_epsilon(cfg.norm_eps).init(device);
        ConvNormAct { conv, norm, negative_slope: cfg.negative_slope, activation }
    }

    pub fn forward(&self, x: Tensor<5>) -> Tensor<5> {
        let y = self.norm.forward(self.conv.forward(x));
        if self.activation { leaky_relu(y, self.negative_slope) } else { y }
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

/// dynamic_network_architectures' `BasicBlockD`: `LeakyReLU(conv2(conv1(x)) + skip(x))`, where
/// `conv1` is strided and changes the features, `conv2` has no LeakyReLU, and `skip` average-pools by
/// the stride (kernel = stride) and projects with a 1×1×1 conv (no bias) + norm where the features
/// change. PyTorch names the projection `skip.1` after a pooling and `skip.0` without one; here it is
/// always `skip.0` ([`crate::weights`] renames).
#[derive(Module, Debug)]
pub struct ResidualBlock {
    pub conv1: ConvNormAct,
    pub conv2: ConvNormAct,
    /// No entry, or the projection.
    pub skip: Vec<ConvNormAct>,
    pub pool: [usize; 3],
    pub negative_slope: f64,
}

impl ResidualBlock {
    fn new(cfg: &UNetConfig, channels: [usize; 2], kernel: [usize; 3], stride: [usize; 3], device: &Device) -> Self {
        let conv1 = ConvNormAct::new(cfg, channels, kernel, stride, device);
        let conv2 = ConvNormAct::with(cfg, [channels[1]; 2], kernel, [1, 1, 1], cfg.conv_bias, false, device);
        let skip = if channels[0] != channels[1] {
            vec![ConvNormAct::with(cfg, channels, [1, 1, 1], [1, 1, 1], false, false, device)]
        } else {
            Vec::new()
        };
        ResidualBlock { conv1, conv2, skip, pool: stride, negative_slope: cfg.negative_slope }
    }

    pub fn forward(&self, x: Tensor<5>) -> Tensor<5> {
        let mut residual = if self.pool == [1, 1, 1] { x.clone() } else { avg_pool(x.clone(), self.pool) };
        if let Some(p) = self.skip.first() {
            residual = p.forward(residual);
        }
        leaky_relu(self.conv2.forward(self.conv1.forward(x)) + residual, self.negative_slope)
    }
}

/// Average pooling with kernel = stride (sizes are multiples of the stride inside a U-Net; a rest is
/// dropped, as PyTorch's `AvgPool3d` drops it).
pub fn avg_pool(x: Tensor<5>, k: [usize; 3]) -> Tensor<5> {
    let [b, c, d, h, w] = x.dims();
    let o = [d / k[0], h / k[1], w / k[2]];
    let x = if o[0] * k[0] != d || o[1] * k[1] != h || o[2] * k[2] != w {
        x.slice([0..b, 0..c, 0..o[0] * k[0], 0..o[1] * k[1], 0..o[2] * k[2]])
    } else {
        x
    };
    let x: Tensor<8> = x.reshape([b, c, o[0], k[0], o[1], k[1], o[2], k[2]]);
    x.mean_dim(7).mean_dim(5).mean_dim(3).reshape([b, c, o[0], o[1], o[2]])
}

/// One encoder stage: plain conv blocks (`PlainConvUNet`) or residual blocks (`ResidualEncoderUNet`);
/// the other list is empty.
#[derive(Module, Debug)]
pub struct EncoderStage {
    pub convs: Vec<ConvNormAct>,
    pub blocks: Vec<ResidualBlock>,
}

impl EncoderStage {
    pub fn forward(&self, mut x: Tensor<5>) -> Tensor<5> {
        for c in &self.convs {
            x = c.forward(x);
        }
        for b in &self.blocks {
            x = b.forward(x);
        }
        x
    }
}

#[derive(Module, Debug)]
pub struct Encoder {
    /// The residual encoder's stem (one conv block to `features_per_stage[0]`).
    pub stem: Option<StackedConvBlocks>,
    pub stages: Vec<EncoderStage>,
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
        let stem = cfg.n_blocks_per_stage.as_ref().map(|_| {
            StackedConvBlocks::new(cfg, 1, [cfg.input_channels, f[0]], cfg.kernel_sizes[0], [1, 1, 1], device)
        });
        let stages = (0..n)
            .map(|s| {
                let cin = if s > 0 {
                    f[s - 1]
                } else if stem.is_some() {
                    f[0]
                } else {
                    cfg.input_channels
                };
                match &cfg.n_blocks_per_stage {
                    None => EncoderStage {
                        convs: StackedConvBlocks::new(
                            cfg,
                            cfg.n_conv_per_stage[s],
                            [cin, f[s]],
                            cfg.kernel_sizes[s],
                            cfg.strides[s],
                            device,
                        )
                        .convs,
                        blocks: Vec::new(),
                    },
                    Some(blocks) => EncoderStage {
                        convs: Vec::new(),
                        blocks: (0..blocks[s])
                            .map(|b| {
                                let (c, stride) = if b == 0 { (cin, cfg.strides[s]) } else { (f[s], [1, 1, 1]) };
                                ResidualBlock::new(cfg, [c, f[s]], cfg.kernel_sizes[s], stride, device)
                            })
                            .collect(),
                    },
                }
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
        UNet { encoder: Encoder { stem, stages }, decoder: Decoder { transpconvs, stages: dstages, seg_layers } }
    }

    fn run(&self, x: Tensor<5>, all_heads: bool) -> Vec<Tensor<5>> {
        let mut skips = Vec::with_capacity(self.encoder.stages.len());
        let mut x = match &self.encoder.stem {
            Some(stem) => stem.forward(x),
            None => x,
        };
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
