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
use burn::module::Param;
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

    /// The stage widths (encoder output channels).
    pub fn stages(&self) -> [usize; 5] {
        let mut widths = [0; 5];
        for (w, stage) in widths.iter_mut().zip(&self.encoder) {
            *w = stage.last().map_or(0, |l| l.conv.weight.dims()[0]);
        }
        widths
    }

    /// The same function with wider stages (Net2Net's "wider" step with zeros): every old
    /// channel keeps its weights, new channels get fresh random incoming weights and default
    /// BatchNorm statistics, and every weight *from* a new channel starts at zero, so the
    /// widened network computes exactly the old logits and training grows the new capacity from
    /// there. Each of `stages` must be at least the current width.
    pub fn widened(&self, stages: [usize; 5], device: &Device) -> Result<Self> {
        self.grown(self.in_channels, stages, device)
    }

    /// The same function taking `in_channels` inputs, the current ones first: the first conv's
    /// weights from the new input planes start at zero (the step from an RGB SegNet to an RGB +
    /// normals one, [`crate::preprocess::normals`]). At least the current count.
    pub fn with_input_channels(&self, in_channels: usize, device: &Device) -> Result<Self> {
        self.grown(in_channels, self.stages(), device)
    }

    fn grown(&self, in_channels: usize, stages: [usize; 5], device: &Device) -> Result<Self> {
        let old = self.stages();
        if stages.iter().zip(&old).any(|(new, old)| new < old) {
            return Err(Error::InvalidArgument(format!("SegNet stages {stages:?} are narrower than the current {old:?}")));
        }
        if in_channels < self.in_channels {
            return Err(Error::InvalidArgument(format!("SegNet input of {in_channels} channels is narrower than the current {}", self.in_channels)));
        }
        let labels = self.classifier.weight.dims()[0];
        let config = SegNetConfig { in_channels, num_labels: labels, stages };
        let mut wide = SegNet::new(&config, &device.clone())?;
        for (new_stage, old_stage) in wide.encoder.iter_mut().chain(wide.decoder.iter_mut()).zip(self.encoder.iter().chain(&self.decoder)) {
            for (new, old) in new_stage.iter_mut().zip(old_stage) {
                new.conv = embed_conv(&new.conv, &old.conv, device);
                new.bn = embed_bn(&new.bn, &old.bn, device);
            }
        }
        wide.classifier = embed_conv(&wide.classifier, &self.classifier, device);
        Ok(wide)
    }

    /// This SegNet with `offsets` (one per label) added to its logits, folded into the
    /// classifier's bias (`train::calibrate`).
    pub fn with_logit_offsets(&self, offsets: &[f32]) -> Result<SegNet> {
        let labels = self.classifier.weight.dims()[0];
        if offsets.len() != labels || offsets.iter().any(|o| !o.is_finite()) {
            return Err(Error::InvalidArgument(format!("{} logit offsets for {labels} labels (all finite)", offsets.len())));
        }
        let mut out = self.clone();
        let device = self.classifier.weight.device();
        let add = Tensor::<1>::from_data(TensorData::new(offsets.to_vec(), [labels]), &device);
        let bias = match &self.classifier.bias {
            Some(b) => b.val() + add,
            None => add,
        };
        out.classifier.bias = Some(Param::from_tensor(bias));
        Ok(out)
    }

    /// Per-pixel argmax of the logits `[b, labels, h, w]` → `[b, h, w]` (as `callSS.py` does).
    pub fn labels(logits: Tensor<4>) -> Tensor<3, Int> {
        let [b, _, h, w] = logits.dims();
        logits.argmax(1).reshape([b, h, w])
    }
}

/// `new` (`[o1, i1, 3, 3]`) with `old` (`[o0, i0, 3, 3]`) in its top-left corner, zeros in the
/// rest of the first `o0` rows (old outputs ignore new inputs) and `new`'s own random weights in
/// the new rows; bias likewise.
fn embed_conv(new: &Conv2d, old: &Conv2d, device: &Device) -> Conv2d {
    let [_, i1, kh, kw] = new.weight.dims();
    let [o0, i0, _, _] = old.weight.dims();
    let w = new.weight.val().to_device(device);
    let w = w.slice_assign([0..o0, 0..i1, 0..kh, 0..kw], Tensor::zeros([o0, i1, kh, kw], device));
    let w = w.slice_assign([0..o0, 0..i0, 0..kh, 0..kw], old.weight.val().to_device(device));
    let mut out = new.clone();
    out.weight = Param::from_tensor(w);
    if let (Some(nb), Some(ob)) = (&new.bias, &old.bias) {
        let b = nb.val().to_device(device).slice_assign([0..o0], ob.val().to_device(device));
        out.bias = Some(Param::from_tensor(b));
    }
    out
}

/// `new`'s parameters and statistics with `old`'s in the first channels.
fn embed_bn(new: &BatchNorm, old: &BatchNorm, device: &Device) -> BatchNorm {
    let [c0] = old.gamma.dims();
    let put = |n: Tensor<1>, o: Tensor<1>| n.to_device(device).slice_assign([0..c0], o.to_device(device));
    let mut out = new.clone();
    out.gamma = Param::from_tensor(put(new.gamma.val(), old.gamma.val()));
    out.beta = Param::from_tensor(put(new.beta.val(), old.beta.val()));
    out.running_mean = burn::module::RunningState::new(put(new.running_mean.value(), old.running_mean.value()));
    out.running_var = burn::module::RunningState::new(put(new.running_var.value(), old.running_var.value()));
    out.epsilon = old.epsilon;
    out.momentum = old.momentum;
    out
}

/// A small SegNet (5 labels, stages 4, 6, 8, 8, 8) whose encoder's BatchNorm running statistics
/// are not the defaults, as a trained network's are: channel `i` has variance 0.5 + 0.1 i and
/// mean `mean(i)`. For tests of what transforms a network's weights.
#[cfg(test)]
pub(crate) fn small_with_statistics(device: &Device, mean: impl Fn(usize) -> f32) -> (SegNetConfig, SegNet) {
    let config = SegNetConfig { in_channels: 3, num_labels: 5, stages: [4, 6, 8, 8, 8] };
    let mut net = SegNet::new(&config, device).expect("a valid config");
    for layer in net.encoder.iter_mut().flatten() {
        let [c] = layer.bn.gamma.dims();
        let var: Vec<f32> = (0..c).map(|i| 0.5 + 0.1 * i as f32).collect();
        let means: Vec<f32> = (0..c).map(&mean).collect();
        layer.bn.running_var = burn::module::RunningState::new(Tensor::from_floats(var.as_slice(), device));
        layer.bn.running_mean = burn::module::RunningState::new(Tensor::from_floats(means.as_slice(), device));
    }
    (config, net)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn widening_preserves_the_logits_and_adds_trainable_channels() {
        let device = Device::flex();
        let _exact = crate::nn::winograd::ModeGuard::new(crate::nn::winograd::Mode::Off);
        let (_, net) = small_with_statistics(&device, |i| -(0.5 + 0.1 * i as f32));
        let x = Tensor::<4>::random([1, 3, 64, 64], burn::tensor::Distribution::Uniform(-2.0, 2.0), &device);
        let want = net.forward(x.clone()).unwrap().into_data().try_to_vec::<f32>().unwrap();
        let wide = net.widened([4, 12, 16, 24, 8], &device).unwrap();
        assert_eq!(wide.stages(), [4, 12, 16, 24, 8]);
        let got = wide.forward(x).unwrap().into_data().try_to_vec::<f32>().unwrap();
        let scale = want.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        let worst = got.iter().zip(&want).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        assert!(worst <= 1e-5 * scale.max(1.0), "widened logits differ by {worst} (scale {scale})");
        // New channels have random incoming weights (they are not dead) and zero outgoing ones.
        let w = wide.encoder[2][1].conv.weight.val().into_data().try_to_vec::<f32>().unwrap(); // [16, 16, 3, 3]
        let row = |o: usize, i: usize| w[(o * 16 + i) * 9..(o * 16 + i) * 9 + 9].to_vec();
        assert!(row(12, 3).iter().any(|v| *v != 0.0), "new output channel has incoming weights");
        assert!(row(3, 12).iter().all(|v| *v == 0.0), "old output ignores the new input channel");
        assert!(net.widened([2, 6, 8, 8, 8], &device).is_err(), "narrowing is refused");
    }

    #[test]
    fn added_input_planes_start_ignored_and_trainable() {
        let device = Device::flex();
        let _exact = crate::nn::winograd::ModeGuard::new(crate::nn::winograd::Mode::Off);
        let (_, net) = small_with_statistics(&device, |i| -(0.5 + 0.1 * i as f32));
        let rgb = Tensor::<4>::random([1, 3, 64, 64], burn::tensor::Distribution::Uniform(-2.0, 2.0), &device);
        let normals = Tensor::<4>::random([1, 3, 64, 64], burn::tensor::Distribution::Uniform(-1.0, 1.0), &device);
        let want = net.forward(rgb.clone()).unwrap().into_data().try_to_vec::<f32>().unwrap();
        let rgbn = net.with_input_channels(6, &device).unwrap();
        assert_eq!((rgbn.in_channels, rgbn.stages()), (6, net.stages()));
        let got = rgbn.forward(Tensor::cat(vec![rgb.clone(), normals], 1)).unwrap().into_data().try_to_vec::<f32>().unwrap();
        let scale = want.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        let worst = got.iter().zip(&want).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        assert!(worst <= 1e-5 * scale.max(1.0), "logits differ by {worst} (scale {scale})");
        // The new planes' weights are zero (the old outputs ignore them), the old ones kept.
        let w = rgbn.encoder[0][0].conv.weight.val().into_data().try_to_vec::<f32>().unwrap(); // [4, 6, 3, 3]
        let old = net.encoder[0][0].conv.weight.val().into_data().try_to_vec::<f32>().unwrap(); // [4, 3, 3, 3]
        for o in 0..4 {
            assert!(w[(o * 6 + 3) * 9..(o * 6 + 6) * 9].iter().all(|v| *v == 0.0));
            assert_eq!(&w[o * 54..o * 54 + 27], &old[o * 27..o * 27 + 27]);
        }
        assert!(rgbn.forward(rgb).is_err(), "a 6-channel SegNet refuses RGB alone");
        assert!(rgbn.with_input_channels(3, &device).is_err(), "dropping inputs is refused");
    }

    #[test]
    fn logit_offsets_shift_each_label_by_its_constant() {
        let device = Device::flex();
        let config = SegNetConfig { in_channels: 3, num_labels: 3, stages: [4, 4, 4, 4, 4] };
        let net = SegNet::new(&config, &device).unwrap();
        let x = Tensor::<4>::random([1, 3, 32, 64], burn::tensor::Distribution::Uniform(-2.0, 2.0), &device);
        let base = net.forward(x.clone()).unwrap().into_data().try_to_vec::<f32>().unwrap();
        let shifted = net.with_logit_offsets(&[0.0, 1.5, -2.0]).unwrap().forward(x).unwrap().into_data().try_to_vec::<f32>().unwrap();
        let plane = 32 * 64;
        for (i, (a, b)) in base.iter().zip(&shifted).enumerate() {
            let want = a + [0.0, 1.5, -2.0][i / plane];
            assert!((b - want).abs() <= 1e-4 * want.abs().max(1.0), "logit {i}: {b} against {want}");
        }
        assert!(net.with_logit_offsets(&[0.0, 1.0]).is_err(), "one offset per label");
        assert!(net.with_logit_offsets(&[0.0, f32::NAN, 0.0]).is_err());
    }
}
