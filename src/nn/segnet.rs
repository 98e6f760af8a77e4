//! SegNet of MaskedFusion's `SemanticSegmentation/segnet.py`: a VGG-16-style encoder of five
//! stages (2, 2, 3, 3, 3 convs of 3×3 + BatchNorm (eval) + ReLU), each followed by a 2×2 max-pool
//! that keeps its argmax indices, and a mirrored decoder that max-unpools with those indices.
//! The very last conv (`conv11d`) has neither BatchNorm nor ReLU: the output is raw logits.
//!
//! The input sides must be multiples of 32 (five exact halvings, so each unpool restores the
//! pre-pool size).

use super::config::SegNetConfig;
use super::ops::{conv2d_capped, max_pool2x2_with_indices, max_unpool2x2};
use super::winograd::Tile;
use crate::error::{Error, Result};
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, PaddingConfig2d};
use burn::prelude::*;
use burn::tensor::activation::relu;

/// Convs per encoder stage (VGG-16).
pub const STAGE_DEPTHS: [usize; 5] = [2, 2, 3, 3, 3];
/// Total downsampling of the encoder.
pub const SEGNET_STRIDE: usize = 32;

fn conv3x3(input: usize, output: usize, device: &Device) -> Conv2d {
    Conv2dConfig::new([input, output], [3, 3]).with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1)).init(device)
}

/// BatchNorm with running statistics, evaluated as PyTorch's CPU kernel does: per channel
/// `α = γ / √(var + ε)`, `β' = β − mean·α`, then `x·α + β'`.
///
/// Mathematically this is `(x − mean)/√(var + ε)·γ + β`, but the rounding differs noticeably here:
/// the reference feeds 0..255-scale pixels, so early activations are in the thousands, and the
/// reference checkpoint's logits are only reproduced to ~1e-4 when the same formula is used.
fn batch_norm_eval(bn: &BatchNorm, x: Tensor<4>) -> Tensor<4> {
    let [c] = bn.gamma.dims();
    let device = x.device();
    let mean = bn.running_mean.value().to_device(&device);
    let var = bn.running_var.value().to_device(&device);
    let alpha = var.add_scalar(bn.epsilon as f32).sqrt().recip() * bn.gamma.val();
    let shift = bn.beta.val() - mean * alpha.clone();
    x * alpha.reshape([1, c, 1, 1]) + shift.reshape([1, c, 1, 1])
}

/// conv 3×3 (bias) → BatchNorm (running statistics, eps 1e-5) → ReLU.
#[derive(Module, Debug)]
pub struct ConvBnRelu {
    pub conv: Conv2d,
    pub bn: BatchNorm,
}

impl ConvBnRelu {
    fn new(input: usize, output: usize, device: &Device) -> Self {
        Self { conv: conv3x3(input, output, device), bn: BatchNormConfig::new(output).init(device) }
    }

    /// Inference uses the running statistics (the reference's eval mode, written out so that
    /// every backend computes it the same way); training on an autodiff device uses burn's
    /// batch-statistics path, which also updates the running statistics.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        // F2 at most: the reference SegNet sees 0–255 pixels, and F4's error there (9.6e-4 on
        // the fixture's logits) exceeds the parity tolerance; F2 stays within it.
        let y = conv2d_capped(&self.conv, x, Tile::F2);
        if y.device().is_autodiff() {
            relu(self.bn.forward(y))
        } else {
            relu(batch_norm_eval(&self.bn, y))
        }
    }
}

/// SegNet. `encoder[s]` is stage `s+1` (`conv{s+1}{l+1}`); `decoder[d]` mirrors stage `5−d`
/// (`conv53d, conv52d, conv51d`, …, `conv12d`); `classifier` is `conv11d`.
#[derive(Module, Debug)]
pub struct SegNet {
    pub encoder: Vec<Vec<ConvBnRelu>>,
    pub decoder: Vec<Vec<ConvBnRelu>>,
    pub classifier: Conv2d,
    pub in_channels: usize,
}

impl SegNet {
    /// Builds the network with lazily initialised (random) parameters; load weights before use.
    pub fn new(config: &SegNetConfig, device: &Device) -> Result<Self> {
        config.validate()?;
        let widths = config.stages;
        let mut encoder = Vec::with_capacity(5);
        let mut input = config.in_channels;
        for (&width, &depth) in widths.iter().zip(&STAGE_DEPTHS) {
            let stage =
                (0..depth).map(|l| ConvBnRelu::new(if l == 0 { input } else { width }, width, device)).collect();
            encoder.push(stage);
            input = width;
        }
        // Decoder stage k (5 → 1): its convs keep width c_k, the last maps to c_{k−1}. Stage 1
        // keeps only its first conv here; its last one is the classifier.
        let mut decoder = Vec::with_capacity(5);
        for k in (0..5).rev() {
            let width = widths[k];
            let depth = STAGE_DEPTHS[k];
            let stage = if k == 0 {
                vec![ConvBnRelu::new(width, width, device)]
            } else {
                (0..depth)
                    .map(|l| ConvBnRelu::new(width, if l + 1 == depth { widths[k - 1] } else { width }, device))
                    .collect()
            };
            decoder.push(stage);
        }
        let classifier = conv3x3(widths[0], config.num_labels, device);
        Ok(Self { encoder, decoder, classifier, in_channels: config.in_channels })
    }

    /// Normalised image `[b, c, h, w]` (sides multiples of 32) → logits `[b, labels, h, w]`.
    pub fn forward(&self, x: Tensor<4>) -> Result<Tensor<4>> {
        let [b, c, h, w] = x.dims();
        if c != self.in_channels || h == 0 || w == 0 || h % SEGNET_STRIDE != 0 || w % SEGNET_STRIDE != 0 {
            return Err(Error::SizeMismatch(format!(
                "SegNet input must be [b, {}, h, w] with h, w positive multiples of {SEGNET_STRIDE}, got {:?}",
                self.in_channels,
                [b, c, h, w]
            )));
        }
        let mut x = x;
        let mut indices = Vec::with_capacity(self.encoder.len());
        for stage in &self.encoder {
            for layer in stage {
                x = layer.forward(x);
            }
            let (pooled, index) = max_pool2x2_with_indices(x);
            indices.push(index);
            x = pooled;
        }
        for stage in &self.decoder {
            if let Some(index) = indices.pop() {
                x = max_unpool2x2(x, index);
            }
            for layer in stage {
                x = layer.forward(x);
            }
        }
        Ok(self.classifier.forward(x))
    }

    /// Per-pixel argmax of the logits `[b, labels, h, w]` → `[b, h, w]` (as `callSS.py` does).
    pub fn labels(logits: Tensor<4>) -> Tensor<3, Int> {
        let [b, _, h, w] = logits.dims();
        logits.argmax(1).reshape([b, h, w])
    }
}
