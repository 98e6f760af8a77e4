//! The synthetic training-data renderer: seeded, deterministic, CPU-only, writing BOP scenes
//! (see [`writer`] for the files) that [`crate::data::bop::BopScene`] reads back.
//!
//! Per scene, 3–8 distinct objects rest on a textured table in random stable poses (a face of
//! their bounding box down, random yaw, non-overlapping footprints); per image a camera looks at
//! them from a random elevation, azimuth and distance (0.5–1.5 m), so objects occlude each other
//! and get truncated at the border. Shading is Gouraud-interpolated Lambert + Blinn–Phong of the
//! vertex colours under 1–3 point lights of a random colour temperature, plus ambient light and
//! soft contact shadows. Depth goes through a sensor model ([`sensor`]).
//!
//! Determinism: every scene and image draws from its own random stream derived from
//! `(seed, scene, image)`, so the output bytes depend on the seed only — not on the number of
//! threads or the order in which they finish.

pub mod model;
pub mod raster;
pub mod scene;
pub mod sensor;
pub mod texture;
pub mod view;
pub mod writer;

use crate::camera::Intrinsics;
use crate::data::models::{ModelInfo, ObjectModel, models_info_json};
use crate::data::progress::Progress;
use crate::data::rng::Rng;
use crate::error::{Error, Result};
use crate::frame::RgbImage;
use model::PreparedModel;
use sensor::DepthNoise;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};

/// The LineMOD camera, the renderer's default.
pub const DEFAULT_INTRINSICS: Intrinsics = crate::data::linemod::LINEMOD_INTRINSICS;

/// Everything that shapes a rendered dataset. Ranges are `(min, max)`.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderConfig {
    pub width: u32,
    pub height: u32,
    pub intrinsics: Intrinsics,
    pub scenes: usize,
    pub images_per_scene: usize,
    pub seed: u64,
    /// Split folder under the output root (BOP: `SPLIT/SCENE`).
    pub split: String,
    /// Distinct objects per scene (capped by the number of models).
    pub objects_per_image: (usize, usize),
    /// Unannotated distractor objects per scene (drawn with repetition), when distractor models
    /// are given.
    pub distractors_per_image: (usize, usize),
    /// Camera distance to the look-at point, metres.
    pub camera_distance: (f64, f64),
    /// Camera elevation above the plane, degrees.
    pub elevation_deg: (f64, f64),
    /// Standard deviation of the camera roll, degrees.
    pub roll_deg: f64,
    /// Look-at jitter as a fraction of the layout's radius (larger → more truncation).
    pub target_jitter: f64,
    pub lights: (usize, usize),
    /// Colour temperature of the lights, kelvin.
    pub colour_temperature: (f64, f64),
    /// Draw the textured table (z = 0); without it only the objects have depth.
    pub ground_plane: bool,
    pub depth_noise: bool,
    pub noise: DepthNoise,
    /// Random blur and pixel noise on RGB.
    pub rgb_augment: bool,
    /// Near and far limits of the depth range, metres (lmo-dev was rendered with znear 50 mm).
    pub near: f64,
    pub far: f64,
    /// Worker threads (0 = all cores).
    pub threads: usize,
}

impl Default for RenderConfig {
    fn default() -> Self {
        Self {
            width: 640,
            height: 480,
            intrinsics: DEFAULT_INTRINSICS,
            scenes: 1,
            images_per_scene: 10,
            seed: 0,
            split: "train_synt".into(),
            objects_per_image: (3, 8),
            distractors_per_image: (2, 6),
            camera_distance: (0.5, 1.5),
            elevation_deg: (15.0, 80.0),
            roll_deg: 5.0,
            target_jitter: 0.5,
            lights: (1, 3),
            colour_temperature: (2700.0, 8000.0),
            ground_plane: true,
            depth_noise: true,
            noise: DepthNoise::default(),
            rgb_augment: true,
            near: 0.05,
            far: 10.0,
            threads: 0,
        }
    }
}

impl RenderConfig {
    /// Noise-free output (exact depth, no RGB augmentation): for checks and ablations.
    pub fn clean(mut self) -> Self {
        self.depth_noise = false;
        self.rgb_augment = false;
        self
    }

    pub fn validate(&self) -> Result<()> {
        self.intrinsics.validate()?;
        let bad = |m: &str| Err(Error::InvalidArgument(format!("render: {m}")));
        if self.width == 0 || self.height == 0 || self.width > crate::frame::MAX_SIDE || self.height > crate::frame::MAX_SIDE {
            return bad("image size out of range");
        }
        if self.scenes == 0 || self.images_per_scene == 0 {
            return bad("need at least one scene and one image per scene");
        }
        if self.scenes > 999_999 || self.images_per_scene > 999_999 {
            return bad("scene and image ids have 6 digits");
        }
        if self.objects_per_image.0 == 0 || self.objects_per_image.0 > self.objects_per_image.1 {
            return bad("objects per image must be 1 ≤ min ≤ max");
        }
        if self.distractors_per_image.0 > self.distractors_per_image.1 {
            return bad("distractors per image must be min ≤ max");
        }
        let range_ok = |r: (f64, f64)| r.0.is_finite() && r.1.is_finite() && r.0 <= r.1;
        if !range_ok(self.camera_distance) || self.camera_distance.0 <= 0.0 {
            return bad("camera distance must be a positive range");
        }
        if !range_ok(self.elevation_deg) || self.elevation_deg.0 <= 0.0 || self.elevation_deg.1 >= 90.0 {
            return bad("elevation must lie in (0°, 90°)");
        }
        if self.lights.0 > self.lights.1 || !range_ok(self.colour_temperature) {
            return bad("light count and colour temperature must be ranges");
        }
        if !(self.near > 0.0 && self.far > self.near) {
            return bad("need 0 < near < far");
        }
        if self.split.is_empty() || self.split.contains(['/', '\\']) || self.split == ".." {
            return bad("split must be a plain folder name");
        }
        Ok(())
    }
}

/// What a run produced.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderStats {
    pub images: usize,
    pub seconds: f64,
    /// The split folder holding the scenes.
    pub split_dir: PathBuf,
}

impl RenderStats {
    pub fn images_per_second(&self) -> f64 {
        if self.seconds > 0.0 { self.images as f64 / self.seconds } else { 0.0 }
    }
}

/// Longest side kept for background photos (larger ones are box-downscaled on load).
const MAX_BACKGROUND_SIDE: u32 = 1280;
/// Background photos kept in memory (the first ones by file name).
const MAX_BACKGROUNDS: usize = 300;

/// The PNG/JPEG files under `dir`, its subfolders included.
fn photo_paths(dir: &Path, out: &mut Vec<PathBuf>) -> Result<()> {
    for entry in std::fs::read_dir(dir).map_err(|e| Error::Io(format!("{}: {e}", dir.display())))? {
        let p = entry.map_err(|e| Error::Io(format!("{}: {e}", dir.display())))?.path();
        if p.is_dir() {
            photo_paths(&p, out)?;
        } else {
            let ext = p.extension().map(|e| e.to_string_lossy().to_ascii_lowercase()).unwrap_or_default();
            if matches!(ext.as_str(), "png" | "jpg" | "jpeg") {
                out.push(p);
            }
        }
    }
    Ok(())
}

/// Loads the PNG/JPEG photos under `dir`, subfolders included (sorted by path, for determinism).
pub fn load_backgrounds(dir: &Path) -> Result<Vec<Arc<RgbImage>>> {
    let mut paths = Vec::new();
    photo_paths(dir, &mut paths)?;
    paths.sort();
    paths.truncate(MAX_BACKGROUNDS);
    if paths.is_empty() {
        return Err(Error::Io(format!("{}: no .png/.jpg backgrounds", dir.display())));
    }
    let mut out = Vec::new();
    for p in paths {
        let img = RgbImage::decode(&crate::data::read_bytes(&p)?).map_err(|e| Error::InvalidImage(format!("{}: {e}", p.display())))?;
        out.push(Arc::new(shrink(img, MAX_BACKGROUND_SIDE)));
    }
    Ok(out)
}

/// Box-downscales by an integer factor until the longest side is at most `max_side`.
fn shrink(img: RgbImage, max_side: u32) -> RgbImage {
    let f = img.width.max(img.height).div_ceil(max_side).max(1);
    if f == 1 {
        return img;
    }
    let (w, h) = (img.width / f, img.height / f);
    let mut data = Vec::with_capacity((w * h * 3) as usize);
    for y in 0..h {
        for x in 0..w {
            for c in 0..3 {
                let mut s = 0u32;
                for dy in 0..f {
                    for dx in 0..f {
                        s += img.data[(((y * f + dy) * img.width + x * f + dx) * 3 + c) as usize] as u32;
                    }
                }
                data.push((s / (f * f)) as u8);
            }
        }
    }
    RgbImage { width: w, height: h, data }
}

/// Writes `OUT/models/` (models_info.json, the PLYs copied from `models_dir` when given,
/// names.json) and `OUT/camera.json`.
fn write_dataset_files(out: &Path, models: &[ObjectModel], models_dir: Option<&Path>, cfg: &RenderConfig) -> Result<()> {
    let mdir = out.join("models");
    std::fs::create_dir_all(&mdir).map_err(|e| Error::Io(format!("{}: {e}", mdir.display())))?;
    let infos: BTreeMap<u32, ModelInfo> = models.iter().map(|m| (m.obj_id, m.info.clone())).collect();
    let p = mdir.join("models_info.json");
    std::fs::write(&p, models_info_json(&infos)).map_err(|e| Error::Io(format!("{}: {e}", p.display())))?;
    if let Some(src) = models_dir {
        for m in models {
            let name = format!("obj_{:06}.ply", m.obj_id);
            let (from, to) = (src.join(&name), mdir.join(&name));
            if from.is_file() && from.canonicalize().ok() != to.canonicalize().ok() {
                std::fs::copy(&from, &to).map_err(|e| Error::Io(format!("{}: {e}", to.display())))?;
            }
        }
    }
    let names: Vec<String> = models.iter().filter_map(|m| m.name.as_ref().map(|n| format!("  \"{}\": {:?}", m.obj_id, n))).collect();
    if !names.is_empty() {
        let p = mdir.join("names.json");
        std::fs::write(&p, format!("{{\n{}\n}}\n", names.join(",\n"))).map_err(|e| Error::Io(format!("{}: {e}", p.display())))?;
    }
    writer::write_camera_json(&out.join("camera.json"), &cfg.intrinsics, cfg.width, cfg.height)
}

/// Random streams: one per scene layout, one per image's view, one per image's noise.
fn layout_rng(seed: u64, scene: usize) -> Rng {
    Rng::derive(seed, &[scene as u64, 0])
}
fn view_rng(seed: u64, scene: usize, image: usize) -> Rng {
    Rng::derive(seed, &[scene as u64, 1, image as u64])
}
fn noise_rng(seed: u64, scene: usize, image: usize) -> Rng {
    Rng::derive(seed, &[scene as u64, 2, image as u64])
}

/// Lays out scene `scene` (the same for a given seed whatever else is rendered).
pub fn scene_layout(models: &[PreparedModel], cfg: &RenderConfig, backgrounds: &[Arc<RgbImage>], scene: usize) -> scene::SceneLayout {
    scene::sample_layout(models, cfg, backgrounds, &mut layout_rng(cfg.seed, scene))
}

/// Renders image `image` of scene `scene` in memory (what [`render_dataset`] writes).
pub fn render_image(
    models: &[PreparedModel],
    layout: &scene::SceneLayout,
    backgrounds: &[Arc<RgbImage>],
    cfg: &RenderConfig,
    scene: usize,
    image: usize,
) -> view::RenderedView {
    let v = scene::sample_view(layout, cfg, backgrounds, &mut view_rng(cfg.seed, scene, image));
    view::render_view(models, layout, &v, cfg, &mut noise_rng(cfg.seed, scene, image))
}

/// Renders `cfg.scenes × cfg.images_per_scene` images of `models` into `out` (BOP layout, see
/// [`writer`]), with a progress bar on stderr when `show_progress`. `distractors` are placed among
/// the objects (`cfg.distractors_per_image`) but not annotated: they occlude and have depth, and
/// their pixels are labelled background. `models_dir` is copied into `OUT/models/` when given;
/// `backgrounds` is a folder of photos to draw backgrounds from.
pub fn render_dataset(
    models: &[ObjectModel],
    distractors: &[ObjectModel],
    models_dir: Option<&Path>,
    backgrounds: Option<&Path>,
    out: &Path,
    cfg: &RenderConfig,
    show_progress: bool,
) -> Result<RenderStats> {
    cfg.validate()?;
    if models.is_empty() {
        return Err(Error::InvalidArgument("render: no object models".into()));
    }
    let mut ids: Vec<u32> = models.iter().map(|m| m.obj_id).collect();
    ids.sort_unstable();
    if ids.windows(2).any(|w| w[0] == w[1]) || ids.iter().any(|&i| i == 0 || i >= u16::MAX as u32) {
        return Err(Error::InvalidArgument("render: object ids must be distinct and in 1..65535".into()));
    }
    let mut prepared = models.iter().map(PreparedModel::new).collect::<Result<Vec<_>>>()?;
    for d in distractors {
        prepared.push(PreparedModel { obj_id: 0, ..PreparedModel::new(d)? });
    }
    let backgrounds = match backgrounds {
        Some(dir) => load_backgrounds(dir)?,
        None => Vec::new(),
    };
    write_dataset_files(out, models, models_dir, cfg)?;
    let split_dir = out.join(&cfg.split);
    let layouts: Vec<scene::SceneLayout> = (0..cfg.scenes).map(|s| scene_layout(&prepared, cfg, &backgrounds, s)).collect();
    for s in 0..cfg.scenes {
        writer::create_scene_dirs(&split_dir.join(format!("{s:06}")))?;
    }

    let total = cfg.scenes * cfg.images_per_scene;
    let threads = if cfg.threads > 0 { cfg.threads } else { std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1) };
    let next = AtomicUsize::new(0);
    let failed = AtomicBool::new(false);
    let first_error: Mutex<Option<Error>> = Mutex::new(None);
    let records: Vec<Mutex<Vec<Option<writer::ViewRecord>>>> =
        (0..cfg.scenes).map(|_| Mutex::new(vec![None; cfg.images_per_scene])).collect();
    let remaining: Vec<AtomicUsize> = (0..cfg.scenes).map(|_| AtomicUsize::new(cfg.images_per_scene)).collect();
    let progress = Mutex::new(Progress::new("render", total as u64, show_progress));
    let start = std::time::Instant::now();

    let work = |job: usize| -> Result<()> {
        let (s, i) = (job / cfg.images_per_scene, job % cfg.images_per_scene);
        let dir = split_dir.join(format!("{s:06}"));
        let v = render_image(&prepared, &layouts[s], &backgrounds, cfg, s, i);
        writer::write_view_images(&dir, i as u32, &v)?;
        let rec = writer::ViewRecord { world_to_camera: v.world_to_camera, instances: v.instances };
        records[s].lock().map_err(|_| Error::Io("render: worker panicked".into()))?[i] = Some(rec);
        if remaining[s].fetch_sub(1, Ordering::AcqRel) == 1 {
            // Last image of the scene: its JSON files can be written now.
            let recs = records[s].lock().map_err(|_| Error::Io("render: worker panicked".into()))?;
            let views: Vec<(u32, writer::ViewRecord)> =
                recs.iter().enumerate().filter_map(|(n, r)| r.clone().map(|r| (n as u32, r))).collect();
            writer::write_scene_json(&dir, &cfg.intrinsics, &views)?;
        }
        if let Ok(mut p) = progress.lock() {
            p.advance(1);
        }
        Ok(())
    };
    std::thread::scope(|scope| {
        for _ in 0..threads.min(total) {
            scope.spawn(|| {
                while !failed.load(Ordering::Relaxed) {
                    let job = next.fetch_add(1, Ordering::Relaxed);
                    if job >= total {
                        break;
                    }
                    if let Err(e) = work(job) {
                        failed.store(true, Ordering::Relaxed);
                        if let Ok(mut slot) = first_error.lock() {
                            slot.get_or_insert(e);
                        }
                    }
                }
            });
        }
    });
    if let Some(e) = first_error.into_inner().ok().flatten() {
        return Err(e);
    }
    Ok(RenderStats { images: total, seconds: start.elapsed().as_secs_f64(), split_dir })
}
