//! The native command line (`maskedfusion`); the binary in `src/bin` only calls [`main`].
//!
//! - `preprocess`: the pipeline's pre-processing on one RGB-D frame with a label image (masks →
//!   3×3 median + 5×5 dilation → reference box → masked crop → `choose` → point cloud), printed as
//!   JSON; with ground-truth poses and model points it also measures how far each cloud lies from
//!   the posed model surface (a check of units, frames and back-projection).
//! - `sample`: `preprocess` on the bundled sample frame (`samples/lmo-000003`).

use clap::{Parser, Subcommand};
use crate::camera::parse_intrinsics_json;
use crate::frame::{DepthImage, RgbImage, RgbdFrame};
use crate::metrics;
use crate::pose::Pose;
use crate::preprocess::{self, DepthConvention, Mask, crop::SplitMix64};
use crate::error::{Error, Result};
use serde_json::json;
use std::path::{Path, PathBuf};

#[derive(Parser)]
#[command(name = "maskedfusion", version, about = "MaskedFusion 6D pose estimation from RGB-D frames")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(clap::Args)]
struct FrameArgs {
    /// 8-bit RGB(A) PNG or JPEG.
    #[arg(long)]
    rgb: PathBuf,
    /// 16-bit depth PNG.
    #[arg(long)]
    depth: PathBuf,
    /// Intrinsics JSON: {fx, fy, cx, cy}, {K: [9]}, {cam_K: [9]} or a BOP scene_camera.json.
    #[arg(long)]
    intrinsics: PathBuf,
    /// Metres per depth unit (default: the BOP `depth_scale` of the intrinsics file ÷ 1000, else 0.001).
    #[arg(long)]
    depth_scale: Option<f32>,
    /// Label image (8-bit, pixel value = object id, 0 = background).
    #[arg(long)]
    labels: PathBuf,
    /// Points per object cloud.
    #[arg(long, default_value_t = 500)]
    points: usize,
    /// Objects with fewer mask pixels are dropped.
    #[arg(long, default_value_t = 100)]
    min_pixels: usize,
    /// Seed of the `choose` sampling.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// BOP-style ground truth for this frame: a list of {obj_id, cam_R_m2c, cam_t_m2c (mm)}.
    #[arg(long)]
    gt: Option<PathBuf>,
    /// Model points JSON ({id: {name, diameter_m, symmetric, points: [[x, y, z] m]}}).
    #[arg(long)]
    model_points: Option<PathBuf>,
}

#[derive(Subcommand)]
enum Command {
    /// Pre-process one frame and print per-object crops and clouds as JSON.
    Preprocess(FrameArgs),
    /// The main job: the default model on the bundled samples, scored against their ground
    /// truth (without a default model: pre-processing of the LM-O sample).
    Sample {
        #[command(flatten)]
        pose: PoseArgs,
        /// Segment every sample with the model's SegNet instead of the annotated masks the
        /// index gives (what the `--segnet-*` options act on).
        #[arg(long)]
        segnet: bool,
    },
    /// Write a model bundle with freshly initialised (untrained) networks for the objects of a
    /// BOP models folder (`models_info.json`, optional `names.json`, `obj_NNNNNN.ply` in mm):
    /// the starting point of training, and a small model for tests.
    InitBundle(InitBundleArgs),
    /// Render synthetic BOP-format training scenes from object models.
    Render(RenderArgs),
    /// Train a network of a bundle (`pose` = PoseNet, `seg` = SegNet, `refine` = the refiner,
    /// from the bundle's trained PoseNet) on BOP scenes; resumes
    /// from the run folder's checkpoint.
    Train(TrainArgs),
    /// Evaluate a model on annotated BOP scenes: the paper's per-object tables.
    Eval(EvalArgs),
    /// Estimate the 6D poses of the objects in one RGB-D frame; prints them as JSON.
    Estimate(EstimateArgs),
    /// Assemble a bundle from trained runs: the base bundle (e.g. the PoseNet run's
    /// `bundle.mfb`) with the SegNet and/or refiner sections taken from other bundles of the same
    /// classes and network config; an optional new description. Prints the sections and sizes.
    ComposeBundle {
        #[arg(long)]
        base: PathBuf,
        /// Bundle whose `segnet` section (with its SegNet config and segmentation scale) replaces
        /// the base's.
        #[arg(long)]
        segnet: Option<PathBuf>,
        /// Bundle whose `refiner` section replaces the base's.
        #[arg(long)]
        refiner: Option<PathBuf>,
        /// Drop the refiner section (an untrained refiner must not ship).
        #[arg(long)]
        no_refiner: bool,
        /// Store the networks' conv and linear weights as f16 (`weights::to_half_bytes`): about
        /// half the size; biases and BatchNorm statistics stay f32, and the networks still
        /// compute in f32.
        #[arg(long)]
        f16: bool,
        #[arg(long)]
        description: Option<String>,
        #[arg(long)]
        out: PathBuf,
    },
    /// Widen a bundle's SegNet to new stage widths without changing what it computes (new
    /// channels start with zero outgoing weights, `SegNet::widened`), to train it further wider.
    WidenSegnet {
        #[arg(long)]
        bundle: PathBuf,
        /// Five comma-separated stage widths, each at least the current one. Default: the
        /// current ones.
        #[arg(long, value_delimiter = ',')]
        stages: Vec<usize>,
        /// SegNet input channels: 6 turns an RGB SegNet into an RGB + surface normals one (the
        /// normals' weights start at zero, so it computes the same labels until trained).
        #[arg(long)]
        in_channels: Option<usize>,
        /// A new SegNet input downscale factor (1 to 16, `bundle::MAX_SEGMENTATION_DOWNSCALE`; the frame's sides divided by it): to train
        /// the same weights further at another resolution. Default: the bundle's.
        #[arg(long)]
        downscale: Option<usize>,
        #[arg(long)]
        out: PathBuf,
    },
    /// Fit one logit offset per SegNet label on a validation split (the mean per-class IoU of its
    /// argmax labels against the annotated masks, `train::calibrate`) and fold them into the
    /// classifier's bias: the same network with its class boundaries moved.
    CalibrateSegnet {
        #[arg(long)]
        bundle: PathBuf,
        /// BOP scene folders or splits (validation frames, not the test split).
        #[arg(long, num_args = 1.., required_unless_present = "offsets")]
        data: Vec<PathBuf>,
        /// Fold these offsets (comma-separated logits, one per label, background first) instead of
        /// fitting them: for a search driven by another measure, such as `eval`'s.
        #[arg(long, value_delimiter = ',', allow_hyphen_values = true, conflicts_with_all = ["data", "frames", "max_offset", "objective"])]
        offsets: Option<Vec<f32>>,
        /// At most this many frames.
        #[arg(long, default_value_t = 200)]
        frames: usize,
        /// Largest offset either way (logits; searched in steps of 0.25).
        #[arg(long, default_value_t = 4.0)]
        max_offset: f32,
        /// `pixels` (the argmax labels' mean per-class IoU) or `largest-blob` (the same after
        /// keeping each class's largest blob per frame, as the pipeline's clean-up does).
        #[arg(long, default_value = "pixels")]
        objective: String,
        #[arg(long)]
        out: PathBuf,
    },
    /// Copy one image of a BOP scene (e.g. from `render`) into a sample folder as the demo and
    /// the SDK tests read it: `rgb.png`, `depth.png`, `label.png`, `camera.json` ({cam_K,
    /// depth_scale}) and `scene_gt.json` (that image's ground-truth list, BOP units).
    ExportSample {
        /// The BOP scene folder (with `scene_camera.json`, `scene_gt.json`, `rgb/`, `depth/`, `label/`).
        #[arg(long)]
        scene: PathBuf,
        /// The image id.
        #[arg(long)]
        image: u32,
        /// The sample folder to write.
        #[arg(long)]
        out: PathBuf,
    },
    /// Convert a reference PyTorch checkpoint (`.pth`, zip or legacy pickle, or gzip of one) into
    /// burn's own weight format (burnpack), gzipped when OUT ends in `.gz`. Prints the network
    /// and the config that builds it (what `weights::load_bytes` needs) as JSON.
    Convert {
        /// The `.pth` / `.pth.gz` checkpoint.
        input: PathBuf,
        /// The burnpack file to write (`.gz`: gzipped).
        output: PathBuf,
        /// `posenet` (MaskedFusion), `densefusion`, `refiner` or `segnet`; detected from the
        /// checkpoint's keys when omitted.
        #[arg(long)]
        network: Option<String>,
    },
}

#[derive(clap::Args)]
struct EvalArgs {
    /// A BOP scene/split/dataset folder, a LineMOD (DenseFusion layout) root, or a YCB-Video
    /// root or video folder: the format is detected from the folder.
    #[arg(long)]
    dataset: PathBuf,
    /// `gt` (annotated masks) or `pipeline` (SegNet).
    #[arg(long, default_value = "gt")]
    masks: String,
    /// Model bundle.
    #[arg(long)]
    model: PathBuf,
    /// BOP models folder (default: the nearest `models/` folder at or above a BOP dataset).
    #[arg(long)]
    objects: Option<PathBuf>,
    #[arg(long, default_value_t = 2)]
    refine: usize,
    #[command(flatten)]
    pose: PoseArgs,
    #[arg(long)]
    max_frames: Option<usize>,
    #[arg(long)]
    json: Option<PathBuf>,
    #[arg(long)]
    markdown: Option<PathBuf>,
    /// Accuracy–threshold curve (ADD-S, 0–10 cm) PNG.
    #[arg(long)]
    curve: Option<PathBuf>,
}

fn eval_command(a: &EvalArgs) -> Result<serde_json::Value> {
    use crate::eval::{EvalOptions, MaskSource, evaluate};
    let masks = match a.masks.as_str() {
        "gt" => MaskSource::Gt,
        "pipeline" => MaskSource::Pipeline,
        other => return Err(Error::InvalidArgument(format!("--masks must be gt or pipeline, got `{other}`"))),
    };
    let dataset = crate::eval::Dataset::open(&a.dataset, a.objects.as_deref())?;
    let bundle = crate::bundle::Bundle::from_bytes(&read(&a.model)?)?;
    let estimator = crate::pipeline::Estimator::from_bundle(&bundle, burn::prelude::Device::flex())?;
    let options = EvalOptions {
        masks,
        estimate: a.pose.options(a.refine),
        max_frames: a.max_frames,
        ..Default::default()
    };
    let report = evaluate(&estimator, &dataset, &a.dataset.display().to_string(), &options)?;
    let md = report.markdown();
    eprintln!("{md}");
    if let Some(p) = &a.markdown {
        std::fs::write(p, &md).map_err(|e| Error::Io(format!("{}: {e}", p.display())))?;
    }
    if let Some(p) = &a.curve {
        report.curve_png(p)?;
    }
    let v = serde_json::to_value(&report).map_err(|e| Error::InvalidArgument(e.to_string()))?;
    if let Some(p) = &a.json {
        std::fs::write(p, serde_json::to_string_pretty(&v).unwrap_or_default()).map_err(|e| Error::Io(format!("{}: {e}", p.display())))?;
    }
    Ok(v)
}

#[derive(clap::Args)]
struct TrainArgs {
    /// `pose`, `seg` or `refine`.
    network: String,
    /// Run folder (checkpoints, log.csv, loss.png, bundle.mfb).
    #[arg(long)]
    out: PathBuf,
    /// JSON config (fields of the training config; flags below override it).
    #[arg(long)]
    config: Option<PathBuf>,
    /// BOP scene or split folders.
    #[arg(long, num_args = 1..)]
    data: Vec<PathBuf>,
    /// BOP models folder (PoseNet: model points of the loss).
    #[arg(long)]
    objects: Option<PathBuf>,
    /// Bundle to start from.
    #[arg(long)]
    init: Option<PathBuf>,
    #[arg(long)]
    epochs: Option<usize>,
    #[arg(long)]
    lr: Option<f64>,
    /// Crops (images for SegNet) per optimiser step.
    #[arg(long)]
    batch: Option<usize>,
    /// Cap on items per epoch.
    #[arg(long)]
    max_items: Option<usize>,
    #[arg(long)]
    seed: Option<u64>,
    /// Training device: flex (CPU, default), ndarray, or vulkan[:N] / cuda[:N] in builds with that
    /// feature; several comma-separated (e.g. cuda:0,cuda:1) train data-parallel through burn's
    /// multi-device train step.
    #[arg(long)]
    device: Option<String>,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

fn train_command(a: &TrainArgs) -> Result<serde_json::Value> {
    // The config file (or the defaults), with each flag given overriding its field.
    fn config<T: serde::de::DeserializeOwned + serde::Serialize + Default>(a: &TrainArgs) -> Result<T> {
        let mut v = match &a.config {
            Some(p) => serde_json::from_str(&read_text(p)?).map_err(|e| Error::InvalidArgument(format!("{}: {e}", p.display())))?,
            None => serde_json::to_value(T::default()).map_err(|e| Error::InvalidArgument(e.to_string()))?,
        };
        let obj = v.as_object_mut().ok_or_else(|| Error::InvalidArgument("the training config must be a JSON object".into()))?;
        let mut set = |k: &str, x: serde_json::Value| {
            obj.insert(k.to_string(), x);
        };
        if !a.data.is_empty() {
            set("data", json!(a.data));
        }
        if let Some(x) = &a.objects {
            set("objects", json!(x));
        }
        if let Some(x) = &a.init {
            set("init", json!(x));
        }
        if let Some(x) = a.epochs {
            set("epochs", json!(x));
        }
        if let Some(x) = a.lr {
            set("lr", json!(x));
        }
        if let Some(x) = a.batch {
            set("batch", json!(x));
        }
        if let Some(x) = a.seed {
            set("seed", json!(x));
        }
        if let Some(x) = a.max_items {
            set("max_items_per_epoch", json!(x));
        }
        if let Some(x) = &a.device {
            set("device", json!(x));
        }
        serde_json::from_value(v).map_err(|e| Error::InvalidArgument(format!("training config: {e}")))
    }
    let progress = !a.quiet;
    let state = match a.network.as_str() {
        "pose" => crate::train::pose::train_posenet(&config(a)?, &a.out, progress)?,
        "seg" => crate::train::seg::train_segnet(&config(a)?, &a.out, progress)?,
        "refine" => crate::train::refine::train_refiner(&config(a)?, &a.out, progress)?,
        other => return Err(Error::InvalidArgument(format!("unknown network `{other}` (pose, seg, refine)"))),
    };
    serde_json::to_value(&state).map_err(|e| Error::InvalidArgument(e.to_string()))
}

#[derive(clap::Args)]
struct InitBundleArgs {
    /// BOP models folder.
    #[arg(long)]
    objects: PathBuf,
    /// Network preset: `lite` or `reference`.
    #[arg(long, default_value = "lite")]
    preset: String,
    /// Output bundle file.
    #[arg(long)]
    out: PathBuf,
    /// Display-mesh decimation cell, millimetres.
    #[arg(long, default_value_t = 6.0)]
    mesh_cell_mm: f32,
}

fn read(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|e| Error::Io(format!("{}: {e}", path.display())))
}

fn read_text(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).map_err(|e| Error::Io(format!("{}: {e}", path.display())))
}

/// An RGB-D frame from files; metres per depth unit from `depth_scale`, else the BOP
/// `depth_scale` of the intrinsics file (mm per unit) ÷ 1000, else 0.001.
pub fn load_frame(rgb: &Path, depth: &Path, intrinsics: &Path, depth_scale: Option<f32>) -> Result<RgbdFrame> {
    let (k, bop_scale) = parse_intrinsics_json(&read_text(intrinsics)?, None)?;
    let scale = depth_scale.unwrap_or(bop_scale.map(|s| s as f32 / 1000.0).unwrap_or(0.001));
    RgbdFrame::new(RgbImage::decode(&read(rgb)?)?, DepthImage::decode_png(&read(depth)?, scale)?, k)
}

/// An 8-bit label image (pixel value = object id) of the frame's size.
pub fn load_labels(path: &Path, w: usize, h: usize) -> Result<Vec<u8>> {
    let labels = image::load_from_memory(&read(path)?).map_err(|e| Error::InvalidImage(format!("labels: {e}")))?.to_luma8();
    if (labels.width() as usize, labels.height() as usize) != (w, h) {
        return Err(Error::SizeMismatch(format!("labels are {}×{}, the frame is {w}×{h}", labels.width(), labels.height())));
    }
    Ok(labels.into_raw())
}

fn preprocess_frame(args: &FrameArgs) -> Result<serde_json::Value> {
    let frame = load_frame(&args.rgb, &args.depth, &args.intrinsics, args.depth_scale)?;
    let (w, h) = (frame.width() as usize, frame.height() as usize);
    let labels = load_labels(&args.labels, w, h)?;
    let gt: Option<Vec<serde_json::Value>> = match &args.gt {
        Some(p) => Some(serde_json::from_str(&read_text(p)?).map_err(|e| Error::InvalidArgument(format!("gt: {e}")))?),
        None => None,
    };
    let models: Option<serde_json::Value> = match &args.model_points {
        Some(p) => Some(serde_json::from_str(&read_text(p)?).map_err(|e| Error::InvalidArgument(format!("model points: {e}")))?),
        None => None,
    };
    let mut ids: Vec<u8> = labels.iter().copied().filter(|&l| l != 0).collect();
    ids.sort_unstable();
    ids.dedup();
    let mut rng = SplitMix64::new(args.seed);
    let mut objects = Vec::new();
    for id in ids {
        let raw = Mask::from_labels(w, h, &labels, id)?;
        if raw.count() < args.min_pixels {
            continue;
        }
        let mask = preprocess::postprocess(&raw);
        let bbox = preprocess::linemod_bbox(preprocess::linemod_mask_to_bbox(&mask), h, w);
        let crop = preprocess::crop_object(&frame, &mask, bbox)?;
        let valid = crop.valid_pixels();
        let choose = preprocess::choose_pixels(&valid, args.points, &mut rng)?;
        let crop_box = preprocess::BBox { rmin: 0, rmax: bbox.height(), cmin: 0, cmax: bbox.width() };
        // Back-project within the crop: shift the principal point into crop coordinates.
        let k = frame.intrinsics();
        let kc = crate::Intrinsics::new(k.fx, k.fy, k.cx - bbox.cmin as f64, k.cy - bbox.rmin as f64)?;
        let cloud = preprocess::backproject(&crop.depth, crop.width(), &kc, &crop_box, &choose, DepthConvention::Metres)?;
        let n = cloud.len() as f64;
        let centroid: Vec<f64> = (0..3).map(|a| cloud.iter().map(|p| p[a] as f64).sum::<f64>() / n).collect();
        let mut obj = json!({
            "obj_id": id,
            "mask_pixels": raw.count(),
            "mask_pixels_postprocessed": mask.count(),
            "box": bbox.to_array(),
            "valid_pixels": valid.len(),
            "points": cloud.len(),
            "cloud_centroid_m": centroid,
        });
        let entry = gt.as_ref().and_then(|g| g.iter().find(|e| e["obj_id"].as_u64() == Some(id as u64)));
        let model = models.as_ref().and_then(|m| m.get(id.to_string()));
        if let (Some(entry), Some(model)) = (entry, model) {
            let r: Vec<f64> = serde_json::from_value(entry["cam_R_m2c"].clone()).map_err(|e| Error::InvalidArgument(e.to_string()))?;
            let t: Vec<f64> = serde_json::from_value(entry["cam_t_m2c"].clone()).map_err(|e| Error::InvalidArgument(e.to_string()))?;
            if r.len() != 9 || t.len() != 3 {
                return Err(Error::InvalidArgument("gt pose must have 9 + 3 numbers".into()));
            }
            let pose = Pose::from_rotation(
                [[r[0], r[1], r[2]], [r[3], r[4], r[5]], [r[6], r[7], r[8]]],
                [t[0] / 1000.0, t[1] / 1000.0, t[2] / 1000.0],
            )?;
            let pts: Vec<[f64; 3]> = serde_json::from_value(model["points"].clone()).map_err(|e| Error::InvalidArgument(e.to_string()))?;
            let posed = metrics::transform_points(&pts, &pose);
            let cloud64: Vec<[f64; 3]> = cloud.iter().map(|p| p.map(|v| v as f64)).collect();
            let d = metrics::mean_nearest_distance(&cloud64, &posed)?;
            // The same on the raw (undilated) mask: the dilation reaches into neighbours' depth,
            // so only this one measures back-projection against the posed model.
            let raw_crop = preprocess::crop_object(&frame, &raw, bbox)?;
            let raw_choose = preprocess::choose_pixels(&raw_crop.valid_pixels(), args.points, &mut rng)?;
            let raw_cloud = preprocess::backproject(&raw_crop.depth, raw_crop.width(), &kc, &crop_box, &raw_choose, DepthConvention::Metres)?;
            let raw64: Vec<[f64; 3]> = raw_cloud.iter().map(|p| p.map(|v| v as f64)).collect();
            let d_raw = metrics::mean_nearest_distance(&raw64, &posed)?;
            obj["name"] = model["name"].clone();
            obj["cloud_to_gt_model_mm"] = json!((d * 1e4).round() / 10.0);
            obj["raw_mask_cloud_to_gt_model_mm"] = json!((d_raw * 1e4).round() / 10.0);
        }
        objects.push(obj);
    }
    Ok(json!({ "width": w, "height": h, "intrinsics": frame.intrinsics(), "objects": objects }))
}

/// The class table of a BOP models folder: ids from `models_info.json`, names from `names.json`
/// (else `obj_N`), diameters mm → m, symmetric when BOP lists symmetries.
pub fn bop_classes(objects: &Path) -> Result<Vec<crate::bundle::ClassInfo>> {
    let info: serde_json::Value = serde_json::from_str(&read_text(&objects.join("models_info.json"))?)
        .map_err(|e| Error::InvalidArgument(format!("models_info.json: {e}")))?;
    let names: serde_json::Value = read_text(&objects.join("names.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or(json!({}));
    let map = info.as_object().ok_or_else(|| Error::InvalidArgument("models_info.json is not an object".into()))?;
    let mut classes = Vec::new();
    for (id, v) in map {
        let obj_id: u32 = id.parse().map_err(|_| Error::InvalidArgument(format!("object id `{id}` is not a number")))?;
        if obj_id == 0 || obj_id > 255 {
            return Err(Error::InvalidArgument(format!("object id {obj_id} must be 1..=255 (it is a label value)")));
        }
        let diameter = v["diameter"].as_f64().ok_or_else(|| Error::InvalidArgument(format!("object {id}: no diameter")))? / 1000.0;
        let symmetric = v.get("symmetries_discrete").is_some() || v.get("symmetries_continuous").is_some();
        let name = names[id].as_str().map(str::to_string).unwrap_or_else(|| format!("obj_{obj_id}"));
        classes.push(crate::bundle::ClassInfo { obj_id, name, label: obj_id, diameter, symmetric });
    }
    classes.sort_by_key(|c| c.obj_id);
    Ok(classes)
}

fn init_bundle(args: &InitBundleArgs) -> Result<Vec<u8>> {
    use crate::bundle::{BundleBuilder, POSENET, REFINER, SEGNET};
    use crate::nn::{NetConfig, PoseNet, PoseRefineNet, SegNet};
    use burn::prelude::Device;
    let classes = bop_classes(&args.objects)?;
    let mut config = match args.preset.as_str() {
        "lite" => NetConfig::lite(),
        "reference" => NetConfig::reference(),
        other => return Err(Error::InvalidArgument(format!("unknown preset `{other}` (lite, reference)"))),
    };
    config.posenet.num_objects = classes.len();
    config.refiner.num_objects = classes.len();
    config.segnet.num_labels = classes.iter().map(|c| c.label as usize).max().unwrap_or(0) + 1;
    config.validate()?;
    let device = Device::flex();
    let posenet = PoseNet::new(&config.posenet, &device)?;
    let refiner = PoseRefineNet::new(&config.refiner, &device)?;
    let segnet = SegNet::new(&config.segnet, &device)?;
    let points = config.posenet.num_points;
    // Lite: SegNet at a quarter of the resolution (160×120 for VGA), masks upsampled.
    let downscale = if args.preset == "lite" { 4 } else { 1 };
    let mut b = BundleBuilder::new(config, classes.clone(), points, format!("untrained {} networks", args.preset))
        .segmentation_downscale(downscale)
        .section(SEGNET, &crate::weights::save_bytes(&segnet)?)?
        .section(POSENET, &crate::weights::save_bytes(&posenet)?)?
        .section(REFINER, &crate::weights::save_bytes(&refiner)?)?;
    for c in &classes {
        let path = args.objects.join(format!("obj_{:06}.ply", c.obj_id));
        if let Ok(bytes) = std::fs::read(&path) {
            let mesh = crate::mesh::Mesh::from_ply(&bytes)?.decimated(args.mesh_cell_mm).scaled(0.001);
            b = b.mesh(c.obj_id, &mesh)?;
        }
    }
    b.to_bytes()
}

/// `convert`: a reference checkpoint → burnpack. The object / label counts come from the head
/// shapes; every other width is the reference preset's. The load is strict (every key, shape).
fn convert_command(input: &Path, output: &Path, network: Option<&str>) -> Result<serde_json::Value> {
    use crate::nn::NetConfig;
    use crate::weights::{posenet_from_state_dict, refiner_from_state_dict, save_bytes, segnet_from_state_dict};
    let dict = crate::weights::pth::read_state_dict(input)?;
    let has = |key: &str| dict.tensors.contains_key(key);
    let detected = if has("conv11d.bias") {
        Some("segnet")
    } else if has("test.weight") {
        Some("posenet")
    } else if has("cnn.model.module.final.0.bias") {
        Some("densefusion")
    } else if has("conv3_t.bias") && has("feat.conv5.weight") {
        Some("refiner")
    } else {
        None
    };
    let network = network.or(detected).ok_or_else(|| {
        Error::InvalidWeights(format!("{}: not a known reference checkpoint: pass --network", input.display()))
    })?;
    let rows = |key: &str| {
        dict.tensors.get(key).and_then(|t| t.shape.first().copied()).ok_or_else(|| {
            Error::InvalidWeights(format!("{}: no `{key}`: not a {network} checkpoint", input.display()))
        })
    };
    let tensors = dict.len();
    let device = burn::prelude::Device::flex();
    let (bytes, config) = match network {
        "posenet" | "densefusion" => {
            let mut c = if network == "posenet" { NetConfig::reference() } else { NetConfig::reference_densefusion() }.posenet;
            c.num_objects = rows("conv4_c.bias")?;
            (save_bytes(&posenet_from_state_dict(dict, &c, &device)?)?, serde_json::to_value(&c))
        }
        "refiner" => {
            let mut c = NetConfig::reference().refiner;
            c.num_objects = rows("conv3_t.bias")? / 3;
            (save_bytes(&refiner_from_state_dict(dict, &c, &device)?)?, serde_json::to_value(&c))
        }
        "segnet" => {
            let mut c = NetConfig::reference().segnet;
            c.num_labels = rows("conv11d.bias")?;
            (save_bytes(&segnet_from_state_dict(dict, &c, &device)?)?, serde_json::to_value(&c))
        }
        other => {
            return Err(Error::InvalidArgument(format!(
                "unknown network `{other}` (posenet, densefusion, refiner, segnet)"
            )));
        }
    };
    let written = if output.extension().is_some_and(|e| e == "gz") {
        use std::io::Write;
        let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
        gz.write_all(&bytes).and_then(|_| gz.finish()).map_err(|e| Error::Io(format!("gzip: {e}")))?
    } else {
        bytes.clone()
    };
    std::fs::write(output, &written).map_err(|e| Error::Io(format!("{}: {e}", output.display())))?;
    Ok(json!({
        "network": network,
        "detected": detected,
        "input": input.display().to_string(),
        "output": output.display().to_string(),
        "tensors": tensors,
        "burnpack_bytes": bytes.len(),
        "file_bytes": written.len(),
        "config": config.map_err(|e| Error::InvalidArgument(e.to_string()))?,
    }))
}

fn run() -> Result<()> {
    let cli = Cli::parse();
    let out = match cli.command {
        Command::Preprocess(args) => preprocess_frame(&args)?,
        Command::InitBundle(args) => {
            let bytes = init_bundle(&args)?;
            std::fs::write(&args.out, &bytes).map_err(|e| Error::Io(format!("{}: {e}", args.out.display())))?;
            json!({ "bundle": args.out.display().to_string(), "bytes": bytes.len() })
        }
        Command::Render(args) => render_command(&args)?,
        Command::Train(args) => train_command(&args)?,
        Command::Eval(args) => eval_command(&args)?,
        Command::Estimate(args) => estimate_command(&args)?,
        Command::Convert { input, output, network } => convert_command(&input, &output, network.as_deref())?,
        Command::ExportSample { scene, image, out } => export_sample(&scene, image, &out)?,
        Command::ComposeBundle { base, segnet, refiner, no_refiner, f16, description, out } => {
            let bytes = compose_bundle(&base, segnet.as_deref(), refiner.as_deref(), no_refiner, f16, description.as_deref())?;
            std::fs::write(&out, &bytes).map_err(|e| Error::Io(format!("{}: {e}", out.display())))?;
            let b = crate::bundle::Bundle::from_bytes(&bytes)?;
            json!({ "bundle": out.display().to_string(), "bytes": bytes.len(), "sections": b.header.sections.iter().map(|s| json!({"name": s.name, "bytes": s.length})).collect::<Vec<_>>() })
        }
        Command::WidenSegnet { bundle, stages, in_channels, downscale, out } => {
            let bytes = widen_segnet(&bundle, &stages, in_channels, downscale)?;
            std::fs::write(&out, &bytes).map_err(|e| Error::Io(format!("{}: {e}", out.display())))?;
            let b = crate::bundle::Bundle::from_bytes(&bytes)?;
            let segnet = &b.header.config.segnet;
            json!({ "bundle": out.display().to_string(), "bytes": bytes.len(), "segnet_stages": segnet.stages, "segnet_in_channels": segnet.in_channels })
        }
        Command::CalibrateSegnet { bundle, data, offsets, frames, max_offset, objective, out } => {
            let base = read(&bundle)?;
            let (bytes, key, what) = match offsets {
                Some(offsets) => (crate::train::calibrate::apply_segnet_offsets(&base, &offsets)?, "offsets", json!(offsets)),
                None => {
                    let (bytes, calibration) = crate::train::calibrate::calibrate_segnet(&base, &data, frames, max_offset, objective.parse()?)?;
                    (bytes, "calibration", json!(calibration))
                }
            };
            std::fs::write(&out, &bytes).map_err(|e| Error::Io(format!("{}: {e}", out.display())))?;
            json!({ "bundle": out.display().to_string(), "bytes": bytes.len(), key: what })
        }
        Command::Sample { pose, segnet } => sample_command(&pose, segnet)?,
    };
    // A closed pipe (`| head`) is not an error worth a panic.
    let _ = std::io::Write::write_all(&mut std::io::stdout(), format!("{}\n", serde_json::to_string_pretty(&out).unwrap_or_default()).as_bytes());
    Ok(())
}

/// `sample`: with an embedded default model, the whole pipeline on every bundled sample
/// (`samples/index.json`), each pose scored against the sample's ground truth (ADD, ADD-S for
/// symmetric objects, pass = below 10 % of the diameter); without one, `preprocess` on
/// `samples/lmo-000003` with its ground truth.
fn sample_command(pose: &PoseArgs, segnet: bool) -> Result<serde_json::Value> {
    use crate::pipeline::{Estimator, ObjectMask, ProvidedMasks};
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("samples");
    let Some(model) = default_model() else {
        let dir = root.join("lmo-000003");
        let mut out = preprocess_frame(&FrameArgs {
            rgb: dir.join("rgb.png"),
            depth: dir.join("depth.png"),
            intrinsics: dir.join("camera.json"),
            depth_scale: None,
            labels: dir.join("label.png"),
            points: 500,
            min_pixels: 100,
            seed: 0,
            gt: Some(dir.join("scene_gt.json")),
            model_points: Some(root.join("lm_model_points.json")),
        })?;
        out["note"] = json!("this build has no default model (models/default.mfb): pre-processing only");
        return Ok(out);
    };
    let parse = |p: &Path| -> Result<serde_json::Value> {
        serde_json::from_str(&read_text(p)?).map_err(|e| Error::InvalidArgument(format!("{}: {e}", p.display())))
    };
    let bundle = crate::bundle::Bundle::from_bytes(model)?;
    let estimator = Estimator::from_bundle(&bundle, burn::prelude::Device::flex())?;
    let index = parse(&root.join("index.json"))?;
    let models = parse(&root.join("lm_model_points.json"))?;
    let mut out = Vec::new();
    for entry in index.as_array().into_iter().flatten() {
        let dir = root.join(entry["dir"].as_str().unwrap_or_default());
        let frame = load_frame(&dir.join("rgb.png"), &dir.join("depth.png"), &dir.join("camera.json"), None)?;
        let options = pose.options(crate::pipeline::EstimateOptions::default().refine_iterations);
        let annotated = entry["masks"].as_bool() == Some(true) && !segnet;
        let result = if annotated {
            let (w, h) = (frame.width() as usize, frame.height() as usize);
            let labels = load_labels(&dir.join("label.png"), w, h)?;
            let mut masks = Vec::new();
            for (class, c) in estimator.classes().iter().enumerate() {
                if c.obj_id < 256 && labels.contains(&(c.obj_id as u8)) {
                    masks.push(ObjectMask { class, mask: Mask::from_labels(w, h, &labels, c.obj_id as u8)? });
                }
            }
            estimator.estimate_poses_blocking(&frame, &ProvidedMasks(masks), &options)?
        } else {
            estimator.estimate_poses_blocking(&frame, &estimator.segmenter_for(&options)?, &options)?
        };
        let gt = parse(&dir.join("scene_gt.json"))?;
        let mut objects = Vec::new();
        let mut passed = 0;
        for g in gt.as_array().into_iter().flatten() {
            let id = g["obj_id"].as_u64().unwrap_or(0);
            let Some(model) = models.get(id.to_string()) else { continue };
            let r: Vec<f64> = serde_json::from_value(g["cam_R_m2c"].clone()).map_err(|e| Error::InvalidArgument(e.to_string()))?;
            let t: Vec<f64> = serde_json::from_value(g["cam_t_m2c"].clone()).map_err(|e| Error::InvalidArgument(e.to_string()))?;
            if r.len() != 9 || t.len() != 3 {
                return Err(Error::InvalidArgument("gt pose must have 9 + 3 numbers".into()));
            }
            let truth = Pose::from_rotation([[r[0], r[1], r[2]], [r[3], r[4], r[5]], [r[6], r[7], r[8]]], [t[0] / 1e3, t[1] / 1e3, t[2] / 1e3])?;
            let pts: Vec<[f64; 3]> = serde_json::from_value(model["points"].clone()).map_err(|e| Error::InvalidArgument(e.to_string()))?;
            let diameter = model["diameter_m"].as_f64().unwrap_or(f64::NAN);
            let name = model["name"].clone();
            match result.objects.iter().find(|o| o.obj_id as u64 == id) {
                Some(o) => {
                    let err = if model["symmetric"].as_bool() == Some(true) {
                        metrics::adds_est2gt(&pts, &truth, &o.pose)?.0
                    } else {
                        metrics::add(&pts, &truth, &o.pose)?
                    };
                    let pass = metrics::linemod_pass(err, diameter);
                    passed += pass as usize;
                    objects.push(json!({
                        "obj_id": id, "name": name, "confidence": o.confidence, "depth_fit": o.depth_fit.map(|f| (f * 1e3).round() / 1e3), "translation_m": o.pose.translation,
                        "error_mm": (err * 1e4).round() / 10.0, "threshold_mm": (diameter * 1e4).round() / 100.0, "pass": pass,
                    }));
                }
                None => objects.push(json!({ "obj_id": id, "name": name, "found": false, "pass": false })),
            }
        }
        out.push(json!({
            "sample": entry["dir"], "name": entry["name"], "masks": if annotated { "annotated" } else { "SegNet" },
            "passed": format!("{passed}/{}", objects.len()), "total_ms": (result.total_ms * 10.0).round() / 10.0, "objects": objects,
        }));
    }
    Ok(json!({ "model": bundle.header.description, "samples": out }))
}

/// See [`Command::ComposeBundle`].
pub fn compose_bundle(base: &Path, segnet: Option<&Path>, refiner: Option<&Path>, no_refiner: bool, f16: bool, description: Option<&str>) -> Result<Vec<u8>> {
    use crate::bundle::{Bundle, BundleBuilder, POSENET, REFINER, SEGNET};
    let network = |name: &str, data: &[u8]| -> Result<Vec<u8>> {
        match (f16, name) {
            (true, SEGNET | POSENET | REFINER) => crate::weights::to_half_bytes(data),
            _ => Ok(data.to_vec()),
        }
    };
    let base = Bundle::from_bytes(&read(base)?)?;
    let load = |p: &Path, what: &str| -> Result<Bundle> {
        let b = Bundle::from_bytes(&read(p)?)?;
        if b.header.classes != base.header.classes {
            return Err(Error::InvalidArgument(format!("{}: its classes differ from the base bundle's", p.display())));
        }
        // A SegNet brings its own config (it may be wider, or take normals too); a refiner must
        // fit the PoseNet.
        if what == REFINER && b.header.config.refiner != base.header.config.refiner {
            return Err(Error::InvalidArgument(format!("{}: its {what} config differs from the base bundle's", p.display())));
        }
        Ok(b)
    };
    let seg = segnet.map(|p| load(p, SEGNET)).transpose()?;
    let refi = refiner.map(|p| load(p, REFINER)).transpose()?;
    let h = &base.header;
    let downscale = seg.as_ref().map_or(h.segmentation_downscale, |s| s.header.segmentation_downscale);
    let mut config = h.config.clone();
    if let Some(seg) = &seg {
        config.segnet = seg.header.config.segnet.clone();
    }
    let mut builder = BundleBuilder::new(config, h.classes.clone(), h.num_points, description.unwrap_or(&h.description))
        .segmentation_downscale(downscale);
    for s in &h.sections {
        let from = match s.name.as_str() {
            SEGNET => seg.as_ref().unwrap_or(&base),
            REFINER if no_refiner => continue,
            REFINER => refi.as_ref().unwrap_or(&base),
            _ => &base,
        };
        let data = from.section(&s.name).ok_or_else(|| Error::InvalidWeights(format!("bundle has no {} section", s.name)))?;
        builder = builder.section(&s.name, &network(&s.name, data)?)?;
    }
    if let (Some(r), false) = (&refi, h.sections.iter().any(|s| s.name == REFINER)) {
        let data = r.section(REFINER).ok_or_else(|| Error::InvalidWeights("refiner bundle has no refiner".into()))?;
        builder = builder.section(REFINER, &network(REFINER, data)?)?;
    }
    builder.to_bytes()
}

/// See [`Command::WidenSegnet`].
pub fn widen_segnet(bundle: &Path, stages: &[usize], in_channels: Option<usize>, downscale: Option<usize>) -> Result<Vec<u8>> {
    use crate::bundle::{Bundle, BundleBuilder, SEGNET};
    use crate::nn::SegNet;
    use burn::prelude::Device;
    let base = Bundle::from_bytes(&read(bundle)?)?;
    let h = &base.header;
    let stages: [usize; 5] = match stages {
        [] => h.config.segnet.stages,
        _ => stages.try_into().map_err(|_| Error::InvalidArgument(format!("--stages takes five widths, got {}", stages.len())))?,
    };
    let in_channels = in_channels.unwrap_or(h.config.segnet.in_channels);
    let mut config = h.config.clone();
    config.segnet.stages = stages;
    config.segnet.in_channels = in_channels;
    config.validate()?;
    let bytes = base.section(SEGNET).ok_or_else(|| Error::InvalidWeights("bundle has no SegNet".into()))?;
    let device = Device::flex();
    let segnet = crate::weights::load_bytes(SegNet::new(&h.config.segnet, &device)?, bytes)?;
    let wide = segnet.widened(stages, &device)?.with_input_channels(in_channels, &device)?;
    let factor = downscale.unwrap_or(h.segmentation_downscale);
    if !(1..=crate::bundle::MAX_SEGMENTATION_DOWNSCALE).contains(&factor) {
        return Err(Error::InvalidArgument(format!("--downscale must be 1 to {}, got {factor}", crate::bundle::MAX_SEGMENTATION_DOWNSCALE)));
    }
    let description = match downscale {
        Some(f) => format!("{} (SegNet widened to {stages:?}, input downscale {f})", h.description),
        None => format!("{} (SegNet widened to {stages:?})", h.description),
    };
    let description = if in_channels == h.config.segnet.in_channels {
        description
    } else {
        format!("{description} (SegNet input {in_channels} channels)")
    };
    let mut builder = BundleBuilder::new(config, h.classes.clone(), h.num_points, &description).segmentation_downscale(factor);
    for s in &h.sections {
        let data = match s.name.as_str() {
            SEGNET => crate::weights::save_bytes(&wide)?,
            _ => base.section(&s.name).ok_or_else(|| Error::InvalidWeights(format!("bundle has no {} section", s.name)))?.to_vec(),
        };
        builder = builder.section(&s.name, &data)?;
    }
    builder.to_bytes()
}

fn export_sample(scene: &Path, image: u32, out: &Path) -> Result<serde_json::Value> {
    let json = |name: &str| -> Result<serde_json::Value> {
        let p = scene.join(name);
        serde_json::from_str(&read_text(&p)?).map_err(|e| Error::InvalidArgument(format!("{}: {e}", p.display())))
    };
    let key = image.to_string();
    let camera = json("scene_camera.json")?;
    let camera = camera.get(&key).ok_or_else(|| Error::InvalidArgument(format!("image {image} not in scene_camera.json")))?;
    let gt = json("scene_gt.json")?;
    let gt = gt.get(&key).ok_or_else(|| Error::InvalidArgument(format!("image {image} not in scene_gt.json")))?;
    std::fs::create_dir_all(out).map_err(|e| Error::Io(format!("{}: {e}", out.display())))?;
    for (from, to) in [("rgb", "rgb.png"), ("depth", "depth.png"), ("label", "label.png")] {
        let src = scene.join(from).join(format!("{image:06}.png"));
        std::fs::copy(&src, out.join(to)).map_err(|e| Error::Io(format!("{}: {e}", src.display())))?;
    }
    let cam = json!({ "cam_K": camera.get("cam_K"), "depth_scale": camera.get("depth_scale").cloned().unwrap_or(json!(1.0)) });
    let write = |name: &str, v: &serde_json::Value| -> Result<()> {
        let p = out.join(name);
        std::fs::write(&p, serde_json::to_string(v).unwrap_or_default()).map_err(|e| Error::Io(format!("{}: {e}", p.display())))
    };
    write("camera.json", &cam)?;
    write("scene_gt.json", gt)?;
    Ok(json!({ "sample": out.display().to_string(), "objects": gt.as_array().map_or(0, |a| a.len()) }))
}

/// Runs the CLI on the process arguments; exits with status 2 and a typed message on error.
pub fn main() {
    if let Err(e) = run() {
        eprintln!("error [{}]: {e}", e.code());
        std::process::exit(2);
    }
}

/// Arguments of `render` (see `crate::data::render`).
#[derive(clap::Args)]
struct RenderArgs {
    /// Folder of `obj_NNNNNN.ply` models in mm (with `models_info.json`, `names.json` if present).
    #[arg(long)]
    objects: PathBuf,
    /// Output dataset root (gets `models/`, `camera.json` and `SPLIT/SCENE/...`).
    #[arg(long)]
    out: PathBuf,
    #[arg(long, default_value_t = 1)]
    scenes: usize,
    #[arg(long, default_value_t = 10)]
    images_per_scene: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[arg(long, default_value_t = 640)]
    width: u32,
    #[arg(long, default_value_t = 480)]
    height: u32,
    #[arg(long, default_value_t = 572.4114)]
    fx: f64,
    #[arg(long, default_value_t = 573.57043)]
    fy: f64,
    #[arg(long, default_value_t = 325.2611)]
    cx: f64,
    #[arg(long, default_value_t = 242.04899)]
    cy: f64,
    /// Folder of background photos (PNG/JPEG, subfolders included); procedural backgrounds otherwise.
    #[arg(long)]
    backgrounds: Option<PathBuf>,
    /// Folder of distractor models (BOP PLYs + models_info.json, e.g. ../shared/objects/hope):
    /// placed among the objects, rendered, but not annotated (labelled background).
    #[arg(long)]
    distractors: Option<PathBuf>,
    #[arg(long, default_value_t = 2)]
    min_distractors: usize,
    #[arg(long, default_value_t = 6)]
    max_distractors: usize,
    /// Only these object ids (comma-separated).
    #[arg(long, value_delimiter = ',')]
    ids: Option<Vec<u32>>,
    #[arg(long, default_value_t = 3)]
    min_objects: usize,
    #[arg(long, default_value_t = 8)]
    max_objects: usize,
    /// BOP split folder name.
    #[arg(long, default_value = "train_synt")]
    split: String,
    /// No depth noise and no RGB augmentation (exact depth).
    #[arg(long)]
    clean: bool,
    /// Exact depth (no sensor noise model) but augmented RGB.
    #[arg(long)]
    no_depth_noise: bool,
    /// No blur or pixel noise on RGB.
    #[arg(long)]
    no_rgb_augment: bool,
    /// No table: only the objects have depth (like lmo-dev).
    #[arg(long)]
    no_plane: bool,
    /// Worker threads (0 = all cores).
    #[arg(long, default_value_t = 0)]
    threads: usize,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

fn render_command(a: &RenderArgs) -> Result<serde_json::Value> {
    use crate::data::render::{RenderConfig, render_dataset};
    let models = crate::data::models::load_models(&a.objects, a.ids.as_deref())?;
    let mut cfg = RenderConfig {
        width: a.width,
        height: a.height,
        intrinsics: crate::Intrinsics::new(a.fx, a.fy, a.cx, a.cy)?,
        scenes: a.scenes,
        images_per_scene: a.images_per_scene,
        seed: a.seed,
        split: a.split.clone(),
        objects_per_image: (a.min_objects, a.max_objects),
        distractors_per_image: (a.min_distractors, a.max_distractors),
        ground_plane: !a.no_plane,
        depth_noise: !a.no_depth_noise,
        rgb_augment: !a.no_rgb_augment,
        threads: a.threads,
        ..RenderConfig::default()
    };
    if a.clean {
        cfg = cfg.clean();
    }
    let distractors = match &a.distractors {
        Some(dir) => crate::data::models::load_models(dir, None)?,
        None => Vec::new(),
    };
    let stats = render_dataset(&models, &distractors, Some(&a.objects), a.backgrounds.as_deref(), &a.out, &cfg, !a.quiet)?;
    Ok(json!({
        "images": stats.images,
        "seconds": stats.seconds,
        "images_per_second": stats.images_per_second(),
        "split_dir": stats.split_dir,
        "objects": models.iter().map(|m| m.obj_id).collect::<Vec<_>>(),
        "distractors": distractors.len(),
    }))
}

#[derive(clap::Args)]
struct EstimateArgs {
    /// 8-bit RGB(A) PNG or JPEG.
    #[arg(long)]
    rgb: PathBuf,
    /// 16-bit depth PNG.
    #[arg(long)]
    depth: PathBuf,
    /// Intrinsics JSON: {fx, fy, cx, cy}, {K: [9]}, {cam_K: [9]} or a BOP scene_camera.json.
    #[arg(long)]
    intrinsics: PathBuf,
    /// Metres per depth unit (default: the BOP `depth_scale` of the intrinsics file ÷ 1000, else 0.001).
    #[arg(long)]
    depth_scale: Option<f32>,
    /// Model bundle (default: the embedded default model).
    #[arg(long)]
    model: Option<PathBuf>,
    /// Your own segmentation: a label image whose pixel values are object ids (skips SegNet).
    #[arg(long)]
    masks: Option<PathBuf>,
    /// Refiner iterations (0 = off).
    #[arg(long, default_value_t = 2)]
    refine: usize,
    #[command(flatten)]
    pose: PoseArgs,
    /// Write the RGB with the posed models' outlines drawn over it.
    #[arg(long)]
    overlay: Option<PathBuf>,
}

/// The estimate options beyond the paper's pipeline, shared by `sample`, `eval` and `estimate`.
#[derive(clap::Args)]
struct PoseArgs {
    /// Depth-ICP iterations after the networks (0 = off, the paper's pipeline).
    #[arg(long, default_value_t = 0)]
    icp: usize,
    /// How PoseNet's per-point predictions become one pose: `most-confident` (the paper's rule)
    /// or `mean` (confidence-weighted mean over all points, not part of MaskedFusion).
    #[arg(long, default_value = "most-confident", value_parser = parse_vote)]
    vote: crate::pipeline::PoseVote,
    /// Pose hypotheses told apart by their fit to the depth (1 = off, the paper's pipeline; each
    /// is polished by the ICP first when `--icp` > 0). Not part of MaskedFusion.
    #[arg(long, default_value_t = 1)]
    hypotheses: usize,
    /// Turns tried per principal axis of the object (0 = off, the paper's pipeline; 2 = the
    /// half-turns, 4 = quarter turns too, up to 12): the chosen pose is also tried turned by each
    /// step about each axis (a short ICP each when `--icp` > 0, the full ICP for the best); a
    /// turn that fits the depth clearly better wins. Not part of MaskedFusion.
    #[arg(long, default_value_t = 0)]
    turns: usize,
    /// The half-turns alone: `--turns 2`.
    #[arg(long, conflicts_with = "turns")]
    flips: bool,
    /// SegNet masks: SegNet also sees the frame mirrored and averages its logits over both
    /// (test-time augmentation, twice the segmentation work).
    #[arg(long)]
    segnet_flip: bool,
    /// SegNet masks: labelled pixels off the table, grouped into depth-connected blobs, each
    /// blob owned by one class (the qualifying class whose posed model best fits its depth; a
    /// blob larger than its class split by that class's posed model) and each class owning
    /// one blob (its other blobs go to a class that has none and fits, or to none); blobs of
    /// unlabelled pixels off the table go to a class that has none when it fits them well. Not
    /// part of MaskedFusion.
    #[arg(long)]
    segnet_blobs: bool,
    /// SegNet masks: each mask also gains the unlabelled pixels that continue its surface in
    /// depth, off the frame's support plane and within the object's size. Not part of
    /// MaskedFusion.
    #[arg(long)]
    segnet_grow: bool,
    /// Poses whose fit to the depth (−1..1, the pose's `depth_fit`) is below this are dropped
    /// (off by default). Needs the model's meshes. Not part of MaskedFusion.
    #[arg(long, allow_hyphen_values = true)]
    min_depth_fit: Option<f64>,
    /// Masks with fewer pixels are not posed (the SDK's `minPixels`).
    #[arg(long, default_value_t = crate::pipeline::EstimateOptions::default().min_pixels)]
    min_pixels: usize,
}

impl PoseArgs {
    fn options(&self, refine_iterations: usize) -> crate::pipeline::EstimateOptions {
        crate::pipeline::EstimateOptions {
            refine_iterations,
            icp_iterations: self.icp,
            pose_vote: self.vote,
            pose_hypotheses: self.hypotheses,
            pose_turns: self.turns,
            pose_flips: self.flips,
            segnet_flip: self.segnet_flip,
            segnet_blobs: self.segnet_blobs,
            segnet_grow: self.segnet_grow,
            min_depth_fit: self.min_depth_fit,
            min_pixels: self.min_pixels,
            ..Default::default()
        }
    }
}

/// `--vote`'s value, spelled as in the SDK's `poseVote`.
fn parse_vote(text: &str) -> std::result::Result<crate::pipeline::PoseVote, String> {
    serde_json::from_value(serde_json::Value::String(text.into()))
        .map_err(|_| format!("`{text}` is not a pose vote (known: most-confident, mean)"))
}

/// The embedded default model, when this build has one (`models/default.mfb`).
fn default_model() -> Option<&'static [u8]> {
    #[cfg(mf_default_model)]
    {
        Some(include_bytes!(concat!(env!("CARGO_MANIFEST_DIR"), "/models/default.mfb")))
    }
    #[cfg(not(mf_default_model))]
    {
        None
    }
}

fn estimate_command(a: &EstimateArgs) -> Result<serde_json::Value> {
    use crate::pipeline::{Estimator, ObjectMask, ProvidedMasks};
    let bytes = match &a.model {
        Some(p) => read(p)?,
        None => default_model()
            .ok_or_else(|| Error::InvalidArgument("this build has no embedded default model: pass --model BUNDLE".into()))?
            .to_vec(),
    };
    let bundle = crate::bundle::Bundle::from_bytes(&bytes)?;
    let frame = load_frame(&a.rgb, &a.depth, &a.intrinsics, a.depth_scale)?;
    let estimator = Estimator::from_bundle(&bundle, burn::prelude::Device::flex())?;
    let options = a.pose.options(a.refine);
    let result = match &a.masks {
        Some(p) => {
            let (w, h) = (frame.width() as usize, frame.height() as usize);
            let labels = load_labels(p, w, h)?;
            let mut masks = Vec::new();
            for (class, c) in estimator.classes().iter().enumerate() {
                if c.obj_id < 256 && labels.contains(&(c.obj_id as u8)) {
                    masks.push(ObjectMask { class, mask: Mask::from_labels(w, h, &labels, c.obj_id as u8)? });
                }
            }
            estimator.estimate_poses_blocking(&frame, &ProvidedMasks(masks), &options)?
        }
        None => estimator.estimate_poses_blocking(&frame, &estimator.segmenter_for(&options)?, &options)?,
    };
    if let Some(p) = &a.overlay {
        overlay(&frame, &bundle, &result, p)?;
    }
    serde_json::to_value(&result).map_err(|e| Error::InvalidArgument(e.to_string()))
}

/// Draws every posed display mesh over the RGB frame: a tinted silhouette with a coloured outline.
fn overlay(frame: &RgbdFrame, bundle: &crate::bundle::Bundle, result: &crate::pipeline::FrameResult, path: &Path) -> Result<()> {
    use crate::data::render::raster::{GBuffer, NO_INSTANCE, draw_mesh};
    const COLOURS: [[u8; 3]; 8] =
        [[230, 25, 75], [60, 180, 75], [255, 225, 25], [0, 130, 200], [245, 130, 48], [145, 30, 180], [70, 240, 240], [240, 50, 230]];
    let (w, h) = (frame.width() as usize, frame.height() as usize);
    let mut gb = GBuffer::new(w, h);
    for (i, o) in result.objects.iter().enumerate() {
        let Some(mesh) = bundle.mesh(o.obj_id) else { continue };
        let mesh = mesh?;
        let verts: Vec<[f64; 3]> = mesh.vertices.iter().map(|v| o.pose.transform_point(v.map(f64::from))).collect();
        draw_mesh(&mut gb, frame.intrinsics(), 0.01, i as u16 + 1, &verts, &mesh.faces);
    }
    let mut img = frame.rgb().data.clone();
    for r in 0..h {
        for c in 0..w {
            let id = gb.instance[r * w + c];
            if id == NO_INSTANCE {
                continue;
            }
            let edge = [(0i64, 1i64), (1, 0), (0, -1), (-1, 0)].iter().any(|(dr, dc)| {
                let (rr, cc) = (r as i64 + dr, c as i64 + dc);
                rr < 0 || cc < 0 || rr >= h as i64 || cc >= w as i64 || gb.instance[rr as usize * w + cc as usize] != id
            });
            let colour = COLOURS[(id as usize - 1) % COLOURS.len()];
            let i = (r * w + c) * 3;
            for k in 0..3 {
                img[i + k] = if edge { colour[k] } else { ((img[i + k] as u16 * 3 + colour[k] as u16) / 4) as u8 };
            }
        }
    }
    image::RgbImage::from_raw(w as u32, h as u32, img)
        .ok_or_else(|| Error::SizeMismatch("overlay buffer".into()))?
        .save(path)
        .map_err(|e| Error::Io(format!("{}: {e}", path.display())))
}
