//! PoseNet training (DenseFusion recipe): one crop per forward pass, gradients accumulated over
//! `batch` crops, Adam, the confidence-weighted ADD / ADD-S loss with the released code's
//! `w` decay; checkpoints with resume, a CSV log and a loss-curve PNG.
//!
//! The run folder holds `state.json` (progress), `posenet.bpk` + `optimizer.bpk` (the last
//! checkpoint), `log.csv` and `loss.png`; `bundle.mfb` is the input bundle with the trained
//! PoseNet swapped in, rewritten at every checkpoint.

use super::examples::{Augment, PoseExample, pose_example, pose_example_with_mask};
use super::loss::{ConfidenceWeight, posenet_loss};
use crate::bundle::{Bundle, BundleBuilder, POSENET};
use crate::data::bop::BopScene;
use crate::data::models::load_models;
use crate::data::progress::{Progress, format_duration};
use crate::error::{Error, Result};
use crate::nn::PoseNet;
use crate::preprocess::crop::SplitMix64;
use crate::weights;
use burn::module::Module;
use super::parallel::{DataParallel, ShareOutput, ShareResult, inference_output, module_device, split_shares, train_output};
use burn::optim::GradientsParams;
use burn::prelude::*;
use burn::train::{InferenceStep, TrainOutput, TrainStep};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Everything a PoseNet run needs (also its `config.json` in the run folder).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PoseTrainConfig {
    /// BOP scene folders, or split folders holding scene folders.
    pub data: Vec<PathBuf>,
    /// BOP models folder (meshes in mm) for the loss's model points.
    pub objects: PathBuf,
    /// The bundle to start from (`init-bundle`, or an earlier run's `bundle.mfb`).
    pub init: PathBuf,
    pub epochs: usize,
    pub lr: f64,
    /// The learning rate over the run ([`super::LrSchedule`]; `lr` is its base rate).
    pub lr_schedule: super::LrSchedule,
    /// Crops per optimiser step (gradients accumulated).
    pub batch: usize,
    pub seed: u64,
    /// Model points in the loss (DenseFusion: 500).
    pub model_points: usize,
    /// Instances less visible than this are skipped.
    pub min_visib: f64,
    /// Cap on crops per epoch (`None` = all).
    pub max_items_per_epoch: Option<usize>,
    /// Optimiser steps between checkpoints.
    pub checkpoint_every: usize,
    /// `flex` (CPU, default), `ndarray`, or a GPU backend of the build; several, comma-separated
    /// (`cuda:0,cuda:1`), train data-parallel (see `training_devices`).
    pub device: String,
    pub augment: Augment,
    pub weight: ConfidenceWeight,
    /// DenseFusion's switch to the refiner: once an epoch's mean distance of the most confident
    /// point falls below this margin (m; DenseFusion uses 0.013), PoseNet training stops and the
    /// refiner trains from the resulting bundle, in `OUT/refine`, for `refine_epochs`.
    pub refine_margin: Option<f32>,
    pub refine_epochs: usize,
    /// Share of the examples whose input mask is the init bundle's own SegNet mask of their class
    /// in the image, cleaned as the pipeline cleans it ([`crate::pipeline::SegNetSegmenter`]),
    /// instead of the annotated (or ragged, `augment.mask_noise`) mask: PoseNet then trains on
    /// the masks it is fed at test time. The targets stay the annotated pose. 0 = off.
    pub segnet_masks: f32,
    /// Smallest IoU with the annotated mask for a SegNet mask to be used (below it, or without a
    /// mask of the class, the example keeps its annotated or ragged mask).
    pub segnet_min_iou: f32,
    /// Those SegNet masks with the depth growth ([`crate::pipeline::SegNetSegmenter::grow`]), as
    /// the pipeline makes them with `segnet_grow`.
    pub segnet_grow: bool,
}

impl Default for PoseTrainConfig {
    fn default() -> Self {
        Self {
            data: Vec::new(),
            objects: PathBuf::new(),
            init: PathBuf::new(),
            epochs: 10,
            lr: 1e-4,
            lr_schedule: super::LrSchedule::Constant,
            batch: 8,
            seed: 1,
            model_points: 500,
            min_visib: 0.1,
            max_items_per_epoch: None,
            device: "flex".into(),
            checkpoint_every: 200,
            augment: Augment::default(),
            weight: ConfidenceWeight::default(),
            refine_margin: None,
            refine_epochs: 10,
            segnet_masks: 0.0,
            segnet_min_iou: 0.3,
            segnet_grow: false,
        }
    }
}

/// Where a run stands (`state.json`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TrainState {
    pub epoch: usize,
    /// Items of the current epoch already done.
    pub position: usize,
    pub steps: usize,
    pub seconds: f64,
    pub weight: Option<ConfidenceWeight>,
    /// Mean distance of the most confident point, per finished epoch (m).
    pub epoch_mean_dis: Vec<f64>,
}

/// One training item: an annotated object of an image of a scene.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Item {
    pub scene: usize,
    pub image_id: u32,
    pub gt_index: usize,
}

/// Every annotated instance of the classes `obj_ids` at least `min_visib` visible.
pub fn index_items(scenes: &[BopScene], obj_ids: &[u32], min_visib: f64) -> Vec<Item> {
    let mut items = Vec::new();
    for (s, scene) in scenes.iter().enumerate() {
        for image_id in scene.image_ids() {
            let infos = scene.gt_info(image_id);
            for (g, gt) in scene.gt(image_id).iter().enumerate() {
                let visib = infos.and_then(|i| i.get(g)).map(|i| i.visib_fract).unwrap_or(1.0);
                if obj_ids.contains(&gt.obj_id) && visib >= min_visib {
                    items.push(Item { scene: s, image_id, gt_index: g });
                }
            }
        }
    }
    items
}

fn io(path: &Path, e: impl std::fmt::Display) -> Error {
    Error::Io(format!("{}: {e}", path.display()))
}

/// Scene folders under each `data` entry (an entry with `scene_gt.json` is a scene itself).
pub fn find_scenes(data: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for d in data {
        if d.join("scene_gt.json").is_file() {
            out.push(d.clone());
            continue;
        }
        let mut dirs: Vec<PathBuf> = std::fs::read_dir(d)
            .map_err(|e| io(d, e))?
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.join("scene_gt.json").is_file())
            .collect();
        dirs.sort();
        if dirs.is_empty() {
            return Err(Error::Io(format!("{}: no BOP scene folders", d.display())));
        }
        out.extend(dirs);
    }
    Ok(out)
}

pub fn shuffle<T>(v: &mut [T], rng: &mut SplitMix64) {
    for i in (1..v.len()).rev() {
        let j = (rng.next_u64() % (i as u64 + 1)) as usize;
        v.swap(i, j);
    }
}

/// The model points of each class: `count` vertices, evenly strided, metres.
pub fn class_model_points(objects: &Path, obj_ids: &[u32], count: usize) -> Result<Vec<Vec<[f32; 3]>>> {
    let models = load_models(objects, Some(obj_ids))?;
    Ok(obj_ids
        .iter()
        .map(|id| models.iter().find(|m| m.obj_id == *id).map(|m| m.mesh.subsample(count)).unwrap_or_default())
        .collect())
}

pub fn example_tensors(ex: &PoseExample, device: &Device) -> (Tensor<4>, Option<Tensor<4>>, Tensor<3>, Tensor<2, Int>, Tensor<1, Int>) {
    let (h, w) = (ex.height, ex.width);
    let n = ex.choose.len();
    let image = Tensor::from_data(TensorData::new(ex.image.clone(), [1, 3, h, w]), device);
    let mask = (!ex.mask.is_empty()).then(|| {
        let c = ex.mask.len() / (h * w);
        Tensor::from_data(TensorData::new(ex.mask.clone(), [1, c, h, w]), device)
    });
    let points = Tensor::from_data(TensorData::new(ex.points.clone(), [1, n, 3]), device);
    let choose = Tensor::from_data(TensorData::new(ex.choose.clone(), [1, n]), device);
    let obj = Tensor::from_data(TensorData::new(vec![ex.class_index as i64], [1]), device);
    (image, mask, points, choose, obj)
}

/// One forward pass; returns the loss tensor, its value and the distance of the most confident
/// point.
pub fn pose_forward(posenet: &PoseNet, ex: &PoseExample, w: f32, device: &Device) -> Result<(Tensor<1>, f32, f32)> {
    let (image, mask, points, choose, obj) = example_tensors(ex, device);
    let out = posenet.forward(image, mask, points.clone(), choose, obj)?;
    let m = ex.model_points.len() / 3;
    let model_points = Tensor::from_data(TensorData::new(ex.model_points.clone(), [m, 3]), device);
    let target = Tensor::from_data(TensorData::new(ex.target.clone(), [m, 3]), device);
    let confidence = out.confidence.clone();
    let (loss, dis) = posenet_loss(out.rotation, out.translation, out.confidence, points, model_points, target, w, ex.symmetric)?;
    let loss_value = loss.clone().into_data().try_to_vec::<f32>().map_err(|e| Error::Backend(format!("{e:?}")))?[0];
    if !loss_value.is_finite() {
        return Err(Error::Backend("training diverged: non-finite loss".into()));
    }
    let c = confidence.detach().into_data().try_to_vec::<f32>().map_err(|e| Error::Backend(format!("{e:?}")))?;
    let d = dis.detach().into_data().try_to_vec::<f32>().map_err(|e| Error::Backend(format!("{e:?}")))?;
    let best = c.iter().enumerate().fold(0, |b, (i, &v)| if v > c[b] { i } else { b });
    Ok((loss, loss_value, d.get(best).copied().unwrap_or(f32::NAN)))
}

/// One forward + backward pass; returns (loss, distance of the most confident point, grads).
pub fn pose_step(posenet: &PoseNet, ex: &PoseExample, w: f32, device: &Device) -> Result<(f32, f32, GradientsParams)> {
    let (loss, value, dis) = pose_forward(posenet, ex, w, device)?;
    Ok((value, dis, GradientsParams::from_grads(loss.backward(), posenet)))
}

/// Whether `examples` can share one forward pass (same CNN input size, point and mask counts;
/// always so with a fixed `input_size`).
pub fn batchable(examples: &[PoseExample]) -> bool {
    examples.windows(2).all(|p| {
        (p[0].height, p[0].width, p[0].choose.len(), p[0].mask.len()) == (p[1].height, p[1].width, p[1].choose.len(), p[1].mask.len())
    })
}

/// One forward + backward pass over a batch of crops of equal size: the mean of the crops'
/// losses, so the gradient equals the average of [`pose_step`]'s. Returns per-crop losses and
/// distances of the most confident point, and the gradients.
pub fn pose_batch_step(posenet: &PoseNet, examples: &[PoseExample], w: f32, device: &Device) -> Result<(Vec<f32>, Vec<f32>, GradientsParams)> {
    let (total, losses, distances) = pose_batch_forward(posenet, examples, w, device)?;
    Ok((losses, distances, GradientsParams::from_grads(total.backward(), posenet)))
}

/// The forward half of [`pose_batch_step`]: the mean loss tensor, per-crop losses and distances.
pub fn pose_batch_forward(posenet: &PoseNet, examples: &[PoseExample], w: f32, device: &Device) -> Result<(Tensor<1>, Vec<f32>, Vec<f32>)> {
    let Some(first) = examples.first() else {
        return Err(Error::InvalidArgument("empty training batch".into()));
    };
    if !batchable(examples) {
        return Err(Error::SizeMismatch("training batch mixes crop sizes".into()));
    }
    let b = examples.len();
    let (h, wd, n) = (first.height, first.width, first.choose.len());
    let cat = |f: &dyn Fn(&PoseExample) -> &[f32]| examples.iter().flat_map(|e| f(e).iter().copied()).collect::<Vec<f32>>();
    let image = Tensor::from_data(TensorData::new(cat(&|e| &e.image), [b, 3, h, wd]), device);
    let mask = (!first.mask.is_empty()).then(|| {
        let c = first.mask.len() / (h * wd);
        Tensor::from_data(TensorData::new(cat(&|e| &e.mask), [b, c, h, wd]), device)
    });
    let points = Tensor::from_data(TensorData::new(cat(&|e| &e.points), [b, n, 3]), device);
    let choose_values: Vec<i64> = examples.iter().flat_map(|e| e.choose.iter().copied()).collect();
    let choose = Tensor::from_data(TensorData::new(choose_values, [b, n]), device);
    let obj = Tensor::from_data(TensorData::new(examples.iter().map(|e| e.class_index as i64).collect::<Vec<_>>(), [b]), device);
    let out = posenet.forward(image, mask, points.clone(), choose, obj)?;
    let mut total: Option<Tensor<1>> = None;
    let mut dis_all = Vec::with_capacity(b);
    for (i, ex) in examples.iter().enumerate() {
        let m = ex.model_points.len() / 3;
        let model_points = Tensor::from_data(TensorData::new(ex.model_points.clone(), [m, 3]), device);
        let target = Tensor::from_data(TensorData::new(ex.target.clone(), [m, 3]), device);
        let (loss, dis) = posenet_loss(
            out.rotation.clone().narrow(0, i, 1),
            out.translation.clone().narrow(0, i, 1),
            out.confidence.clone().narrow(0, i, 1),
            points.clone().narrow(0, i, 1),
            model_points,
            target,
            w,
            ex.symmetric,
        )?;
        dis_all.push(dis.detach());
        total = Some(match total {
            Some(t) => t + loss,
            None => loss,
        });
    }
    let to_vec = |t: Tensor<1>| t.into_data().try_to_vec::<f32>().map_err(|e| Error::Backend(format!("{e:?}")));
    let confidence = to_vec(out.confidence.detach().reshape([b * n]))?;
    let distances = to_vec(Tensor::cat(dis_all, 0))?;
    let total = total.map(|t| t / b as f32).ok_or_else(|| Error::InvalidArgument("empty batch".into()))?;
    let loss_value = to_vec(total.clone())?[0];
    if !loss_value.is_finite() {
        return Err(Error::Backend("training diverged: non-finite loss".into()));
    }
    let mut best_dis = Vec::with_capacity(b);
    let mut losses = Vec::with_capacity(b);
    for i in 0..b {
        let c = &confidence[i * n..(i + 1) * n];
        let best = c.iter().enumerate().fold(0, |k, (j, &v)| if v > c[k] { j } else { k });
        best_dis.push(distances[i * n + best]);
        losses.push(loss_value);
    }
    Ok((total, losses, best_dis))
}

/// The mean loss of `examples` as one tensor (one forward pass when they are [`batchable`], else
/// one per crop), with per-crop losses and distances of the most confident point.
pub fn pose_examples_forward(posenet: &PoseNet, examples: &[PoseExample], w: f32, device: &Device) -> Result<(Tensor<1>, Vec<f32>, Vec<f32>)> {
    if batchable(examples) {
        return pose_batch_forward(posenet, examples, w, device);
    }
    let (mut total, mut losses, mut distances): (Option<Tensor<1>>, Vec<f32>, Vec<f32>) = (None, Vec::new(), Vec::new());
    for ex in examples {
        let (loss, value, dis) = pose_forward(posenet, ex, w, device)?;
        total = Some(match total {
            Some(t) => t + loss,
            None => loss,
        });
        losses.push(value);
        distances.push(dis);
    }
    let total = total.ok_or_else(|| Error::InvalidArgument("empty training batch".into()))?;
    Ok((total / examples.len() as f32, losses, distances))
}

/// One device's share of a PoseNet training step (see [`super::parallel`]).
pub struct PoseShare {
    /// Position of the share in the batch.
    pub index: usize,
    pub examples: Vec<PoseExample>,
    /// The loss's confidence weight `w`.
    pub w: f32,
    /// The share's fraction of the batch: its mean loss is scaled by it, so the shares' summed
    /// gradients are the gradient of the whole batch's mean loss.
    pub fraction: f32,
}

impl TrainStep for PoseNet {
    type Input = PoseShare;
    type Output = ShareOutput;

    fn step(&self, share: PoseShare) -> TrainOutput<ShareOutput> {
        let run = || -> ShareResult<GradientsParams> {
            let device = module_device(self)?;
            let (total, losses, distances) = pose_examples_forward(self, &share.examples, share.w, &device)?;
            Ok((losses, distances, GradientsParams::from_grads((total * share.fraction).backward(), self)))
        };
        train_output(share.index, run())
    }
}

impl InferenceStep for PoseNet {
    type Input = PoseShare;
    type Output = ShareOutput;

    /// The share's losses and distances without gradients.
    fn step(&self, share: PoseShare) -> ShareOutput {
        let run = || -> ShareResult<()> {
            let device = module_device(self)?;
            let (_, losses, distances) = pose_examples_forward(self, &share.examples, share.w, &device)?;
            Ok((losses, distances, ()))
        };
        inference_output(share.index, run())
    }
}

/// The training items in epoch order: images shuffled, each image's instances together (so a
/// decoded image serves all its crops).
pub fn epoch_order(items: &[Item], rng: &mut SplitMix64) -> Vec<Item> {
    let mut images: Vec<(usize, u32)> = items.iter().map(|i| (i.scene, i.image_id)).collect();
    images.dedup();
    images.sort_unstable();
    images.dedup();
    shuffle(&mut images, rng);
    let mut order = Vec::with_capacity(items.len());
    for img in images {
        order.extend(items.iter().filter(|i| (i.scene, i.image_id) == img).copied());
    }
    order
}

/// The crops of a PoseNet or refiner run: the scenes, every usable instance, the loss's model
/// points per class, and the last decoded image (items come grouped by image, see
/// [`epoch_order`]).
pub struct PoseData {
    scenes: Vec<BopScene>,
    obj_ids: Vec<u32>,
    model_points: Vec<Vec<[f32; 3]>>,
    /// Every usable instance.
    pub items: Vec<Item>,
    cache: Option<((usize, u32), crate::data::bop::Sample)>,
    /// [`PoseData::with_segnet_masks`]: the segmenting estimator, the share and the IoU floor,
    /// and the cached image's SegNet masks.
    segnet: Option<SegNetMasks>,
}

struct SegNetMasks {
    estimator: crate::pipeline::Estimator,
    share: f32,
    min_iou: f32,
    /// The SegNet stage's options (the depth growth or not).
    options: crate::pipeline::EstimateOptions,
    masks: Option<((usize, u32), Vec<crate::pipeline::ObjectMask>)>,
}

impl PoseData {
    /// Indexes `data` for the classes of `header`.
    pub fn open(data: &[PathBuf], objects: &Path, header: &crate::bundle::Header, model_points: usize, min_visib: f64) -> Result<Self> {
        let scenes: Vec<BopScene> = find_scenes(data)?.iter().map(|d| BopScene::open(d)).collect::<Result<_>>()?;
        let obj_ids: Vec<u32> = header.classes.iter().map(|c| c.obj_id).collect();
        let model_points = class_model_points(objects, &obj_ids, model_points)?;
        let items = index_items(&scenes, &obj_ids, min_visib);
        if items.is_empty() {
            return Err(Error::InvalidArgument("no training items: no annotated instance of the bundle's classes".into()));
        }
        Ok(Self { scenes, obj_ids, model_points, items, cache: None, segnet: None })
    }

    /// The example of `item` (`None` when its mask leaves nothing to crop).
    pub fn example(&mut self, item: Item, header: &crate::bundle::Header, augment: &Augment, rng: &mut SplitMix64) -> Result<Option<PoseExample>> {
        let key = (item.scene, item.image_id);
        if self.cache.as_ref().is_none_or(|(k, _)| *k != key) {
            self.cache = Some((key, self.scenes[item.scene].sample(item.image_id)?));
        }
        let Some((_, sample)) = self.cache.as_ref() else { return Ok(None) };
        let Some(object) = sample.objects.iter().find(|o| o.gt_index == item.gt_index) else { return Ok(None) };
        let Some(c) = self.obj_ids.iter().position(|&id| id == object.obj_id) else { return Ok(None) };
        let (symmetric, points, posenet) = (header.classes[c].symmetric, &self.model_points[c], &header.config.posenet);
        if let Some(seg) = self.segnet.as_mut() {
            if seg.share > 0.0 && rng.next_f64() < seg.share as f64 {
                if seg.masks.as_ref().is_none_or(|(k, _)| *k != key) {
                    let frame = sample.frame()?;
                    seg.masks = Some((key, seg.estimator.segment_blocking_with(&frame, &seg.options)?));
                }
                let predicted = seg.masks.as_ref().and_then(|(_, masks)| masks.iter().find(|m| m.class == c));
                if let Some(m) = predicted.filter(|m| crate::eval::mask_iou(Some(&m.mask), &[&object.mask]) >= seg.min_iou as f64) {
                    return pose_example_with_mask(sample, object, &m.mask, c, symmetric, points, header.num_points, posenet, augment, rng);
                }
            }
        }
        pose_example(sample, object, c, symmetric, points, header.num_points, posenet, augment, rng)
    }

    /// Feeds a `share` of the examples the masks that `bundle`'s SegNet finds (see
    /// [`PoseTrainConfig::segnet_masks`]); an error when the bundle has no SegNet.
    pub fn with_segnet_masks(mut self, bundle: &Bundle, share: f32, min_iou: f32) -> Result<Self> {
        if !(0.0..=1.0).contains(&share) || !(0.0..=1.0).contains(&min_iou) {
            return Err(Error::InvalidArgument(format!("segnet_masks {share} and segnet_min_iou {min_iou} must lie in [0, 1]")));
        }
        let estimator = crate::pipeline::Estimator::from_bundle(bundle, Device::flex())?;
        if !estimator.has_segnet() {
            return Err(Error::InvalidArgument("segnet_masks needs an init bundle with a SegNet".into()));
        }
        self.segnet = Some(SegNetMasks { estimator, share, min_iou, options: crate::pipeline::EstimateOptions::default(), masks: None });
        Ok(self)
    }

    /// With `grow`, the SegNet masks of [`Self::with_segnet_masks`] get the depth growth
    /// ([`PoseTrainConfig::segnet_grow`]); no effect without them.
    pub fn with_segnet_grow(mut self, grow: bool) -> Self {
        if let Some(seg) = self.segnet.as_mut() {
            seg.options.segnet_grow = grow;
        }
        self
    }
}

/// Trains PoseNet per `config`, in (and resuming from) the run folder `out`.
pub fn train_posenet(config: &PoseTrainConfig, out: &Path, progress: bool) -> Result<TrainState> {
    config.lr_schedule.validate_with(config.lr)?;
    let mut run = super::RunFolder::open(out, config, &config.init, "posenet.bpk", POSENET, "epoch,step,loss,dis_m,w,seconds")?;
    let header = run.header.clone();
    let parallel = DataParallel::<PoseNet>::new(super::training_devices(&config.device)?)?;
    let device = parallel.main_device().clone();
    let mut posenet = weights::load_bytes(PoseNet::new(&header.config.posenet, &device)?, &run.start_weights()?)?.train();
    let mut optim = run.optimizer()?;
    let mut weight = run.state.weight.unwrap_or(config.weight);

    let mut data = PoseData::open(&config.data, &config.objects, &header, config.model_points, config.min_visib)?;
    if config.segnet_masks != 0.0 {
        // Negative or NaN shares reach the range check there.
        data = data.with_segnet_masks(&run.bundle()?, config.segnet_masks, config.segnet_min_iou)?.with_segnet_grow(config.segnet_grow);
    }
    let per_epoch = config.max_items_per_epoch.map_or(data.items.len(), |m| m.min(data.items.len()));
    while run.state.epoch < config.epochs {
        let mut order = epoch_order(&data.items, &mut SplitMix64::new(config.seed ^ (run.state.epoch as u64 + 1).wrapping_mul(0xA24B_AED4_963E_E407)));
        order.truncate(per_epoch);
        let mut bar = Progress::new(&format!("posenet epoch {}/{}", run.state.epoch + 1, config.epochs), per_epoch as u64, progress);
        bar.advance(run.state.position as u64);
        let (mut sum_dis, mut count) = (0.0f64, 0usize);
        let mut pending: Vec<PoseExample> = Vec::with_capacity(config.batch);
        while run.state.position < per_epoch {
            let item = order[run.state.position];
            let mut rng = SplitMix64::new(config.seed ^ ((run.state.epoch * per_epoch + run.state.position) as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
            run.state.position += 1;
            bar.advance(1);
            let example = data.example(item, &header, &config.augment, &mut rng)?;
            pending.extend(example);
            if pending.len() < config.batch.max(1) && run.state.position < per_epoch {
                continue;
            }
            if pending.is_empty() {
                continue;
            }
            let total = pending.len() as f32;
            let shares = split_shares(std::mem::take(&mut pending), parallel.devices().len())
                .into_iter()
                .enumerate()
                .map(|(index, examples)| PoseShare { index, fraction: examples.len() as f32 / total, examples, w: weight.w })
                .collect();
            let (outputs, grads) = parallel.step(&posenet, shares)?;
            let lr = config.lr_schedule.rate(config.lr, super::run_progress(run.state.epoch, run.state.position, config.epochs, per_epoch));
            posenet = optim.step(lr, posenet, grads);
            run.state.steps += 1;
            let seconds = run.seconds();
            for (loss, dis) in outputs.iter().flat_map(|o| o.losses.iter().zip(&o.metrics)) {
                sum_dis += *dis as f64;
                count += 1;
                let (epoch, steps) = (run.state.epoch, run.state.steps);
                run.log(format_args!("{epoch},{steps},{loss:.6},{dis:.6},{},{seconds:.1}", weight.w))?;
            }
            if run.state.steps % config.checkpoint_every.max(1) == 0 {
                run.state.weight = Some(weight);
                run.checkpoint(&weights::save_bytes(&posenet.valid())?, &optim)?;
            }
        }
        let mean = if count > 0 { sum_dis / count as f64 } else { f64::NAN };
        weight.update(mean as f32);
        run.state.epoch_mean_dis.push(mean);
        run.state.weight = Some(weight);
        run.end_epoch(&weights::save_bytes(&posenet.valid())?, &optim)?;
        if progress {
            eprintln!(
                "epoch {} done: mean distance of the most confident point {:.1} mm, w {:.4}, total {}",
                run.state.epoch,
                mean * 1000.0,
                weight.w,
                format_duration(run.state.seconds)
            );
        }
        if config.refine_margin.is_some_and(|m| mean < m as f64) {
            if progress {
                eprintln!("below the refine margin: training the refiner in {}", out.join("refine").display());
            }
            let refine = super::refine::RefineTrainConfig {
                data: config.data.clone(),
                objects: config.objects.clone(),
                init: out.join("bundle.mfb"),
                epochs: config.refine_epochs,
                lr: config.lr,
                lr_schedule: config.lr_schedule.clone(),
                batch: config.batch,
                seed: config.seed,
                model_points: config.model_points,
                min_visib: config.min_visib,
                max_items_per_epoch: config.max_items_per_epoch,
                checkpoint_every: config.checkpoint_every,
                device: config.device.clone(),
                augment: config.augment,
                ..Default::default()
            };
            super::refine::train_refiner(&refine, &out.join("refine"), progress)?;
            break;
        }
    }
    Ok(run.state)
}

/// `bundle` with section `name` replaced by `data` (other sections kept as they are).
pub fn replace_section(bundle: &[u8], name: &str, data: &[u8]) -> Result<Vec<u8>> {
    let b = Bundle::from_bytes(bundle)?;
    let h = &b.header;
    let mut builder = BundleBuilder::new(h.config.clone(), h.classes.clone(), h.num_points, h.description.clone())
        .segmentation_downscale(h.segmentation_downscale);
    let mut replaced = false;
    for s in &h.sections {
        if s.name == name {
            builder = builder.section(name, data)?;
            replaced = true;
        } else if let Some(bytes) = b.section(&s.name) {
            builder = builder.section(&s.name, bytes)?;
        }
    }
    if !replaced {
        builder = builder.section(name, data)?;
    }
    builder.to_bytes()
}
