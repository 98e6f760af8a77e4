//! SegNet training: per-pixel cross-entropy against the label images of BOP scenes (pixel value
//! = object id, mapped to the bundle's class labels; everything else is background 0), at the
//! bundle's segmentation scale, with colour jitter. Same run-folder layout as PoseNet training
//! (`segnet.bpk`, `optimizer.bpk`, `state.json`, `log.csv`, `loss.png`, `bundle.mfb`).

use super::examples::{Augment, jitter_colours};
use super::pose::{TrainState, find_scenes};
use crate::pipeline::{segnet_input, segnet_planes};
use crate::bundle::SEGNET;
use crate::data::bop::BopScene;
use crate::data::progress::{Progress, format_duration};
use crate::error::{Error, Result};
use crate::nn::SegNet;
use crate::preprocess::crop::SplitMix64;
use crate::weights;
use burn::module::Module;
use super::parallel::{DataParallel, ShareOutput, ShareResult, inference_output, module_device, split_shares, train_output};
use burn::optim::{GradientsAccumulator, GradientsParams};
use burn::prelude::*;
use burn::train::{InferenceStep, TrainOutput, TrainStep};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SegTrainConfig {
    pub data: Vec<PathBuf>,
    pub init: PathBuf,
    pub epochs: usize,
    pub lr: f64,
    /// The learning rate over the run ([`super::LrSchedule`]; `lr` is its base rate).
    pub lr_schedule: super::LrSchedule,
    pub batch: usize,
    pub seed: u64,
    pub max_items_per_epoch: Option<usize>,
    /// Optimiser steps between checkpoints.
    pub checkpoint_every: usize,
    /// `flex` (CPU, default), `ndarray`, a GPU backend of the build, or several comma-separated
    /// (data-parallel, see `training_devices`).
    pub device: String,
    pub augment: Augment,
    /// Class balancing exponent `γ`: pixels of class `c` weigh `(median_f / f_c)^γ`, `f_c` the
    /// class's pixel frequency in the batch and `median_f` the median over the classes present
    /// (SegNet's median frequency balancing at γ = 1; 0 = plain cross-entropy). Without it a
    /// small SegNet settles on "all background" (objects cover ~5 % of the pixels).
    pub class_balance: f32,
    /// Probability that a training image is mirrored left to right (with its labels) before the
    /// rest of the augmentation; 0 = never (the default).
    pub mirror: f32,
}

impl Default for SegTrainConfig {
    fn default() -> Self {
        Self {
            data: Vec::new(),
            init: PathBuf::new(),
            epochs: 10,
            lr: 1e-3,
            lr_schedule: super::LrSchedule::Constant,
            batch: 4,
            seed: 1,
            max_items_per_epoch: None,
            device: "flex".into(),
            checkpoint_every: 25,
            augment: Augment { noise_trans: 0.0, ..Augment::default() },
            class_balance: 0.5,
            mirror: 0.0,
        }
    }
}

/// `data` (row-major `w × h`, `channels` bytes per pixel) mirrored left to right.
fn mirrored<T: Copy>(data: &[T], w: usize, h: usize, channels: usize) -> Vec<T> {
    let mut out = Vec::with_capacity(data.len());
    for row in data.chunks_exact(w * channels).take(h) {
        for px in row.chunks_exact(channels).rev() {
            out.extend_from_slice(px);
        }
    }
    out
}

/// Mean cross-entropy of `logits [b, L, h, w]` against `labels` (`b·h·w` class indices, image
/// after image).
pub fn cross_entropy(logits: Tensor<4>, labels: &[i64]) -> Tensor<1> {
    let [b, l, h, w] = logits.dims();
    let device = logits.device();
    let logp = crate::nn::ops::log_softmax(logits, 1).reshape([b, l, h * w]).swap_dims(1, 2).reshape([b * h * w, l]);
    let idx = Tensor::<2, Int>::from_data(TensorData::new(labels.to_vec(), [b * h * w, 1]), &device);
    logp.gather(1, idx).mean().neg()
}

/// Cross-entropy with per-pixel `weights` (same layout as `labels`): `Σ w·(−log p) / Σ w`.
pub fn weighted_cross_entropy(logits: Tensor<4>, labels: &[i64], weights: &[f32]) -> Tensor<1> {
    let [b, l, h, w] = logits.dims();
    let device = logits.device();
    let n = b * h * w;
    let logp = crate::nn::ops::log_softmax(logits, 1).reshape([b, l, h * w]).swap_dims(1, 2).reshape([n, l]);
    let idx = Tensor::<2, Int>::from_data(TensorData::new(labels.to_vec(), [n, 1]), &device);
    let total: f32 = weights.iter().sum::<f32>().max(f32::MIN_POSITIVE);
    let wt = Tensor::<2>::from_data(TensorData::new(weights.iter().map(|w| w / total).collect::<Vec<f32>>(), [n, 1]), &device);
    (logp.gather(1, idx) * wt).sum().neg()
}

/// Per-pixel weights of [`SegTrainConfig::class_balance`] for `labels`.
pub fn class_balance_weights(labels: &[i64], gamma: f32) -> Vec<f32> {
    let mut counts: std::collections::BTreeMap<i64, usize> = std::collections::BTreeMap::new();
    for &l in labels {
        *counts.entry(l).or_default() += 1;
    }
    let mut freqs: Vec<f64> = counts.values().map(|&c| c as f64).collect();
    freqs.sort_by(f64::total_cmp);
    let median = freqs.get(freqs.len() / 2).copied().unwrap_or(1.0);
    let weight: std::collections::BTreeMap<i64, f32> =
        counts.iter().map(|(&l, &c)| (l, (median / c as f64).powf(gamma as f64) as f32)).collect();
    labels.iter().map(|l| weight.get(l).copied().unwrap_or(1.0)).collect()
}

/// One training image at the SegNet's input size: normalised planes `[c, h, w]` (colour, then
/// normals for an RGB-D SegNet) and labels.
#[derive(Debug, Clone)]
pub struct SegImage {
    pub planes: Vec<f32>,
    pub labels: Vec<i64>,
    /// Per-pixel loss weights (class balancing over the whole batch, see
    /// [`class_balance_weights`]; all 1 without it).
    pub weights: Vec<f32>,
    pub width: usize,
    pub height: usize,
}

/// One device's share of a SegNet training step (see [`super::parallel`]).
pub struct SegShare {
    /// Position of the share in the batch.
    pub index: usize,
    pub images: Vec<SegImage>,
    /// The sum of the pixel weights over the whole batch: each forward pass's loss is
    /// `Σ w·(−log p) / weight_total` over its pixels, so the shares' losses (and gradients) add up
    /// to the batch's weighted mean cross-entropy, however the batch is split.
    pub weight_total: f32,
}

impl SegShare {
    /// Per forward pass (one per image size; datasets with several cameras mix sizes): the
    /// weighted loss tensor, its value and the pixel error of the argmax labels.
    fn losses(&self, segnet: &SegNet) -> Result<Vec<(Tensor<1>, f32, f32)>> {
        let device = module_device(segnet)?;
        let mut rest: Vec<&SegImage> = self.images.iter().collect();
        let mut out = Vec::new();
        while let Some(&&SegImage { width, height, .. }) = rest.first() {
            let (group, others): (Vec<&SegImage>, Vec<&SegImage>) = rest.into_iter().partition(|i| (i.width, i.height) == (width, height));
            rest = others;
            let b = group.len();
            let planes: Vec<f32> = group.iter().flat_map(|g| g.planes.iter().copied()).collect();
            let target: Vec<i64> = group.iter().flat_map(|g| g.labels.iter().copied()).collect();
            let weights: Vec<f32> = group.iter().flat_map(|g| g.weights.iter().copied()).collect();
            let group_total: f32 = weights.iter().sum();
            let x = Tensor::from_data(TensorData::new(planes, [b, segnet.in_channels, height, width]), &device);
            let logits = segnet.forward(x)?;
            let predicted = SegNet::labels(logits.clone().detach()).into_data().try_into_vec_as::<i64>().map_err(|e| Error::Backend(format!("{e:?}")))?;
            let error = predicted.iter().zip(&target).filter(|(a, b)| a != b).count() as f32 / target.len().max(1) as f32;
            let loss = weighted_cross_entropy(logits, &target, &weights) * (group_total / self.weight_total.max(f32::MIN_POSITIVE));
            let value = loss.clone().into_data().try_to_vec::<f32>().map_err(|e| Error::Backend(format!("{e:?}")))?[0];
            if !value.is_finite() {
                return Err(Error::Backend("training diverged: non-finite loss".into()));
            }
            out.push((loss, value, error));
        }
        Ok(out)
    }
}

impl TrainStep for SegNet {
    type Input = SegShare;
    type Output = ShareOutput;

    fn step(&self, share: SegShare) -> TrainOutput<ShareOutput> {
        let run = || -> ShareResult<GradientsParams> {
            let mut accum = GradientsAccumulator::<SegNet>::new();
            let (mut values, mut errors) = (Vec::new(), Vec::new());
            for (loss, value, error) in share.losses(self)? {
                accum.accumulate(self, GradientsParams::from_grads(loss.backward(), self));
                values.push(value);
                errors.push(error);
            }
            Ok((values, errors, accum.grads()))
        };
        train_output(share.index, run())
    }
}

impl InferenceStep for SegNet {
    type Input = SegShare;
    type Output = ShareOutput;

    /// The share's weighted losses and pixel errors without gradients.
    fn step(&self, share: SegShare) -> ShareOutput {
        let result = share.losses(self).map(|l| (l.iter().map(|x| x.1).collect(), l.iter().map(|x| x.2).collect(), ()));
        inference_output(share.index, result)
    }
}

pub fn train_segnet(config: &SegTrainConfig, out: &Path, progress: bool) -> Result<TrainState> {
    config.lr_schedule.validate_with(config.lr)?;
    if !(0.0..=1.0).contains(&config.mirror) {
        return Err(Error::InvalidArgument(format!("mirror must be a probability in 0..=1, got {}", config.mirror)));
    }
    let mut run = super::RunFolder::open(out, config, &config.init, "segnet.bpk", SEGNET, "epoch,step,loss,pixel_error,lr,seconds")?;
    let header = run.header.clone();
    let factor = header.segmentation_downscale.max(1);
    let parallel = DataParallel::<SegNet>::new(super::training_devices(&config.device)?)?;
    let device = parallel.main_device().clone();
    let mut segnet = weights::load_bytes(SegNet::new(&header.config.segnet, &device)?, &run.start_weights()?)?.train();
    let channels = header.config.segnet.in_channels;
    let mut optim = run.optimizer()?;
    // Label value (object id in the images) → SegNet class.
    let mut lut = [0u8; 256];
    for c in &header.classes {
        if c.obj_id < 256 && c.label < header.config.segnet.num_labels as u32 {
            lut[c.obj_id as usize] = c.label as u8;
        }
    }
    let scenes: Vec<BopScene> = find_scenes(&config.data)?.iter().map(|d| BopScene::open(d)).collect::<Result<_>>()?;
    let items: Vec<(usize, u32)> = scenes.iter().enumerate().flat_map(|(s, sc)| sc.image_ids().into_iter().map(move |i| (s, i))).collect();
    if items.is_empty() {
        return Err(Error::InvalidArgument("no training images".into()));
    }
    let per_epoch = config.max_items_per_epoch.map_or(items.len(), |m| m.min(items.len()));
    while run.state.epoch < config.epochs {
        let mut order = items.clone();
        let mut rng = SplitMix64::new(config.seed ^ (run.state.epoch as u64 + 7).wrapping_mul(0xA24B_AED4_963E_E407));
        for i in (1..order.len()).rev() {
            let j = (rng.next_u64() % (i as u64 + 1)) as usize;
            order.swap(i, j);
        }
        order.truncate(per_epoch);
        let mut bar = Progress::new(&format!("segnet epoch {}/{}", run.state.epoch + 1, config.epochs), per_epoch as u64, progress);
        bar.advance(run.state.position as u64);
        // Images of one batch (all the same padded size go through one forward pass).
        let mut pending: Vec<SegImage> = Vec::new();
        while run.state.position < per_epoch {
            let (s, image_id) = order[run.state.position];
            let mut rng = SplitMix64::new(config.seed ^ ((run.state.epoch * per_epoch + run.state.position) as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
            run.state.position += 1;
            bar.advance(1);
            let sample = scenes[s].sample(image_id)?;
            if let Some((lw, lh, raw)) = scenes[s].labels(image_id)? {
                let (w, h) = (sample.rgb.width as usize, sample.rgb.height as usize);
                if (lw as usize, lh as usize) == (w, h) {
                    let labels: Vec<u8> = raw.iter().map(|&v| if v < 256 { lut[v as usize] } else { 0 }).collect();
                    let mirror = config.mirror > 0.0 && rng.next_f64() < f64::from(config.mirror);
                    let (rgb_in, labels) = if mirror {
                        (std::borrow::Cow::Owned(mirrored(&sample.rgb.data, w, h, 3)), mirrored(&labels, w, h, 1))
                    } else {
                        (std::borrow::Cow::Borrowed(&sample.rgb.data[..]), labels)
                    };
                    // Mirrored depth seen through the mirrored camera (its principal point
                    // reflected), so the normals are those of the mirrored scene.
                    let (depth_in, k_in) = if mirror && channels != 3 {
                        let k = sample.intrinsics;
                        (std::borrow::Cow::Owned(mirrored(&sample.depth.data, w, h, 1)), crate::Intrinsics { cx: (w - 1) as f64 - k.cx, ..k })
                    } else {
                        (std::borrow::Cow::Borrowed(&sample.depth.data[..]), sample.intrinsics)
                    };
                    // Jitter at the network's resolution (factor² fewer pixels: the full-size jitter
                    // was a sixth of a step). Colour changes are per-pixel affine, so the order
                    // barely matters; Gaussian noise averaged by the f×f box filter has σ/f, so
                    // that is what is added after it.
                    let (mut rgb, labels, pw, ph) = segnet_input(&rgb_in, &labels, w, h, factor);
                    let augment = Augment { pixel_noise: config.augment.pixel_noise / factor as f32, ..config.augment };
                    jitter_colours(&mut rgb, &augment, &mut rng);
                    let planes = segnet_planes(&rgb, &depth_in, w, h, &k_in, factor, (pw, ph), channels)?;
                    pending.push(SegImage { planes, labels: labels.iter().map(|&l| l as i64).collect(), weights: Vec::new(), width: pw, height: ph });
                }
            }
            if pending.is_empty() || (pending.len() < config.batch.max(1) && run.state.position < per_epoch) {
                continue;
            }
            // Class balancing from the whole batch's label frequencies, before it is split.
            let all_labels: Vec<i64> = pending.iter().flat_map(|i| i.labels.iter().copied()).collect();
            let mut weights = class_balance_weights(&all_labels, config.class_balance.max(0.0)).into_iter();
            for image in &mut pending {
                image.weights = weights.by_ref().take(image.labels.len()).collect();
            }
            let weight_total: f32 = pending.iter().flat_map(|i| i.weights.iter()).sum();
            let shares = split_shares(std::mem::take(&mut pending), parallel.devices().len())
                .into_iter()
                .enumerate()
                .map(|(index, images)| SegShare { index, images, weight_total })
                .collect();
            let (outputs, grads) = parallel.step(&segnet, shares)?;
            let lr = config.lr_schedule.rate(config.lr, super::run_progress(run.state.epoch, run.state.position, config.epochs, per_epoch));
            segnet = optim.step(lr, segnet, grads);
            let values: Vec<f32> = outputs.iter().flat_map(|o| o.losses.iter().copied()).collect();
            let errors: Vec<f64> = outputs.iter().flat_map(|o| o.metrics.iter().map(|&e| e as f64)).collect();
            run.state.steps += 1;
            let value: f32 = values.iter().sum();
            let err = errors.iter().sum::<f64>() / errors.len().max(1) as f64;
            let (epoch, steps, seconds) = (run.state.epoch, run.state.steps, run.seconds());
            run.log(format_args!("{epoch},{steps},{value:.6},{err:.6},{lr:e},{seconds:.1}"))?;
            if run.state.steps % config.checkpoint_every.max(1) == 0 {
                run.checkpoint(&weights::save_bytes(&segnet.valid())?, &optim)?;
            }
        }
        run.end_epoch(&weights::save_bytes(&segnet.valid())?, &optim)?;
        if progress {
            eprintln!("segnet epoch {} done, total {}", run.state.epoch, format_duration(run.state.seconds));
        }
    }
    Ok(run.state)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn balance_weights_follow_median_frequency() {
        // 6 background, 3 of class 1, 1 of class 2: median count 3.
        let labels = [0, 0, 0, 0, 0, 0, 1, 1, 1, 2];
        let w = class_balance_weights(&labels, 1.0);
        assert!((w[0] - 0.5).abs() < 1e-6 && (w[6] - 1.0).abs() < 1e-6 && (w[9] - 3.0).abs() < 1e-6);
        assert!(class_balance_weights(&labels, 0.0).iter().all(|&v| v == 1.0));
        // Uniform weights give the plain cross-entropy.
        let device = Device::flex();
        let logits = Tensor::<4>::from_data(TensorData::new((0..30).map(|i| (i as f32 * 0.37).sin()).collect::<Vec<_>>(), [1, 3, 2, 5]), &device);
        let l: Vec<i64> = labels.to_vec();
        let a = cross_entropy(logits.clone(), &l).into_data().try_to_vec::<f32>().unwrap()[0];
        let b = weighted_cross_entropy(logits, &l, &[2.0; 10]).into_data().try_to_vec::<f32>().unwrap()[0];
        assert!((a - b).abs() < 1e-6, "{a} vs {b}");
    }

    #[test]
    fn mirroring_reverses_each_row_and_keeps_pixels_whole() {
        // 3 × 2 RGB: pixel (r, c) = [10r + c, 100 + c, 200 + r].
        let rgb: Vec<u8> = (0..2u8).flat_map(|r| (0..3u8).flat_map(move |c| [10 * r + c, 100 + c, 200 + r])).collect();
        let m = mirrored(&rgb, 3, 2, 3);
        assert_eq!(&m[..9], &[2, 102, 200, 1, 101, 200, 0, 100, 200]);
        assert_eq!(&m[9..], &[12, 102, 201, 11, 101, 201, 10, 100, 201]);
        assert_eq!(mirrored(&m, 3, 2, 3), rgb);
        assert_eq!(mirrored(&[1, 2, 3, 4, 5, 6], 3, 2, 1), vec![3, 2, 1, 6, 5, 4]);
    }

    #[test]
    fn mirror_probability_outside_0_to_1_is_refused() {
        for bad in [-0.1f32, 1.5, f32::NAN] {
            let config = SegTrainConfig { mirror: bad, ..SegTrainConfig::default() };
            let dir = std::env::temp_dir().join(format!("mf-seg-mirror-{}", std::process::id()));
            let err = train_segnet(&config, &dir, false).unwrap_err();
            assert!(matches!(err, Error::InvalidArgument(_)) && err.to_string().contains("mirror"), "{err}");
            assert!(!dir.exists(), "refused before the run folder is made");
        }
    }
}
