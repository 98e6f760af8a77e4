//! The dilated ResNet-18 backbone of the reference PSPNet (`lib/extractors.py`).
//!
//! Reference conventions reproduced here:
//! * no BatchNorm anywhere and no conv bias (the released extractor was built without BN);
//! * output stride 8: the 7×7 stem (stride 2) and the 3×3 max-pool (stride 2) then `layer2`
//!   (stride 2); `layer3` and `layer4` keep stride 1;
//! * in `layer3`/`layer4` only the **second** block is dilated (2 and 4); the first block of
//!   every layer uses dilation 1, and changes width through a 1×1 conv downsample without BN.

use burn::nn::PaddingConfig2d;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::prelude::*;
use burn::tensor::activation::relu;
use super::ops::{conv2d, max_pool2d};

/// A 3×3 conv with padding = dilation (size preserving at stride 1), no bias.
fn conv3x3(input: usize, output: usize, stride: usize, dilation: usize, device: &Device) -> Conv2d {
    Conv2dConfig::new([input, output], [3, 3])
        .with_stride([stride, stride])
        .with_dilation([dilation, dilation])
        .with_padding(PaddingConfig2d::Explicit(dilation, dilation, dilation, dilation))
        .with_bias(false)
        .init(device)
}

/// ResNet `BasicBlock`: conv3×3 → ReLU → conv3×3, plus the (possibly downsampled) input, ReLU.
#[derive(Module, Debug)]
pub struct BasicBlock {
    pub conv1: Conv2d,
    pub conv2: Conv2d,
    /// 1×1 conv (no BN, no bias) when the block changes width or stride.
    pub downsample: Option<Conv2d>,
}

impl BasicBlock {
    fn new(input: usize, output: usize, stride: usize, dilation: usize, device: &Device) -> Self {
        let downsample = (stride != 1 || input != output).then(|| {
            Conv2dConfig::new([input, output], [1, 1]).with_stride([stride, stride]).with_bias(false).init(device)
        });
        Self {
            conv1: conv3x3(input, output, stride, dilation, device),
            conv2: conv3x3(output, output, 1, dilation, device),
            downsample,
        }
    }

    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let residual = match &self.downsample {
            Some(down) => down.forward(x.clone()),
            None => x.clone(),
        };
        let out = relu(conv2d(&self.conv1, x));
        relu(conv2d(&self.conv2, out) + residual)
    }
}

/// One ResNet-18 layer: the first block carries the stride (dilation 1), the second block the
/// layer's dilation.
fn layer(input: usize, output: usize, stride: usize, dilation: usize, device: &Device) -> Vec<BasicBlock> {
    vec![BasicBlock::new(input, output, stride, 1, device), BasicBlock::new(output, output, 1, dilation, device)]
}

/// ResNet-18 (two blocks per layer) with the reference's dilation pattern.
#[derive(Module, Debug)]
pub struct DilatedResNet18 {
    pub conv1: Conv2d,
    pub layer1: Vec<BasicBlock>,
    pub layer2: Vec<BasicBlock>,
    pub layer3: Vec<BasicBlock>,
    pub layer4: Vec<BasicBlock>,
}

impl DilatedResNet18 {
    /// `widths` are the output channels of `layer1..layer4`; the stem outputs `widths[0]`.
    pub fn new(in_channels: usize, widths: [usize; 4], device: &Device) -> Self {
        let conv1 = Conv2dConfig::new([in_channels, widths[0]], [7, 7])
            .with_stride([2, 2])
            .with_padding(PaddingConfig2d::Explicit(3, 3, 3, 3))
            .with_bias(false)
            .init(device);
        let [w1, w2, w3, w4] = widths;
        Self {
            conv1,
            layer1: layer(w1, w1, 1, 1, device),
            layer2: layer(w1, w2, 2, 1, device),
            layer3: layer(w2, w3, 1, 2, device),
            layer4: layer(w3, w4, 1, 4, device),
        }
    }

    /// `[b, c, h, w]` → `[b, widths[3], h/8, w/8]` (for `h`, `w` multiples of 8).
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let x = relu(conv2d(&self.conv1, x));
        let mut x = max_pool2d(x, [3, 3], [2, 2], [1, 1]);
        for block in self.layer1.iter().chain(&self.layer2).chain(&self.layer3).chain(&self.layer4) {
            x = block.forward(x);
        }
        x
    }
}
