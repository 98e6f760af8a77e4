//! The MaskedFusion pipeline, one frame at a time:
//! SegNet → per-class masks (small ones dropped) → 3×3 median + 5×5 dilation → reference box →
//! masked crop → `choose` + point cloud → PoseNet → refiner (k iterations, 0 = off) → [`ObjectPose`].
//!
//! Segmentation is a stage behind the [`Segmenter`] trait: [`SegNetSegmenter`] runs the bundle's
//! SegNet, [`ProvidedMasks`] takes the caller's own masks (from any instance segmenter).
//!
//! **Several instances of one class.** SegNet labels classes, not instances, so with SegNet every
//! class yields at most one object (all its pixels, as the reference LineMOD and YCB evaluations
//! assume). Caller-supplied masks are instances: each mask gives one object, and several masks may
//! share a class.
//!
//! Every entry point is `async` because WebGPU reads tensors back asynchronously; natively,
//! [`Estimator::estimate_poses_blocking`] drives the same code to completion.

use crate::bundle::{Bundle, ClassInfo, POSENET, REFINER, SEGNET};
use crate::clock::now_ms;
use crate::error::{Error, Result};
use crate::frame::RgbdFrame;
use crate::icp::{self, IcpOptions, KdTree};
use crate::nn::estimate::{EstimateInput, Refinement, estimate_async_with, image_tensor};
pub use crate::nn::estimate::PoseVote;
use crate::nn::posenet::CNN_STRIDE;
use crate::nn::reference::{mask_planes, normalize_rgb};
use crate::nn::config::PoseNetConfig;
use crate::nn::{NetConfig, PoseNet, PoseRefineNet, SegNet};
use crate::nn::winograd::{Scoped, WeightCache};
use crate::pose::{Pose, quaternion_matrix};
use crate::preprocess::crop::SplitMix64;
use crate::preprocess::{self, BBox, DepthConvention, Mask};
use crate::weights;
use burn::prelude::*;
use serde::{Deserialize, Serialize};
use std::future::Future;
use std::sync::Arc;

/// One object's mask, full frame size. `class` indexes the bundle's class table.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectMask {
    pub class: usize,
    pub mask: Mask,
}

/// Produces the object masks of a frame.
pub trait Segmenter {
    fn segment<'a>(&'a self, frame: &'a RgbdFrame) -> impl Future<Output = Result<Vec<ObjectMask>>> + 'a;
}

/// Masks supplied by the caller (skips segmentation).
#[derive(Debug, Clone)]
pub struct ProvidedMasks(pub Vec<ObjectMask>);

impl Segmenter for ProvidedMasks {
    async fn segment<'a>(&'a self, _frame: &'a RgbdFrame) -> Result<Vec<ObjectMask>> {
        Ok(self.0.clone())
    }
}

/// Per-call options.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, rename_all = "camelCase")]
pub struct EstimateOptions {
    /// Refiner iterations (0 = off). The released evaluation uses 2 (LineMOD) or 2 (YCB).
    pub refine_iterations: usize,
    /// Only these object ids (`None` = every class).
    pub classes: Option<Vec<u32>>,
    /// Masks with fewer pixels (before post-processing) are dropped.
    pub min_pixels: usize,
    /// Seed of the `choose` sampling (results are deterministic for a given seed).
    pub seed: u64,
    /// Iterations of depth-based ICP after the networks (0 = off, the paper's pipeline): the
    /// object's model points fitted to the observed points of its mask ([`crate::icp`]). Needs
    /// the bundle's object meshes.
    pub icp_iterations: usize,
    /// How PoseNet's per-point predictions become one pose ([`PoseVote`]): `most-confident` (the
    /// paper's rule, default) or `mean` (confidence-weighted mean over all points).
    pub pose_vote: PoseVote,
    /// Pose hypotheses checked against the depth (1 = off, the paper's pipeline): the voted pose
    /// and the poses of the next most confident points whose rotations differ
    /// ([`crate::nn::estimate::Estimate::hypotheses`]), each polished by the ICP when
    /// `icp_iterations > 0`; the one whose model best explains the observed points (minus the
    /// model points it puts in front of the frame's depth: [`ObjectPose::depth_fit`]) wins.
    /// Needs the bundle's object meshes. Not part of MaskedFusion.
    pub pose_hypotheses: usize,
    /// Turns tried per principal axis (0 = off, the paper's pipeline; 2..=12): the chosen pose
    /// is also tried turned by `k / pose_turns` of a full turn (`k = 1 .. pose_turns`) about each
    /// of the object's three principal axes through its centroid
    /// ([`crate::icp::principal_turns`]; 2 = the half-turns, 4 = quarter turns as well). Each
    /// turn gets a short ICP ([`TURN_COARSE_ITERATIONS`], when `icp_iterations > 0`), the one
    /// that then fits the depth best gets the full ICP, and it replaces the pose when it fits
    /// clearly better ([`ObjectPose::depth_fit`] higher by more than 0.02). Repairs poses PoseNet
    /// put the wrong way round or turned about an axis of near-symmetry, which no local fit
    /// undoes. Needs the bundle's object meshes. Not part of MaskedFusion.
    pub pose_turns: usize,
    /// The half-turns alone: the same as `pose_turns: 2` where `pose_turns` is 0 (kept for
    /// callers of earlier versions).
    pub pose_flips: bool,
    /// SegNet also sees the frame mirrored left to right and its logits are averaged over both
    /// passes (test-time augmentation; twice the segmentation time). For the SegNet stage only:
    /// callers that build the segmenter themselves pass it to [`SegNetSegmenter::flip`].
    pub segnet_flip: bool,
    /// SegNet's labels are also grouped into depth-connected blobs; in a blob no larger than an
    /// object that SegNet split between classes (or hesitated over), each likely class is posed
    /// and the one whose posed model best explains the blob's depth gains the pixels its model
    /// explains ([`SegNetSegmenter::blobs`]). Needs the bundle's meshes. For the SegNet stage
    /// only. Not part of MaskedFusion.
    pub segnet_blobs: bool,
    /// Each SegNet mask also gains the pixels SegNet left unlabelled that continue its surface
    /// in depth, off the frame's support plane and within the object's size
    /// ([`SegNetSegmenter::grow`]). For the SegNet stage only. Not part of MaskedFusion.
    pub segnet_grow: bool,
    /// Poses whose [`ObjectPose::depth_fit`] is below this are dropped (`None` = keep every
    /// pose, the default): a filter of false detections and wrong poses, in −1..1. Needs the
    /// bundle's object meshes. Not part of MaskedFusion.
    pub min_depth_fit: Option<f64>,
}

impl Default for EstimateOptions {
    fn default() -> Self {
        Self {
            refine_iterations: 2,
            classes: None,
            min_pixels: 100,
            seed: 0,
            icp_iterations: 0,
            pose_vote: PoseVote::MostConfident,
            pose_hypotheses: 1,
            pose_turns: 0,
            pose_flips: false,
            segnet_flip: false,
            segnet_blobs: false,
            segnet_grow: false,
            min_depth_fit: None,
        }
    }
}

impl EstimateOptions {
    /// Range checks, so that bad options fail before any work.
    pub fn validate(&self) -> Result<()> {
        if self.refine_iterations > 32 {
            return Err(Error::InvalidArgument(format!("refineIterations must be 0..=32, got {}", self.refine_iterations)));
        }
        if self.min_pixels == 0 {
            return Err(Error::InvalidArgument("minPixels must be ≥ 1".into()));
        }
        if self.icp_iterations > MAX_ICP_ITERATIONS {
            return Err(Error::InvalidArgument(format!("icpIterations must be 0..={MAX_ICP_ITERATIONS}, got {}", self.icp_iterations)));
        }
        if !(1..=MAX_POSE_HYPOTHESES).contains(&self.pose_hypotheses) {
            return Err(Error::InvalidArgument(format!("poseHypotheses must be 1..={MAX_POSE_HYPOTHESES}, got {}", self.pose_hypotheses)));
        }
        if self.pose_turns == 1 || self.pose_turns > MAX_POSE_TURNS {
            return Err(Error::InvalidArgument(format!("poseTurns must be 0 (off) or 2..={MAX_POSE_TURNS}, got {}", self.pose_turns)));
        }
        if let Some(f) = self.min_depth_fit {
            if !(-1.0..=1.0).contains(&f) {
                return Err(Error::InvalidArgument(format!("minDepthFit must be a number in -1..=1, got {f}")));
            }
        }
        Ok(())
    }

    /// The turns per principal axis these options try ([`Self::pose_turns`], or 2 for
    /// [`Self::pose_flips`]); 0 = none.
    pub fn turn_steps(&self) -> usize {
        match (self.pose_turns, self.pose_flips) {
            (0, true) => 2,
            (n, _) => n,
        }
    }
}

/// How much better (in [`ObjectPose::depth_fit`]) a turn must fit than the pose it turns
/// ([`EstimateOptions::pose_turns`]).
const TURN_MARGIN: f64 = 0.02;

/// Upper bound of [`EstimateOptions::pose_turns`] (30° steps).
pub const MAX_POSE_TURNS: usize = 12;

/// ICP iterations each turn gets before the best is chosen ([`EstimateOptions::pose_turns`]);
/// the one chosen then gets `icp_iterations` more.
pub const TURN_COARSE_ITERATIONS: usize = 10;

/// Upper bound of [`EstimateOptions::pose_hypotheses`] (the voted pose and every point hypothesis).
pub const MAX_POSE_HYPOTHESES: usize = crate::nn::estimate::MAX_HYPOTHESES + 1;

/// Upper bound of [`EstimateOptions::icp_iterations`].
pub const MAX_ICP_ITERATIONS: usize = 100;
/// Observed points ICP uses at most per object (an even subsample of the mask's valid pixels).
const ICP_MAX_POINTS: usize = 1500;
/// Model points per object for ICP (an even subsample of the display mesh's vertices).
const ICP_MODEL_POINTS: usize = 3000;

/// Per-object stage times, milliseconds.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct ObjectTimings {
    /// Mask post-processing, box, crop, `choose`, back-projection, tensor upload.
    pub preprocess_ms: f64,
    /// PoseNet forward and read-back.
    pub posenet_ms: f64,
    /// The refiner iterations.
    pub refine_ms: f64,
    /// Depth ICP (0 when off).
    pub icp_ms: f64,
}

/// One detected object and its pose in the camera frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct ObjectPose {
    /// Index into the bundle's class table.
    pub class_index: usize,
    /// Dataset object id.
    pub obj_id: u32,
    pub label: String,
    /// `x_cam = R·x_model + t`, metres.
    pub pose: Pose,
    /// (w, x, y, z), w ≥ 0.
    pub quaternion: [f64; 4],
    /// PoseNet confidence of the winning point (0..1).
    pub confidence: f32,
    /// The crop box (rmin, rmax, cmin, cmax).
    pub bbox: BBox,
    /// Mask pixels before post-processing.
    pub mask_pixels: usize,
    pub timings: ObjectTimings,
    /// How well the posed model explains the frame's depth: the share of the mask's depth points
    /// within 3 % of the object's diameter of the posed model's surface, less the share of the
    /// model's points the camera would see in front of the frame's depth, in −1..1; `None` when
    /// the bundle has no mesh of the class. A check of the pose against the depth, not a
    /// probability: on held-out renders it ranks right and wrong poses better than
    /// [`Self::confidence`] does.
    #[serde(default)]
    pub depth_fit: Option<f64>,
}

/// The result of one frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct FrameResult {
    pub objects: Vec<ObjectPose>,
    pub segmentation_ms: f64,
    pub total_ms: f64,
}

/// The networks of a bundle on one device.
pub struct Estimator {
    device: Device,
    config: NetConfig,
    classes: Vec<ClassInfo>,
    num_points: usize,
    segnet: Option<SegNet>,
    posenet: PoseNet,
    refiner: Option<PoseRefineNet>,
    segmentation_downscale: usize,
    /// Winograd-domain filters of these (never modified) networks, built on first use.
    convs: Arc<WeightCache>,
    /// Per class: its model points for ICP (from the bundle's meshes), when known.
    icp_models: Vec<Option<KdTree>>,
}

impl Estimator {
    /// Builds the networks of `bundle` on `device` (weights loaded before first use).
    pub fn from_bundle(bundle: &Bundle, device: Device) -> Result<Self> {
        let h = &bundle.header;
        let config = h.config.clone();
        let posenet_bytes = bundle.section(POSENET).ok_or_else(|| Error::InvalidWeights("bundle has no PoseNet".into()))?;
        let posenet = weights::load_bytes(PoseNet::new(&config.posenet, &device)?, posenet_bytes)?;
        let refiner = match bundle.section(REFINER) {
            Some(b) => Some(weights::load_bytes(PoseRefineNet::new(&config.refiner, &device)?, b)?),
            None => None,
        };
        let segnet = match bundle.section(SEGNET) {
            Some(b) => Some(weights::load_bytes(SegNet::new(&config.segnet, &device)?, b)?),
            None => None,
        };
        if h.num_points == 0 {
            return Err(Error::InvalidWeights("bundle declares 0 points per cloud".into()));
        }
        let icp_models = h
            .classes
            .iter()
            .map(|c| match bundle.mesh(c.obj_id) {
                Some(mesh) => mesh.map(|m| Some(icp_model(&m))),
                None => Ok(None),
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            device,
            config,
            classes: h.classes.clone(),
            num_points: h.num_points,
            segnet,
            posenet,
            refiner,
            segmentation_downscale: h.segmentation_downscale.max(1),
            convs: WeightCache::new(),
            icp_models,
        })
    }

    /// Builds an estimator from networks already in memory (tests, training).
    pub fn from_parts(
        device: Device,
        config: NetConfig,
        classes: Vec<ClassInfo>,
        num_points: usize,
        segnet: Option<SegNet>,
        posenet: PoseNet,
        refiner: Option<PoseRefineNet>,
    ) -> Result<Self> {
        if classes.len() != posenet.num_objects || num_points == 0 {
            return Err(Error::InvalidArgument("class table and PoseNet disagree, or no points".into()));
        }
        let convs = WeightCache::new();
        let icp_models = vec![None; classes.len()];
        Ok(Self { device, config, classes, num_points, segnet, posenet, refiner, segmentation_downscale: 1, convs, icp_models })
    }

    pub fn classes(&self) -> &[ClassInfo] {
        &self.classes
    }

    pub fn device(&self) -> &Device {
        &self.device
    }

    pub fn config(&self) -> &NetConfig {
        &self.config
    }

    pub fn has_segnet(&self) -> bool {
        self.segnet.is_some()
    }

    /// This estimator's SegNet as a [`Segmenter`].
    pub fn segmenter(&self) -> Result<SegNetSegmenter<'_>> {
        match &self.segnet {
            Some(segnet) => Ok(SegNetSegmenter { estimator: self, segnet, raw: false, flip: false, blobs: None, grow: false }),
            None => Err(Error::InvalidArgument("this model has no SegNet: supply masks".into())),
        }
    }

    /// [`Self::segmenter`] set up as `options` ask (`segnet_flip`, `segnet_blobs`, `segnet_grow`): the segmentation stage of
    /// [`Self::estimate_poses`] when the caller brings no masks.
    pub fn segmenter_for(&self, options: &EstimateOptions) -> Result<SegNetSegmenter<'_>> {
        Ok(self.segmenter()?.flip(options.segnet_flip).blobs(options.segnet_blobs.then(|| options.clone())).grow(options.segnet_grow))
    }

    /// Estimates the poses of every object `segmenter` finds in `frame`.
    pub async fn estimate_poses<S: Segmenter>(&self, frame: &RgbdFrame, segmenter: &S, options: &EstimateOptions) -> Result<FrameResult> {
        Scoped::new(self.convs.clone(), self.estimate_poses_unscoped(frame, segmenter, options)).await
    }

    async fn estimate_poses_unscoped<S: Segmenter>(&self, frame: &RgbdFrame, segmenter: &S, options: &EstimateOptions) -> Result<FrameResult> {
        options.validate()?;
        if let Some(unknown) = options.classes.iter().flatten().find(|id| !self.classes.iter().any(|c| c.obj_id == **id)) {
            return Err(Error::InvalidArgument(format!(
                "options.classes names object id {unknown}, which this model does not know (it knows {:?})",
                self.classes.iter().map(|c| c.obj_id).collect::<Vec<_>>()
            )));
        }
        let start = now_ms();
        let masks = segmenter.segment(frame).await?;
        let segmentation_ms = now_ms() - start;
        let mut objects = Vec::new();
        for (i, m) in masks.into_iter().enumerate() {
            let class = self.classes.get(m.class).ok_or_else(|| {
                Error::InvalidMask(format!("mask {i} names class {} but the model has {}", m.class, self.classes.len()))
            })?;
            if let Some(only) = &options.classes {
                if !only.contains(&class.obj_id) {
                    continue;
                }
            }
            if m.mask.count() < options.min_pixels {
                continue;
            }
            let mut rng = SplitMix64::new(options.seed ^ (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
            match self.estimate_object(frame, &m, class, options, &mut rng).await {
                Ok(obj) => {
                    if let Some(min) = options.min_depth_fit {
                        let fit = obj.depth_fit.ok_or_else(|| {
                            Error::InvalidArgument(format!("minDepthFit needs the model points of {}: the bundle has no mesh of it", class.name))
                        })?;
                        if fit < min {
                            continue;
                        }
                    }
                    objects.push(obj);
                }
                // A mask without any depth reading cannot be posed: skip it, as the reference does.
                Err(Error::InvalidMask(_)) => continue,
                Err(e) => return Err(e),
            }
        }
        Ok(FrameResult { objects, segmentation_ms, total_ms: now_ms() - start })
    }

    /// This estimator's SegNet masks of `frame` ([`Self::segmenter`]), run to completion on the
    /// current thread (native CPU backends).
    #[cfg(not(target_arch = "wasm32"))]
    pub fn segment_blocking(&self, frame: &RgbdFrame) -> Result<Vec<ObjectMask>> {
        self.segment_blocking_with(frame, &EstimateOptions::default())
    }

    /// [`Self::segment_blocking`] with the SegNet stage's `options` (`segnet_flip`,
    /// `segnet_blobs`, `segnet_grow`; [`Self::segmenter_for`]).
    #[cfg(not(target_arch = "wasm32"))]
    pub fn segment_blocking_with(&self, frame: &RgbdFrame, options: &EstimateOptions) -> Result<Vec<ObjectMask>> {
        let segmenter = self.segmenter_for(options)?;
        futures_lite::future::block_on(Scoped::new(self.convs.clone(), segmenter.segment(frame)))
    }

    /// [`Self::estimate_poses`] run to completion on the current thread (native CPU backends).
    #[cfg(not(target_arch = "wasm32"))]
    pub fn estimate_poses_blocking<S: Segmenter>(&self, frame: &RgbdFrame, segmenter: &S, options: &EstimateOptions) -> Result<FrameResult> {
        futures_lite::future::block_on(self.estimate_poses(frame, segmenter, options))
    }

    async fn estimate_object(
        &self,
        frame: &RgbdFrame,
        m: &ObjectMask,
        class: &ClassInfo,
        options: &EstimateOptions,
        rng: &mut SplitMix64,
    ) -> Result<ObjectPose> {
        let t0 = now_ms();
        let (w, h) = (frame.width() as usize, frame.height() as usize);
        if m.mask.width() != w || m.mask.height() != h {
            return Err(Error::SizeMismatch(format!(
                "mask is {}×{}, frame is {w}×{h}",
                m.mask.width(),
                m.mask.height()
            )));
        }
        let mask = preprocess::postprocess(&m.mask);
        let bbox = fit_box(preprocess::linemod_bbox(preprocess::linemod_mask_to_bbox(&mask), h, w), h, w)?;
        let crop = preprocess::crop_object(frame, &mask, bbox)?;
        let valid = crop.valid_pixels();
        let choose = preprocess::choose_pixels(&valid, self.num_points, rng)?;
        let (ch, cw) = (crop.height(), crop.width());
        let k = frame.intrinsics();
        let crop_k = crate::Intrinsics::new(k.fx, k.fy, k.cx - bbox.cmin as f64, k.cy - bbox.rmin as f64)?;
        let whole = BBox { rmin: 0, rmax: ch as i64, cmin: 0, cmax: cw as i64 };
        let cloud = preprocess::backproject(&crop.depth, cw, &crop_k, &whole, &choose, DepthConvention::Metres)?;
        let points: Vec<f32> = cloud.iter().flatten().copied().collect();
        let cnn = posenet_input(&crop, &choose, &self.config.posenet)?;
        let image = image_tensor(cnn.image, 3, cnn.height, cnn.width, &self.device)?;
        let mask_tensor = match cnn.mask {
            Some((planes, c)) => Some(image_tensor(planes, c, cnn.height, cnn.width, &self.device)?),
            None => None,
        };
        let choose = cnn.choose;
        let class_index = self.classes.iter().position(|c| std::ptr::eq(c, class)).unwrap_or(m.class);
        let input = EstimateInput { image, mask: mask_tensor, points: &points, choose: &choose, obj: class_index };
        let t1 = now_ms();
        let refinement = match (&self.refiner, options.refine_iterations) {
            (Some(refiner), k) if k > 0 => Some(Refinement { refiner, iterations: k }),
            _ => None,
        };
        let est = estimate_async_with(&self.posenet, refinement, &input, options.pose_vote).await?;
        let q = est.pose();
        let mut pose = Pose { rotation: quaternion_matrix(q.q), translation: q.t };
        let t2 = now_ms();
        let turn_steps = options.turn_steps();
        let needs_model = options.icp_iterations > 0 || options.pose_hypotheses > 1 || turn_steps > 0;
        let tree = self.icp_models.get(class_index).and_then(Option::as_ref);
        if needs_model && tree.is_none() {
            return Err(Error::InvalidArgument(format!(
                "icpIterations, poseHypotheses and poseTurns (poseFlips) need the model points of {}: the bundle has no mesh of it",
                class.name
            )));
        }
        let mut icp_ms = 0.0;
        let mut fit = None;
        if let Some(tree) = tree {
            let stride = valid.len().div_ceil(ICP_MAX_POINTS).max(1);
            let picked: Vec<usize> = valid.iter().step_by(stride).copied().collect();
            let observed = preprocess::backproject(&crop.depth, cw, &crop_k, &whole, &picked, DepthConvention::Metres)?;
            let observed: Vec<[f64; 3]> = observed.iter().map(|p| p.map(f64::from)).collect();
            let frame_depth = DepthView { depth: &frame.depth().data, width: w, height: h, k };
            if needs_model {
                let icp_options = IcpOptions::for_diameter(options.icp_iterations, class.diameter);
                let polish = |p: Pose| if options.icp_iterations > 0 { icp::refine(tree, &observed, p, &icp_options).pose } else { p };
                pose = polish(pose);
                let score = |p: &Pose| depth_fit(tree, &observed, &frame_depth, p, class.diameter);
                if options.pose_hypotheses > 1 {
                    let mut best = score(&pose);
                    // Under the paper's rule without refinement the first hypothesis is the voted
                    // pose itself: skip it rather than polish and score it twice.
                    let repeat = usize::from(options.pose_vote == PoseVote::MostConfident && est.iterations.is_empty());
                    let points = est.hypotheses.iter().skip(repeat).map(|h| Pose { rotation: quaternion_matrix(h.q), translation: h.t });
                    for start in points.take(options.pose_hypotheses - 1) {
                        let candidate = polish(start);
                        let s = score(&candidate);
                        // Strictly better: on a tie the voted pose stays.
                        if s > best {
                            best = s;
                            pose = candidate;
                        }
                    }
                    fit = Some(best);
                }
                if turn_steps > 0 {
                    let coarse_options = IcpOptions::for_diameter(options.icp_iterations.min(TURN_COARSE_ITERATIONS), class.diameter);
                    let coarse = |p: Pose| if options.icp_iterations > 0 { icp::refine(tree, &observed, p, &coarse_options).pose } else { p };
                    let current = fit.unwrap_or_else(|| score(&pose));
                    let (turned, best) = best_turn(tree, pose, current, turn_steps, coarse, polish, score);
                    pose = turned;
                    fit = Some(best);
                }
                icp_ms = now_ms() - t2;
            }
            // The hypotheses leave the final pose's score behind; otherwise it is computed here.
            fit = fit.or_else(|| Some(depth_fit(tree, &observed, &frame_depth, &pose, class.diameter)));
        }
        Ok(ObjectPose {
            class_index,
            obj_id: class.obj_id,
            label: class.name.clone(),
            quaternion: pose.quaternion(),
            pose,
            confidence: est.confidence,
            bbox,
            mask_pixels: m.mask.count(),
            timings: ObjectTimings { preprocess_ms: t1 - t0, posenet_ms: est.posenet_ms, refine_ms: est.refine_ms, icp_ms },
            depth_fit: fit,
        })
    }
}

/// What PoseNet's CNNs see of one crop: normalised image planes `3×h×w`, the mask planes and
/// their channel count (MaskedFusion), the size, and `choose` on that grid.
#[derive(Debug, Clone)]
pub struct PoseNetInput {
    pub image: Vec<f32>,
    pub mask: Option<(Vec<f32>, usize)>,
    pub height: usize,
    pub width: usize,
    pub choose: Vec<i64>,
}

/// PoseNet's CNN inputs from a masked crop and its `choose` (crop pixel indices): the crop at its
/// own size (the released code), or resampled to the config's `input_size` with `choose` mapped
/// onto the resampled grid. Training and inference both build their inputs here.
pub fn posenet_input(crop: &preprocess::ObjectCrop, choose: &[usize], config: &PoseNetConfig) -> Result<PoseNetInput> {
    let (ch, cw) = (crop.height(), crop.width());
    let (rgb, mask, height, width, choose) = match config.input_size {
        Some([h, w]) if [h, w] != [ch, cw] => {
            let (rgb, mask) = preprocess::resample_crop(crop, [h, w])?;
            (std::borrow::Cow::Owned(rgb), std::borrow::Cow::Owned(mask), h, w, preprocess::map_choose(choose, [ch, cw], [h, w]))
        }
        _ => (std::borrow::Cow::Borrowed(&crop.rgb[..]), std::borrow::Cow::Borrowed(&crop.mask[..]), ch, cw, choose.to_vec()),
    };
    let image = normalize_rgb(&rgb, height * width).ok_or_else(|| Error::SizeMismatch("crop buffer".into()))?;
    let mask = config.mask_input_channels().map(|c| (mask_planes(&mask, c), c));
    Ok(PoseNetInput { image, mask, height, width, choose: choose.into_iter().map(|c| c as i64).collect() })
}

/// Boxes from the reference helpers can exceed small images or end at a size PoseNet's stride
/// does not divide (sizes above the border list); shrink them to a fitting multiple of 8.
fn fit_box(b: BBox, h: usize, w: usize) -> Result<BBox> {
    let fit = |min: i64, max: i64, n: usize| -> Option<(i64, i64)> {
        let n = n as i64;
        let (mut lo, mut hi) = (min.max(0), max.min(n));
        let len = (hi - lo) / CNN_STRIDE as i64 * CNN_STRIDE as i64;
        if len <= 0 {
            return None;
        }
        let excess = (hi - lo) - len;
        lo += excess / 2;
        hi = lo + len;
        Some((lo, hi))
    };
    match (fit(b.rmin, b.rmax, h), fit(b.cmin, b.cmax, w)) {
        (Some((rmin, rmax)), Some((cmin, cmax))) => Ok(BBox { rmin, rmax, cmin, cmax }),
        _ => Err(Error::InvalidMask(format!("object box {b:?} does not fit the {w}×{h} frame"))),
    }
}

/// Downscales interleaved RGB by an integer `factor` (box filter) and labels by picking the
/// centre-most sample of each block; then pads both to multiples of 32 (black / background),
/// as SegNet's five 2×2 pools need.
pub fn segnet_input(rgb: &[u8], labels: &[u8], w: usize, h: usize, factor: usize) -> (Vec<u8>, Vec<u8>, usize, usize) {
    let f = factor.max(1);
    let (sw, sh) = (w / f, h / f);
    let (pw, ph) = (sw.div_ceil(32) * 32, sh.div_ceil(32) * 32);
    let mut out_rgb = vec![0u8; pw * ph * 3];
    let mut out_lab = vec![0u8; pw * ph];
    for r in 0..sh {
        for c in 0..sw {
            let mut acc = [0u32; 3];
            for dr in 0..f {
                for dc in 0..f {
                    let i = ((r * f + dr) * w + c * f + dc) * 3;
                    for k in 0..3 {
                        acc[k] += rgb[i + k] as u32;
                    }
                }
            }
            let n = (f * f) as u32;
            for k in 0..3 {
                out_rgb[(r * pw + c) * 3 + k] = ((acc[k] + n / 2) / n) as u8;
            }
            out_lab[r * pw + c] = labels[(r * f + f / 2) * w + c * f + f / 2];
        }
    }
    (out_rgb, out_lab, pw, ph)
}

/// SegNet's input planes for a frame of `w × h` pixels, `rgb` being [`segnet_input`]'s padded
/// `pw × ph` colour (jittered or not): the normalised colour planes, then, for a SegNet of
/// [`preprocess::normals::RGBN_CHANNELS`] inputs, the surface normals of the metric `depth` at
/// the same cells ([`preprocess::normals::normal_planes`]).
#[allow(clippy::too_many_arguments)]
pub fn segnet_planes(rgb: &[u8], depth: &[f32], w: usize, h: usize, k: &crate::Intrinsics, factor: usize, (pw, ph): (usize, usize), channels: usize) -> Result<Vec<f32>> {
    use preprocess::normals::{RGBN_CHANNELS, RGB_CHANNELS, normal_planes};
    let mut planes = normalize_rgb(rgb, pw * ph).ok_or_else(|| Error::SizeMismatch(format!("SegNet colour input is not {pw}×{ph}")))?;
    match channels {
        RGB_CHANNELS => {}
        RGBN_CHANNELS => {
            let normals = normal_planes(depth, w, h, k, factor, pw, ph)
                .ok_or_else(|| Error::SizeMismatch(format!("depth of {} values for a {w}×{h} frame", depth.len())))?;
            planes.extend_from_slice(&normals);
        }
        c => return Err(Error::InvalidWeights(format!("SegNet takes {c} input channels; only {RGB_CHANNELS} (RGB) and {RGBN_CHANNELS} (RGB + normals) are known"))),
    }
    Ok(planes)
}

/// SegNet input `planes` (`channels` planes of `pw × ph`) mirrored left to right: each row
/// reversed, and the normals' x negated ([`preprocess::normals::mirror_normal_x`]).
pub fn mirrored_planes(planes: &[f32], channels: usize, pw: usize, ph: usize) -> Vec<f32> {
    let mut out: Vec<f32> = planes.chunks_exact(pw.max(1)).flat_map(|row| row.iter().rev().copied()).collect();
    preprocess::normals::mirror_normal_x(&mut out, channels, pw * ph);
    out
}

/// The bundle's SegNet as a segmentation stage: one class map per frame, one mask per class.
///
/// Each class's pixels are cleaned of what cannot be that one object before the pipeline's own
/// post-processing (3×3 median, 5×5 dilation): pixels whose 3-D point lies farther than the
/// object's diameter from the mask's robust centre go ([`preprocess::depth_gate`]), then all but
/// the largest 8-connected blob ([`preprocess::largest_component`]; a bundle's classes are one
/// instance each). A SegNet that scatters its classes over the background otherwise widens the
/// crop and feeds PoseNet foreign points. [`Self::raw`] keeps every labelled pixel (the released
/// code's masks).
pub struct SegNetSegmenter<'a> {
    estimator: &'a Estimator,
    segnet: &'a SegNet,
    raw: bool,
    flip: bool,
    blobs: Option<EstimateOptions>,
    grow: bool,
}

impl SegNetSegmenter<'_> {
    /// `true`: the masks are exactly SegNet's labels, without the depth gate and the largest-blob
    /// selection.
    pub fn raw(mut self, raw: bool) -> Self {
        self.raw = raw;
        self
    }

    /// `true`: SegNet also sees the frame mirrored left to right, and its logits are the mean of
    /// both passes (test-time augmentation: twice SegNet's work).
    pub fn flip(mut self, flip: bool) -> Self {
        self.flip = flip;
        self
    }

    /// `Some(options)`: SegNet's labelled pixels off the support plane (more than
    /// [`BLOB_PLANE_M`] on the camera's side of the table, [`preprocess::grow::support_plane`]:
    /// labels spilled onto the table would join objects) are also grouped into depth-connected
    /// blobs ([`preprocess::depth_blobs`]; under [`BLOB_MIN_PIXELS`] they change nothing), and
    /// each blob goes to one class. A blob larger than its majority class (robust extent,
    /// [`preprocess::blob_extent`], above its diameter: more than one object) is split by that
    /// class's rough pose (one hypothesis, no turns): the pixels its posed model does not explain
    /// within [`BLOB_SPLIT_M`] form blobs of their own, the rest is the majority's (as is an
    /// unsplit one). A blob of one class is its class's. Otherwise its candidates are the
    /// classes whose mean SegNet probability over the blob is [`BLOB_MIN_SHARE`] or more and
    /// whose diameter is no smaller than its extent, at most [`BLOB_MAX_CANDIDATES`] of the most
    /// probable (the majority among them); each is posed on the whole blob with `options` (the
    /// ICP at least [`BLOB_ICP_ITERATIONS`] iterations) and the one whose posed model best
    /// explains the blob's points, with its mean probability weighed in ([`BLOB_PROB_WEIGHT`]),
    /// wins. The fit: the share within [`BLOB_FIT_M`] of the model's surface, less the share of
    /// model points in front of the observed surface by more than that (as [`depth_fit`], at one
    /// distance for every class, so that larger models are not favoured).
    /// The winner takes the other classes' pixels of the blob that its posed model explains (at
    /// least [`BLOB_EXPLAINED`] of each class's points there): the fragments of one object that
    /// SegNet split between look-alike classes join, another object that touches it does not.
    ///
    /// A class is one object, so of the blobs a class wins, the one where its posed model
    /// explains most pixels stays its own. Each other one (largest first, from
    /// [`BLOB_ORPHAN_MIN_PIXELS`] up) goes, whole, to the best-fitting of the most probable
    /// classes that own no blob (with a mean probability of at least [`BLOB_ORPHAN_MIN_SHARE`])
    /// when its fit reaches [`BLOB_ORPHAN_FIT`] (SegNet gave an object the label of a look-alike
    /// that is also in the frame), else to the background (a duplicate detection). A class keeps
    /// no label outside its blob.
    ///
    /// Last, the objects SegNet labelled background: the depth-connected blobs of unlabelled
    /// pixels off the support plane (from [`UNLABELLED_MIN_PIXELS`] up, largest first) are posed
    /// as the most probable classes that still own no blob and go to the best-fitting one when its
    /// fit reaches [`UNLABELLED_FIT`]; a smaller one that such a class's posed model explains
    /// ([`BLOB_EXPLAINED`]) joins it. Needs the bundle's meshes. Ignored with [`Self::raw`]. Not
    /// part of MaskedFusion.
    pub fn blobs(mut self, options: Option<EstimateOptions>) -> Self {
        self.blobs = options;
        self
    }

    /// `true`: after the clean-up, each class's mask gains the pixels that continue its surface
    /// through depth ([`preprocess::grow::grow_mask`]): 8-connected to it with continuous depth,
    /// in no other mask, labelled background by SegNet (or with the mask's own label, where the
    /// clean-up dropped a fragment of its class that the depth joins back), off the frame's support plane
    /// ([`preprocess::grow::support_plane`], the table; without one, depth alone bounds the
    /// growth) and within [`GROW_RADIUS`] of the object's diameter from the mask's median point.
    /// A small SegNet labels the pale or shadowed parts of an object as background; their depth
    /// still continues the labelled part, the table's does not. Masks only gain pixels, in class
    /// order (the first mask to reach a pixel keeps it). Ignored with [`Self::raw`]. Not part of
    /// MaskedFusion.
    pub fn grow(mut self, grow: bool) -> Self {
        self.grow = grow;
        self
    }

    /// [`Self::grow`] on the cleaned `masks` of `frame`, whose SegNet labels are `labels`.
    fn complete(&self, frame: &RgbdFrame, labels: &[i64], masks: &mut [ObjectMask]) -> Result<()> {
        let (w, h) = (frame.width() as usize, frame.height() as usize);
        let depth = &frame.depth().data;
        let k = frame.intrinsics();
        let plane = preprocess::grow::support_plane(depth, w, k, GROW_PLANE_SEED);
        let classes = &self.estimator.classes;
        let mut claimed: Vec<bool> = labels.iter().map(|&l| classes.iter().any(|c| c.label as i64 == l)).collect();
        let mut in_mask = vec![false; w * h];
        for m in masks.iter() {
            for ((c, x), &v) in claimed.iter_mut().zip(in_mask.iter_mut()).zip(m.mask.data()) {
                *c |= v != 0;
                *x |= v != 0;
            }
        }
        for m in masks.iter_mut() {
            let label = classes[m.class].label as i64;
            // Background pixels, and pixels of its own label that the clean-up dropped.
            let free: Vec<bool> = (0..w * h).map(|i| !in_mask[i] && (!claimed[i] || labels[i] == label)).collect();
            let radius = (GROW_RADIUS * classes[m.class].diameter) as f32;
            let added = preprocess::grow::grow_mask(m.mask.data(), &free, depth, w, k, plane.as_ref(), radius);
            if added.is_empty() {
                continue;
            }
            let mut data = m.mask.data().to_vec();
            for i in added {
                data[i] = 255;
                claimed[i] = true;
                in_mask[i] = true;
            }
            m.mask = Mask::new(w, h, data)?;
        }
        Ok(())
    }

    /// Who owns each depth-connected blob of labelled pixels (see [`Self::blobs`]), from
    /// `labels` (SegNet's label values at the frame's size): the blobs won by a class, and the
    /// blobs no class keeps.
    async fn regroup(&self, frame: &RgbdFrame, labels: &[i64], scores: &LabelScores, options: &EstimateOptions) -> Result<Regrouped> {
        let (w, h) = (frame.width() as usize, frame.height() as usize);
        let classes = &self.estimator.classes;
        let mut trees = Vec::with_capacity(classes.len());
        for (c, tree) in classes.iter().zip(&self.estimator.icp_models) {
            trees.push(tree.as_ref().ok_or_else(|| {
                Error::InvalidArgument(format!("segnetBlobs needs the model points of {}: the bundle has no mesh of it", c.name))
            })?);
        }
        let owner: Vec<Option<usize>> = labels.iter().map(|&l| classes.iter().position(|c| c.label as i64 == l)).collect();
        let depth = &frame.depth().data;
        let k = frame.intrinsics();
        let view = DepthView { depth, width: w, height: h, k };
        // Labels spilled onto the table (within BLOB_PLANE_M of the support plane, or beyond
        // it) belong to no blob: through them objects would join.
        let plane = preprocess::grow::support_plane(depth, w, k, GROW_PLANE_SEED);
        let off_plane = |p: [f32; 3]| plane.as_ref().is_none_or(|plane| plane.distance(p) * plane.offset.signum() > BLOB_PLANE_M);
        let foreground: Vec<bool> =
            (0..w * h).map(|i| owner[i].is_some() && preprocess::cloud::pixel_point(depth, w, k, i).is_none_or(off_plane)).collect();
        // A blob's (or a piece's) 3-D points, at most ICP_MAX_POINTS of them.
        let points = |pixels: Vec<usize>| -> Vec<[f64; 3]> {
            let (_, all) = preprocess::cloud::frame_points(depth, w, k, pixels);
            let stride = all.len().div_ceil(ICP_MAX_POINTS).max(1);
            all.iter().step_by(stride).map(|p| p.map(f64::from)).collect()
        };
        let verify = EstimateOptions { icp_iterations: options.icp_iterations.max(BLOB_ICP_ITERATIONS), ..options.clone() };
        // The split of a blob larger than its majority class needs a rough pose only.
        let rough = EstimateOptions { pose_hypotheses: 1, pose_turns: 0, pose_flips: false, ..verify.clone() };
        // Class `c` posed on the whole blob `b` with `options`: its fit to the blob's points and
        // the pose.
        let pose_with = async |b: &Blob, index: usize, c: usize, options: &EstimateOptions| -> Result<Option<(f64, Pose)>> {
            let info = &classes[c];
            let m = ObjectMask { class: c, mask: clean_segnet_mask(&b.whole, frame, info.diameter) };
            let mut rng = SplitMix64::new(options.seed ^ (index as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0xB10B);
            match self.estimator.estimate_object(frame, &m, info, options, &mut rng).await {
                Ok(posed) => Ok(Some((fit_at(trees[c], &b.observed, &view, &posed.pose, BLOB_FIT_M), posed.pose))),
                Err(Error::InvalidMask(_)) => Ok(None),
                Err(e) => Err(e),
            }
        };
        let pose_on = async |b: &Blob, index: usize, c: usize| pose_with(b, index, c, &verify).await;
        // Of the `candidates` posed on blob `b`, the best-fitting one whose fit reaches `least`.
        let best_of = async |b: &Blob, index: usize, candidates: &[usize], least: f64| -> Result<Option<(f64, usize, Pose)>> {
            let mut best: Option<(f64, usize, Pose)> = None;
            for &c in candidates {
                if let Some((fit, pose)) = pose_on(b, index, c).await?
                    && fit >= least
                    && best.as_ref().is_none_or(|(f, _, _)| fit > *f)
                {
                    best = Some((fit, c, pose));
                }
            }
            Ok(best)
        };
        // Which classes own a blob.
        let owners = |wins: &[Option<(usize, Option<(f64, Pose)>)>]| -> Vec<bool> {
            (0..classes.len()).map(|c| wins.iter().any(|x| x.as_ref().is_some_and(|(y, _)| *y == c))).collect()
        };
        let make_blob = |pixels: Vec<usize>| -> Result<Blob> {
            let mut counts = vec![0usize; classes.len()];
            for &i in &pixels {
                if let Some(c) = owner[i] {
                    counts[c] += 1;
                }
            }
            // Each class's mean probability over the blob.
            let mean: Vec<f64> = classes
                .iter()
                .map(|c| pixels.iter().map(|&i| f64::from(scores.at(c.label as usize, i))).sum::<f64>() / pixels.len() as f64)
                .collect();
            let extent = preprocess::blob_extent(&pixels, depth, w, k, GATE_MIN_POINTS).map(f64::from);
            let mut mask = vec![0u8; w * h];
            for &i in &pixels {
                mask[i] = 255;
            }
            let whole = Mask::new(w, h, mask)?;
            let observed = points(pixels.clone());
            Ok(Blob { pixels, counts, mean, extent, whole, observed })
        };
        let majority = |blob: &Blob| (0..classes.len()).max_by_key(|&c| (blob.counts[c], std::cmp::Reverse(c))).unwrap_or(0);
        // A blob larger than its majority class is more than one object (touching in depth):
        // that class is posed on it, and what its posed model does not explain splits off into
        // blobs of their own. `presplit[b]`: the majority's win of such an explained part.
        let mut blobs = Vec::new();
        let mut presplit: Vec<Option<(usize, Option<(f64, Pose)>)>> = Vec::new();
        for pixels in preprocess::depth_blobs(&foreground, depth, w, h) {
            if pixels.len() < BLOB_MIN_PIXELS {
                continue;
            }
            let blob = make_blob(pixels)?;
            let top = majority(&blob);
            if blob.extent.is_some_and(|e| e > classes[top].diameter)
                && let Some((_, pose)) = pose_with(&blob, blobs.len(), top, &rough).await?
            {
                let inverse = pose.inverse();
                let (explained, rest): (Vec<usize>, Vec<usize>) = blob.pixels.iter().partition(|&&i| {
                    preprocess::cloud::pixel_point(depth, w, k, i).is_none_or(|p| {
                        trees[top].nearest(inverse.transform_point(p.map(f64::from))).is_some_and(|(_, d2)| d2 <= BLOB_SPLIT_M * BLOB_SPLIT_M)
                    })
                });
                if explained.len() >= BLOB_MIN_PIXELS && rest.len() >= BLOB_MIN_PIXELS {
                    let part = make_blob(explained)?;
                    let fit = fit_at(trees[top], &part.observed, &view, &pose, BLOB_FIT_M);
                    blobs.push(part);
                    presplit.push(Some((top, Some((fit, pose)))));
                    let mut left = vec![false; w * h];
                    for &i in &rest {
                        left[i] = true;
                    }
                    for piece in preprocess::depth_blobs(&left, depth, w, h) {
                        if piece.len() >= BLOB_MIN_PIXELS {
                            blobs.push(make_blob(piece)?);
                            presplit.push(None);
                        }
                    }
                    continue;
                }
            }
            blobs.push(blob);
            presplit.push(None);
        }
        // Each blob's winner: the majority class of a blob of one class, else the candidate
        // whose posed model fits the blob's depth best.
        let mut wins: Vec<Option<(usize, Option<(f64, Pose)>)>> = Vec::with_capacity(blobs.len());
        for (b, blob) in blobs.iter().enumerate() {
            if let Some(win) = presplit[b].take() {
                wins.push(Some(win));
                continue;
            }
            let top = majority(blob);
            let mixed = blob.counts.iter().filter(|&&n| n > 0).count() > 1;
            let Some(extent) = blob.extent else {
                wins.push(None);
                continue;
            };
            if !mixed && blob.mean.iter().filter(|&&p| p >= BLOB_MIN_SHARE).count() < 2 {
                wins.push(Some((top, None)));
                continue;
            }
            let mut candidates: Vec<usize> = (0..classes.len())
                .filter(|&c| blob.mean[c] >= BLOB_MIN_SHARE && extent <= classes[c].diameter)
                .collect();
            candidates.sort_by(|&a, &c| blob.mean[c].total_cmp(&blob.mean[a]));
            candidates.truncate(BLOB_MAX_CANDIDATES);
            // The class with most pixels must fit: a blob too large for it is more than one
            // object (or labels spilled onto the background), and stays its majority's.
            if !candidates.contains(&top) {
                wins.push(Some((top, None)));
                continue;
            }
            // (score, fit, class, pose): the fit plus the class's weighted mean probability.
            let mut best: Option<(f64, f64, usize, Pose)> = None;
            for &c in &candidates {
                if let Some((fit, pose)) = pose_on(blob, b, c).await? {
                    let score = fit + BLOB_PROB_WEIGHT * blob.mean[c];
                    // Strictly better: on a tie the more probable class stays.
                    if best.as_ref().is_none_or(|(s, ..)| score > *s) {
                        best = Some((score, fit, c, pose));
                    }
                }
            }
            wins.push(best.map(|(_, fit, c, pose)| (c, Some((fit, pose)))));
        }
        // A class is one object: of the blobs it won, the best-fitting one stays its own; the
        // others go to a class that won none, the best-fitting of the most probable ones,
        // when its fit is at least BLOB_ORPHAN_FIT; else to no class.
        let mut orphans = Vec::new();
        for c in 0..classes.len() {
            let won: Vec<usize> = (0..blobs.len()).filter(|&b| wins[b].as_ref().is_some_and(|(x, _)| *x == c)).collect();
            if won.len() < 2 {
                continue;
            }
            let mut fits = Vec::with_capacity(won.len());
            for &b in &won {
                if wins[b].as_ref().is_some_and(|(_, f)| f.is_none()) {
                    let posed = pose_on(&blobs[b], b, c).await?;
                    wins[b] = Some((c, posed));
                }
                fits.push(wins[b].as_ref().and_then(|(_, f)| f.as_ref().map(|(fit, _)| *fit)).unwrap_or(f64::NEG_INFINITY));
            }
            // Scored by the pixels its posed model explains: a small patch is easily fitted.
            let explained: Vec<f64> = won.iter().zip(&fits).map(|(&b, f)| f.max(0.0) * blobs[b].pixels.len() as f64).collect();
            let keep = (0..won.len()).max_by(|&a, &b| explained[a].total_cmp(&explained[b])).unwrap_or(0);
            for (j, &b) in won.iter().enumerate() {
                if j != keep {
                    orphans.push(b);
                    wins[b] = None;
                }
            }
        }
        orphans.sort_by_key(|&b| std::cmp::Reverse(blobs[b].pixels.len()));
        let mut dropped = Vec::new();
        for b in orphans {
            let blob = &blobs[b];
            let taken = owners(&wins);
            let extent = blob.extent.unwrap_or(f64::INFINITY);
            let big = blob.pixels.len() >= BLOB_ORPHAN_MIN_PIXELS;
            let mut candidates: Vec<usize> = (0..classes.len())
                .filter(|&c| big && !taken[c] && extent <= classes[c].diameter && blob.mean[c] >= BLOB_ORPHAN_MIN_SHARE)
                .collect();
            candidates.sort_by(|&a, &c| blob.mean[c].total_cmp(&blob.mean[a]));
            candidates.truncate(BLOB_MAX_CANDIDATES);
            match best_of(blob, b, &candidates, BLOB_ORPHAN_FIT).await? {
                Some((fit, c, pose)) => wins[b] = Some((c, Some((fit, pose)))),
                None => dropped.push(blob.pixels.clone()),
            }
        }
        // Objects that SegNet labelled background: blobs of unlabelled pixels off the support
        // plane, largest first, each posed as the likeliest classes that own no blob; the
        // best-fitting takes it when its fit reaches UNLABELLED_FIT. A smaller one that a
        // taker's posed model explains (an object cut into pieces by its depth edges) joins it.
        let labelled = blobs.len();
        let free: Vec<bool> = (0..w * h)
            .map(|i| owner[i].is_none() && preprocess::cloud::pixel_point(depth, w, k, i).is_some_and(off_plane))
            .collect();
        let mut found = preprocess::depth_blobs(&free, depth, w, h);
        found.retain(|pixels| pixels.len() >= UNLABELLED_MIN_PIXELS);
        found.sort_by_key(|pixels| std::cmp::Reverse(pixels.len()));
        'found: for pixels in found {
            let taken = owners(&wins);
            if taken.iter().all(|&t| t) {
                break;
            }
            let piece = points(pixels.clone());
            for u in labelled..blobs.len() {
                if let Some((c, Some((_, pose)))) = &wins[u]
                    && !piece.is_empty()
                    && icp::inlier_fraction(trees[*c], &piece, pose, BLOB_FIT_M) >= BLOB_EXPLAINED
                {
                    blobs[u].pixels.extend(pixels);
                    continue 'found;
                }
            }
            let blob = make_blob(pixels)?;
            let Some(extent) = blob.extent else { continue };
            let mut candidates: Vec<usize> = (0..classes.len()).filter(|&c| !taken[c] && extent <= classes[c].diameter).collect();
            candidates.sort_by(|&a, &c| blob.mean[c].total_cmp(&blob.mean[a]));
            candidates.truncate(BLOB_MAX_CANDIDATES);
            if let Some((fit, c, pose)) = best_of(&blob, blobs.len(), &candidates, UNLABELLED_FIT).await? {
                blobs.push(blob);
                wins.push(Some((c, Some((fit, pose)))));
            }
        }
        let mut won = Vec::new();
        for (b, (blob, win)) in blobs.iter().zip(wins).enumerate() {
            let Some((chosen, posed)) = win else { continue };
            if b >= labelled {
                // All of an unlabelled blob's pixels join its class.
                won.push(BlobWin { class: chosen, blob: blob.pixels.clone(), joined: blob.pixels.clone() });
                continue;
            }
            // The other classes' pieces of the blob that the winner's posed model explains (all
            // of them for a blob no label of the winner's was in).
            let mut joined = Vec::new();
            if let Some((_, pose)) = &posed {
                for c in (0..classes.len()).filter(|&c| c != chosen && blob.counts[c] > 0) {
                    let pixels: Vec<usize> = blob.pixels.iter().copied().filter(|&i| owner[i] == Some(c)).collect();
                    let piece = points(pixels.clone());
                    let whole = blob.counts[chosen] == 0;
                    if whole || (!piece.is_empty() && icp::inlier_fraction(trees[chosen], &piece, pose, BLOB_FIT_M) >= BLOB_EXPLAINED) {
                        joined.extend(pixels);
                    }
                }
            }
            joined.sort_unstable();
            won.push(BlobWin { class: chosen, blob: blob.pixels.clone(), joined });
        }
        Ok(Regrouped { won, dropped })
    }
}

/// A depth-connected blob of labelled pixels ([`SegNetSegmenter::regroup`]).
struct Blob {
    pixels: Vec<usize>,
    /// Labelled pixels per class.
    counts: Vec<usize>,
    /// Mean SegNet probability per class.
    mean: Vec<f64>,
    /// Robust extent (metres), `None` with too few depth readings.
    extent: Option<f64>,
    whole: Mask,
    /// Its 3-D points (at most ICP_MAX_POINTS).
    observed: Vec<[f64; 3]>,
}

/// What [`SegNetSegmenter::regroup`] found.
#[derive(Debug)]
struct Regrouped {
    won: Vec<BlobWin>,
    /// Blobs of a class that owns a better-fitting one, which no other class fits.
    dropped: Vec<Vec<usize>>,
}

/// A blob of [`SegNetSegmenter::blobs`] and the class that won it.
#[derive(Debug)]
struct BlobWin {
    class: usize,
    /// The blob's pixels.
    blob: Vec<usize>,
    /// The pixels of other classes in the blob that the winner's posed model explains.
    joined: Vec<usize>,
}

/// How far from a mask's median point [`SegNetSegmenter::grow`] adds pixels, in diameters of
/// its object.
pub const GROW_RADIUS: f64 = 0.75;
/// The support plane's RANSAC seed (fixed: a frame always gets the same plane).
const GROW_PLANE_SEED: u64 = 7;

/// Blobs with fewer pixels keep SegNet's labels ([`SegNetSegmenter::blobs`]).
pub const BLOB_MIN_PIXELS: usize = 100;
/// The least mean SegNet probability over a blob that makes a class one of its candidates.
pub const BLOB_MIN_SHARE: f64 = 0.15;
/// The fewest ICP iterations a blob's candidate poses get before their depth fits are compared.
pub const BLOB_ICP_ITERATIONS: usize = 30;
/// The least share of another class's points in a blob that the winning class's posed model
/// must explain for them to join it.
pub const BLOB_EXPLAINED: f64 = 0.5;
/// How near (metres) a posed model must come to a blob's point to explain it.
pub const BLOB_FIT_M: f64 = 0.005;
/// The most classes a blob is posed as (those of highest mean probability).
pub const BLOB_MAX_CANDIDATES: usize = 3;
/// The least fit (see [`BLOB_FIT_M`]) with which a class that won no blob takes a blob of a class
/// that owns a better-fitting one.
pub const BLOB_ORPHAN_FIT: f64 = 0.5;
/// How near (metres) a pixel's point must lie to the posed model of a blob's majority class to
/// stay in the blob when a blob larger than that class is split.
pub const BLOB_SPLIT_M: f64 = 0.01;
/// How far (metres) a labelled pixel's point must lie off the support plane, on the camera's
/// side, to be in a blob of [`SegNetSegmenter::blobs`].
pub const BLOB_PLANE_M: f32 = 0.01;
/// Smaller blobs of a class that owns a better one go to no class.
pub const BLOB_ORPHAN_MIN_PIXELS: usize = 300;
/// The least mean SegNet probability over a blob with which a class that won no blob is posed on
/// a blob of a class that owns a better-fitting one.
pub const BLOB_ORPHAN_MIN_SHARE: f64 = 0.05;
/// How much a class's mean SegNet probability over a blob adds to its fit when the classes posed
/// on the blob are compared (the fit alone favours a look-alike whose model covers a partial
/// view: the egg box on a glue bottle's label).
pub const BLOB_PROB_WEIGHT: f64 = 1.0;
/// The least fit (see [`BLOB_FIT_M`]) with which a class that owns no blob takes a blob of
/// unlabelled pixels off the support plane.
pub const UNLABELLED_FIT: f64 = 0.8;
/// Smaller blobs of unlabelled pixels are not posed.
pub const UNLABELLED_MIN_PIXELS: usize = 300;

/// SegNet's probability of each label at its own resolution, read at frame pixels as the labels
/// are upsampled (nearest; pixels past the last full block use the last one).
struct LabelScores {
    /// `[label][row][col]` at SegNet's padded resolution.
    probs: Vec<f32>,
    plane: usize,
    pw: usize,
    f: usize,
    sw: usize,
    sh: usize,
    w: usize,
}

impl LabelScores {
    /// From SegNet's logits `[labels][plane]` (`plane` = padded rows × `pw`), for a frame `w`
    /// wide segmented at `1/f` scale (`sw × sh` full blocks).
    fn softmax(mut logits: Vec<f32>, plane: usize, pw: usize, f: usize, (sw, sh): (usize, usize), w: usize) -> Self {
        let labels = if plane == 0 { 0 } else { logits.len() / plane };
        for s in 0..plane {
            let max = (0..labels).map(|l| logits[l * plane + s]).fold(f32::NEG_INFINITY, f32::max);
            let mut sum = 0.0;
            for l in 0..labels {
                let e = (logits[l * plane + s] - max).exp();
                logits[l * plane + s] = e;
                sum += e;
            }
            for l in 0..labels {
                logits[l * plane + s] /= sum;
            }
        }
        Self { probs: logits, plane, pw, f, sw, sh, w }
    }

    /// The probability of `label` at frame pixel `i` (0 for a label SegNet does not have).
    fn at(&self, label: usize, i: usize) -> f32 {
        let (r, c) = (i / self.w, i % self.w);
        let s = (r / self.f).min(self.sh.saturating_sub(1)) * self.pw + (c / self.f).min(self.sw.saturating_sub(1));
        self.probs.get(label * self.plane + s).copied().unwrap_or(0.0)
    }
}

/// Fewest points the depth gate keeps (below that it leaves a mask alone).
const GATE_MIN_POINTS: usize = 50;

/// The clean-up [`SegNetSegmenter`] applies to one class's mask in `frame`: the depth gate at the
/// object's `diameter` (m), then the largest 8-connected blob.
pub fn clean_segnet_mask(mask: &Mask, frame: &RgbdFrame, diameter: f64) -> Mask {
    let gated = preprocess::depth_gate(mask, &frame.depth().data, frame.intrinsics(), diameter as f32, GATE_MIN_POINTS);
    preprocess::largest_component(&gated)
}

impl Segmenter for SegNetSegmenter<'_> {
    async fn segment<'a>(&'a self, frame: &'a RgbdFrame) -> Result<Vec<ObjectMask>> {
        let (w, h) = (frame.width() as usize, frame.height() as usize);
        let f = self.estimator.segmentation_downscale;
        if w < f * 32 || h < f * 32 {
            return Err(Error::SizeMismatch(format!("frame {w}×{h} is too small to segment (≥ {} pixels per side)", f * 32)));
        }
        let (rgb, _, pw, ph) = segnet_input(&frame.rgb().data, &vec![0u8; w * h], w, h, f);
        let channels = self.segnet.in_channels;
        let planes = segnet_planes(&rgb, &frame.depth().data, w, h, frame.intrinsics(), f, (pw, ph), channels)?;
        let logits = if self.flip {
            let mirrored = image_tensor(mirrored_planes(&planes, channels, pw, ph), channels, ph, pw, &self.estimator.device)?;
            let mirrored = self.segnet.forward(mirrored)?.flip([3]);
            let x = image_tensor(planes, channels, ph, pw, &self.estimator.device)?;
            (self.segnet.forward(x)? + mirrored) * 0.5
        } else {
            self.segnet.forward(image_tensor(planes, channels, ph, pw, &self.estimator.device)?)?
        };
        // The blobs weigh every class's probability, not only the winning label.
        let scores = match (&self.blobs, self.raw) {
            (Some(_), false) => {
                let data = logits.clone().into_data_async().await.map_err(|e| Error::Backend(format!("reading back SegNet logits: {e:?}")))?;
                let logits: Vec<f32> = data.try_into_vec_as::<f32>().map_err(|e| Error::Backend(format!("SegNet logits: {e:?}")))?;
                Some(LabelScores::softmax(logits, ph * pw, pw, f, (w / f, h / f), w))
            }
            _ => None,
        };
        let small = SegNet::labels(logits);
        let data = small
            .into_data_async()
            .await
            .map_err(|e| Error::Backend(format!("reading back SegNet labels: {e:?}")))?;
        let small: Vec<i64> = data.try_into_vec_as::<i64>().map_err(|e| Error::Backend(format!("SegNet labels: {e:?}")))?;
        // Nearest upsampling back to the frame (pixels past the last full block use the last one).
        let (sw, sh) = (w / f, h / f);
        let mut labels = vec![0i64; w * h];
        for r in 0..h {
            let sr = (r / f).min(sh - 1);
            for c in 0..w {
                labels[r * w + c] = small[sr * pw + (c / f).min(sw - 1)];
            }
        }
        let Regrouped { won: wins, dropped } = match (&self.blobs, &scores) {
            (Some(options), Some(scores)) => Scoped::new(self.estimator.convs.clone(), self.regroup(frame, &labels, scores, options)).await?,
            _ => Regrouped { won: Vec::new(), dropped: Vec::new() },
        };
        // Each blob is its winner's alone: the pieces it explains leave their classes, a class
        // keeps no label outside its blob, and the blobs no class keeps go to the background.
        for &i in dropped.iter().flatten() {
            labels[i] = 0;
        }
        let mut owned = vec![None; w * h];
        for win in &wins {
            let label = self.estimator.classes[win.class].label as i64;
            for &i in &win.joined {
                labels[i] = label;
            }
            for &i in win.blob.iter().chain(&win.joined) {
                owned[i] = Some(label);
            }
        }
        let winners: Vec<i64> = wins.iter().map(|win| self.estimator.classes[win.class].label as i64).collect();
        for (l, owner) in labels.iter_mut().zip(&owned) {
            if winners.contains(l) && *owner != Some(*l) {
                *l = 0;
            }
        }
        let pw = w;
        let mut masks = Vec::new();
        for (class, info) in self.estimator.classes.iter().enumerate() {
            let mut data = vec![0u8; w * h];
            let mut any = false;
            for r in 0..h {
                for c in 0..w {
                    if labels[r * pw + c] == info.label as i64 {
                        data[r * w + c] = 255;
                        any = true;
                    }
                }
            }
            if any {
                let mask = Mask::new(w, h, data)?;
                let mask = if self.raw { mask } else { clean_segnet_mask(&mask, frame, info.diameter) };
                masks.push(ObjectMask { class, mask });
            }
        }
        if self.grow && !self.raw {
            self.complete(frame, &labels, &mut masks)?;
        }
        Ok(masks)
    }
}

/// A depth image (metres, 0 = none) and its intrinsics.
struct DepthView<'a> {
    depth: &'a [f32],
    width: usize,
    height: usize,
    k: &'a crate::Intrinsics,
}

/// How well `pose` puts the model (`tree`, model frame) on the observed points: the share of
/// `observed` within 3 % of the `diameter` of the posed model's surface, less the share of the
/// model points that land on a pixel of `depth` with a reading but lie more than that in front
/// of it (the camera would see them there, and sees something farther instead).
fn depth_fit(tree: &KdTree, observed: &[[f64; 3]], depth: &DepthView<'_>, pose: &Pose, diameter: f64) -> f64 {
    fit_at(tree, observed, depth, pose, (0.03 * diameter).max(0.003))
}

/// [`depth_fit`] at a given `tolerance` (metres).
fn fit_at(tree: &KdTree, observed: &[[f64; 3]], depth: &DepthView<'_>, pose: &Pose, tolerance: f64) -> f64 {
    let explained = icp::inlier_fraction(tree, observed, pose, tolerance);
    let (mut seen, mut in_front) = (0usize, 0usize);
    for &m in tree.points() {
        let p = pose.transform_point(m);
        if !(p[2] > 0.0) {
            continue;
        }
        let u = depth.k.fx * p[0] / p[2] + depth.k.cx;
        let v = depth.k.fy * p[1] / p[2] + depth.k.cy;
        if !(u >= 0.0 && v >= 0.0 && u < depth.width as f64 && v < depth.height as f64) {
            continue;
        }
        let d = f64::from(depth.depth[v as usize * depth.width + u as usize]);
        if d > 0.0 {
            seen += 1;
            if p[2] < d - tolerance {
                in_front += 1;
            }
        }
    }
    let violated = if seen == 0 { 0.0 } else { in_front as f64 / seen as f64 };
    explained - violated
}

/// [`EstimateOptions::pose_turns`]: `pose` (whose [`depth_fit`] is `fit`) or, when it fits
/// clearly better (by [`TURN_MARGIN`]), the best of its `steps`-step turns about the model's
/// principal axes: every turn `coarse`ly fitted and `score`d, the best-scoring one `polish`ed and
/// scored again; with its score.
fn best_turn(
    tree: &KdTree,
    pose: Pose,
    fit: f64,
    steps: usize,
    coarse: impl Fn(Pose) -> Pose,
    polish: impl Fn(Pose) -> Pose,
    score: impl Fn(&Pose) -> f64,
) -> (Pose, f64) {
    let Some(turns) = icp::principal_turns(tree.points(), steps) else { return (pose, fit) };
    let mut best: Option<(f64, Pose)> = None;
    for turn in &turns {
        let candidate = coarse(pose.compose(turn));
        let s = score(&candidate);
        if best.as_ref().is_none_or(|(b, _)| s > *b) {
            best = Some((s, candidate));
        }
    }
    let Some((_, candidate)) = best else { return (pose, fit) };
    let candidate = polish(candidate);
    let s = score(&candidate);
    // By a margin: a nearly symmetric shape fits its turns almost as well, and a hair's
    // difference in the depth is no reason to turn it.
    if s > fit + TURN_MARGIN { (candidate, s) } else { (pose, fit) }
}

/// A k-d tree over at most [`ICP_MODEL_POINTS`] of the mesh's vertices (an even subsample),
/// metres, with each vertex's normal (the area-weighted sum of its faces' normals) for
/// point-to-plane ICP; vertices on no face are left out. A mesh without faces gives its
/// vertices without normals (point-to-point ICP).
fn icp_model(mesh: &crate::mesh::Mesh) -> KdTree {
    let v = &mesh.vertices;
    let at = |i: usize| glam::DVec3::new(f64::from(v[i][0]), f64::from(v[i][1]), f64::from(v[i][2]));
    let mut normals = vec![glam::DVec3::ZERO; v.len()];
    for f in &mesh.faces {
        let [a, b, c] = f.map(|i| i as usize);
        if a < v.len() && b < v.len() && c < v.len() {
            let n = (at(b) - at(a)).cross(at(c) - at(a));
            for i in [a, b, c] {
                normals[i] += n;
            }
        }
    }
    let stride = v.len().div_ceil(ICP_MODEL_POINTS).max(1);
    let points: Vec<[f64; 3]> = v.iter().step_by(stride).map(|p| p.map(f64::from)).collect();
    let normals: Vec<[f64; 3]> = normals.iter().step_by(stride).map(|n| n.to_array()).collect();
    match KdTree::with_normals(&points, &normals) {
        Some(tree) if !tree.is_empty() => tree,
        _ => KdTree::new(&points),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn segnet_planes_add_normals_for_an_rgbd_segnet_and_mirror_them() {
        let (w, h, f) = (64, 64, 2);
        let k = crate::Intrinsics::new(300.0, 300.0, 31.5, 31.5).unwrap();
        // A wall 0.5 m away whose depth grows to the right: its normals lean to +x.
        let depth: Vec<f32> = (0..w * h).map(|i| 0.5 + 0.001 * (i % w) as f32).collect();
        let rgb = vec![128u8; w * h * 3];
        let (small, _, pw, ph) = segnet_input(&rgb, &vec![0; w * h], w, h, f);
        let plane = pw * ph;
        assert_eq!(segnet_planes(&small, &depth, w, h, &k, f, (pw, ph), 3).unwrap().len(), 3 * plane);
        let planes = segnet_planes(&small, &depth, w, h, &k, f, (pw, ph), 6).unwrap();
        assert_eq!(planes.len(), 6 * plane);
        assert_eq!(&planes[..3 * plane], &normalize_rgb(&small, plane).unwrap()[..]);
        let cell = |p: &[f32], r: usize, c: usize| [p[3 * plane + r * pw + c], p[4 * plane + r * pw + c], p[5 * plane + r * pw + c]];
        let n = cell(&planes, 10, 5);
        assert!(n[0] > 0.4 && n[1].abs() < 1e-3 && n[2] < -0.8, "{n:?}");
        // Mirrored: rows reversed, x of the normals negated, colour and y, z kept.
        let m = mirrored_planes(&planes, 6, pw, ph);
        let nm = cell(&m, 10, pw - 1 - 5);
        assert_eq!(nm, [-n[0], n[1], n[2]]);
        assert_eq!(m[10 * pw + pw - 1 - 5], planes[10 * pw + 5]);
        // A SegNet of another input width, or depth of the wrong size, is an error, not a panic.
        assert!(matches!(segnet_planes(&small, &depth, w, h, &k, f, (pw, ph), 4), Err(Error::InvalidWeights(_))));
        assert!(matches!(segnet_planes(&small, &depth[1..], w, h, &k, f, (pw, ph), 6), Err(Error::SizeMismatch(_))));
        assert!(matches!(segnet_planes(&small[1..], &depth, w, h, &k, f, (pw, ph), 3), Err(Error::SizeMismatch(_))));
    }

    /// The surface of an 8 × 4 × 2 cm box (2 mm grid) with a 2 cm cube on one corner of its
    /// +z face, so that no rotation maps it onto itself; model frame, metres.
    fn lopsided_box() -> Vec<[f64; 3]> {
        let mut pts = Vec::new();
        let mut face = |half: [f64; 3], lo: [f64; 3]| {
            // The six faces of the box with corner `lo` and half sizes `half`.
            let steps = half.map(|h| (2.0 * h / 0.002).round() as usize);
            for axis in 0..3 {
                let (a, b) = ((axis + 1) % 3, (axis + 2) % 3);
                for side in [0.0, 2.0 * half[axis]] {
                    for i in 0..=steps[a] {
                        for j in 0..=steps[b] {
                            let mut p = lo;
                            p[axis] += side;
                            p[a] += i as f64 * 0.002;
                            p[b] += j as f64 * 0.002;
                            pts.push(p);
                        }
                    }
                }
            }
        };
        face([0.04, 0.02, 0.01], [-0.04, -0.02, -0.01]);
        face([0.01, 0.01, 0.01], [0.02, 0.0, 0.01]);
        pts
    }

    /// A z-buffer depth image (metres, 0 = nothing) of `model` at `pose`, and its points.
    fn render(model: &[[f64; 3]], pose: &Pose, k: &crate::Intrinsics, w: usize, h: usize) -> (Vec<f32>, Vec<[f64; 3]>) {
        let mut depth = vec![0f32; w * h];
        for &m in model {
            let p = pose.transform_point(m);
            let (u, v) = (k.fx * p[0] / p[2] + k.cx, k.fy * p[1] / p[2] + k.cy);
            if u >= 0.0 && v >= 0.0 && (u as usize) < w && (v as usize) < h {
                let d = &mut depth[v as usize * w + u as usize];
                if *d == 0.0 || (p[2] as f32) < *d {
                    *d = p[2] as f32;
                }
            }
        }
        let mut cloud = Vec::new();
        for (i, &d) in depth.iter().enumerate() {
            if d > 0.0 {
                let (u, v, z) = ((i % w) as f64 + 0.5, (i / w) as f64 + 0.5, f64::from(d));
                cloud.push([(u - k.cx) * z / k.fx, (v - k.cy) * z / k.fy, z]);
            }
        }
        (depth, cloud)
    }

    fn rotation(axis: usize, deg: f64) -> [[f64; 3]; 3] {
        let (s, c) = deg.to_radians().sin_cos();
        let (a, b) = ((axis + 1) % 3, (axis + 2) % 3);
        let mut r = [[0.0; 3]; 3];
        r[axis][axis] = 1.0;
        r[a][a] = c;
        r[a][b] = -s;
        r[b][a] = s;
        r[b][b] = c;
        r
    }

    #[test]
    fn depth_fit_prefers_the_true_pose_over_rotated_flipped_and_shifted_ones() {
        let model = lopsided_box();
        let tree = KdTree::new(&model);
        let (w, h) = (140, 140);
        let k = crate::Intrinsics::new(500.0, 500.0, 70.0, 70.0).unwrap();
        // 150° about x: the face with the cube looks at the camera, and one long side shows.
        let truth = Pose { rotation: rotation(0, 150.0), translation: [0.0, 0.0, 0.5] };
        let (depth, observed) = render(&model, &truth, &k, w, h);
        assert!(observed.len() > 2000, "{}", observed.len());
        let view = DepthView { depth: &depth, width: w, height: h, k: &k };
        let diameter = (0.08f64.powi(2) + 0.04f64.powi(2) + 0.03f64.powi(2)).sqrt();
        let fit = |p: &Pose| depth_fit(&tree, &observed, &view, p, diameter);
        let right = fit(&truth);
        assert!(right > 0.95, "true pose fit {right}");
        let turned = |axis: usize, deg: f64| {
            let (a, b) = (truth.rotation, rotation(axis, deg));
            let r = std::array::from_fn(|i| std::array::from_fn(|j| (0..3).map(|l| a[i][l] * b[l][j]).sum()));
            Pose { rotation: r, translation: truth.translation }
        };
        for (what, wrong) in [
            ("90° about the model's z", turned(2, 90.0)),
            ("180° about the model's x (bump at the back)", turned(0, 180.0)),
            ("180° about the model's z (bump at the other corner)", turned(2, 180.0)),
            ("2 cm towards the camera", Pose { translation: [0.0, 0.0, 0.48], ..truth }),
        ] {
            let f = fit(&wrong);
            assert!(f < right - 0.02, "{what}: fit {f} against the true pose's {right}");
        }
        // Two centimetres in front of the surface: nothing explained, and the near half of the
        // model (about a quarter of the points over pixels with depth) in front of it.
        let ahead = fit(&Pose { translation: [0.0, 0.0, 0.48], ..truth });
        assert!(ahead < -0.2, "{ahead}");
    }

    /// `poseTurns`: a pose turned half a turn about one of the model's principal axes is turned
    /// back (and polished by the ICP) by the half-turns and by the quarter turns, one turned a
    /// quarter turn by the quarter turns only, and the true pose is kept as it is.
    #[test]
    fn half_turns_undo_a_pose_the_wrong_way_round() {
        let model = lopsided_box();
        let tree = KdTree::new(&model);
        let (w, h) = (140, 140);
        let k = crate::Intrinsics::new(500.0, 500.0, 70.0, 70.0).unwrap();
        let truth = Pose { rotation: rotation(0, 150.0), translation: [0.0, 0.0, 0.5] };
        let (depth, observed) = render(&model, &truth, &k, w, h);
        let view = DepthView { depth: &depth, width: w, height: h, k: &k };
        let diameter = (0.08f64.powi(2) + 0.04f64.powi(2) + 0.03f64.powi(2)).sqrt();
        let score = |p: &Pose| depth_fit(&tree, &observed, &view, p, diameter);
        let icp_options = IcpOptions::for_diameter(30, diameter);
        let polish = |p: Pose| icp::refine(&tree, &observed, p, &icp_options).pose;
        let coarse_options = IcpOptions::for_diameter(TURN_COARSE_ITERATIONS, diameter);
        let coarse = |p: Pose| icp::refine(&tree, &observed, p, &coarse_options).pose;
        for steps in [2, 4] {
            let (kept, kept_fit) = best_turn(&tree, truth, score(&truth), steps, coarse, polish, score);
            assert_eq!((kept, kept_fit), (truth, score(&truth)));
        }
        let turns = icp::principal_turns(tree.points(), 2).unwrap();
        for (i, (turn, steps)) in turns.iter().flat_map(|t| [(t, 2), (t, 4)]).enumerate() {
            // A few millimetres and degrees off as well, as PoseNet's poses are.
            let turned = truth.compose(turn).compose(&Pose { rotation: rotation(1, 4.0), translation: [0.0; 3] });
            let t = turned.translation;
            let wrong = Pose { translation: [t[0] + 0.003, t[1] - 0.002, t[2] + 0.004], ..turned };
            assert!(wrong.rotation_angle_to(&truth).to_degrees() > 150.0);
            let (back, fit) = best_turn(&tree, wrong, score(&wrong), steps, coarse, polish, score);
            assert!(back.rotation_angle_to(&truth).to_degrees() < 1.0, "turn {i}: {:.1}° off", back.rotation_angle_to(&truth).to_degrees());
            // Within 3 mm: along the box's long side only its ends and the cube hold the ICP.
            assert!(back.translation.iter().zip(truth.translation).all(|(a, b)| (a - b).abs() < 3e-3), "turn {i}: {:?}", back.translation);
            assert!(fit > 0.95, "turn {i}: fit {fit}");
        }
        // A pose a quarter turn off about a principal axis: the quarter turns bring it back, the
        // half-turns cannot (each leaves it a quarter turn off about some axis).
        let quarters = icp::principal_turns(tree.points(), 4).unwrap();
        for (i, turn) in quarters.iter().enumerate().filter(|(i, _)| i % 3 != 1) {
            let wrong = truth.compose(turn).compose(&Pose { rotation: rotation(1, 4.0), translation: [0.0; 3] });
            assert!((wrong.rotation_angle_to(&truth).to_degrees() - 90.0).abs() < 5.0);
            let (back, _) = best_turn(&tree, wrong, score(&wrong), 4, coarse, polish, score);
            assert!(back.rotation_angle_to(&truth).to_degrees() < 1.0, "quarter turn {i}: {:.1}° off", back.rotation_angle_to(&truth).to_degrees());
            let (halves, _) = best_turn(&tree, wrong, score(&wrong), 2, coarse, polish, score);
            assert!(halves.rotation_angle_to(&truth).to_degrees() > 30.0, "quarter turn {i} undone by a half-turn");
        }
    }

    /// The default model (with its meshes), the rendered sample `synt-000003-000007` and its
    /// annotated label image.
    #[cfg(not(target_arch = "wasm32"))]
    fn default_model_on_a_sample() -> (Vec<u8>, Estimator, RgbdFrame, Vec<i64>) {
        let root = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"));
        let bytes = std::fs::read(root.join("models/default.mfb")).expect("models/default.mfb");
        let est = Estimator::from_bundle(&Bundle::from_bytes(&bytes).unwrap(), Device::flex()).unwrap();
        let dir = root.join("samples/synt-000003-000007");
        let read = |f: &str| std::fs::read(dir.join(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
        let (k, scale) = crate::camera::parse_intrinsics_json(&String::from_utf8(read("camera.json")).unwrap(), None).unwrap();
        let rgb = crate::frame::RgbImage::decode(&read("rgb.png")).unwrap();
        let depth = crate::frame::DepthImage::decode_png(&read("depth.png"), scale.unwrap() as f32 / 1000.0).unwrap();
        let frame = RgbdFrame::new(rgb, depth, k).unwrap();
        let annotated: Vec<i64> = image::load_from_memory(&read("label.png")).unwrap().to_luma8().into_raw().into_iter().map(i64::from).collect();
        assert_eq!(annotated.len(), (frame.width() * frame.height()) as usize);
        (bytes, est, frame, annotated)
    }

    /// SegNet's probabilities as `labels` (label values of a `w`-wide frame) say: one-hot.
    #[cfg(not(target_arch = "wasm32"))]
    fn one_hot(est: &Estimator, labels: &[i64], w: usize) -> LabelScores {
        let n_labels = est.classes().iter().map(|c| c.label as usize).max().unwrap() + 1;
        let plane = labels.len();
        let mut probs = vec![0.0f32; n_labels * plane];
        for (i, &l) in labels.iter().enumerate() {
            probs[l as usize * plane + i] = 1.0;
        }
        let h = plane / w;
        LabelScores { probs, plane, pw: w, f: 1, sw: w, sh: h, w }
    }

    /// The egg box's label in `est`, its annotated pixels of the `w`-wide label image and their
    /// median column (the split between its halves).
    #[cfg(not(target_arch = "wasm32"))]
    fn egg_box_pixels(est: &Estimator, annotated: &[i64], w: usize) -> (i64, Vec<usize>, usize) {
        let eggbox = est.classes().iter().find(|c| c.name == "eggbox").map(|c| c.label as i64).unwrap();
        let egg: Vec<usize> = (0..annotated.len()).filter(|&i| annotated[i] == eggbox).collect();
        assert!(egg.len() > 2000, "the sample shows the egg box ({} pixels)", egg.len());
        let mut cols: Vec<usize> = egg.iter().map(|&i| i % w).collect();
        cols.sort_unstable();
        let mid = cols[cols.len() / 2];
        (eggbox, egg, mid)
    }

    /// Depth growth on a rendered sample with the default model: with the left half of the egg
    /// box out of its mask (an inner band labelled background, the rest a cut-off fragment of
    /// its own label) the mask gains that half back, and the complete masks of the other
    /// objects gain no more than a rim.
    #[cfg(not(target_arch = "wasm32"))]
    #[test]
    fn growth_gives_back_the_part_of_an_object_labelled_background() {
        let (_, est, frame, annotated) = default_model_on_a_sample();
        let (w, h) = (frame.width() as usize, frame.height() as usize);
        // The egg box's left half out of its mask: its inner band labelled background, as a small
        // SegNet does with pale surfaces, the rest still labelled egg box but cut off by that band
        // (the fragment the clean-up's largest-blob rule drops).
        let (eggbox, egg, mid) = egg_box_pixels(&est, &annotated, w);
        let mut split = annotated.clone();
        let removed: Vec<usize> = egg.iter().copied().filter(|&i| i % w < mid).collect();
        for &i in &removed {
            if i % w + 8 >= mid {
                split[i] = 0;
            }
        }
        let fragment = removed.iter().filter(|&&i| split[i] == eggbox).count();
        assert!(fragment > 300, "a cut-off fragment keeps its label ({fragment} of {} pixels)", removed.len());
        let mut masks: Vec<ObjectMask> = Vec::new();
        for (class, info) in est.classes().iter().enumerate() {
            let data: Vec<u8> = (0..w * h).map(|i| if split[i] == info.label as i64 && !(split[i] == eggbox && i % w < mid) { 255 } else { 0 }).collect();
            if data.iter().any(|&v| v != 0) {
                masks.push(ObjectMask { class, mask: Mask::new(w, h, data).unwrap() });
            }
        }
        let before: Vec<Vec<u8>> = masks.iter().map(|m| m.mask.data().to_vec()).collect();
        let seg = est.segmenter().unwrap().grow(true);
        seg.complete(&frame, &split, &mut masks).unwrap();
        let egg_class = est.classes().iter().position(|c| c.label as i64 == eggbox).unwrap();
        for (m, old) in masks.iter().zip(&before) {
            let label = est.classes()[m.class].label as i64;
            let added: Vec<usize> = (0..w * h).filter(|&i| m.mask.data()[i] != 0 && old[i] == 0).collect();
            assert!(old.iter().zip(m.mask.data()).all(|(&o, &n)| o == 0 || n != 0), "masks only gain pixels");
            let own = added.iter().filter(|&&i| annotated[i] == label).count();
            if m.class == egg_class {
                let back = removed.iter().filter(|&&i| m.mask.data()[i] != 0).count();
                assert!(back as f64 > 0.9 * removed.len() as f64, "the egg box regains {back} of its {} pixels", removed.len());
                assert!(own as f64 >= 0.97 * added.len() as f64, "{own} of the egg box's {} added pixels are its own", added.len());
            } else {
                // Complete masks gain at most a rim of their own depth edge.
                assert!(added.len() - own < 100 && (added.len() as f64) < 0.05 * old.iter().filter(|&&v| v != 0).count() as f64, "{}: {own} own of {} added", est.classes()[m.class].name, added.len());
            }
        }
    }

    /// The depth fit on a rendered sample with the default model: each object posed from its
    /// annotated mask fits the depth better than any pose of a patch of the table called an
    /// object, `min_depth_fit` between the two keeps the objects and drops the patch, and
    /// without meshes there is no fit (and the filter is an error).
    #[cfg(not(target_arch = "wasm32"))]
    #[test]
    fn depth_fit_ranks_the_objects_above_poses_of_the_table() {
        let (bytes, est, frame, annotated) = default_model_on_a_sample();
        let (w, h) = (frame.width() as usize, frame.height() as usize);
        let depth = &frame.depth().data;
        let mask_of = |pixels: &dyn Fn(usize) -> bool| Mask::new(w, h, (0..w * h).map(|i| if pixels(i) { 255 } else { 0 }).collect()).unwrap();
        let objects: Vec<ObjectMask> = est
            .classes()
            .iter()
            .enumerate()
            .filter(|(_, c)| annotated.contains(&(c.label as i64)))
            .map(|(class, c)| ObjectMask { class, mask: mask_of(&|i| annotated[i] == c.label as i64) })
            .collect();
        assert!(objects.len() >= 3, "the sample shows {} objects", objects.len());
        // 48-pixel squares of the table: no object within 16 pixels, depth at 90 % of them (the
        // renders drop readings as a sensor does).
        let clear = |r0: usize, c0: usize| {
            let valid = (r0..r0 + 48).flat_map(|r| (c0..c0 + 48).map(move |c| r * w + c)).filter(|&i| depth[i] > 0.0).count();
            (r0.saturating_sub(16)..(r0 + 64).min(h)).all(|r| (c0.saturating_sub(16)..(c0 + 64).min(w)).all(|c| annotated[r * w + c] == 0))
                && valid * 10 >= 48 * 48 * 9
        };
        let squares: Vec<(usize, usize)> = (0..h - 48).step_by(48).flat_map(|r| (0..w - 48).step_by(48).map(move |c| (r, c))).filter(|&(r, c)| clear(r, c)).take(4).collect();
        assert!(squares.len() >= 2, "the sample shows the table ({} clear squares)", squares.len());
        let options = EstimateOptions { refine_iterations: 0, pose_vote: PoseVote::Mean, ..Default::default() };
        let fits = |masks: Vec<ObjectMask>| -> Vec<f64> {
            let r = est.estimate_poses_blocking(&frame, &ProvidedMasks(masks), &options).unwrap();
            r.objects.iter().map(|o| o.depth_fit.expect("the default model has meshes")).collect()
        };
        let right = fits(objects.clone());
        assert_eq!(right.len(), objects.len());
        let square_at = |(r0, c0): (usize, usize)| mask_of(&|i| (r0..r0 + 48).contains(&(i / w)) && (c0..c0 + 48).contains(&(i % w)));
        let mut table = Vec::new();
        for &at in &squares {
            for class in 0..est.classes().len() {
                table.extend(fits(vec![ObjectMask { class, mask: square_at(at) }]));
            }
        }
        let worst_right = right.iter().copied().fold(f64::INFINITY, f64::min);
        let best_table = table.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        assert!(right.iter().chain(&table).all(|f| (-1.0..=1.0).contains(f)), "fits in −1..1: {right:?} {table:?}");
        assert!(worst_right > best_table, "objects {right:?} against table patches (best {best_table:.3})");
        // `min_depth_fit` between them keeps every object and drops every table patch.
        let threshold = EstimateOptions { min_depth_fit: Some((worst_right + best_table) / 2.0), ..options.clone() };
        let mut with_patches = objects.clone();
        with_patches.push(ObjectMask { class: 0, mask: square_at(squares[0]) });
        let kept = est.estimate_poses_blocking(&frame, &ProvidedMasks(with_patches), &threshold).unwrap();
        assert_eq!(kept.objects.len(), objects.len(), "the objects stay, the table patch goes");
        for bad in [f64::NAN, 1.5, -1.01] {
            let e = est.estimate_poses_blocking(&frame, &ProvidedMasks(objects.clone()), &EstimateOptions { min_depth_fit: Some(bad), ..options.clone() });
            assert!(matches!(&e, Err(Error::InvalidArgument(m)) if m.contains("minDepthFit")), "{bad}: {e:?}");
        }
        // Without meshes: no fit, and still a pose.
        let mut bare = Estimator::from_bundle(&Bundle::from_bytes(&bytes).unwrap(), Device::flex()).unwrap();
        bare.icp_models = vec![None; bare.classes.len()];
        let r = bare.estimate_poses_blocking(&frame, &ProvidedMasks(objects.clone()), &options).unwrap();
        assert!(!r.objects.is_empty() && r.objects.iter().all(|o| o.depth_fit.is_none()));
        // … and a depth-fit filter is a typed error, not a silent pass.
        let e = bare.estimate_poses_blocking(&frame, &ProvidedMasks(objects), &threshold);
        assert!(matches!(&e, Err(Error::InvalidArgument(m)) if m.contains("minDepthFit")), "{e:?}");
    }

    /// The blob regrouping on a rendered sample with the default model: with the egg box's
    /// annotated pixels split between egg box and glue bottle (left half glue, the kind of split
    /// a small SegNet makes between look-alike classes) the egg box's mask gains the glue half
    /// back, and no pixel of another object.
    #[cfg(not(target_arch = "wasm32"))]
    #[test]
    fn blobs_rejoin_an_object_split_between_classes() {
        let (bytes, est, frame, annotated) = default_model_on_a_sample();
        let w = frame.width() as usize;
        let glue = est.classes().iter().find(|c| c.name == "glue").map(|c| c.label as i64).unwrap();
        let (eggbox, egg, mid) = egg_box_pixels(&est, &annotated, w);
        let mut split = annotated.clone();
        for &i in &egg {
            if i % w < mid {
                split[i] = glue;
            }
        }
        let share = |l: &[i64]| egg.iter().filter(|&&i| l[i] == eggbox).count() as f64 / egg.len() as f64;
        assert!(share(&split) < 0.6, "the split leaves {:.2} of the egg box labelled so", share(&split));
        let options = EstimateOptions { refine_iterations: 0, pose_vote: PoseVote::Mean, ..Default::default() };
        let seg = est.segmenter().unwrap().blobs(Some(options.clone()));
        let scores = one_hot(&est, &split, w);
        let regrouped = futures_lite::future::block_on(seg.regroup(&frame, &split, &scores, &options)).unwrap();
        let egg_class = est.classes().iter().position(|c| c.label as i64 == eggbox).unwrap();
        let mut joined = split.clone();
        for win in regrouped.won.iter().filter(|b| !b.joined.is_empty()) {
            assert_eq!(win.class, egg_class, "only the egg box gains pixels");
            for &i in &win.joined {
                assert_eq!(annotated[i], eggbox, "pixel {i} of another object joins the egg box");
                joined[i] = eggbox;
            }
        }
        assert!(share(&joined) > 0.95, "after regrouping {:.3} of the egg box is in its mask", share(&joined));
        assert!(regrouped.dropped.is_empty(), "every object is its own class's only blob");
        // Without meshes the option is a typed error, not a guess.
        let mut bare = Estimator::from_bundle(&Bundle::from_bytes(&bytes).unwrap(), Device::flex()).unwrap();
        bare.icp_models = vec![None; bare.classes.len()];
        let seg = bare.segmenter().unwrap().blobs(Some(options.clone()));
        let e = futures_lite::future::block_on(seg.regroup(&frame, &split, &scores, &options));
        assert!(matches!(&e, Err(Error::InvalidArgument(m)) if m.contains("segnetBlobs")), "{e:?}");
    }

    /// The blob regrouping with a whole object labelled as another object of the frame (the egg
    /// box labelled can, as SegNet does with look-alike pale objects, giving the egg box a fifth
    /// of its probability there): the can keeps its own blob, the egg box's blob goes to the egg
    /// box, the one class that won none, and a patch of table also labelled can goes to no class
    /// (it lies on the support plane). Where SegNet gives the egg box no probability at all, its
    /// blob goes to no class.
    #[cfg(not(target_arch = "wasm32"))]
    #[test]
    fn blobs_give_a_class_one_blob_and_its_other_blobs_to_the_missing_classes() {
        let (_, est, frame, annotated) = default_model_on_a_sample();
        let (w, h) = (frame.width() as usize, frame.height() as usize);
        let class_of = |name: &str| est.classes().iter().position(|c| c.name == name).unwrap();
        let label_of = |name: &str| est.classes()[class_of(name)].label as i64;
        let (eggbox, egg, _) = egg_box_pixels(&est, &annotated, w);
        let can = label_of("can");
        assert!(annotated.iter().filter(|&&l| l == can).count() > 1000, "the sample shows the can");
        let mut relabelled: Vec<i64> = annotated.iter().map(|&l| if l == eggbox { can } else { l }).collect();
        // A 40-pixel square of table, away from every object, labelled can too.
        let depth = &frame.depth().data;
        let clear = |r0: usize, c0: usize| {
            (r0.saturating_sub(20)..(r0 + 60).min(h)).all(|r| (c0.saturating_sub(20)..(c0 + 60).min(w)).all(|c| annotated[r * w + c] == 0))
                && (r0..r0 + 40).all(|r| (c0..c0 + 40).all(|c| depth[r * w + c] > 0.0))
        };
        let (r0, c0) = (0..h - 40).step_by(20).flat_map(|r| (0..w - 40).step_by(20).map(move |c| (r, c))).find(|&(r, c)| clear(r, c)).expect("a clear patch of table");
        let patch: Vec<usize> = (r0..r0 + 40).flat_map(|r| (c0..c0 + 40).map(move |c| r * w + c)).collect();
        for &i in &patch {
            relabelled[i] = can;
        }
        let options = EstimateOptions { refine_iterations: 0, pose_vote: PoseVote::Mean, ..Default::default() };
        let seg = est.segmenter().unwrap().blobs(Some(options.clone()));
        let certain = one_hot(&est, &relabelled, w);
        let mut scores = one_hot(&est, &relabelled, w);
        for &i in &egg {
            scores.probs[can as usize * scores.plane + i] = 0.8;
            scores.probs[eggbox as usize * scores.plane + i] = 0.2;
        }
        let regrouped = futures_lite::future::block_on(seg.regroup(&frame, &relabelled, &scores, &options)).unwrap();
        let share = |win: &BlobWin, label: i64| win.blob.iter().filter(|&&i| annotated[i] == label).count() as f64 / win.blob.len() as f64;
        let of_in = |r: &Regrouped, class: usize| r.won.iter().filter(|b| b.class == class).count();
        let of = |class: usize| regrouped.won.iter().filter(|b| b.class == class).collect::<Vec<_>>();
        let cans = of(class_of("can"));
        assert_eq!(cans.len(), 1, "the can owns one blob");
        assert!(share(cans[0], can) > 0.95, "the can's blob is the can ({:.2})", share(cans[0], can));
        let eggs = of(class_of("eggbox"));
        assert_eq!(eggs.len(), 1, "the egg box gets a blob");
        assert!(share(eggs[0], eggbox) > 0.95 && eggs[0].joined.len() * 10 >= egg.len() * 9, "the egg box's blob is the egg box, all of it");
        assert!(regrouped.won.iter().all(|b| !b.blob.iter().any(|i| patch.contains(i))), "no class owns the table patch");
        // With no probability for the egg box (below BLOB_ORPHAN_MIN_SHARE) its blob goes to no class.
        let regrouped = futures_lite::future::block_on(seg.regroup(&frame, &relabelled, &certain, &options)).unwrap();
        assert_eq!(of_in(&regrouped, class_of("eggbox")), 0, "no egg box without its probability");
        assert!(regrouped.dropped.iter().any(|d| d.iter().filter(|i| egg.contains(i)).count() * 10 >= egg.len() * 9), "the egg box's blob is dropped");
    }

    /// The blob regrouping with a whole object labelled background (the egg box, as a small
    /// SegNet does with a pale object in unusual light, leaving it a twentieth of its
    /// probability): its unlabelled pixels off the table form a blob that the egg box, a class
    /// that owns no blob, takes whole; every labelled object keeps its own blob.
    #[cfg(not(target_arch = "wasm32"))]
    #[test]
    fn blobs_give_an_object_labelled_background_to_a_class_that_has_none() {
        let (_, est, frame, annotated) = default_model_on_a_sample();
        let w = frame.width() as usize;
        let (eggbox, egg, _) = egg_box_pixels(&est, &annotated, w);
        let egg_class = est.classes().iter().position(|c| c.label as i64 == eggbox).unwrap();
        let unlabelled: Vec<i64> = annotated.iter().map(|&l| if l == eggbox { 0 } else { l }).collect();
        let mut scores = one_hot(&est, &unlabelled, w);
        for &i in &egg {
            scores.probs[i] = 0.95;
            scores.probs[eggbox as usize * scores.plane + i] = 0.05;
        }
        let options = EstimateOptions { refine_iterations: 0, pose_vote: PoseVote::Mean, ..Default::default() };
        let seg = est.segmenter().unwrap().blobs(Some(options.clone()));
        let regrouped = futures_lite::future::block_on(seg.regroup(&frame, &unlabelled, &scores, &options)).unwrap();
        let eggs: Vec<&BlobWin> = regrouped.won.iter().filter(|b| b.class == egg_class).collect();
        assert_eq!(eggs.len(), 1, "the egg box gets a blob");
        let own = eggs[0].joined.iter().filter(|&&i| annotated[i] == eggbox).count();
        assert!(own as f64 >= 0.95 * eggs[0].joined.len() as f64, "{own} of its {} pixels are the egg box's", eggs[0].joined.len());
        assert!(own * 10 >= egg.len() * 8, "it takes {own} of the egg box's {} pixels", egg.len());
        for class in (0..est.classes().len()).filter(|&c| c != egg_class) {
            let label = est.classes()[class].label as i64;
            let pixels = annotated.iter().filter(|&&l| l == label).count();
            let wins: Vec<&BlobWin> = regrouped.won.iter().filter(|b| b.class == class).collect();
            if pixels > 300 {
                assert_eq!(wins.len(), 1, "{} keeps its blob", est.classes()[class].name);
                assert!(wins[0].blob.iter().all(|&i| annotated[i] == label), "{} owns only its own pixels", est.classes()[class].name);
            }
        }
    }

    /// The blob regrouping with the can's label spilled onto the table around it (SegNet's
    /// spill on a pale surface), so that the can and the table form one blob larger than the
    /// can: the can's posed model splits it, the can keeps the part it explains, and the table
    /// goes to no class.
    #[cfg(not(target_arch = "wasm32"))]
    #[test]
    fn blobs_split_a_blob_larger_than_its_class_by_its_posed_model() {
        let (_, est, frame, annotated) = default_model_on_a_sample();
        let (w, h) = (frame.width() as usize, frame.height() as usize);
        let can_class = est.classes().iter().position(|c| c.name == "can").unwrap();
        let can = est.classes()[can_class].label as i64;
        let on_can: Vec<usize> = (0..w * h).filter(|&i| annotated[i] == can).collect();
        assert!(on_can.len() > 1000, "the sample shows the can");
        // Every background pixel within 16 pixels of the can, with a depth reading, labelled can.
        let depth = &frame.depth().data;
        let near = |i: usize| on_can.iter().any(|&j| (i / w).abs_diff(j / w) <= 16 && (i % w).abs_diff(j % w) <= 16);
        let (r0, r1) = (on_can.iter().map(|&i| i / w).min().unwrap().saturating_sub(16), (on_can.iter().map(|&i| i / w).max().unwrap() + 17).min(h));
        let spill: Vec<usize> = (r0 * w..r1 * w).filter(|&i| annotated[i] == 0 && depth[i] > 0.0 && near(i)).collect();
        let mut labels = annotated.clone();
        for &i in &spill {
            labels[i] = can;
        }
        // The precondition: the can and the spill are one depth-connected blob, larger than the can.
        let foreground: Vec<bool> = labels.iter().map(|&l| l == can).collect();
        let blobs = preprocess::depth_blobs(&foreground, depth, w, h);
        let joint = blobs.iter().max_by_key(|b| b.len()).unwrap();
        let spilled = joint.iter().filter(|&&i| annotated[i] == 0).count();
        assert!(spilled > on_can.len() / 4, "the spill joins the can's blob ({spilled} of {} pixels)", spill.len());
        let extent = preprocess::blob_extent(joint, depth, w, frame.intrinsics(), GATE_MIN_POINTS).unwrap();
        assert!(f64::from(extent) > est.classes()[can_class].diameter, "the blob ({extent} m) is larger than the can");
        let options = EstimateOptions { refine_iterations: 0, pose_vote: PoseVote::Mean, ..Default::default() };
        let seg = est.segmenter().unwrap().blobs(Some(options.clone()));
        let scores = one_hot(&est, &labels, w);
        let regrouped = futures_lite::future::block_on(seg.regroup(&frame, &labels, &scores, &options)).unwrap();
        let cans: Vec<&BlobWin> = regrouped.won.iter().filter(|b| b.class == can_class).collect();
        assert_eq!(cans.len(), 1, "the can owns one blob");
        let mine = cans[0].blob.iter().filter(|&&i| annotated[i] == can).count();
        assert!(mine * 10 >= on_can.len() * 9, "the can keeps {mine} of its {} pixels", on_can.len());
        let table = cans[0].blob.len() - mine;
        assert!(table * 5 <= on_can.len(), "the can's blob keeps {table} pixels of table (can {})", on_can.len());
        assert!(regrouped.won.iter().all(|b| b.blob.iter().filter(|&&i| annotated[i] == 0).count() * 5 <= b.blob.len().max(1) || b.class == can_class), "no class owns the table");
    }
}
