//! Evaluation on annotated scenes, the rows of the paper's tables: per object ADD(-S) < 0.1·d
//! (LineMOD), ADD-S AUC to 0.1 m and ADD-S < 2 cm (YCB-Video), the mean error, and the time per
//! stage; with ground-truth masks (pose stage alone) or the pipeline's own segmentation.
//!
//! Metric conventions: for LineMOD success, symmetric objects use ADD-S as the released
//! `eval_linemod.py` computes it (estimate → nearest ground-truth point), others ADD. The
//! YCB-style AUC and < 2 cm use ADD-S as YCB's `adi` (ground truth → nearest estimate point) for
//! every object, as PoseCNN's toolbox does. An object the pipeline misses counts as a failure at
//! every threshold (distance +∞).

use crate::data::bop::BopScene;
use crate::data::models::load_models;
use crate::error::{Error, Result};
use crate::metrics;
use crate::pipeline::{EstimateOptions, Estimator, ObjectMask, ProvidedMasks};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// Where the masks come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum MaskSource {
    /// The annotated visible masks (pose stage alone, as the paper's LineMOD table).
    Gt,
    /// The pipeline's SegNet.
    Pipeline,
}

/// One row of the table (an object, or `all`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Row {
    pub name: String,
    pub obj_id: Option<u32>,
    pub count: usize,
    /// Fraction with ADD(-S) < 0.1·diameter.
    pub add_01d: f64,
    /// ADD-S AUC, thresholds 0..0.1 m.
    pub auc_adds: f64,
    /// Fraction with ADD-S < 0.02 m.
    pub lt_2cm: f64,
    /// Mean ADD(-S) over the detected instances, metres (`NaN` when there is none, written as
    /// JSON `null`, read back as `NaN`).
    #[serde(deserialize_with = "null_as_nan")]
    pub mean_err_m: f64,
    /// Median translation error ‖t̂ − t‖ over the detected instances, metres; `None` when there
    /// is none.
    #[serde(default)]
    pub median_trans_err_m: Option<f64>,
    /// Median rotation error (geodesic angle between R̂ and R) over the detected instances of
    /// non-symmetric classes, degrees; `None` when there is none (a symmetric class's rotation
    /// is only defined up to its symmetries, so its angle says little).
    #[serde(default)]
    pub median_rot_err_deg: Option<f64>,
    /// Instances the pipeline produced no pose for.
    pub missed: usize,
    /// Mean segmentation IoU (SegNet's class mask vs the union of the class's annotated visible
    /// masks), with the pipeline's masks only.
    #[serde(default)]
    pub seg_iou: Option<f64>,
}

/// The whole evaluation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Report {
    pub dataset: String,
    pub masks: MaskSource,
    pub frames: usize,
    pub objects: Vec<Row>,
    pub overall: Row,
    /// Mean milliseconds per frame of each stage.
    pub ms: BTreeMap<String, f64>,
    /// ADD-S accuracy at 0, 1, …, 100 mm (all objects).
    pub curve_mm: Vec<f64>,
    /// Every evaluated instance, in dataset order (for failure analysis and picking samples).
    #[serde(default)]
    pub instances: Vec<Instance>,
    /// Poses returned for classes with no annotated instance in their frame: with the pipeline's
    /// masks, SegNet's false detections (a class the frame does not show); 0 with annotated masks.
    #[serde(default)]
    pub false_positives: usize,
    /// Those false detections one by one (what a confidence or mask-size threshold would drop).
    #[serde(default)]
    pub false_detections: Vec<Detection>,
    /// With the pipeline's masks: where each class's annotated pixels went; `None` with
    /// annotated masks.
    #[serde(default)]
    pub seg_confusion: Option<SegConfusion>,
}

/// Pixel confusion of the segmenter's final masks (after its clean-up) over an evaluation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SegConfusion {
    /// The model's class names (n).
    pub classes: Vec<String>,
    /// (n + 1) × (n + 1) pixel counts. Row `c` < n: the pixels of class `c`'s evaluated annotated
    /// visible masks; row n: the pixels of no annotated object (background). Column `k` < n: in
    /// the segmenter's mask of class `k` (where masks overlap, as with `segnet_blobs`, the first
    /// such class in the model's order); column n: in no mask.
    pub pixels: Vec<Vec<u64>>,
}

/// A pose of a class the frame does not show (see [`Report::false_positives`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Detection {
    pub frame: String,
    pub obj_id: u32,
    /// The pose's confidence ([`crate::pipeline::ObjectPose::confidence`]).
    pub confidence: f32,
    /// The segmenter's mask pixels.
    pub mask_pixels: usize,
    /// The pose's [`crate::pipeline::ObjectPose::depth_fit`].
    #[serde(default)]
    pub depth_fit: Option<f64>,
}

/// One evaluated object instance.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Instance {
    /// The frame: `scene/image` (BOP), `object/frame` (LineMOD), `video/frame` (YCB-Video).
    pub frame: String,
    pub obj_id: u32,
    /// ADD (ADD-S for symmetric classes), metres; `None` when no pose was produced.
    pub err_m: Option<f64>,
    /// ADD-S, metres; `None` when no pose was produced.
    pub adds_m: Option<f64>,
    /// ADD(-S) < 0.1·diameter.
    pub pass_01d: bool,
    /// ‖t̂ − t‖, metres; `None` when no pose was produced.
    #[serde(default)]
    pub trans_err_m: Option<f64>,
    /// Geodesic angle between the estimated and the annotated rotation, degrees (for symmetric
    /// classes the raw angle, not reduced by the symmetry); `None` when no pose was produced.
    #[serde(default)]
    pub rot_err_deg: Option<f64>,
    /// The pose's confidence and its mask's pixels; `None` when no pose was produced.
    #[serde(default)]
    pub confidence: Option<f32>,
    #[serde(default)]
    pub mask_pixels: Option<usize>,
    /// The pose's [`crate::pipeline::ObjectPose::depth_fit`].
    #[serde(default)]
    pub depth_fit: Option<f64>,
}

/// An `f64` that JSON writes as `null` when it is `NaN`.
fn null_as_nan<'de, D: serde::Deserializer<'de>>(d: D) -> std::result::Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// Median of the finite values (`NaN` when there is none).
fn median(values: &[f64]) -> f64 {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 { v[n / 2] } else { 0.5 * (v[n / 2 - 1] + v[n / 2]) }
}

#[derive(Default)]
struct Acc {
    add_pass: Vec<bool>,
    adds: Vec<f64>,
    err: Vec<f64>,
    missed: usize,
    iou: Vec<f64>,
    /// Translation errors (m) of the detected instances.
    trans: Vec<f64>,
    /// Rotation errors (degrees) of the detected instances of non-symmetric classes.
    rot: Vec<f64>,
}

impl Acc {
    fn row(&self, name: String, obj_id: Option<u32>) -> Row {
        let n = self.add_pass.len();
        let pass = self.add_pass.iter().filter(|&&p| p).count();
        let finite: Vec<f64> = self.err.iter().copied().filter(|e| e.is_finite()).collect();
        Row {
            name,
            obj_id,
            count: n,
            add_01d: if n > 0 { pass as f64 / n as f64 } else { 0.0 },
            auc_adds: metrics::vocap_auc(&self.adds, metrics::YCB_AUC_MAX),
            lt_2cm: metrics::fraction_below(&self.adds, metrics::YCB_LT_THRESHOLD),
            mean_err_m: if finite.is_empty() { f64::NAN } else { finite.iter().sum::<f64>() / finite.len() as f64 },
            median_trans_err_m: (!self.trans.is_empty()).then(|| median(&self.trans)),
            median_rot_err_deg: (!self.rot.is_empty()).then(|| median(&self.rot)),
            missed: self.missed,
            seg_iou: (!self.iou.is_empty()).then(|| self.iou.iter().sum::<f64>() / self.iou.len() as f64),
        }
    }
}

/// Options of an evaluation run.
#[derive(Debug, Clone)]
pub struct EvalOptions {
    pub masks: MaskSource,
    pub estimate: EstimateOptions,
    /// Instances less visible than this are not evaluated (LM-O convention: 0.1).
    pub min_visib: f64,
    /// Model points used by the metrics (evenly strided vertices).
    pub model_points: usize,
    /// Evaluate at most this many frames (all when `None`).
    pub max_frames: Option<usize>,
}

impl Default for EvalOptions {
    fn default() -> Self {
        Self { masks: MaskSource::Gt, estimate: EstimateOptions::default(), min_visib: 0.1, model_points: 1000, max_frames: None }
    }
}

/// An annotated dataset in one of the supported layouts, detected from its folder.
pub enum Dataset {
    /// BOP scenes (`scene_gt.json`; also the lmo-dev variant with `label/`), with a BOP models folder.
    Bop { scenes: Vec<std::path::PathBuf>, objects: std::path::PathBuf },
    /// LineMOD as preprocessed for DenseFusion (`data/NN/gt.yml`, `models/obj_NN.ply`): the test split.
    Linemod(crate::data::linemod::Linemod),
    /// YCB-Video frames of one or more video folders (`NNNNNN-meta.mat`), with `models/<class>/points.xyz`
    /// under `models` (class folders in `cls_indexes` order, 1-based).
    Ycb { videos: Vec<crate::data::ycb::YcbVideo>, models: std::path::PathBuf },
}

/// One frame of a [`Dataset`].
#[derive(Debug, Clone, Copy)]
enum FrameRef {
    Bop(usize, u32),
    Linemod(u32, u32),
    Ycb(usize, u32),
}

impl Dataset {
    /// Detects the layout of `dir`: BOP (a `scene_gt.json` at or below it), LineMOD (`data/NN/gt.yml`
    /// and `models/`), or YCB-Video (`*-meta.mat` files in it or in its `data/*` folders).
    /// `objects` is the BOP models folder (default: the nearest `models/` at or above `dir`).
    pub fn open(dir: &Path, objects: Option<&Path>) -> Result<Dataset> {
        let has_meta = |d: &Path| {
            std::fs::read_dir(d).map(|r| r.flatten().any(|e| e.file_name().to_string_lossy().ends_with("-meta.mat"))).unwrap_or(false)
        };
        if dir.join("data").is_dir() && dir.join("models").is_dir() {
            let data = dir.join("data");
            let lm = std::fs::read_dir(&data).map(|r| r.flatten().any(|e| e.path().join("gt.yml").is_file())).unwrap_or(false);
            if lm {
                return Ok(Dataset::Linemod(crate::data::linemod::Linemod::open(dir)?));
            }
            let mut videos: Vec<std::path::PathBuf> =
                std::fs::read_dir(&data).map_err(|e| Error::Io(e.to_string()))?.flatten().map(|e| e.path()).filter(|p| has_meta(p)).collect();
            videos.sort();
            if !videos.is_empty() {
                let videos = videos.iter().map(|v| crate::data::ycb::YcbVideo::open(v)).collect::<Result<_>>()?;
                return Ok(Dataset::Ycb { videos, models: dir.join("models") });
            }
        }
        if has_meta(dir) {
            let models = dir
                .ancestors()
                .map(|d| d.join("models"))
                .find(|d| d.is_dir())
                .ok_or_else(|| Error::InvalidArgument("no models/ folder above the YCB video".into()))?;
            return Ok(Dataset::Ycb { videos: vec![crate::data::ycb::YcbVideo::open(dir)?], models });
        }
        let scenes = crate::train::pose::find_scenes(&[dir.to_path_buf()])?;
        let objects = match objects {
            Some(o) => o.to_path_buf(),
            None => dir
                .ancestors()
                .map(|d| d.join("models"))
                .find(|d| d.join("models_info.json").is_file())
                .ok_or_else(|| Error::InvalidArgument("no models/ folder found above the dataset: pass --objects".into()))?,
        };
        Ok(Dataset::Bop { scenes, objects })
    }

    /// `count` evenly strided model points (metres) of each object id.
    fn model_points(&self, ids: &[u32], count: usize) -> Result<Vec<Vec<[f64; 3]>>> {
        let stride = |pts: Vec<[f64; 3]>| -> Vec<[f64; 3]> {
            if pts.len() <= count { pts } else { (0..count).map(|i| pts[i * pts.len() / count]).collect() }
        };
        match self {
            Dataset::Bop { objects, .. } => {
                let models = load_models(objects, Some(ids))?;
                Ok(ids
                    .iter()
                    .map(|id| models.iter().find(|m| m.obj_id == *id).map(|m| stride(m.mesh.points_f64())).unwrap_or_default())
                    .collect())
            }
            Dataset::Linemod(lm) => ids.iter().map(|&id| Ok(stride(lm.model(id)?.mesh.points_f64()))).collect(),
            Dataset::Ycb { models, .. } => {
                let mut classes: Vec<std::path::PathBuf> = std::fs::read_dir(models)
                    .map_err(|e| Error::Io(format!("{}: {e}", models.display())))?
                    .flatten()
                    .map(|e| e.path())
                    .filter(|p| p.join("points.xyz").is_file())
                    .collect();
                classes.sort();
                ids.iter()
                    .map(|&id| {
                        let dir = classes.get((id as usize).wrapping_sub(1)).ok_or_else(|| Error::InvalidArgument(format!("no YCB model for class {id}")))?;
                        Ok(stride(crate::data::ycb::read_points_xyz(&dir.join("points.xyz"))?))
                    })
                    .collect()
            }
        }
    }

    fn frames(&self) -> Result<Vec<FrameRef>> {
        let mut out = Vec::new();
        match self {
            Dataset::Bop { scenes, .. } => {
                for (i, d) in scenes.iter().enumerate() {
                    out.extend(BopScene::open(d)?.image_ids().into_iter().map(|id| FrameRef::Bop(i, id)));
                }
            }
            Dataset::Linemod(lm) => {
                for obj in lm.objects()? {
                    let seq = lm.sequence(obj)?;
                    out.extend(seq.frames(crate::data::linemod::Split::Test)?.into_iter().map(|f| FrameRef::Linemod(obj, f)));
                }
            }
            Dataset::Ycb { videos, .. } => {
                for (i, v) in videos.iter().enumerate() {
                    out.extend(v.frames()?.into_iter().map(|f| FrameRef::Ycb(i, f)));
                }
            }
        }
        Ok(out)
    }

    /// A readable name of frame `f` (see [`Instance::frame`]).
    fn frame_name(&self, f: FrameRef) -> String {
        let leaf = |p: &Path| p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        match (self, f) {
            (Dataset::Bop { scenes, .. }, FrameRef::Bop(i, id)) => format!("{}/{id:06}", leaf(&scenes[i])),
            (Dataset::Ycb { videos, .. }, FrameRef::Ycb(i, frame)) => format!("{}/{frame:06}", leaf(videos[i].dir())),
            (_, FrameRef::Linemod(obj, frame)) => format!("{obj:02}/{frame:04}"),
            _ => format!("{f:?}"),
        }
    }

    fn sample(&self, f: FrameRef, cache: &mut Option<(usize, BopScene)>) -> Result<crate::data::bop::Sample> {
        match (self, f) {
            (Dataset::Bop { scenes, .. }, FrameRef::Bop(i, id)) => {
                if cache.as_ref().is_none_or(|(c, _)| *c != i) {
                    *cache = Some((i, BopScene::open(&scenes[i])?));
                }
                cache.as_ref().map(|(_, s)| s.sample(id)).unwrap_or_else(|| Err(Error::InvalidArgument("scene".into())))
            }
            (Dataset::Linemod(lm), FrameRef::Linemod(obj, frame)) => lm.sequence(obj)?.sample(frame),
            (Dataset::Ycb { videos, .. }, FrameRef::Ycb(i, frame)) => videos[i].sample(frame),
            _ => Err(Error::InvalidArgument("frame of another dataset".into())),
        }
    }
}

/// Evaluates `estimator` on `dataset`.
pub fn evaluate(estimator: &Estimator, dataset: &Dataset, name: &str, options: &EvalOptions) -> Result<Report> {
    let classes = estimator.classes().to_vec();
    let ids: Vec<u32> = classes.iter().map(|c| c.obj_id).collect();
    let points = dataset.model_points(&ids, options.model_points)?;
    let mut per: Vec<Acc> = (0..classes.len()).map(|_| Acc::default()).collect();
    let mut ms: BTreeMap<String, f64> = BTreeMap::new();
    let mut frames = 0usize;
    let mut instances = Vec::new();
    let mut false_positives = 0usize;
    let mut false_detections = Vec::new();
    let mut confusion = Vec::new();
    let mut cache = None;
    for f in dataset.frames()? {
        if options.max_frames.is_some_and(|m| frames >= m) {
            break;
        }
        {
            let sample = dataset.sample(f, &mut cache)?;
            let frame = sample.frame()?;
            let wanted: Vec<_> = sample
                .objects
                .iter()
                .filter(|o| o.visib_fract.unwrap_or(1.0) >= options.min_visib && o.mask.count() > 0)
                .filter_map(|o| ids.iter().position(|&id| id == o.obj_id).map(|c| (c, o)))
                .collect();
            if wanted.is_empty() {
                continue;
            }
            frames += 1;
            let result = match options.masks {
                MaskSource::Gt => {
                    let masks = wanted.iter().map(|(c, o)| ObjectMask { class: *c, mask: o.mask.clone() }).collect();
                    estimator.estimate_poses_blocking(&frame, &ProvidedMasks(masks), &options.estimate)?
                }
                MaskSource::Pipeline => {
                    // Segment once, score the masks, then pose them (the same as the pipeline
                    // with its SegNet stage).
                    let seg = estimator.segmenter_for(&options.estimate)?;
                    let t0 = crate::clock::now_ms();
                    let masks = futures_lite::future::block_on(crate::pipeline::Segmenter::segment(&seg, &frame))?;
                    let segmentation_ms = crate::clock::now_ms() - t0;
                    let mut scored = Vec::new();
                    for (c, _) in &wanted {
                        if scored.contains(c) {
                            continue;
                        }
                        scored.push(*c);
                        let truth: Vec<&crate::preprocess::Mask> =
                            wanted.iter().filter(|(k, _)| k == c).map(|(_, o)| &o.mask).collect();
                        let predicted = masks.iter().find(|m| m.class == *c).map(|m| &m.mask);
                        per[*c].iou.push(mask_iou(predicted, &truth));
                    }
                    let truth: Vec<(usize, &crate::preprocess::Mask)> = wanted.iter().map(|(c, o)| (*c, &o.mask)).collect();
                    let annotated: Vec<&crate::preprocess::Mask> = sample.objects.iter().map(|o| &o.mask).collect();
                    add_confusion(&mut confusion, classes.len(), &truth, &annotated, &masks);
                    let mut r = estimator.estimate_poses_blocking(&frame, &ProvidedMasks(masks), &options.estimate)?;
                    r.segmentation_ms = segmentation_ms;
                    r.total_ms += segmentation_ms;
                    r
                }
            };
            *ms.entry("segmentation".into()).or_default() += result.segmentation_ms;
            *ms.entry("total".into()).or_default() += result.total_ms;
            for o in &result.objects {
                *ms.entry("preprocess".into()).or_default() += o.timings.preprocess_ms;
                *ms.entry("posenet".into()).or_default() += o.timings.posenet_ms;
                *ms.entry("refine".into()).or_default() += o.timings.refine_ms;
            }
            // Any annotated instance of a class counts as its presence, however little of it shows.
            let present: Vec<usize> = sample.objects.iter().filter_map(|o| ids.iter().position(|&id| id == o.obj_id)).collect();
            let frame_name = dataset.frame_name(f);
            for o in result.objects.iter().filter(|o| !present.contains(&o.class_index)) {
                false_positives += 1;
                false_detections.push(Detection { frame: frame_name.clone(), obj_id: o.obj_id, confidence: o.confidence, mask_pixels: o.mask_pixels, depth_fit: o.depth_fit });
            }
            for (c, gt) in &wanted {
                let acc = &mut per[*c];
                let pts = &points[*c];
                let est = result.objects.iter().find(|o| o.class_index == *c);
                let mut instance = Instance { frame: frame_name.clone(), obj_id: gt.obj_id, err_m: None, adds_m: None, pass_01d: false, trans_err_m: None, rot_err_deg: None, confidence: None, mask_pixels: None, depth_fit: None };
                match est {
                    Some(e) => {
                        let symmetric = classes[*c].symmetric;
                        let lm = if symmetric { metrics::adds_est2gt(pts, &gt.pose, &e.pose)?.0 } else { metrics::add(pts, &gt.pose, &e.pose)? };
                        let adds = metrics::adds(pts, &gt.pose, &e.pose)?;
                        let pass = metrics::linemod_pass(lm, classes[*c].diameter);
                        acc.add_pass.push(pass);
                        acc.adds.push(adds);
                        acc.err.push(lm);
                        let (te, tg) = (e.pose.translation, gt.pose.translation);
                        let trans = (0..3).map(|j| (te[j] - tg[j]).powi(2)).sum::<f64>().sqrt();
                        let rot = e.pose.rotation_angle_to(&gt.pose).to_degrees();
                        acc.trans.push(trans);
                        if !symmetric {
                            acc.rot.push(rot);
                        }
                        instance = Instance { err_m: Some(lm), adds_m: Some(adds), pass_01d: pass, trans_err_m: Some(trans), rot_err_deg: Some(rot), confidence: Some(e.confidence), mask_pixels: Some(e.mask_pixels), depth_fit: e.depth_fit, ..instance };
                    }
                    None => {
                        acc.add_pass.push(false);
                        acc.adds.push(f64::INFINITY);
                        acc.err.push(f64::INFINITY);
                        acc.missed += 1;
                    }
                }
                instances.push(instance);
            }
        }
    }
    if frames == 0 {
        return Err(Error::InvalidArgument(format!("{name}: no frame with an object of the model's classes")));
    }
    for v in ms.values_mut() {
        *v /= frames as f64;
    }
    let mut all = Acc::default();
    let mut rows = Vec::new();
    for (c, acc) in per.iter().enumerate() {
        if acc.add_pass.is_empty() {
            continue;
        }
        rows.push(acc.row(classes[c].name.clone(), Some(classes[c].obj_id)));
        all.add_pass.extend(&acc.add_pass);
        all.adds.extend(&acc.adds);
        all.err.extend(&acc.err);
        all.missed += acc.missed;
        all.iou.extend(&acc.iou);
        all.trans.extend(&acc.trans);
        all.rot.extend(&acc.rot);
    }
    let curve_mm = (0..=100).map(|mm| metrics::fraction_below(&all.adds, mm as f64 / 1000.0 + 1e-12)).collect();
    Ok(Report {
        dataset: name.to_string(),
        masks: options.masks,
        frames,
        objects: rows,
        overall: all.row("all".into(), None),
        ms,
        curve_mm,
        instances,
        false_positives,
        false_detections,
        seg_confusion: (!confusion.is_empty()).then(|| SegConfusion { classes: classes.iter().map(|c| c.name.clone()).collect(), pixels: confusion }),
    })
}

/// Adds one frame to `confusion` ((n + 1) × (n + 1), made on first use; see
/// [`Report::seg_confusion`]): `truth` are the evaluated instances' (class, visible mask),
/// `annotated` every annotated mask of the frame (its pixels are not background even when the
/// instance is not evaluated), `predicted` the segmenter's masks. Pixels of an annotated but not
/// evaluated instance count nowhere; where two evaluated instances overlap the first wins.
fn add_confusion(
    confusion: &mut Vec<Vec<u64>>,
    n: usize,
    truth: &[(usize, &crate::preprocess::Mask)],
    annotated: &[&crate::preprocess::Mask],
    predicted: &[ObjectMask],
) {
    if confusion.is_empty() {
        *confusion = vec![vec![0; n + 1]; n + 1];
    }
    let Some(len) = truth.first().map(|(_, m)| m.data().len()).or_else(|| annotated.first().map(|m| m.data().len())) else {
        return;
    };
    let on = |m: &crate::preprocess::Mask, i: usize| m.data().get(i).is_some_and(|&v| v != 0);
    for i in 0..len {
        let row = match truth.iter().find(|(_, m)| on(m, i)) {
            Some(&(c, _)) if c < n => c,
            Some(_) => continue,
            None if annotated.iter().any(|m| on(m, i)) => continue,
            None => n,
        };
        let col = predicted.iter().find(|p| p.class < n && on(&p.mask, i)).map_or(n, |p| p.class);
        confusion[row][col] += 1;
    }
}

impl SegConfusion {
    /// The matrix as a Markdown table, each row in per cent of its pixels.
    pub fn markdown(&self) -> String {
        let mut s = String::from("\nSegmentation confusion (share of each row's annotated pixels in each class's final mask):\n\n| annotated \\ mask |");
        for name in &self.classes {
            s += &format!(" {name} |");
        }
        s += " none | pixels |\n|---|";
        s += &"---:|".repeat(self.classes.len() + 2);
        s += "\n";
        for (r, row) in self.pixels.iter().enumerate() {
            let total: u64 = row.iter().sum();
            s += &format!("| {} |", self.classes.get(r).map_or("background", String::as_str));
            for &v in row {
                s += &if total == 0 { " – |".to_string() } else { format!(" {:.1} |", 100.0 * v as f64 / total as f64) };
            }
            s += &format!(" {total} |\n");
        }
        s
    }
}

/// IoU of `predicted` (none = empty) with the union of `truth` (all of the frame's size).
pub(crate) fn mask_iou(predicted: Option<&crate::preprocess::Mask>, truth: &[&crate::preprocess::Mask]) -> f64 {
    let Some(first) = truth.first() else { return 0.0 };
    let n = first.data().len();
    let (mut inter, mut union) = (0usize, 0usize);
    for i in 0..n {
        let t = truth.iter().any(|m| m.data().get(i).is_some_and(|&v| v != 0));
        let p = predicted.is_some_and(|m| m.data().get(i).is_some_and(|&v| v != 0));
        inter += (t && p) as usize;
        union += (t || p) as usize;
    }
    if union == 0 { 0.0 } else { inter as f64 / union as f64 }
}

impl Report {
    /// The table as Markdown (the paper's columns).
    pub fn markdown(&self) -> String {
        let mut s = format!(
            "Dataset `{}`, masks: {}, {} frames.\n\n| object | n | ADD(-S) < 0.1d | ADD-S AUC (10 cm) | ADD-S < 2 cm | mean error (mm) | median t error (mm) | median R error (°) | missed | seg. IoU |\n|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n",
            self.dataset,
            match self.masks {
                MaskSource::Gt => "ground truth",
                MaskSource::Pipeline => "pipeline (SegNet)",
            },
            self.frames
        );
        for r in self.objects.iter().chain(std::iter::once(&self.overall)) {
            s += &format!(
                "| {} | {} | {:.1} % | {:.1} % | {:.1} % | {} | {} | {} | {} | {} |\n",
                r.name,
                r.count,
                100.0 * r.add_01d,
                100.0 * r.auc_adds,
                100.0 * r.lt_2cm,
                if r.mean_err_m.is_finite() { format!("{:.1}", 1000.0 * r.mean_err_m) } else { "–".to_string() },
                r.median_trans_err_m.filter(|v| v.is_finite()).map_or("–".to_string(), |v| format!("{:.1}", 1000.0 * v)),
                r.median_rot_err_deg.filter(|v| v.is_finite()).map_or("–".to_string(), |v| format!("{v:.1}")),
                r.missed,
                r.seg_iou.map_or("–".to_string(), |v| format!("{:.1} %", 100.0 * v))
            );
        }
        if self.masks == MaskSource::Pipeline {
            s += &format!("\nFalse detections (poses of classes not in their frame): {} in {} frames.\n", self.false_positives, self.frames);
        }
        if let Some(c) = &self.seg_confusion {
            s += &c.markdown();
        }
        s += "\nMean time per frame: ";
        s += &self.ms.iter().map(|(k, v)| format!("{k} {v:.0} ms")).collect::<Vec<_>>().join(", ");
        s += "\n";
        s
    }

    /// The accuracy–threshold curve (ADD-S, 0–100 mm) as a PNG.
    pub fn curve_png(&self, path: &Path) -> Result<()> {
        let (w, h, m) = (480u32, 320u32, 30u32);
        let mut img = image::RgbImage::from_pixel(w, h, image::Rgb([255, 255, 255]));
        for x in m..w - m {
            img.put_pixel(x, h - m, image::Rgb([0, 0, 0]));
        }
        for y in m..h - m {
            img.put_pixel(m, y, image::Rgb([0, 0, 0]));
        }
        // 2 cm and 10 % grid ticks.
        for k in 1..10 {
            let y = h - m - (h - 2 * m) * k / 10;
            for x in (m..w - m).step_by(4) {
                img.put_pixel(x, y, image::Rgb([210, 210, 210]));
            }
        }
        let pts: Vec<(f32, f32)> = self
            .curve_mm
            .iter()
            .enumerate()
            .map(|(i, &a)| (m as f32 + (w - 2 * m) as f32 * i as f32 / 100.0, (h - m) as f32 - (h - 2 * m) as f32 * a as f32))
            .collect();
        for p in pts.windows(2) {
            let n = 20;
            for i in 0..=n {
                let t = i as f32 / n as f32;
                let (x, y) = (p[0].0 + (p[1].0 - p[0].0) * t, p[0].1 + (p[1].1 - p[0].1) * t);
                for dy in 0..2 {
                    let yy = (y as u32 + dy).min(h - 1);
                    img.put_pixel((x as u32).min(w - 1), yy, image::Rgb([31, 119, 180]));
                }
            }
        }
        img.save(path).map_err(|e| Error::Io(format!("{}: {e}", path.display())))
    }
}


#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_count_misses_as_failures() {
        let acc = Acc {
            add_pass: vec![true, false, false, true],
            adds: vec![0.0, 0.01, f64::INFINITY, 0.03],
            err: vec![0.001, 0.05, f64::INFINITY, 0.002],
            missed: 1,
            iou: vec![],
            trans: vec![0.004, 0.001, 0.009],
            rot: vec![10.0, 2.0, 4.0, 30.0],
        };
        let r = acc.row("x".into(), Some(1));
        assert!((r.median_trans_err_m.unwrap() - 0.004).abs() < 1e-15, "odd count: the middle value");
        assert_eq!(r.median_rot_err_deg, Some(7.0), "even count: the mean of the middle two");
        let empty = Acc::default().row("e".into(), None);
        assert!(empty.median_trans_err_m.is_none() && empty.median_rot_err_deg.is_none());
        // A row without detections (mean error NaN) survives JSON.
        let json = serde_json::to_string(&empty).unwrap();
        assert!(json.contains(r#""mean_err_m":null"#), "{json}");
        assert!(serde_json::from_str::<Row>(&json).unwrap().mean_err_m.is_nan());
        assert_eq!((r.count, r.missed), (4, 1));
        assert!((r.add_01d - 0.5).abs() < 1e-12);
        assert!((r.lt_2cm - 0.5).abs() < 1e-12);
        assert!((r.mean_err_m - (0.053 / 3.0)).abs() < 1e-12);
        // AUC: same as the metric on the raw distances (∞ = failure).
        assert!((r.auc_adds - metrics::vocap_auc(&[0.0, 0.01, f64::INFINITY, 0.03], 0.1)).abs() < 1e-12);
        let report = Report { dataset: "d".into(), masks: MaskSource::Gt, frames: 1, objects: vec![r.clone()], overall: r, ms: BTreeMap::new(), curve_mm: vec![0.0; 101], instances: vec![], false_positives: 0, false_detections: vec![], seg_confusion: None };
        assert!(report.markdown().contains("| x | 4 | 50.0 % |"));
        assert!(report.markdown().contains("| 17.7 | 4.0 | 7.0 | 1 |"), "{}", report.markdown());
    }

    #[test]
    fn confusion_counts_each_pixel_once_by_annotation_and_mask() {
        use crate::preprocess::Mask;
        let m = |v: &[u8]| Mask::new(6, 1, v.to_vec()).unwrap();
        // Pixels: 0–1 class 0, 2 class 1, 3 an annotated instance not evaluated, 4–5 background.
        let (t0, t1, skipped) = (m(&[1, 1, 0, 0, 0, 0]), m(&[0, 0, 1, 0, 0, 0]), m(&[0, 0, 0, 1, 0, 0]));
        // Class 0's mask covers pixel 0 and class 1's pixel 2 and background pixel 4; class 1's
        // covers pixel 1 and the skipped pixel 3.
        let predicted = vec![
            ObjectMask { class: 0, mask: m(&[9, 0, 9, 0, 9, 0]) },
            ObjectMask { class: 1, mask: m(&[0, 9, 0, 9, 0, 0]) },
        ];
        let mut conf = Vec::new();
        add_confusion(&mut conf, 2, &[(0, &t0), (1, &t1)], &[&t0, &t1, &skipped], &predicted);
        assert_eq!(conf, vec![vec![1, 1, 0], vec![1, 0, 0], vec![1, 0, 1]]);
        // A second frame adds up; no prediction at all puts everything in the last column.
        add_confusion(&mut conf, 2, &[(0, &t0)], &[&t0], &[]);
        assert_eq!(conf, vec![vec![1, 1, 2], vec![1, 0, 0], vec![1, 0, 5]]);
        let table = SegConfusion { classes: vec!["ape".into(), "can".into()], pixels: conf }.markdown();
        assert!(table.contains("| ape | 25.0 | 25.0 | 50.0 | 4 |"), "{table}");
        assert!(table.contains("| background | 16.7 | 0.0 | 83.3 | 6 |"), "{table}");
    }

    #[test]
    fn iou_of_masks() {
        use crate::preprocess::Mask;
        let m = |v: &[u8]| Mask::new(4, 1, v.to_vec()).unwrap();
        let (a, b) = (m(&[255, 255, 0, 0]), m(&[0, 255, 255, 0]));
        assert!((mask_iou(Some(&a), &[&b]) - 1.0 / 3.0).abs() < 1e-12);
        assert_eq!(mask_iou(None, &[&b]), 0.0);
        assert_eq!(mask_iou(Some(&a), &[&a]), 1.0);
        // Two instances of one class: their union is the truth.
        assert_eq!(mask_iou(Some(&m(&[255, 255, 255, 0])), &[&a, &b]), 1.0);
    }
}
