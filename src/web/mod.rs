//! The wasm-bindgen face of the crate: a thin wrapper over [`crate::pipeline::Estimator`].
//! The TypeScript SDK in `js/` builds the public API (`MaskedFusion.create`, `estimatePoses`,
//! input conversion, workers) on top of these bindings; nothing here knows about the page.
//!
//! Errors reach JS as `Error` objects with a `code` property (the Rust [`Error::code`]), which
//! the SDK rethrows as `MaskedFusionError`.

use crate::bundle::Bundle;
use crate::camera::{Intrinsics, Viewport};
use crate::error::Error;
use crate::frame::{DepthImage, RgbImage, RgbdFrame};
use crate::pipeline::{EstimateOptions, Estimator, FrameResult, ObjectMask, ProvidedMasks};
use crate::preprocess::Mask;
use burn::prelude::*;
use serde::Serialize;
use std::cell::RefCell;
use std::rc::Rc;
use wasm_bindgen::prelude::*;

#[cfg(feature = "threads")]
mod threads;

/// The number of threads the CPU backend uses; always 1 in the single-threaded build (the
/// threaded one, feature `threads`, also exports `buildThreadPool` and `runPoolThread`).
#[cfg(not(feature = "threads"))]
#[wasm_bindgen(js_name = poolThreads)]
pub fn pool_threads() -> usize {
    1
}

/// The embedded default model (`models/default.mfb`), when the build found one.
#[cfg(mf_default_model)]
static DEFAULT_MODEL: &[u8] = include_bytes!(concat!(env!("CARGO_MANIFEST_DIR"), "/models/default.mfb"));
#[cfg(not(mf_default_model))]
static DEFAULT_MODEL: &[u8] = &[];

fn js_error(e: &Error) -> JsValue {
    let err = js_sys::Error::new(&e.to_string());
    let _ = js_sys::Reflect::set(&err, &"code".into(), &e.code().into());
    err.into()
}

fn code_error(code: &str, message: &str) -> JsValue {
    let err = js_sys::Error::new(message);
    let _ = js_sys::Reflect::set(&err, &"code".into(), &code.into());
    err.into()
}

/// Runs the module's static constructors (the `inventory`/`linkme` registrations that burn's
/// WebGPU backend relies on) exactly once; idempotent, cheap after the first call.
///
/// Why explicitly: when a wasm module's code never calls `__wasm_call_ctors` itself, wasm-ld
/// wraps *every export* in a call to it, so each call from JS re-ran all constructors (about
/// 20 ms per call here, and registries grew on every call). Referencing the symbol here turns that
/// off for the whole module; [`start`] (run by the wasm-bindgen glue on instantiation) calls it.
/// Code that enters the module without `start` — `wasm-bindgen-test` binaries — must call this
/// first.
pub fn init_runtime() {
    unsafe extern "C" {
        fn __wasm_call_ctors();
    }
    static ONCE: std::sync::Once = std::sync::Once::new();
    // SAFETY: the linker-synthesised constructor runner takes no arguments; the `Once` makes it
    // run a single time, before anything that reads what it registers.
    ONCE.call_once(|| unsafe { __wasm_call_ctors() });
}

/// The global function the SDK installs to hear of panics (`js/panic.ts`).
const PANIC_LISTENER: &str = "__maskedfusionPanic";

/// Logs Rust panics to the console instead of leaving a bare `unreachable` trap, and tells the
/// SDK's [`PANIC_LISTENER`]: a panic inside an async estimate traps in a microtask, and that
/// call's promise would otherwise never settle.
#[wasm_bindgen(start)]
pub fn start() {
    init_runtime();
    std::panic::set_hook(Box::new(|info| {
        let message = format!("maskedfusion: internal error (panic): {info}");
        web_sys::console::error_1(&message.as_str().into());
        let global = js_sys::global();
        let listener = js_sys::Reflect::get(&global, &PANIC_LISTENER.into()).and_then(|f| f.dyn_into::<js_sys::Function>());
        if let Ok(listener) = listener {
            let _ = listener.call1(&global, &message.into());
        }
    }));
}

/// The global allocator of the wasm build: the system allocator (dlmalloc), counting the bytes it
/// hands out so that [`memory_usage`] can tell a leak from allocator slack. One relaxed atomic
/// add per allocation (plain arithmetic in single-threaded wasm).
mod heap {
    use std::alloc::{GlobalAlloc, Layout, System};
    use std::sync::atomic::{AtomicUsize, Ordering::Relaxed};

    pub static IN_USE: AtomicUsize = AtomicUsize::new(0);
    pub static PEAK: AtomicUsize = AtomicUsize::new(0);

    pub struct Counting;

    fn grew(bytes: usize) {
        let now = IN_USE.fetch_add(bytes, Relaxed) + bytes;
        PEAK.fetch_max(now, Relaxed);
    }

    // SAFETY: every call forwards to `System` unchanged; only the counters are added.
    unsafe impl GlobalAlloc for Counting {
        unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
            let p = unsafe { System.alloc(layout) };
            if !p.is_null() {
                grew(layout.size());
            }
            p
        }
        unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
            let p = unsafe { System.alloc_zeroed(layout) };
            if !p.is_null() {
                grew(layout.size());
            }
            p
        }
        unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
            unsafe { System.dealloc(ptr, layout) };
            IN_USE.fetch_sub(layout.size(), Relaxed);
        }
        unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
            let p = unsafe { System.realloc(ptr, layout, new_size) };
            if !p.is_null() {
                IN_USE.fetch_sub(layout.size(), Relaxed);
                grew(new_size);
            }
            p
        }
    }

    #[global_allocator]
    static ALLOCATOR: Counting = Counting;
}

/// Memory of this wasm instance (the page's, or one worker's): `wasmMemoryBytes` (the linear
/// memory; it only ever grows, as wasm memories do), `heapBytesInUse` (bytes allocated and not
/// yet freed by Rust code: what a leak would raise) and `heapPeakBytes`.
#[wasm_bindgen(js_name = memoryUsage)]
pub fn memory_usage() -> JsValue {
    use std::sync::atomic::Ordering::Relaxed;
    let usage = js_sys::Object::new();
    let pages = core::arch::wasm32::memory_size(0) as f64;
    let _ = js_sys::Reflect::set(&usage, &"wasmMemoryBytes".into(), &(pages * 65536.0).into());
    let _ = js_sys::Reflect::set(&usage, &"heapBytesInUse".into(), &(heap::IN_USE.load(Relaxed) as f64).into());
    let _ = js_sys::Reflect::set(&usage, &"heapPeakBytes".into(), &(heap::PEAK.load(Relaxed) as f64).into());
    usage.into()
}

/// The bytes of the embedded default model, or an empty array when this build has none.
#[wasm_bindgen(js_name = defaultModel)]
pub fn default_model() -> Vec<u8> {
    DEFAULT_MODEL.to_vec()
}

/// The threaded build has no WebGPU backend (see `Cargo.toml`): the SDK loads it for the CPU only.
#[cfg(target_feature = "atomics")]
async fn webgpu_device() -> Result<Device, String> {
    Err("this is the threaded CPU build of maskedfusion, which has no WebGPU backend (the SDK runs WebGPU on its single-threaded build)".to_string())
}

/// The WebGPU device, created once per page or worker (burn refuses a second initialisation).
#[cfg(not(target_feature = "atomics"))]
async fn webgpu_device() -> Result<Device, String> {
    thread_local! {
        static DEVICE: RefCell<Option<Result<Device, String>>> = const { RefCell::new(None) };
    }
    if let Some(d) = DEVICE.with(|d| d.borrow().clone()) {
        return d;
    }
    let gpu = js_sys::Reflect::get(&js_sys::global(), &"navigator".into())
        .ok()
        .and_then(|n| js_sys::Reflect::get(&n, &"gpu".into()).ok())
        .filter(|g| !g.is_undefined() && !g.is_null());
    let result = match gpu {
        None => Err("navigator.gpu is not available in this browser or context".to_string()),
        Some(_) => Device::wgpu_options()
            .graphics_api(burn::tensor::wgpu::WgpuBackend::WebGpu)
            .init_async()
            .await
            .map_err(|e| format!("WebGPU initialisation failed: {e:?}")),
    };
    DEVICE.with(|d| *d.borrow_mut() = Some(result.clone()));
    result
}

/// One loaded model on one backend.
#[wasm_bindgen]
pub struct WasmEstimator {
    inner: Rc<RefCell<Option<Estimator>>>,
    busy: Rc<RefCell<bool>>,
    backend: String,
    fallback_reason: Option<String>,
}

/// A class of the model as JS sees it (camelCase).
#[derive(Serialize)]
#[serde(rename_all = "camelCase")]
struct JsClass {
    obj_id: u32,
    name: String,
    label: u32,
    diameter: f64,
    symmetric: bool,
}

#[derive(Serialize)]
#[serde(rename_all = "camelCase")]
struct JsBox {
    rmin: i64,
    rmax: i64,
    cmin: i64,
    cmax: i64,
}

#[derive(Serialize)]
#[serde(rename_all = "camelCase")]
struct JsObject {
    class_id: u32,
    label: String,
    quaternion: [f64; 4],
    rotation: [f64; 9],
    translation: [f64; 3],
    model_matrix: [f64; 16],
    gl_model_matrix: [f64; 16],
    confidence: f32,
    #[serde(rename = "box")]
    bbox: JsBox,
    mask_pixels: usize,
    depth_fit: Option<f64>,
    timings: crate::pipeline::ObjectTimings,
}

#[derive(Serialize)]
#[serde(rename_all = "camelCase")]
struct JsResult {
    objects: Vec<JsObject>,
    segmentation_ms: f64,
    total_ms: f64,
}

fn to_js(r: FrameResult) -> JsResult {
    let objects = r
        .objects
        .into_iter()
        .map(|o| JsObject {
            class_id: o.obj_id,
            label: o.label,
            quaternion: o.quaternion,
            rotation: [0, 1, 2, 3, 4, 5, 6, 7, 8].map(|i| o.pose.rotation[i / 3][i % 3]),
            translation: o.pose.translation,
            model_matrix: o.pose.to_column_major(),
            gl_model_matrix: o.pose.to_gl_column_major(),
            confidence: o.confidence,
            bbox: JsBox { rmin: o.bbox.rmin, rmax: o.bbox.rmax, cmin: o.bbox.cmin, cmax: o.bbox.cmax },
            mask_pixels: o.mask_pixels,
            depth_fit: o.depth_fit,
            timings: o.timings,
        })
        .collect();
    JsResult { objects, segmentation_ms: r.segmentation_ms, total_ms: r.total_ms }
}

fn serialize<T: Serialize>(v: &T) -> Result<JsValue, JsValue> {
    v.serialize(&serde_wasm_bindgen::Serializer::json_compatible())
        .map_err(|e| code_error("INTERNAL", &format!("cannot convert the result: {e}")))
}

#[wasm_bindgen]
impl WasmEstimator {
    /// Loads `model` (bundle bytes) on `backend`: `"webgpu"`, `"cpu"` or `"auto"` (WebGPU when
    /// an adapter is available, else CPU; the reason for a fallback is kept in `fallbackReason`).
    pub async fn create(model: Vec<u8>, backend: String) -> Result<WasmEstimator, JsValue> {
        let bundle = Bundle::from_bytes(&model).map_err(|e| js_error(&e))?;
        let (device, actual, fallback_reason) = match backend.as_str() {
            "cpu" => (Device::flex(), "cpu", None),
            "webgpu" => match webgpu_device().await {
                Ok(d) => (d, "webgpu", None),
                Err(e) => return Err(code_error("BACKEND_UNAVAILABLE", &e)),
            },
            "auto" => match webgpu_device().await {
                Ok(d) => (d, "webgpu", None),
                Err(e) => (Device::flex(), "cpu", Some(e)),
            },
            other => {
                return Err(code_error(
                    "INVALID_ARGUMENT",
                    &format!("backend must be 'auto', 'webgpu' or 'cpu', got '{other}'"),
                ));
            }
        };
        let estimator = Estimator::from_bundle(&bundle, device).map_err(|e| js_error(&e))?;
        Ok(WasmEstimator {
            inner: Rc::new(RefCell::new(Some(estimator))),
            busy: Rc::new(RefCell::new(false)),
            backend: actual.to_string(),
            fallback_reason,
        })
    }

    /// The backend that actually runs: `"webgpu"` or `"cpu"`.
    #[wasm_bindgen(getter)]
    pub fn backend(&self) -> String {
        self.backend.clone()
    }

    /// Why `"auto"` fell back to the CPU, if it did.
    #[wasm_bindgen(getter, js_name = fallbackReason)]
    pub fn fallback_reason(&self) -> Option<String> {
        self.fallback_reason.clone()
    }

    /// The model's classes: `[{objId, name, label, diameter, symmetric}]`.
    pub fn classes(&self) -> Result<JsValue, JsValue> {
        let inner = self.inner.borrow();
        let est = inner.as_ref().ok_or_else(|| code_error("DISPOSED", "this estimator was disposed"))?;
        let classes: Vec<JsClass> = est
            .classes()
            .iter()
            .map(|c| JsClass { obj_id: c.obj_id, name: c.name.clone(), label: c.label, diameter: c.diameter, symmetric: c.symmetric })
            .collect();
        serialize(&classes)
    }

    /// Whether the model can segment (else masks must be supplied).
    #[wasm_bindgen(js_name = hasSegmentation)]
    pub fn has_segmentation(&self) -> bool {
        self.inner.borrow().as_ref().is_some_and(|e| e.has_segnet())
    }

    /// Estimates poses. `rgb`: `width×height×channels` bytes (3 or 4 channels); `depth`: metres,
    /// `width×height` (0 = no reading); intrinsics in pixels; `options`: JSON of
    /// [`EstimateOptions`]; `masks`: `n` concatenated `width×height` masks for the object ids in
    /// `mask_classes` (empty = run SegNet). Resolves to the result object; rejects with `BUSY` while
    /// another estimate of this estimator runs (a WebGPU read-back suspends it midway: the SDK
    /// queues calls instead), with `DISPOSED` after [`Self::dispose`].
    #[allow(clippy::too_many_arguments)]
    pub fn estimate(
        &self,
        rgb: Vec<u8>,
        width: u32,
        height: u32,
        channels: u32,
        depth: Vec<f32>,
        fx: f64,
        fy: f64,
        cx: f64,
        cy: f64,
        options: String,
        masks: Vec<u8>,
        mask_classes: Vec<u32>,
    ) -> js_sys::Promise {
        let inner = self.inner.clone();
        let busy = self.busy.clone();
        wasm_bindgen_futures::future_to_promise(async move {
            if inner.borrow().is_none() {
                return Err(code_error("DISPOSED", "this estimator was disposed"));
            }
            if *busy.borrow() {
                return Err(code_error("BUSY", "an estimate is already running on this estimator"));
            }
            // All validation before any work.
            let options = parse_options(&options)?;
            options.validate().map_err(|e| js_error(&e))?;
            let k = Intrinsics::new(fx, fy, cx, cy).map_err(|e| js_error(&e))?;
            let rgb = RgbImage::from_interleaved(width, height, channels, &rgb).map_err(|e| js_error(&e))?;
            let depth = DepthImage::from_metres(width, height, depth).map_err(|e| js_error(&e))?;
            let frame = RgbdFrame::new(rgb, depth, k).map_err(|e| js_error(&e))?;
            *busy.borrow_mut() = true;
            let result = {
                let guard = inner.borrow();
                match guard.as_ref() {
                    None => Err(Error::InvalidArgument("disposed".into())),
                    Some(est) => run(est, &frame, &options, masks, mask_classes).await,
                }
            };
            *busy.borrow_mut() = false;
            let result = result.map_err(|e| js_error(&e))?;
            serialize(&to_js(result))
        })
    }

    /// Releases the networks' memory. Idempotent; later calls reject with code `DISPOSED`.
    pub fn dispose(&self) {
        if !*self.busy.borrow() {
            self.inner.borrow_mut().take();
        }
    }

    #[wasm_bindgen(getter)]
    pub fn disposed(&self) -> bool {
        self.inner.borrow().is_none()
    }
}

/// The options JSON: empty (the defaults) or an object whose keys are [`EstimateOptions`]' own
/// (serde alone would also take a JSON array, and would ignore unknown keys).
fn parse_options(text: &str) -> Result<EstimateOptions, JsValue> {
    if text.is_empty() {
        return Ok(EstimateOptions::default());
    }
    let invalid = |message: String| code_error("INVALID_ARGUMENT", &format!("options: {message}"));
    let value: serde_json::Value = serde_json::from_str(text).map_err(|e| invalid(e.to_string()))?;
    let known = serde_json::to_value(EstimateOptions::default()).map_err(|e| invalid(e.to_string()))?;
    let (Some(given), Some(known)) = (value.as_object(), known.as_object()) else {
        return Err(invalid("must be a JSON object".into()));
    };
    if let Some(key) = given.keys().find(|k| !known.contains_key(*k)) {
        return Err(invalid(format!("unknown option `{key}`")));
    }
    serde_json::from_value(value).map_err(|e| invalid(e.to_string()))
}

async fn run(
    est: &Estimator,
    frame: &RgbdFrame,
    options: &EstimateOptions,
    masks: Vec<u8>,
    mask_classes: Vec<u32>,
) -> crate::Result<FrameResult> {
    let (w, h) = (frame.width() as usize, frame.height() as usize);
    if mask_classes.is_empty() {
        if !masks.is_empty() {
            return Err(Error::InvalidMask("masks were given without their classes".into()));
        }
        let seg = est.segmenter_for(options)?;
        return est.estimate_poses(frame, &seg, options).await;
    }
    // Checked: on wasm32 a hostile class count could wrap the product and pass the comparison.
    let needed = mask_classes.len().checked_mul(w * h);
    if needed != Some(masks.len()) {
        return Err(Error::SizeMismatch(format!(
            "{} masks need {}×{} bytes each, got {} bytes",
            mask_classes.len(),
            w,
            h,
            masks.len()
        )));
    }
    let mut list = Vec::with_capacity(mask_classes.len());
    for (i, id) in mask_classes.iter().enumerate() {
        let class = est
            .classes()
            .iter()
            .position(|c| c.obj_id == *id)
            .ok_or_else(|| Error::InvalidMask(format!("mask {i}: the model has no class with id {id}")))?;
        list.push(ObjectMask { class, mask: Mask::new(w, h, masks[i * w * h..(i + 1) * w * h].to_vec())? });
    }
    est.estimate_poses(frame, &ProvidedMasks(list), options).await
}

/// OpenCV intrinsics `{fx, fy, cx, cy}` of an image covering `viewport`, from a WebGL/WebXR
/// column-major projection matrix (see `Intrinsics::from_gl_projection`).
#[wasm_bindgen(js_name = intrinsicsFromProjection)]
pub fn intrinsics_from_projection(projection: Vec<f32>, x: f64, y: f64, width: f64, height: f64) -> Result<JsValue, JsValue> {
    let k = Intrinsics::from_gl_projection(&projection, Viewport { x, y, width, height }).map_err(|e| js_error(&e))?;
    serialize(&k)
}

/// A column-major GL projection matrix for drawing over an image with these intrinsics.
#[wasm_bindgen(js_name = projectionFromIntrinsics)]
pub fn projection_from_intrinsics(fx: f64, fy: f64, cx: f64, cy: f64, width: f64, height: f64, near: f64, far: f64) -> Result<Vec<f32>, JsValue> {
    let k = Intrinsics::new(fx, fy, cx, cy).map_err(|e| js_error(&e))?;
    k.to_gl_projection(width, height, near, far).map(|p| p.to_vec()).map_err(|e| js_error(&e))
}
