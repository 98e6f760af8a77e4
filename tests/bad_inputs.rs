//! The bad-input suite (issue #8): a few hundred malformed or hostile inputs, generated from
//! parameter grids, against every native entry point that takes user data — frame buffers, image
//! decoding, intrinsics (values, `K`, GL projections and viewports, JSON), masks, options, frame
//! sizes the networks cannot take, and model bundles (foreign, truncated, corrupted, hostile
//! headers, wrong tensor shapes).
//!
//! Every case must end in its exact typed error code (or, where the documented contract is a
//! result — an empty mask is dropped, a mask without depth poses nothing — exactly that result),
//! without panicking, within a deadline (a watchdog aborts a hanging case, naming it) and within
//! an allocation budget (a counting global allocator; a single oversized request aborts, naming
//! the case). After every case the same estimator must pose the good frame — the bundled sample
//! with its ape mask — exactly as before the suite started.
#![cfg(not(target_arch = "wasm32"))]

mod common;

use burn::prelude::*;
use maskedfusion::bundle::{Bundle, BundleBuilder, FORMAT_VERSION, MAGIC, POSENET, REFINER, SEGNET};
use maskedfusion::camera::{Intrinsics, Viewport, parse_intrinsics_json};
use maskedfusion::frame::{DepthImage, MAX_SIDE, RgbImage, RgbdFrame};
use maskedfusion::pipeline::{EstimateOptions, Estimator, ObjectMask, ObjectPose, ProvidedMasks};
use maskedfusion::preprocess::Mask;
use maskedfusion::{Error, Result};
use serde_json::{Value, json};
use std::alloc::{GlobalAlloc, Layout, System};
use std::io::Write;
use std::path::PathBuf;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering::Relaxed};
use std::time::{Duration, Instant};

// ---------------------------------------------------------------------------------------------
// Guards: allocation budget, deadline.

/// Bytes live on the heap now, and the most since the last reset.
static LIVE: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);
/// While a case runs, a single request above this aborts the run (naming the case) instead of
/// letting a hostile size reach the system allocator.
const MAX_REQUEST: usize = 1 << 30;
/// What one case may add to the heap at its peak. The largest legitimate peak: a PNG header that
/// declares 8192×8192 RGB (`MAX_SIDE`) makes the decoder allocate its 192 MiB before the data runs
/// out; a good frame's estimate takes about 10 MiB.
const CASE_BUDGET: usize = 256 << 20;
/// What one case may take, watchdog-enforced (the slowest legitimate case, a bundle load plus a
/// SegNet pass, takes well under a second on a loaded 2-core machine).
const CASE_DEADLINE: Duration = Duration::from_secs(60);

static IN_CASE: AtomicBool = AtomicBool::new(false);
/// The running case's name, for the messages of the guards (fixed storage: the allocator must
/// not allocate to report).
static CASE_NAME: Mutex<([u8; 200], usize)> = Mutex::new(([0; 200], 0));
/// Milliseconds since `EPOCH` when the running case must have finished (0: none running).
static DEADLINE_MS: AtomicU64 = AtomicU64::new(0);

fn report_and_abort(what: &str) -> ! {
    let mut err = std::io::stderr();
    let _ = err.write_all(b"\nbad_inputs: ");
    let _ = err.write_all(what.as_bytes());
    if let Ok(name) = CASE_NAME.try_lock() {
        let _ = err.write_all(b" in case `");
        let _ = err.write_all(&name.0[..name.1]);
        let _ = err.write_all(b"`");
    }
    let _ = err.write_all(b"\n");
    std::process::abort()
}

struct Counting;

impl Counting {
    fn grew(size: usize) {
        let now = LIVE.fetch_add(size, Relaxed) + size;
        PEAK.fetch_max(now, Relaxed);
    }

    fn check(size: usize) {
        if size > MAX_REQUEST && IN_CASE.load(Relaxed) {
            report_and_abort("an allocation request above 1 GiB");
        }
    }
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        Self::check(layout.size());
        let p = unsafe { System.alloc(layout) };
        if !p.is_null() {
            Self::grew(layout.size());
        }
        p
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        Self::check(layout.size());
        let p = unsafe { System.alloc_zeroed(layout) };
        if !p.is_null() {
            Self::grew(layout.size());
        }
        p
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) };
        LIVE.fetch_sub(layout.size(), Relaxed);
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        Self::check(new_size);
        let p = unsafe { System.realloc(ptr, layout, new_size) };
        if !p.is_null() {
            if new_size >= layout.size() {
                Self::grew(new_size - layout.size());
            } else {
                LIVE.fetch_sub(layout.size() - new_size, Relaxed);
            }
        }
        p
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

fn epoch() -> Instant {
    static EPOCH: std::sync::OnceLock<Instant> = std::sync::OnceLock::new();
    *EPOCH.get_or_init(Instant::now)
}

fn start_watchdog() {
    static STARTED: std::sync::Once = std::sync::Once::new();
    STARTED.call_once(|| {
        epoch();
        std::thread::spawn(|| {
            loop {
                std::thread::sleep(Duration::from_millis(200));
                let deadline = DEADLINE_MS.load(Relaxed);
                if deadline != 0 && epoch().elapsed().as_millis() as u64 > deadline {
                    report_and_abort("deadline exceeded (a hang)");
                }
            }
        });
    });
}

// ---------------------------------------------------------------------------------------------
// Cases.

/// What a case must end in.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Want {
    /// This typed error code.
    Code(&'static str),
    /// A result with exactly this many posed objects, every pose finite (the documented outcome of
    /// inputs that are not errors: dropped masks, masks without depth, full-frame masks).
    Objects(usize),
    /// A result with any number of objects, every pose finite (untrained SegNet on odd sizes).
    AnyObjects,
}

type Run = Box<dyn Fn(&Fixture) -> Result<Vec<ObjectPose>>>;

struct Case {
    group: &'static str,
    name: String,
    want: Want,
    run: Run,
}

fn case(group: &'static str, name: impl Into<String>, want: Want, run: impl Fn(&Fixture) -> Result<Vec<ObjectPose>> + 'static) -> Case {
    Case { group, name: name.into(), want, run: Box::new(run) }
}

const fn code(c: &'static str) -> Want {
    Want::Code(c)
}

/// For entry points that return something other than poses.
fn none<T>(r: Result<T>) -> Result<Vec<ObjectPose>> {
    r.map(|_| Vec::new())
}

// ---------------------------------------------------------------------------------------------
// The good frame, the model, the sample files.

const W: u32 = 640;
const H: u32 = 480;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

struct Files {
    rgb_png: Vec<u8>,
    depth_png: Vec<u8>,
    label_png: Vec<u8>,
}

struct Fixture {
    est: Estimator,
    model: Vec<u8>,
    frame: RgbdFrame,
    labels: Vec<u8>,
    files: Files,
    /// The good frame's ape mask (class index 0, object id 1) and its poses before any case.
    ape: ObjectMask,
    baseline: Vec<ObjectPose>,
}


fn good_options() -> EstimateOptions {
    EstimateOptions { refine_iterations: 0, ..Default::default() }
}

fn fixture() -> Fixture {
    let dir = root().join("samples/lmo-000003");
    let read = |f: &str| std::fs::read(dir.join(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
    let (k, scale) = parse_intrinsics_json(&String::from_utf8(read("camera.json")).unwrap(), None).unwrap();
    let files = Files { rgb_png: read("rgb.png"), depth_png: read("depth.png"), label_png: read("label.png") };
    let rgb = RgbImage::decode(&files.rgb_png).unwrap();
    let depth = DepthImage::decode_png(&files.depth_png, scale.unwrap() as f32 / 1000.0).unwrap();
    let labels = image::load_from_memory(&files.label_png).unwrap().to_luma8().into_raw();
    let frame = RgbdFrame::new(rgb, depth, k).unwrap();
    let model = common::init_bundle();
    let est = Estimator::from_bundle(&Bundle::from_bytes(&model).unwrap(), Device::flex()).unwrap();
    assert_eq!(est.classes()[0].obj_id, 1, "class 0 is the ape");
    let ape = ObjectMask { class: 0, mask: Mask::from_labels(W as usize, H as usize, &labels, 1).unwrap() };
    let baseline = est.estimate_poses_blocking(&frame, &ProvidedMasks(vec![ape.clone()]), &good_options()).unwrap().objects;
    assert_eq!(baseline.len(), 1, "the good frame poses its ape");
    Fixture { est, model, frame, labels, files, ape, baseline }
}

impl Fixture {
    /// The good frame's poses with these masks and options.
    fn estimate(&self, masks: Vec<ObjectMask>, options: &EstimateOptions) -> Result<Vec<ObjectPose>> {
        self.estimate_frame(&self.frame, masks, options)
    }

    fn estimate_frame(&self, frame: &RgbdFrame, masks: Vec<ObjectMask>, options: &EstimateOptions) -> Result<Vec<ObjectPose>> {
        self.est.estimate_poses_blocking(frame, &ProvidedMasks(masks), options).map(|r| r.objects)
    }

    /// A frame with the good frame's RGB and intrinsics and this depth.
    fn with_depth(&self, depth: Vec<f32>) -> Result<RgbdFrame> {
        RgbdFrame::new(self.frame.rgb().clone(), DepthImage::from_metres(W, H, depth)?, *self.frame.intrinsics())
    }

    /// A `w × h` frame cut from (or zero-padded around) the top-left of the good frame.
    fn resized(&self, w: u32, h: u32) -> Result<RgbdFrame> {
        let (w_, h_) = (w as usize, h as usize);
        let mut rgb = vec![0u8; w_ * h_ * 3];
        let mut depth = vec![0f32; w_ * h_];
        for r in 0..h_.min(H as usize) {
            for c in 0..w_.min(W as usize) {
                let src = r * W as usize + c;
                rgb[(r * w_ + c) * 3..][..3].copy_from_slice(&self.frame.rgb().data[src * 3..][..3]);
                depth[r * w_ + c] = self.frame.depth().data[src];
            }
        }
        RgbdFrame::new(RgbImage::from_interleaved(w, h, 3, &rgb)?, DepthImage::from_metres(w, h, depth)?, *self.frame.intrinsics())
    }

    fn bundle(&self) -> Bundle {
        Bundle::from_bytes(&self.model).unwrap()
    }
}

/// Loads bundle bytes the way a user does: parse, verify, build the networks.
fn load_bundle(bytes: &[u8]) -> Result<Vec<ObjectPose>> {
    let bundle = Bundle::from_bytes(bytes)?;
    Estimator::from_bundle(&bundle, Device::flex())?;
    Ok(Vec::new())
}

/// [`load_bundle`], then the good frame's ape through the new estimator: a header that loads but
/// sizes activations without bound would show here.
fn load_and_estimate(f: &Fixture, bytes: &[u8]) -> Result<Vec<ObjectPose>> {
    let est = Estimator::from_bundle(&Bundle::from_bytes(bytes)?, Device::flex())?;
    est.estimate_poses_blocking(&f.frame, &ProvidedMasks(vec![f.ape.clone()]), &good_options()).map(|r| r.objects)
}

/// Every pose finite, a unit quaternion with w ≥ 0.
fn poses_are_finite(poses: &[ObjectPose]) -> bool {
    poses.iter().all(|p| {
        let q = p.quaternion;
        q.iter().chain(&p.pose.translation).all(|v| v.is_finite())
            && (q.iter().map(|v| v * v).sum::<f64>().sqrt() - 1.0).abs() < 1e-6
            && q[0] >= 0.0
            && p.confidence.is_finite()
    })
}

/// Same objects, boxes, poses and confidences (timings aside).
fn same_poses(a: &[ObjectPose], b: &[ObjectPose]) -> bool {
    a.len() == b.len()
        && a.iter().zip(b).all(|(x, y)| {
            (x.class_index, x.pose, x.quaternion, x.confidence, x.bbox, x.mask_pixels) == (y.class_index, y.pose, y.quaternion, y.confidence, y.bbox, y.mask_pixels)
        })
}

// ---------------------------------------------------------------------------------------------
// Grids.

/// Sizes that no image may have.
const BAD_SIZES: [(u32, u32); 6] = [(0, 1), (1, 0), (0, 0), (MAX_SIDE + 1, 1), (1, MAX_SIDE + 1), (u32::MAX, u32::MAX)];
/// Depth values that are not distances.
const BAD_DEPTHS: [f32; 6] = [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, -1.0, -1e-30, -f32::MAX];

fn rgb_cases() -> Vec<Case> {
    let mut out = Vec::new();
    for (w, h) in BAD_SIZES {
        for ch in [3, 4] {
            out.push(case("rgb buffer", format!("{w}×{h}×{ch}"), code("SIZE_MISMATCH"), move |_| {
                none(RgbImage::from_interleaved(w, h, ch, &[]))
            }));
        }
    }
    for ch in [0, 1, 2, 5, 16, u32::MAX] {
        out.push(case("rgb buffer", format!("{ch} channels"), code("INVALID_IMAGE"), move |_| {
            none(RgbImage::from_interleaved(4, 3, ch, &[0; 12 * 2]))
        }));
    }
    for ch in [3u32, 4] {
        let n = 4 * 3 * ch as usize;
        for len in [0, n - 1, n + 1, 2 * n] {
            out.push(case("rgb buffer", format!("{len} bytes for 4×3×{ch}"), code("SIZE_MISMATCH"), move |_| {
                none(RgbImage::from_interleaved(4, 3, ch, &vec![7; len]))
            }));
        }
    }
    out
}

fn depth_cases() -> Vec<Case> {
    let mut out = Vec::new();
    for (w, h) in BAD_SIZES {
        out.push(case("depth buffer", format!("u16 {w}×{h}"), code("SIZE_MISMATCH"), move |_| none(DepthImage::from_u16(w, h, &[], 0.001))));
        out.push(case("depth buffer", format!("metres {w}×{h}"), code("SIZE_MISMATCH"), move |_| none(DepthImage::from_metres(w, h, vec![]))));
    }
    for scale in [0.0, -0.0, -0.001, f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
        out.push(case("depth buffer", format!("scale {scale}"), code("INVALID_DEPTH"), move |_| none(DepthImage::from_u16(4, 3, &[1000; 12], scale))));
    }
    // Finite scales whose product with the raw values is not finite.
    for (scale, raw) in [(f32::MAX, 2u16), (1e35, 65535), (f32::MAX, 65535)] {
        out.push(case("depth buffer", format!("scale {scale:e} × raw {raw} overflows"), code("INVALID_DEPTH"), move |_| {
            let mut data = [0u16; 12];
            data[11] = raw;
            none(DepthImage::from_u16(4, 3, &data, scale))
        }));
    }
    for len in [11usize, 13, 0, 24] {
        out.push(case("depth buffer", format!("u16 {len} values for 4×3"), code("SIZE_MISMATCH"), move |_| none(DepthImage::from_u16(4, 3, &vec![1; len], 0.001))));
        out.push(case("depth buffer", format!("metres {len} values for 4×3"), code("SIZE_MISMATCH"), move |_| none(DepthImage::from_metres(4, 3, vec![1.0; len]))));
    }
    // Every bad value at the first, a middle and the last pixel of a full frame.
    for v in BAD_DEPTHS {
        for at in [0usize, (W * H / 2 + W / 2) as usize, (W * H - 1) as usize] {
            out.push(case("depth buffer", format!("{v} at pixel {at}"), code("INVALID_DEPTH"), move |f| {
                let mut d = f.frame.depth().data.clone();
                d[at] = v;
                none(f.with_depth(d))
            }));
        }
    }
    // No depth anywhere, or none under the mask: nothing can be posed, and nothing is.
    out.push(case("depth buffer", "all-zero depth", Want::Objects(0), |f| {
        f.estimate_frame(&f.with_depth(vec![0.0; (W * H) as usize])?, vec![f.ape.clone()], &good_options())
    }));
    out.push(case("depth buffer", "zero depth under the mask", Want::Objects(0), |f| {
        let mut d = f.frame.depth().data.clone();
        // The mask after its 5×5 dilation: clear a margin of 3 pixels around it.
        let (w, h) = (W as i64, H as i64);
        for r in 0..h {
            for c in 0..w {
                let near = (-3..=3).any(|dr| (-3..=3).any(|dc| f.ape.mask.get((r + dr).clamp(0, h - 1) as usize, (c + dc).clamp(0, w - 1) as usize)));
                if near {
                    d[(r * w + c) as usize] = 0.0;
                }
            }
        }
        f.estimate_frame(&f.with_depth(d)?, vec![f.ape.clone()], &good_options())
    }));
    out
}

fn frame_cases() -> Vec<Case> {
    let mut out = Vec::new();
    for (w, h) in [(641, 480), (639, 480), (640, 481), (640, 479), (480, 640), (320, 240), (1, 1)] {
        out.push(case("frame", format!("depth {w}×{h} for RGB 640×480"), code("SIZE_MISMATCH"), move |f| {
            none(RgbdFrame::new(f.frame.rgb().clone(), DepthImage::from_metres(w, h, vec![0.5; (w * h) as usize])?, *f.frame.intrinsics()))
        }));
    }
    for (field, value) in [("fx", 1e-30), ("fx", 1e-3), ("fy", 1e30), ("cx", 1e30), ("cy", -1e30), ("fx", 1e30)] {
        out.push(case("frame", format!("extreme intrinsics {field} = {value:e}"), Want::AnyObjects, move |f| {
            let frame = RgbdFrame::new(f.frame.rgb().clone(), f.frame.depth().clone(), with_field(*f.frame.intrinsics(), field, value))?;
            f.estimate_frame(&frame, vec![f.ape.clone()], &good_options())
        }));
    }
    for value in [1e30f32, 1e10, 1e5, 1e-30] {
        out.push(case("frame", format!("extreme depth {value:e} everywhere"), Want::AnyObjects, move |f| {
            f.estimate_frame(&f.with_depth(vec![value; (W * H) as usize])?, vec![f.ape.clone()], &good_options())
        }));
    }
    for (field, value) in bad_intrinsic_values() {
        out.push(case("frame", format!("intrinsics {field} = {value}"), code("INVALID_INTRINSICS"), move |f| {
            none(RgbdFrame::new(f.frame.rgb().clone(), f.frame.depth().clone(), with_field(*f.frame.intrinsics(), field, value)))
        }));
    }
    out
}

/// Every (field, value) that makes intrinsics invalid: focal lengths that are not positive and
/// finite, principal points that are not finite.
fn bad_intrinsic_values() -> Vec<(&'static str, f64)> {
    let mut v = Vec::new();
    for field in ["fx", "fy", "cx", "cy"] {
        // Beyond f32 too: the pipeline back-projects in single precision.
        let values: &[f64] = if field.starts_with('f') {
            &[0.0, -0.0, -1.0, f64::NAN, f64::INFINITY, f64::NEG_INFINITY, 1e-300, 1e39]
        } else {
            &[f64::NAN, f64::INFINITY, f64::NEG_INFINITY, 1e39, -1e300]
        };
        v.extend(values.iter().map(|&x| (field, x)));
    }
    v
}

fn with_field(k: Intrinsics, field: &str, value: f64) -> Intrinsics {
    let mut k = k;
    match field {
        "fx" => k.fx = value,
        "fy" => k.fy = value,
        "cx" => k.cx = value,
        _ => k.cy = value,
    }
    k
}

fn lm_k() -> [f64; 9] {
    [572.4114, 0.0, 325.2611, 0.0, 573.57043, 242.04899, 0.0, 0.0, 1.0]
}

fn good_projection() -> [f32; 16] {
    let k = lm_k();
    Intrinsics::new(k[0], k[4], k[2], k[5]).unwrap().to_gl_projection(640.0, 480.0, 0.05, 10.0).unwrap()
}

fn intrinsics_cases() -> Vec<Case> {
    let mut out = Vec::new();
    for (field, value) in bad_intrinsic_values() {
        out.push(case("intrinsics", format!("new: {field} = {value}"), code("INVALID_INTRINSICS"), move |_| {
            let k = with_field(Intrinsics { fx: 500.0, fy: 500.0, cx: 320.0, cy: 240.0 }, field, value);
            none(Intrinsics::new(k.fx, k.fy, k.cx, k.cy))
        }));
    }
    // K: wrong lengths, skew, a non-canonical last row, non-finite or non-positive entries.
    for len in [0usize, 1, 8, 10, 16] {
        out.push(case("intrinsics", format!("K with {len} entries"), code("INVALID_INTRINSICS"), move |_| {
            none(Intrinsics::from_k(&lm_k().iter().copied().cycle().take(len).collect::<Vec<_>>()))
        }));
    }
    for (at, value) in [(1, 3.0), (1, -0.5), (3, 1.0), (6, 1.0), (7, 1.0), (8, 0.0), (8, 2.0), (0, 0.0), (4, -573.0), (2, f64::NAN), (5, f64::INFINITY), (8, f64::NAN)] {
        out.push(case("intrinsics", format!("K[{at}] = {value}"), code("INVALID_INTRINSICS"), move |_| {
            let mut k = lm_k();
            k[at] = value;
            none(Intrinsics::from_k(&k))
        }));
    }
    // Degenerate projection matrices (column-major, index = 4·column + row).
    let vp = Viewport { x: 0.0, y: 0.0, width: 640.0, height: 480.0 };
    let mut matrices: Vec<(String, Vec<f32>)> = vec![
        ("zeros".into(), vec![0.0; 16]),
        ("identity".into(), (0..16).map(|i| if i % 5 == 0 { 1.0 } else { 0.0 }).collect()),
        ("orthographic".into(), vec![1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 1.0]),
        ("15 entries".into(), good_projection()[..15].to_vec()),
        ("17 entries".into(), good_projection().iter().copied().chain([0.0]).collect()),
        ("no entries".into(), vec![]),
    ];
    for (at, value) in [
        (0, 0.0),
        (0, -1.7),
        (5, 0.0),
        (5, -2.4),
        (0, f32::NAN),
        (5, f32::INFINITY),
        (8, f32::NEG_INFINITY),
        (11, 0.0),
        (11, 1.0),
        (15, 1.0),
        (3, 0.5),
        (7, 0.5),
        (1, 0.2),
        (4, 0.2),
        (12, 0.3),
        (13, -0.3),
    ] {
        let mut p = good_projection().to_vec();
        p[at] = value;
        matrices.push((format!("P[{at}] = {value}"), p));
    }
    for (name, p) in matrices {
        out.push(case("intrinsics", format!("projection {name}"), code("INVALID_INTRINSICS"), move |_| none(Intrinsics::from_gl_projection(&p, vp))));
    }
    for (w, h) in [(0.0, 480.0), (640.0, 0.0), (-640.0, 480.0), (0.5, 480.0), (f64::NAN, 480.0), (640.0, f64::INFINITY), (f64::NEG_INFINITY, f64::NAN)] {
        out.push(case("intrinsics", format!("viewport {w}×{h}"), code("INVALID_INTRINSICS"), move |_| {
            none(Intrinsics::from_gl_projection(&good_projection(), Viewport { width: w, height: h, ..vp }))
        }));
    }
    // JSON in every shape, broken.
    let deep = "[".repeat(100_000) + &"]".repeat(100_000);
    let texts: Vec<(String, String)> = vec![
        ("empty".into(), String::new()),
        ("not JSON".into(), "fx=500".into()),
        ("an array".into(), "[572.4, 0, 325.2, 0, 573.5, 242.0, 0, 0, 1]".into()),
        ("null".into(), "null".into()),
        ("an empty object".into(), "{}".into()),
        ("fx = 0".into(), r#"{"fx": 0, "fy": 500, "cx": 320, "cy": 240}"#.into()),
        ("fy negative".into(), r#"{"fx": 500, "fy": -500, "cx": 320, "cy": 240}"#.into()),
        ("fx a string".into(), r#"{"fx": "500", "fy": 500, "cx": 320, "cy": 240}"#.into()),
        ("fx out of range".into(), r#"{"fx": 1e999, "fy": 500, "cx": 320, "cy": 240}"#.into()),
        ("K short".into(), r#"{"K": [1, 2, 3]}"#.into()),
        ("K of strings".into(), r#"{"K": ["a", "b", "c", "d", "e", "f", "g", "h", "i"]}"#.into()),
        ("cam_K null".into(), r#"{"cam_K": null}"#.into()),
        ("cam_K skewed".into(), r#"{"cam_K": [572.4, 5, 325.2, 0, 573.5, 242.0, 0, 0, 1]}"#.into()),
        ("scene_camera without cam_K".into(), r#"{"3": {"depth_scale": 1.0}}"#.into()),
        ("100 000 nested arrays".into(), deep),
        ("truncated".into(), r#"{"cam_K": [572.4, 0, 325.2, 0, 5"#.into()),
    ];
    for (name, text) in texts {
        out.push(case("intrinsics", format!("JSON: {name}"), code("INVALID_INTRINSICS"), move |_| none(parse_intrinsics_json(&text, None))));
    }
    out
}

/// Deterministic noise (SplitMix64).
fn noise(seed: u64, len: usize) -> Vec<u8> {
    let mut s = seed;
    (0..len)
        .map(|_| {
            s = s.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = s;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            (z ^ (z >> 31)) as u8
        })
        .collect()
}

fn crc32(bytes: &[u8]) -> u32 {
    let mut c = !0u32;
    for &b in bytes {
        c ^= b as u32;
        for _ in 0..8 {
            c = if c & 1 != 0 { 0xEDB8_8320 ^ (c >> 1) } else { c >> 1 };
        }
    }
    !c
}

/// A PNG whose header declares `w × h` pixels of `bit_depth` / `colour` but whose data is a
/// few bytes: decoders must refuse it before allocating for the declared size.
fn lying_png(w: u32, h: u32, bit_depth: u8, colour: u8) -> Vec<u8> {
    let chunk = |kind: &[u8], body: &[u8]| {
        let mut c = (body.len() as u32).to_be_bytes().to_vec();
        c.extend_from_slice(kind);
        c.extend_from_slice(body);
        let mut crc_input = kind.to_vec();
        crc_input.extend_from_slice(body);
        c.extend_from_slice(&crc32(&crc_input).to_be_bytes());
        c
    };
    let mut ihdr = w.to_be_bytes().to_vec();
    ihdr.extend_from_slice(&h.to_be_bytes());
    ihdr.extend_from_slice(&[bit_depth, colour, 0, 0, 0]);
    let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
    png.extend(chunk(b"IHDR", &ihdr));
    // A valid zlib stream of one stored, empty block.
    png.extend(chunk(b"IDAT", &[0x78, 0x01, 0x01, 0x00, 0x00, 0xff, 0xff, 0x00, 0x00, 0x00, 0x01]));
    png.extend(chunk(b"IEND", &[]));
    png
}

fn encode(img: image::DynamicImage, format: image::ImageFormat) -> Vec<u8> {
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, format).unwrap();
    out.into_inner()
}

/// Images of other pixel formats than a decoder accepts.
fn other_formats() -> Vec<(&'static str, Vec<u8>)> {
    use image::{DynamicImage as D, ImageBuffer, ImageFormat::*};
    vec![
        ("RGB 16-bit PNG", encode(D::ImageRgb16(ImageBuffer::from_pixel(8, 8, image::Rgb([1000u16, 2000, 3000]))), Png)),
        ("RGBA 16-bit PNG", encode(D::ImageRgba16(ImageBuffer::from_pixel(8, 8, image::Rgba([1000u16, 2000, 3000, 65535]))), Png)),
        ("gray+alpha 16-bit PNG", encode(D::ImageLumaA16(ImageBuffer::from_pixel(8, 8, image::LumaA([1000u16, 65535]))), Png)),
    ]
}

fn decode_cases() -> Vec<Case> {
    let mut out = Vec::new();
    // Bytes that are no image at all.
    let mut junk: Vec<(String, Vec<u8>)> = [0usize, 1, 7, 8, 64, 4096].iter().map(|&n| (format!("{n} random bytes"), noise(n as u64 + 1, n))).collect();
    junk.push(("a PNG signature only".into(), b"\x89PNG\r\n\x1a\n".to_vec()));
    junk.push(("a GIF".into(), b"GIF89a\x01\x00\x01\x00\x00\x00\x00;".to_vec()));
    junk.push(("a BMP header".into(), b"BM\x1e\x00\x00\x00\x00\x00\x00\x00\x1a\x00\x00\x00".to_vec()));
    junk.push(("a JPEG SOI only".into(), vec![0xff, 0xd8, 0xff]));
    junk.push(("JSON".into(), br#"{"fx": 500}"#.to_vec()));
    // Headers that declare more pixels than the data holds, or more than MAX_SIDE.
    for (w, h) in [(MAX_SIDE + 1, 1), (1, MAX_SIDE + 1), (100_000, 100_000), (u32::MAX / 2, 2), (0, 0), (8192, 8192)] {
        junk.push((format!("PNG header declaring {w}×{h} RGB"), lying_png(w, h, 8, 2)));
        junk.push((format!("PNG header declaring {w}×{h} 16-bit gray"), lying_png(w, h, 16, 0)));
    }
    for (name, bytes) in junk {
        let (a, b) = (bytes.clone(), bytes);
        out.push(case("decode", format!("rgb: {name}"), code("INVALID_IMAGE"), move |_| none(RgbImage::decode(&a))));
        out.push(case("decode", format!("depth: {name}"), code("INVALID_IMAGE"), move |_| none(DepthImage::decode_png(&b, 0.001))));
    }
    // The sample's own files cut short (inside their image data) or with a flipped byte there.
    for frac in [0.01, 0.1, 0.3, 0.5, 0.7, 0.9] {
        out.push(case("decode", format!("rgb.png cut at {frac}"), code("INVALID_IMAGE"), move |f| {
            let b = &f.files.rgb_png;
            none(RgbImage::decode(&b[..(b.len() as f64 * frac) as usize]))
        }));
        out.push(case("decode", format!("depth.png cut at {frac}"), code("INVALID_IMAGE"), move |f| {
            let b = &f.files.depth_png;
            none(DepthImage::decode_png(&b[..(b.len() as f64 * frac) as usize], 0.001))
        }));
    }
    for (name, at) in [("IHDR width", 18usize), ("IHDR colour type", 25), ("IHDR CRC", 30)] {
        out.push(case("decode", format!("rgb.png with a flipped {name} byte"), code("INVALID_IMAGE"), move |f| {
            let mut b = f.files.rgb_png.clone();
            b[at] ^= 0xff;
            none(RgbImage::decode(&b))
        }));
        out.push(case("decode", format!("depth.png with a flipped {name} byte"), code("INVALID_IMAGE"), move |f| {
            let mut b = f.files.depth_png.clone();
            b[at] ^= 0xff;
            none(DepthImage::decode_png(&b, 0.001))
        }));
    }
    // Real images of a format the other decoder refuses: 8-bit as depth, 16-bit as colour.
    out.push(case("decode", "depth: 8-bit label.png", code("INVALID_IMAGE"), |f| none(DepthImage::decode_png(&f.files.label_png, 0.001))));
    out.push(case("decode", "depth: 8-bit RGB rgb.png", code("INVALID_IMAGE"), |f| none(DepthImage::decode_png(&f.files.rgb_png, 0.001))));
    out.push(case("decode", "depth: a JPEG", code("INVALID_IMAGE"), |_| {
        none(DepthImage::decode_png(&encode(image::DynamicImage::ImageLuma8(image::GrayImage::from_pixel(8, 8, image::Luma([9]))), image::ImageFormat::Jpeg), 0.001))
    }));
    out.push(case("decode", "rgb: 16-bit depth.png", code("INVALID_IMAGE"), |f| none(RgbImage::decode(&f.files.depth_png))));
    for (name, bytes) in other_formats() {
        let (a, b) = (bytes.clone(), bytes);
        out.push(case("decode", format!("rgb: {name}"), code("INVALID_IMAGE"), move |_| none(RgbImage::decode(&a))));
        out.push(case("decode", format!("depth: {name}"), code("INVALID_IMAGE"), move |_| none(DepthImage::decode_png(&b, 0.001))));
    }
    // A good 16-bit depth PNG with a depth scale that is not one.
    for scale in [0.0, -0.001, f32::NAN, f32::INFINITY, 1e38] {
        out.push(case("decode", format!("depth.png with scale {scale}"), code("INVALID_DEPTH"), move |f| none(DepthImage::decode_png(&f.files.depth_png, scale))));
    }
    out
}

fn mask_cases() -> Vec<Case> {
    let mut out = Vec::new();
    let (w, h) = (W as usize, H as usize);
    for (mw, mh) in [(w + 1, h), (w - 1, h), (w, h + 1), (w, h - 1), (h, w), (1, 1), (2 * w, h), (w / 2, h / 2)] {
        out.push(case("masks", format!("full mask {mw}×{mh} for a 640×480 frame"), code("SIZE_MISMATCH"), move |f| {
            f.estimate(vec![ObjectMask { class: 0, mask: Mask::new(mw, mh, vec![1; mw * mh])? }], &EstimateOptions { min_pixels: 1, ..good_options() })
        }));
    }
    for (mw, mh, len) in [(0, h, 0), (w, 0, 0), (w, h, w * h - 1), (w, h, w * h + 1), (w, h, 0)] {
        let want = if mw == 0 || mh == 0 { code("INVALID_MASK") } else { code("SIZE_MISMATCH") };
        out.push(case("masks", format!("mask {mw}×{mh} with {len} values"), want, move |f| {
            f.estimate(vec![ObjectMask { class: 0, mask: Mask::new(mw, mh, vec![1; len])? }], &good_options())
        }));
    }
    for class in [8usize, 13, 999, usize::MAX] {
        out.push(case("masks", format!("class index {class}"), code("INVALID_MASK"), move |f| {
            f.estimate(vec![ObjectMask { class, mask: f.ape.mask.clone() }], &good_options())
        }));
    }
    // Not errors by contract: an empty mask is dropped (fewer than minPixels pixels), a full-frame
    // mask is posed (its box clamped to the frame), any nonzero value is "inside".
    for (name, fill, min_pixels, want) in [("empty", 0u8, 1usize, 0usize), ("empty", 0, 100, 0), ("full-frame", 1, 100, 1), ("full-frame 255", 255, 1, 1), ("full-frame 7", 7, 1, 1)] {
        out.push(case("masks", format!("{name} mask, minPixels {min_pixels}"), Want::Objects(want), move |f| {
            f.estimate(vec![ObjectMask { class: 0, mask: Mask::new(w, h, vec![fill; w * h])? }], &EstimateOptions { min_pixels, ..good_options() })
        }));
    }
    // One-pixel masks at the corners and the centre: posed when the dilated pixel has depth.
    for (r, c) in [(0, 0), (0, w - 1), (h - 1, 0), (h - 1, w - 1), (h / 2, w / 2)] {
        out.push(case("masks", format!("one-pixel mask at ({r}, {c})"), Want::AnyObjects, move |f| {
            let mut data = vec![0u8; w * h];
            data[r * w + c] = 1;
            let posed = f.estimate(vec![ObjectMask { class: 0, mask: Mask::new(w, h, data)? }], &EstimateOptions { min_pixels: 1, ..good_options() })?;
            let has_depth = (r.saturating_sub(2)..(r + 3).min(h)).any(|rr| (c.saturating_sub(2)..(c + 3).min(w)).any(|cc| f.frame.depth().data[rr * w + cc] > 0.0));
            assert_eq!(posed.len(), has_depth as usize, "posed iff the dilated pixel has depth");
            Ok(posed)
        }));
    }
    // Masks of every other class on the ape's pixels, a mask per class at once.
    out.push(case("masks", "the ape mask under all 8 classes", Want::Objects(8), |f| {
        f.estimate((0..8).map(|class| ObjectMask { class, mask: f.ape.mask.clone() }).collect(), &good_options())
    }));
    out.push(case("masks", "label image masks of all objects", Want::Objects(8), move |f| {
        let masks = f.est.classes().iter().enumerate().map(|(class, c)| Ok(ObjectMask { class, mask: Mask::from_labels(w, h, &f.labels, c.label as u8)? })).collect::<Result<Vec<_>>>()?;
        f.estimate(masks, &good_options())
    }));
    out
}

fn option_cases() -> Vec<Case> {
    let mut out = Vec::new();
    for refine in [33usize, 1000, usize::MAX] {
        out.push(case("options", format!("refine_iterations {refine}"), code("INVALID_ARGUMENT"), move |f| {
            f.estimate(vec![f.ape.clone()], &EstimateOptions { refine_iterations: refine, ..good_options() })
        }));
    }
    out.push(case("options", "min_pixels 0", code("INVALID_ARGUMENT"), |f| f.estimate(vec![f.ape.clone()], &EstimateOptions { min_pixels: 0, ..good_options() })));
    out.push(case("options", "min_pixels 0 with no masks", code("INVALID_ARGUMENT"), |f| f.estimate(vec![], &EstimateOptions { min_pixels: 0, ..good_options() })));
    out.push(case("options", "refine_iterations 33 with SegNet", code("INVALID_ARGUMENT"), |f| {
        f.est.estimate_poses_blocking(&f.frame, &f.est.segmenter()?, &EstimateOptions { refine_iterations: 33, ..good_options() }).map(|r| r.objects)
    }));
    for hypotheses in [0usize, 18, usize::MAX] {
        out.push(case("options", format!("pose_hypotheses {hypotheses}"), code("INVALID_ARGUMENT"), move |f| {
            f.estimate(vec![f.ape.clone()], &EstimateOptions { pose_hypotheses: hypotheses, ..good_options() })
        }));
    }
    // Unknown class ids are an error (as in the SDK); known ones filter.
    for (name, classes) in [("an unknown id", vec![2u32]), ("u32::MAX", vec![u32::MAX]), ("the ape and an unknown id", vec![1, 4])] {
        out.push(case("options", format!("classes: {name}"), code("INVALID_ARGUMENT"), move |f| {
            f.estimate(vec![f.ape.clone()], &EstimateOptions { classes: Some(classes.clone()), ..good_options() })
        }));
    }
    for (name, classes, want) in [("no id", vec![], 0usize), ("the ape twice", vec![1, 1], 1), ("another class", vec![5], 0)] {
        out.push(case("options", format!("classes: {name}"), Want::Objects(want), move |f| {
            f.estimate(vec![f.ape.clone()], &EstimateOptions { classes: Some(classes.clone()), ..good_options() })
        }));
    }
    for min_pixels in [usize::MAX, 1 << 40] {
        out.push(case("options", format!("min_pixels {min_pixels}"), Want::Objects(0), move |f| f.estimate(vec![f.ape.clone()], &EstimateOptions { min_pixels, ..good_options() })));
    }
    for seed in [u64::MAX, 1 << 63] {
        out.push(case("options", format!("seed {seed}"), Want::Objects(1), move |f| f.estimate(vec![f.ape.clone()], &EstimateOptions { seed, ..good_options() })));
    }
    out
}

fn frame_size_cases() -> Vec<Case> {
    let mut out = Vec::new();
    // The lite SegNet runs at a quarter of the resolution and needs 32 pixels per side there.
    for (w, h) in [(1, 1), (2, 3), (127, 480), (640, 127), (33, 17), (127, 127)] {
        out.push(case("frame size", format!("{w}×{h} frame through SegNet"), code("SIZE_MISMATCH"), move |f| {
            f.est.estimate_poses_blocking(&f.resized(w, h)?, &f.est.segmenter()?, &good_options()).map(|r| r.objects)
        }));
    }
    for (w, h) in [(128, 128), (129, 131), (641, 481), (333, 257)] {
        out.push(case("frame size", format!("{w}×{h} frame through SegNet"), Want::AnyObjects, move |f| {
            f.est.estimate_poses_blocking(&f.resized(w, h)?, &f.est.segmenter()?, &EstimateOptions { refine_iterations: 1, ..good_options() }).map(|r| r.objects)
        }));
    }
    // Frames too small for any crop box: a full mask poses nothing.
    for (w, h) in [(1, 1), (7, 5), (1, 480), (640, 1)] {
        out.push(case("frame size", format!("{w}×{h} frame with a full mask"), Want::Objects(0), move |f| {
            let (w_, h_) = (w as usize, h as usize);
            let frame = f.resized(w, h)?;
            f.estimate_frame(&frame, vec![ObjectMask { class: 0, mask: Mask::new(w_, h_, vec![1; w_ * h_])? }], &EstimateOptions { min_pixels: 1, ..good_options() })
        }));
    }
    out
}

// ---------------------------------------------------------------------------------------------
// Bundles.

/// The header JSON and payload of bundle bytes.
fn split_bundle(bytes: &[u8]) -> (Value, Vec<u8>) {
    let len = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
    (serde_json::from_slice(&bytes[16..16 + len]).unwrap(), bytes[16 + len..].to_vec())
}

fn join_bundle(header: &[u8], payload: &[u8]) -> Vec<u8> {
    let mut out = MAGIC.to_vec();
    out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    out.extend_from_slice(&(header.len() as u32).to_le_bytes());
    out.extend_from_slice(header);
    out.extend_from_slice(payload);
    out
}

/// The model with its header JSON edited.
fn edit_header(model: &[u8], edit: impl Fn(&mut Value)) -> Vec<u8> {
    let (mut header, payload) = split_bundle(model);
    edit(&mut header);
    join_bundle(&serde_json::to_vec(&header).unwrap(), &payload)
}

/// The model with section `name` replaced by `data` (checksums recomputed: only the content is
/// wrong), or dropped for `None`.
fn replace_section(f: &Fixture, name: &str, data: Option<Vec<u8>>) -> Result<Vec<u8>> {
    let bundle = f.bundle();
    let h = &bundle.header;
    let mut b = BundleBuilder::new(h.config.clone(), h.classes.clone(), h.num_points, h.description.clone()).segmentation_downscale(h.segmentation_downscale);
    for s in &h.sections {
        if s.name == name {
            if let Some(d) = &data {
                b = b.section(name, d)?;
            }
        } else {
            b = b.section(&s.name, bundle.section(&s.name).unwrap())?;
        }
    }
    b.to_bytes()
}

fn section_index(header: &Value, name: &str) -> usize {
    header["sections"].as_array().unwrap().iter().position(|s| s["name"] == name).unwrap_or_else(|| panic!("no section {name}"))
}

fn bundle_cases() -> Vec<Case> {
    let mut out = Vec::new();
    let weights = code("INVALID_WEIGHTS");
    let foreign: Vec<(&str, Vec<u8>)> = vec![
        ("empty", vec![]),
        ("15 bytes of the magic", b"MFBUNDLE\x01\x00\x00\x00\x00\x00\x00".to_vec()),
        ("a zip header", b"PK\x03\x04\x14\x00\x00\x00\x08\x00".to_vec()),
        ("JSON", br#"{"format": 1, "sections": []}"#.to_vec()),
        ("4096 zeros", vec![0; 4096]),
        ("4096 random bytes", noise(99, 4096)),
        ("a burnpack", b"NRUB\x01\x00\x10\x00\x00\x00".to_vec()),
    ];
    for (name, bytes) in foreign {
        out.push(case("bundle", format!("foreign: {name}"), weights, move |_| load_bundle(&bytes)));
    }
    out.push(case("bundle", "foreign: a PNG", weights, |f| load_bundle(&f.files.rgb_png)));
    for at in 0..8 {
        out.push(case("bundle", format!("magic byte {at} flipped"), weights, move |f| {
            let mut b = f.model.clone();
            b[at] ^= 0x20;
            load_bundle(&b)
        }));
    }
    for version in [0u32, 2, 256, u32::MAX] {
        out.push(case("bundle", format!("format version {version}"), weights, move |f| {
            let mut b = f.model.clone();
            b[8..12].copy_from_slice(&version.to_le_bytes());
            load_bundle(&b)
        }));
    }
    for (name, len) in [("0", Some(0u32)), ("1", Some(1)), ("u32::MAX", Some(u32::MAX)), ("16 MiB + 1", Some((16 << 20) + 1)), ("one more", None), ("one less", None)] {
        out.push(case("bundle", format!("header length {name}"), weights, move |f| {
            let mut b = f.model.clone();
            let real = u32::from_le_bytes(b[12..16].try_into().unwrap());
            let len = len.unwrap_or(if name == "one more" { real + 1 } else { real - 1 });
            b[12..16].copy_from_slice(&len.to_le_bytes());
            load_bundle(&b)
        }));
    }
    for i in 0..16 {
        out.push(case("bundle", format!("truncated at {i}/16"), weights, move |f| load_bundle(&f.model[..f.model.len() * i / 16])));
    }
    out.push(case("bundle", "truncated by one byte", weights, |f| load_bundle(&f.model[..f.model.len() - 1])));
    // A flipped byte anywhere in the payload: its section's checksum catches it.
    for i in 0..16 {
        out.push(case("bundle", format!("payload byte flipped at {i}/16"), weights, move |f| {
            let (header, payload) = split_bundle(&f.model);
            let mut payload = payload;
            let at = payload.len() * i / 16;
            payload[at] ^= 0x01;
            load_bundle(&join_bundle(&serde_json::to_vec(&header).unwrap(), &payload))
        }));
    }
    // Hostile section tables: sizes and offsets past the file, overflowing, wrong checksums.
    for section in [POSENET, REFINER, SEGNET, "mesh/1"] {
        let edits: Vec<(&str, Box<dyn Fn(&mut Value, u64)>)> = vec![
            ("length u64::MAX", Box::new(|s, _| s["length"] = json!(u64::MAX))),
            ("length 2^62", Box::new(|s, _| s["length"] = json!(1u64 << 62))),
            ("length past the end", Box::new(|s, payload| s["length"] = json!(payload + 1))),
            ("offset u64::MAX", Box::new(|s, _| s["offset"] = json!(u64::MAX))),
            ("offset at the end", Box::new(|s, payload| s["offset"] = json!(payload))),
            ("length negative", Box::new(|s, _| s["length"] = json!(-1))),
            ("checksum zeros", Box::new(|s, _| s["sha256"] = json!("0".repeat(64)))),
            ("checksum empty", Box::new(|s, _| s["sha256"] = json!(""))),
            ("one byte longer", Box::new(|s, _| s["length"] = json!(s["length"].as_u64().unwrap() + 1))),
            ("one byte later", Box::new(|s, _| s["offset"] = json!(s["offset"].as_u64().unwrap() + 1))),
        ];
        for (name, edit) in edits {
            out.push(case("bundle", format!("section {section}: {name}"), weights, move |f| {
                let payload_len = split_bundle(&f.model).1.len() as u64;
                load_bundle(&edit_header(&f.model, |h| {
                    let i = section_index(h, section);
                    edit(&mut h["sections"][i], payload_len)
                }))
            }));
        }
    }
    // Hostile or inconsistent header fields.
    let header_edits: Vec<(&str, Box<dyn Fn(&mut Value)>)> = vec![
        ("format 2 inside", Box::new(|h| h["format"] = json!(2))),
        ("segmentation downscale 0", Box::new(|h| h["segmentation_downscale"] = json!(0))),
        ("segmentation downscale 17", Box::new(|h| h["segmentation_downscale"] = json!(17))),
        ("segmentation downscale 2^40", Box::new(|h| h["segmentation_downscale"] = json!(1u64 << 40))),
        ("no classes", Box::new(|h| h["classes"] = json!([]))),
        ("one class fewer", Box::new(|h| {
            h["classes"].as_array_mut().unwrap().pop();
        })),
        ("classes not a list", Box::new(|h| h["classes"] = json!("ape"))),
        ("0 points", Box::new(|h| h["num_points"] = json!(0))),
        ("2^40 points", Box::new(|h| h["num_points"] = json!(1u64 << 40))),
        ("10^7 points", Box::new(|h| h["num_points"] = json!(10_000_000))),
        ("no posenet section", Box::new(|h| {
            let i = section_index(h, POSENET);
            h["sections"].as_array_mut().unwrap().remove(i);
        })),
        ("no sections", Box::new(|h| h["sections"] = json!([]))),
        ("no config", Box::new(|h| {
            h.as_object_mut().unwrap().remove("config");
        })),
        ("PoseNet knows one object more", Box::new(|h| h["config"]["posenet"]["num_objects"] = json!(9))),
        ("PoseNet head width doubled", Box::new(|h| h["config"]["posenet"]["head"][0] = json!(h["config"]["posenet"]["head"][0].as_u64().unwrap() * 2))),
        ("PoseNet CNN stem one wider", Box::new(|h| h["config"]["posenet"]["cnn"]["layers"][0] = json!(h["config"]["posenet"]["cnn"]["layers"][0].as_u64().unwrap() + 1))),
        ("PoseNet embedding 32", Box::new(|h| h["config"]["posenet"]["cnn"]["embedding"] = json!(32))),
        ("PoseNet without its mask encoder", Box::new(|h| h["config"]["posenet"]["mask"] = json!({"kind": "none"}))),
        ("refiner head width doubled", Box::new(|h| h["config"]["refiner"]["head"][0] = json!(h["config"]["refiner"]["head"][0].as_u64().unwrap() * 2))),
        ("refiner knows one object more", Box::new(|h| h["config"]["refiner"]["num_objects"] = json!(9))),
        ("SegNet stage width doubled", Box::new(|h| h["config"]["segnet"]["stages"][0] = json!(h["config"]["segnet"]["stages"][0].as_u64().unwrap() * 2))),
        ("SegNet 200 labels", Box::new(|h| h["config"]["segnet"]["num_labels"] = json!(200))),
        ("a zero width", Box::new(|h| h["config"]["posenet"]["geometry"][0] = json!(0))),
        ("PoseNet widths 2^40", Box::new(|h| h["config"]["posenet"]["head"] = json!([1u64 << 40, 1u64 << 40, 1u64 << 40]))),
        ("CNN widths 2^20", Box::new(|h| h["config"]["posenet"]["cnn"]["layers"] = json!([1 << 20, 1 << 20, 1 << 20, 1 << 20]))),
        ("pyramid size 100 000", Box::new(|h| h["config"]["posenet"]["cnn"]["pyramid_sizes"] = json!([1, 2, 3, 100_000]))),
        ("SegNet 2^32 labels", Box::new(|h| h["config"]["segnet"]["num_labels"] = json!(1u64 << 32))),
        ("mask encoder pyramid size 2^20", Box::new(|h| h["config"]["posenet"]["mask"]["pyramid_sizes"] = json!([1, 2, 3, 1 << 20]))),
        ("PoseNet input size 2^20", Box::new(|h| h["config"]["posenet"]["input_size"] = json!([1 << 20, 1 << 20]))),
        ("PoseNet input size 8192", Box::new(|h| h["config"]["posenet"]["input_size"] = json!([8192, 8192]))),
        ("PoseNet input size 60", Box::new(|h| h["config"]["posenet"]["input_size"] = json!([60, 60]))),
        ("PoseNet config 2^40 points", Box::new(|h| h["config"]["posenet"]["num_points"] = json!(1u64 << 40))),
        ("refiner config 2^40 points", Box::new(|h| h["config"]["refiner"]["num_points"] = json!(1u64 << 40))),
    ];
    for (name, edit) in header_edits {
        out.push(case("bundle", format!("header: {name}"), weights, move |f| load_and_estimate(f, &edit_header(&f.model, &edit))));
    }
    // f16 storage (`compose-bundle --f16`): the same hostile widths with half-precision records,
    // which are widened to f32 on load, before the shape check.
    out.push(case("bundle", "header: PoseNet widths 2^40, f16 weights", weights, |f| {
        let half = replace_section(f, POSENET, Some(maskedfusion::weights::to_half_bytes(f.bundle().section(POSENET).unwrap())?))?;
        load_and_estimate(f, &edit_header(&half, |h| h["config"]["posenet"]["head"] = json!([1u64 << 40, 1u64 << 40, 1u64 << 40])))
    }));
    out.push(case("bundle", "header: not JSON", weights, |f| {
        let (_, payload) = split_bundle(&f.model);
        load_bundle(&join_bundle(b"{\"format\": 1, \"config\": ", &payload))
    }));
    out.push(case("bundle", "header: a JSON array", weights, |f| load_bundle(&join_bundle(b"[1, 2, 3]", &split_bundle(&f.model).1))));
    out.push(case("bundle", "header: 100 000 nested objects", weights, |f| {
        let deep = "{\"a\":".repeat(100_000) + "1" + &"}".repeat(100_000);
        load_bundle(&join_bundle(deep.as_bytes(), &split_bundle(&f.model).1))
    }));
    // Sections with the right checksum and the wrong content: other networks' weights (wrong
    // tensor shapes and names), garbage, nothing, half a record, a record with a hostile header.
    let swaps: Vec<(&str, &str, Box<dyn Fn(&Fixture) -> Option<Vec<u8>>>)> = vec![
        (POSENET, "the refiner's weights", Box::new(|f| Some(f.bundle().section(REFINER).unwrap().to_vec()))),
        (POSENET, "SegNet's weights", Box::new(|f| Some(f.bundle().section(SEGNET).unwrap().to_vec()))),
        (REFINER, "PoseNet's weights", Box::new(|f| Some(f.bundle().section(POSENET).unwrap().to_vec()))),
        (SEGNET, "the refiner's weights", Box::new(|f| Some(f.bundle().section(REFINER).unwrap().to_vec()))),
        (POSENET, "nothing", Box::new(|_| Some(vec![]))),
        (SEGNET, "random bytes", Box::new(|_| Some(noise(7, 10_000)))),
        (REFINER, "a PNG", Box::new(|f| Some(f.files.label_png.clone()))),
        (POSENET, "its first half", Box::new(|f| {
            let s = f.bundle().section(POSENET).unwrap().to_vec();
            Some(s[..s.len() / 2].to_vec())
        })),
        (POSENET, "a record declaring 4 GiB of metadata", Box::new(|f| {
            let mut s = f.bundle().section(POSENET).unwrap().to_vec();
            s[6..10].copy_from_slice(&u32::MAX.to_le_bytes());
            Some(s)
        })),
        (SEGNET, "a record of another version", Box::new(|f| {
            let mut s = f.bundle().section(SEGNET).unwrap().to_vec();
            s[4..6].copy_from_slice(&0x7fffu16.to_le_bytes());
            Some(s)
        })),
        (REFINER, "a record with garbage metadata", Box::new(|f| {
            let mut s = f.bundle().section(REFINER).unwrap().to_vec();
            for b in &mut s[10..200] {
                *b = !*b;
            }
            Some(s)
        })),
        (POSENET, "SegNet's weights in f16", Box::new(|f| Some(maskedfusion::weights::to_half_bytes(f.bundle().section(SEGNET).unwrap()).expect("an f16 copy")))),
        (POSENET, "the first half of its f16 copy", Box::new(|f| {
            let s = maskedfusion::weights::to_half_bytes(f.bundle().section(POSENET).unwrap()).expect("an f16 copy");
            Some(s[..s.len() / 2].to_vec())
        })),
        (POSENET, "no section", Box::new(|_| None)),
    ];
    for (section, name, data) in swaps {
        out.push(case("bundle", format!("{section} holds {name}"), weights, move |f| load_bundle(&replace_section(f, section, data(f))?)));
    }
    out
}

// ---------------------------------------------------------------------------------------------
// The run.

struct Outcome {
    name: String,
    group: &'static str,
    got: std::result::Result<std::result::Result<Vec<ObjectPose>, Error>, String>,
    want: Want,
    peak: usize,
    elapsed: Duration,
    good_after: std::result::Result<bool, String>,
}

fn run_one(f: &Fixture, c: &Case) -> Outcome {
    {
        let mut name = CASE_NAME.lock().unwrap();
        let label = format!("{}: {}", c.group, c.name);
        let n = label.len().min(name.0.len());
        name.0[..n].copy_from_slice(&label.as_bytes()[..n]);
        name.1 = n;
    }
    let base = LIVE.load(Relaxed);
    PEAK.store(base, Relaxed);
    let start = Instant::now();
    DEADLINE_MS.store(epoch().elapsed().as_millis() as u64 + CASE_DEADLINE.as_millis() as u64, Relaxed);
    IN_CASE.store(true, Relaxed);
    let got = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| (c.run)(f))).map_err(|p| {
        p.downcast_ref::<String>().cloned().or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string())).unwrap_or_default()
    });
    IN_CASE.store(false, Relaxed);
    let elapsed = start.elapsed();
    let peak = PEAK.load(Relaxed).saturating_sub(base);
    // The same estimator, the good frame, the same poses.
    let good_after = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        f.estimate(vec![f.ape.clone()], &good_options()).map(|p| same_poses(&p, &f.baseline)).unwrap_or(false)
    }))
    .map_err(|_| "panicked".to_string());
    DEADLINE_MS.store(0, Relaxed);
    Outcome { name: c.name.clone(), group: c.group, got, want: c.want, peak, elapsed, good_after }
}

fn check(o: &Outcome) -> Option<String> {
    let what = format!("[{}] {}", o.group, o.name);
    let got = match &o.got {
        Err(panic) => return Some(format!("{what}: panicked: {panic}")),
        Ok(r) => r,
    };
    let verdict = match (o.want, got) {
        (Want::Code(c), Err(e)) if e.code() == c => None,
        (Want::Code(c), Err(e)) => Some(format!("expected {c}, got {}: {e}", e.code())),
        (Want::Code(c), Ok(p)) => Some(format!("expected {c}, got a result with {} objects", p.len())),
        (Want::Objects(n), Ok(p)) if p.len() == n && poses_are_finite(p) => None,
        (Want::AnyObjects, Ok(p)) if poses_are_finite(p) => None,
        (want, Ok(p)) => Some(format!("expected {want:?}, got {} objects (finite: {})", p.len(), poses_are_finite(p))),
        (want, Err(e)) => Some(format!("expected {want:?}, got {}: {e}", e.code())),
    };
    let verdict = verdict.or_else(|| (o.peak > CASE_BUDGET).then(|| format!("allocated {} MiB at its peak", o.peak >> 20)));
    let verdict = verdict.or_else(|| match &o.good_after {
        Ok(true) => None,
        Ok(false) => Some("the estimator no longer poses the good frame as before".into()),
        Err(e) => Some(format!("the good frame afterwards {e}")),
    });
    verdict.map(|v| format!("{what}: {v}"))
}

#[test]
fn bad_inputs_end_in_typed_errors_and_leave_the_estimator_working() {
    start_watchdog();
    let f = fixture();
    let groups: Vec<Vec<Case>> = vec![rgb_cases(), depth_cases(), frame_cases(), intrinsics_cases(), decode_cases(), mask_cases(), option_cases(), frame_size_cases(), bundle_cases()];
    // MF_BAD_INPUTS=text runs only the cases whose `group: name` contains it (debugging).
    let only = std::env::var("MF_BAD_INPUTS").unwrap_or_default();
    let cases: Vec<Case> = groups.into_iter().flatten().filter(|c| format!("{}: {}", c.group, c.name).contains(&only)).collect();
    let mut names = std::collections::BTreeSet::new();
    for c in &cases {
        assert!(names.insert(format!("{}: {}", c.group, c.name)), "duplicate case name {}", c.name);
    }
    let outcomes: Vec<Outcome> = cases.iter().map(|c| run_one(&f, c)).collect();
    let failures: Vec<String> = outcomes.iter().filter_map(check).collect();

    let mut per_group: std::collections::BTreeMap<&str, (usize, usize, Duration)> = Default::default();
    for o in &outcomes {
        let e = per_group.entry(o.group).or_default();
        e.0 += 1;
        e.1 = e.1.max(o.peak);
        e.2 = e.2.max(o.elapsed);
    }
    println!("{} cases:", outcomes.len());
    for (group, (n, peak, slowest)) in &per_group {
        println!("  {group:14} {n:4} cases, peak {:6.1} MiB, slowest {:7.1} ms", *peak as f64 / (1 << 20) as f64, slowest.as_secs_f64() * 1e3);
    }
    let errors = outcomes.iter().filter(|o| matches!(o.got, Ok(Err(_)))).count();
    println!("  {errors} typed errors, {} defined results", outcomes.len() - errors);
    assert!(!only.is_empty() || outcomes.len() >= 200, "only {} cases", outcomes.len());
    assert!(failures.is_empty(), "{} of {} cases failed:\n{}", failures.len(), outcomes.len(), failures.join("\n"));
}
