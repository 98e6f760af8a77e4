//! The reference PSPNet colour CNN (`lib/pspnet.py`): dilated ResNet-18 → pyramid pooling →
//! three ×2 upsampling blocks → 1×1 conv → log-softmax over channels.
//!
//! Reference conventions reproduced here:
//! * pyramid: adaptive average pooling to each size (PyTorch bins), 1×1 conv without bias,
//!   bilinear upsampling back with `align_corners=False`; concatenated as
//!   `[pool sizes…, features]`, then a 1×1 bottleneck (with bias) and ReLU;
//! * `PSPUpsample`: bilinear ×2 with `align_corners=True`, 3×3 conv (bias), PReLU (one slope);
//! * the output is a per-pixel **log-probability** vector (`LogSoftmax(dim=1)`), at the input
//!   resolution for inputs whose sides are multiples of 8. The dropouts are identity at inference.

use super::config::CnnConfig;
use super::ops::{adaptive_avg_pool, conv2d, log_softmax, resize_bilinear};
use super::resnet::DilatedResNet18;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{PRelu, PReluConfig, PaddingConfig2d};
use burn::prelude::*;
use burn::tensor::activation::relu;

/// Pyramid pooling module (`PSPModule`).
#[derive(Module, Debug)]
pub struct PyramidPooling {
    /// One 1×1 conv (no bias) per pyramid size.
    pub stages: Vec<Conv2d>,
    pub bottleneck: Conv2d,
    #[module(skip)]
    pub sizes: Vec<usize>,
}

impl PyramidPooling {
    fn new(features: usize, output: usize, sizes: &[usize], device: &Device) -> Self {
        let stages = sizes
            .iter()
            .map(|_| Conv2dConfig::new([features, features], [1, 1]).with_bias(false).init(device))
            .collect();
        let bottleneck = Conv2dConfig::new([features * (sizes.len() + 1), output], [1, 1]).init(device);
        Self { stages, bottleneck, sizes: sizes.to_vec() }
    }

    pub fn forward(&self, features: Tensor<4>) -> Tensor<4> {
        let [_, _, h, w] = features.dims();
        let mut priors: Vec<Tensor<4>> = self
            .stages
            .iter()
            .zip(&self.sizes)
            .map(|(conv, &size)| {
                let pooled = conv.forward(adaptive_avg_pool(features.clone(), [size, size]));
                resize_bilinear(pooled, [h, w], false)
            })
            .collect();
        priors.push(features);
        relu(self.bottleneck.forward(Tensor::cat(priors, 1)))
    }
}

/// `PSPUpsample`: bilinear ×2 (`align_corners=True`), 3×3 conv, PReLU.
#[derive(Module, Debug)]
pub struct UpsampleBlock {
    pub conv: Conv2d,
    pub prelu: PRelu,
}

impl UpsampleBlock {
    fn new(input: usize, output: usize, device: &Device) -> Self {
        Self {
            conv: Conv2dConfig::new([input, output], [3, 3])
                .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
                .init(device),
            prelu: PReluConfig::new().init(device),
        }
    }

    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let [_, _, h, w] = x.dims();
        let x = resize_bilinear(x, [2 * h, 2 * w], true);
        self.prelu.forward(conv2d(&self.conv, x))
    }
}

/// The PSPNet colour CNN. Both PoseNets wrap it as `cnn.model` (a `DataParallel`, hence the
/// `cnn.model.module.` key prefix of the checkpoints; see `weights::reference_keys`).
#[derive(Module, Debug)]
pub struct PspNet {
    pub feats: DilatedResNet18,
    pub psp: PyramidPooling,
    pub up_1: UpsampleBlock,
    pub up_2: UpsampleBlock,
    pub up_3: UpsampleBlock,
    /// The reference's `final.0` (1×1 conv to the embedding width, with bias).
    pub final_conv: Conv2d,
}

impl PspNet {
    pub fn new(config: &CnnConfig, device: &Device) -> Self {
        let [_, _, _, top] = config.layers;
        let [u1, u2, u3] = config.up;
        Self {
            feats: DilatedResNet18::new(config.in_channels, config.layers, device),
            psp: PyramidPooling::new(top, config.bottleneck, &config.pyramid_sizes, device),
            up_1: UpsampleBlock::new(config.bottleneck, u1, device),
            up_2: UpsampleBlock::new(u1, u2, device),
            up_3: UpsampleBlock::new(u2, u3, device),
            final_conv: Conv2dConfig::new([u3, config.embedding], [1, 1]).init(device),
        }
    }

    /// `[b, in, h, w]` → per-pixel log-probabilities `[b, embedding, h, w]` (sides multiples of 8).
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let x = self.psp.forward(self.feats.forward(x));
        let x = self.up_3.forward(self.up_2.forward(self.up_1.forward(x)));
        log_softmax(self.final_conv.forward(x), 1)
    }
}
