//! The network, as the source study describes it: each RGB-D frame through a ViT (patch embedding,
//! class token, learned positions, pre-norm transformer) and each previous action through an MLP;
//! the two feature vectors of every frame of the window into an LSTM; causal multi-head attention
//! over the LSTM's outputs; an MLP head on each step's output and attention context gives that
//! step's next action (16 values, normalised; with `residual`, the change from that step's previous
//! action in units of the data's per-frame change, see [`crate::data::Normalizer`]). Each step's
//! action input is the previous action z-scored and its last change. Training weighs every step
//! (the temporal loss); acting uses the last.

use burn::module::Param;
use burn::nn::attention::{MhaInput, MultiHeadAttention, MultiHeadAttentionConfig, generate_autoregressive_mask};
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::transformer::{TransformerEncoder, TransformerEncoderConfig, TransformerEncoderInput};
use burn::nn::{LayerNorm, LayerNormConfig, Linear, LinearConfig, Lstm, LstmConfig};
use burn::prelude::*;
use burn::tensor::Distribution;
use burn::tensor::activation::{gelu, relu};

use crate::config::PolicyConfig;
use crate::data::{INPUT_LEN, STATE_LEN};

/// The ViT's layer-norm epsilon: timm's (so an imported timm checkpoint computes what it did there).
pub const VIT_LAYER_NORM_EPS: f64 = 1e-6;

/// A vision transformer over `channels × size × size` frames; its class token's final features.
#[derive(Module, Debug)]
pub struct Vit {
    pub patch_embed: Conv2d,
    pub cls_token: Param<Tensor<3>>,
    pub pos_embed: Param<Tensor<3>>,
    pub encoder: TransformerEncoder,
    pub norm: LayerNorm,
}

impl Vit {
    pub fn new(cfg: &PolicyConfig, device: &Device) -> Self {
        let n = &cfg.network;
        let d = n.vit_dim;
        let grid = n.image_size / n.patch_size;
        let normal = Distribution::Normal(0.0, 0.02);
        Vit {
            patch_embed: Conv2dConfig::new([cfg.channels(), d], [n.patch_size, n.patch_size])
                .with_stride([n.patch_size, n.patch_size])
                .init(device),
            cls_token: Param::from_tensor(Tensor::random([1, 1, d], normal, device)),
            pos_embed: Param::from_tensor(Tensor::random([1, grid * grid + 1, d], normal, device)),
            encoder: TransformerEncoderConfig::new(d, d * n.vit_mlp_ratio, n.vit_heads, n.vit_depth)
                .with_norm_first(true)
                .with_dropout(0.0)
                .with_layer_norm_eps(VIT_LAYER_NORM_EPS)
                .init(device),
            norm: LayerNormConfig::new(d).with_epsilon(VIT_LAYER_NORM_EPS).init(device),
        }
    }

    /// The patch embedding: the conv's weights (`[d, C, p, p]`, as PyTorch's ViTs store them) applied
    /// as one matrix product to the frames cut into patches — the same values as the strided
    /// convolution, which burn's CPU backend runs through its generic 3D convolution at several
    /// times the cost. `[N, C, S, S]` → `[N, patches, d]`, patches in row-major order.
    pub fn embed_patches(&self, x: Tensor<4>) -> Tensor<3> {
        let [n, c, h, w] = x.dims();
        let [d, _, p, _] = self.patch_embed.weight.dims();
        let (gh, gw) = (h / p, w / p);
        let patches = x.reshape([n, c, gh, p, gw, p]).permute([0, 2, 4, 1, 3, 5]).reshape([n * gh * gw, c * p * p]);
        let weight = self.patch_embed.weight.val().reshape([d, c * p * p]).transpose();
        let mut y = patches.matmul(weight);
        if let Some(bias) = &self.patch_embed.bias {
            y = y + bias.val().unsqueeze_dim::<2>(0);
        }
        y.reshape([n, gh * gw, d])
    }

    /// `[N, C, S, S]` → `[N, vit_dim]`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<2> {
        let x = self.embed_patches(x);
        let [b, _, d] = x.dims();
        let cls = self.cls_token.val().repeat_dim(0, b);
        let x = Tensor::cat(vec![cls, x], 1) + self.pos_embed.val();
        let x = self.norm.forward(self.encoder.forward(TransformerEncoderInput::new(x)));
        x.slice([0..b, 0..1, 0..d]).reshape([b, d])
    }
}

#[derive(Module, Debug)]
pub struct Policy {
    pub vit: Vit,
    pub action_in: Linear,
    pub action_out: Linear,
    pub lstm: Lstm,
    pub attention: MultiHeadAttention,
    pub head_hidden: Linear,
    pub head_out: Linear,
}

impl Policy {
    pub fn new(cfg: &PolicyConfig, device: &Device) -> Self {
        let n = &cfg.network;
        Policy {
            vit: Vit::new(cfg, device),
            action_in: LinearConfig::new(INPUT_LEN, n.action_hidden).init(device),
            action_out: LinearConfig::new(n.action_hidden, n.action_dim).init(device),
            lstm: LstmConfig::new(n.vit_dim + n.action_dim, n.lstm_hidden, true).init(device),
            attention: MultiHeadAttentionConfig::new(n.lstm_hidden, n.attention_heads).with_dropout(0.0).init(device),
            head_hidden: LinearConfig::new(2 * n.lstm_hidden, n.lstm_hidden).init(device),
            head_out: LinearConfig::new(n.lstm_hidden, STATE_LEN).init(device),
        }
    }

    /// Frames `[B·w, C, S, S]` (window steps of one sample together, oldest first) and action
    /// inputs `[B, w, 32]` ([`crate::data::Normalizer::input`]) → every step's output, `[B, w, 16]`.
    pub fn forward(&self, frames: Tensor<4>, prev_actions: Tensor<3>) -> Tensor<3> {
        let [b, w, _] = prev_actions.dims();
        let f = self.encode(frames);
        let [_, d] = f.dims();
        self.decode(f.reshape([b, w, d]), prev_actions)
    }

    /// The ViT's features of each frame, `[N, C, S, S]` → `[N, vit_dim]` (frames are encoded
    /// independently, so a rollout encodes each new frame once).
    pub fn encode(&self, frames: Tensor<4>) -> Tensor<2> {
        self.vit.forward(frames)
    }

    /// Frame features `[B, w, vit_dim]` and action inputs `[B, w, 32]` → outputs `[B, w, 16]`.
    pub fn decode(&self, features: Tensor<3>, prev_actions: Tensor<3>) -> Tensor<3> {
        let [b, w, _] = prev_actions.dims();
        let device = prev_actions.device();
        let a = self.action_out.forward(gelu(self.action_in.forward(prev_actions.clone())));
        let (h, _) = self.lstm.forward(Tensor::cat(vec![features, a], 2), None);
        let mask = generate_autoregressive_mask(b, w, &device);
        let c = self.attention.forward(MhaInput::self_attn(h.clone()).mask_attn(mask)).context;
        self.head_out.forward(relu(self.head_hidden.forward(Tensor::cat(vec![h, c], 2))))
    }

    /// How many parameters the network has.
    pub fn parameter_count(&self) -> usize {
        self.num_params()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn patch_embedding_equals_the_strided_convolution() {
        let cfg = PolicyConfig::from_toml(
            "[network]\nimage_size = 16\npatch_size = 4\nvit_dim = 8\nvit_depth = 1\nvit_heads = 2\n\
             lstm_hidden = 8\nattention_heads = 2\n",
        )
        .unwrap();
        let device = Device::flex();
        device.seed(3);
        let vit = Vit::new(&cfg, &device);
        let x = Tensor::<4>::random([2, 4, 16, 16], Distribution::Normal(0.0, 1.0), &device);
        let conv = vit.patch_embed.forward(x.clone());
        let [n, d, g1, g2] = conv.dims();
        let conv: Vec<f32> = conv.reshape([n, d, g1 * g2]).swap_dims(1, 2).into_data().try_to_vec().unwrap();
        let ours: Vec<f32> = vit.embed_patches(x).into_data().try_to_vec().unwrap();
        assert_eq!(conv.len(), ours.len());
        let err = conv.iter().zip(&ours).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
        assert!(err < 1e-4, "largest difference {err}");
    }
}
