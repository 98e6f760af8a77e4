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
use super::ops::{adaptive_avg_pool, bilinear_taps, flex_inference, log_softmax, resize_bilinear, upsample_conv3x3};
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

    /// `relu(bottleneck(cat([up(stage₁(pool₁ x)), …, x])))`, computed without the concatenation:
    /// the bottleneck is a 1×1 conv and bilinear upsampling acts on each channel plane alone, so
    /// the two commute. Each pyramid level's slice of the bottleneck weight is applied to the
    /// pooled `s×s` map (1 to 36 pixels) and only that bottleneck-width result is upsampled; the
    /// full-resolution product is the features' slice alone. For the reference widths at 15×20
    /// that is 0.2 GMAC instead of 0.8 per crop (the same function, up to float summation order).
    pub fn forward(&self, features: Tensor<4>) -> Tensor<4> {
        let [b, c, h, w] = features.dims();
        let weight = self.bottleneck.weight.val();
        let [out, input, _, _] = weight.dims();
        let weight = weight.reshape([1, out, input]);
        let slice = |level: usize| weight.clone().narrow(2, level * c, c);
        let levels = self.sizes.len();
        let mut y = slice(levels).matmul(features.clone().reshape([b, c, h * w]));
        for (level, (conv, &size)) in self.stages.iter().zip(&self.sizes).enumerate() {
            let pooled = conv.forward(adaptive_avg_pool(features.clone(), [size, size]));
            let mixed = slice(level).matmul(pooled.reshape([b, c, size * size]));
            y = match size {
                // Upsampling a 1×1 map repeats its value.
                1 => y + mixed,
                _ => y + resize_bilinear(mixed.reshape([b, out, size, size]), [h, w], false).reshape([b, out, h * w]),
            };
        }
        if let Some(bias) = &self.bottleneck.bias {
            y = y + bias.val().reshape([1, out, 1]);
        }
        relu(y).reshape([b, out, h, w])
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
        upsample_conv3x3(&self.conv, Some(&self.prelu), x, [2 * h, 2 * w], true)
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

    /// [`PspNet::forward`] at the row-major pixels `choose [b, n]` only: `[b, embedding, n]`, the
    /// values of gathering the full map there (up to float summation order).
    ///
    /// Everything after `up_3`'s resize is per pixel given its 3×3 neighbourhood (the 3×3 conv,
    /// PReLU, the 1×1 conv, the log-softmax over channels), so it runs on the `n` chosen pixels'
    /// patches, a matrix product of `b·n` rows, instead of on every pixel of the crop: for a
    /// 120×160 crop and 500 points, 38 times fewer rows in the largest 3×3 conv.
    pub fn forward_at(&self, x: Tensor<4>, choose: Tensor<2, Int>) -> Tensor<3> {
        let x = self.psp.forward(self.feats.forward(x));
        let x = self.up_2.forward(self.up_1.forward(x));
        let [b, _, h, w] = x.dims();
        let [_, n] = choose.dims();
        let rows = upsampled_patches_3x3(x, choose, [2 * h, 2 * w]);
        let hidden = self.up_3.prelu.forward(conv_rows(&self.up_3.conv, rows));
        let embedding = self.final_conv.weight.dims()[0];
        log_softmax(conv_rows(&self.final_conv, hidden), 1).reshape([b, n, embedding]).swap_dims(1, 2)
    }
}

/// [`patches_3x3`] of `resize_bilinear(x, out, true)`; on burn-flex inference read through the
/// bilinear taps on the host, without resizing `x` ([`crate::nn::upconv::upsampled_patches_3x3`]).
fn upsampled_patches_3x3(x: Tensor<4>, choose: Tensor<2, Int>, out: [usize; 2]) -> Tensor<2> {
    if !flex_inference(&x) || crate::nn::winograd::mode() == crate::nn::winograd::Mode::Off {
        return patches_3x3(resize_bilinear(x, out, true), choose);
    }
    let device = x.device();
    let [b, c, h, w] = x.dims();
    let [_, n] = choose.dims();
    // `x` by value: a uniquely held flex tensor gives its buffer up without a copy.
    let data = x.into_data();
    let patches = choose.clone().into_data().convert::<i64>().try_into_vec::<i64>().ok().and_then(|picks| {
        let (rows, cols) = (bilinear_taps(h, out[0], true), bilinear_taps(w, out[1], true));
        crate::nn::upconv::upsampled_patches_3x3(data.as_slice::<f32>().ok()?, [b, c, h, w], &rows, &cols, &picks, n)
    });
    match patches {
        Some(patches) => Tensor::from_data(TensorData::new(patches, [b * n, c * 9]), &device),
        // Out-of-range `choose` values (a caller's contract) take the tensor ops' gather.
        None => patches_3x3(resize_bilinear(Tensor::from_data(data, &device), out, true), choose),
    }
}

/// The zero-padded 3×3 neighbourhoods of the row-major pixels `choose [b, n]` of `x [b, c, h, w]`,
/// as rows `[b·n, c·9]` in the `(channel, ky, kx)` order of a conv weight's last three axes.
fn patches_3x3(x: Tensor<4>, choose: Tensor<2, Int>) -> Tensor<2> {
    let [b, c, h, w] = x.dims();
    let [_, n] = choose.dims();
    let device = x.device();
    let stride = (w + 2) as i64;
    // Pixel (r, col) is (r + 1, col + 1) in the padded map; its taps are offsets from there.
    let centre = choose.clone().div_scalar(w as i64).add_scalar(1).mul_scalar(stride) + choose.remainder_scalar(w as i64).add_scalar(1);
    let offsets: Vec<i64> = (-1..=1).flat_map(|dy| (-1..=1).map(move |dx| dy * stride + dx)).collect();
    let offsets = Tensor::<1, Int>::from_data(TensorData::new(offsets, [9]), &device);
    let index = (centre.reshape([b, n, 1]) + offsets.reshape([1, 1, 9])).reshape([b, 1, n * 9]).expand([b, c, n * 9]);
    let padded = x.pad((1, 1, 1, 1), 0.0f32).reshape([b, c, (h + 2) * (w + 2)]);
    padded.gather(2, index).reshape([b, c, n, 9]).swap_dims(1, 2).reshape([b * n, c * 9])
}

/// A conv layer applied to rows of its receptive fields (`[m, in·kh·kw]` → `[m, out]`).
fn conv_rows(conv: &Conv2d, rows: Tensor<2>) -> Tensor<2> {
    let [out, input, kh, kw] = conv.weight.dims();
    let y = rows.matmul(conv.weight.val().reshape([out, input * kh * kw]).transpose());
    match &conv.bias {
        Some(bias) => y + bias.val().reshape([1, out]),
        None => y,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The pyramid's commuted form equals the reference's: upsample each level, concatenate with
    /// the features, then the 1×1 bottleneck (here with its bias) and ReLU.
    #[test]
    fn pyramid_equals_concatenate_then_bottleneck() {
        let device = Device::flex();
        let (c, out) = (24, 40);
        let psp = PyramidPooling::new(c, out, &[1, 2, 3, 6], &device);
        let x = Tensor::<4>::random([2, c, 15, 20], burn::tensor::Distribution::Uniform(-1.0, 1.0), &device);
        let mut priors: Vec<Tensor<4>> = psp
            .stages
            .iter()
            .zip(&psp.sizes)
            .map(|(conv, &size)| resize_bilinear(conv.forward(adaptive_avg_pool(x.clone(), [size, size])), [15, 20], false))
            .collect();
        priors.push(x.clone());
        let want = relu(psp.bottleneck.forward(Tensor::cat(priors, 1)));
        let got = psp.forward(x);
        assert_eq!(got.dims(), [2, out, 15, 20]);
        let scale: f32 = want.clone().abs().max().into_scalar();
        let worst: f32 = (got - want).abs().max().into_scalar();
        assert!(scale > 0.1 && worst < 1e-5 * scale, "commuted pyramid differs by {worst} (scale {scale})");
    }

    /// `forward_at` equals the full map gathered at `choose`, border pixels included.
    #[test]
    fn forward_at_equals_the_gathered_full_map() {
        let device = Device::flex();
        let net = PspNet::new(&CnnConfig::lite(), &device);
        let (b, h, w) = (3, 24, 32);
        let x = Tensor::<4>::random([b, 3, h, w], burn::tensor::Distribution::Uniform(-1.0, 1.0), &device);
        let last = (h * w - 1) as i64;
        let w64 = w as i64;
        let picks: Vec<i64> = (0..b as i64)
            .flat_map(|i| [0, w64 - 1, last - w64 + 1, last, 5 * w64 + 7 + i, (i * 97) % (last + 1), w64 * 11, w64 * 11 - 1])
            .collect();
        let n = picks.len() / b;
        let choose = Tensor::<2, Int>::from_data(TensorData::new(picks, [b, n]), &device);
        let full = net.forward(x.clone());
        let [_, e, _, _] = full.dims();
        let want = full.reshape([b, e, h * w]).gather(2, choose.clone().reshape([b, 1, n]).expand([b, e, n]));
        let got = net.forward_at(x, choose);
        assert_eq!(got.dims(), [b, e, n]);
        let worst: f32 = (got - want).abs().max().into_scalar();
        assert!(worst < 1e-5, "forward_at differs from the gathered map by {worst}");
    }
}
