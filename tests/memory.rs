//! Native memory over many frames (issue #8): the estimate loop on the CPU backends must neither
//! leak nor grow, and dropping an estimator must give back what it held. A counting global
//! allocator is the leak checker here: it sees every byte the process allocates (the networks'
//! tensors, burn's buffers, the pre-processing), so a leak of one buffer per call shows as a
//! steady climb. `scripts/leak-check.sh` runs the CLI under valgrind's memcheck as well.
//!
//! MF_MEMORY_CALLS overrides the number of calls per backend (default 200).
#![cfg(not(target_arch = "wasm32"))]

mod common;

use burn::prelude::*;
use maskedfusion::bundle::Bundle;
use maskedfusion::camera::parse_intrinsics_json;
use maskedfusion::frame::{DepthImage, RgbImage, RgbdFrame};
use maskedfusion::pipeline::{EstimateOptions, Estimator, ObjectMask, ProvidedMasks};
use maskedfusion::preprocess::Mask;
use std::alloc::{GlobalAlloc, Layout, System};
use std::path::PathBuf;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering::Relaxed};

/// Bytes allocated and not yet freed, process-wide.
static LIVE: AtomicUsize = AtomicUsize::new(0);

struct Counting;

// SAFETY: forwards every call to `System` unchanged; only `LIVE` is added.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let p = unsafe { System.alloc(layout) };
        if !p.is_null() {
            LIVE.fetch_add(layout.size(), Relaxed);
        }
        p
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        let p = unsafe { System.alloc_zeroed(layout) };
        if !p.is_null() {
            LIVE.fetch_add(layout.size(), Relaxed);
        }
        p
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) };
        LIVE.fetch_sub(layout.size(), Relaxed);
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let p = unsafe { System.realloc(ptr, layout, new_size) };
        if !p.is_null() {
            LIVE.fetch_sub(layout.size(), Relaxed);
            LIVE.fetch_add(new_size, Relaxed);
        }
        p
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// The tests share one process-wide counter: one at a time.
static SERIAL: Mutex<()> = Mutex::new(());

const WARM_UP: usize = 20;
const SAMPLE_EVERY: usize = 20;
/// Allowed drift of the live bytes after warm-up (issue #8: ±5 %).
const TOLERANCE: f64 = 0.05;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn calls() -> usize {
    std::env::var("MF_MEMORY_CALLS").ok().and_then(|v| v.parse().ok()).unwrap_or(200)
}


/// The bundled LM-O sample with the annotated masks of its objects 1 (ape) and 5 (can).
fn sample() -> (RgbdFrame, Vec<u8>) {
    let dir = root().join("samples/lmo-000003");
    let read = |f: &str| std::fs::read(dir.join(f)).unwrap_or_else(|e| panic!("{}: {e}", dir.join(f).display()));
    let (k, scale) = parse_intrinsics_json(&String::from_utf8(read("camera.json")).unwrap(), None).unwrap();
    let rgb = RgbImage::decode(&read("rgb.png")).unwrap();
    let depth = DepthImage::decode_png(&read("depth.png"), scale.unwrap() as f32 / 1000.0).unwrap();
    let labels = image::load_from_memory(&read("label.png")).unwrap().to_luma8().into_raw();
    (RgbdFrame::new(rgb, depth, k).unwrap(), labels)
}

fn masks(est: &Estimator, frame: &RgbdFrame, labels: &[u8]) -> ProvidedMasks {
    let (w, h) = (frame.width() as usize, frame.height() as usize);
    let objects = [1u32, 5]
        .iter()
        .map(|&id| {
            let class = est.classes().iter().position(|c| c.obj_id == id).expect("class in the bundle");
            ObjectMask { class, mask: Mask::from_labels(w, h, labels, id as u8).unwrap() }
        })
        .collect();
    ProvidedMasks(objects)
}

/// `calls` estimates (2 objects, 2 refiner iterations) on a fresh estimator; the live bytes are
/// sampled after warm-up, then after dropping the estimator.
fn memory_stays_flat(device: Device, name: &str) {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let model = common::init_bundle();
    let (frame, labels) = sample();
    let options = EstimateOptions { refine_iterations: 2, ..Default::default() };
    // One full cycle first: what a backend allocates once per process (thread pools, caches
    // keyed by shape) is not the estimator's.
    {
        let est = Estimator::from_bundle(&Bundle::from_bytes(&model).unwrap(), device.clone()).unwrap();
        let m = masks(&est, &frame, &labels);
        for _ in 0..WARM_UP {
            est.estimate_poses_blocking(&frame, &m, &options).unwrap();
        }
    }
    let before_create = LIVE.load(Relaxed);
    let est = Estimator::from_bundle(&Bundle::from_bytes(&model).unwrap(), device).unwrap();
    let held = LIVE.load(Relaxed) as i64 - before_create as i64;
    let m = masks(&est, &frame, &labels);
    let reference = est.estimate_poses_blocking(&frame, &m, &options).unwrap().objects;
    assert_eq!(reference.len(), 2, "{name}: both objects posed");
    let mut samples = Vec::new();
    for i in 1..=calls() {
        let got = est.estimate_poses_blocking(&frame, &m, &options).unwrap().objects;
        assert_eq!(got.len(), reference.len());
        for (a, b) in got.iter().zip(&reference) {
            assert_eq!(a.quaternion, b.quaternion, "{name}: call {i} gave another pose");
        }
        if i >= WARM_UP && (i - WARM_UP) % SAMPLE_EVERY == 0 {
            samples.push((i, LIVE.load(Relaxed)));
        }
    }
    drop(m);
    drop(est);
    let after_drop = LIVE.load(Relaxed);

    let base = samples[0].1 as f64;
    let drift = samples.iter().map(|&(_, b)| (b as f64 - base).abs() / base).fold(0.0, f64::max);
    let curve: Vec<String> = samples.iter().map(|(i, b)| format!("{i}:{:.3}", *b as f64 / 1048576.0)).collect();
    println!(
        "{name}: model held {:.2} MiB; live MiB by call {}; max drift {:.3} %; after drop {} bytes vs before create",
        held as f64 / 1048576.0,
        curve.join(" "),
        100.0 * drift,
        after_drop as i64 - before_create as i64
    );
    assert!(held > 1_000_000, "{name}: creating the estimator allocated only {held} bytes");
    assert!(drift <= TOLERANCE, "{name}: live bytes drifted {:.2} % after warm-up: {curve:?}", 100.0 * drift);
    assert!(
        (after_drop as i64 - before_create as i64).abs() <= 256 * 1024,
        "{name}: {} bytes stayed allocated after the estimator was dropped",
        after_drop as i64 - before_create as i64
    );
}

#[test]
fn flex_estimates_do_not_leak() {
    memory_stays_flat(Device::flex(), "flex");
}

#[test]
#[allow(deprecated)] // Device::ndarray: deprecated upstream, still the product's named CPU fallback.
fn ndarray_estimates_do_not_leak() {
    memory_stays_flat(Device::ndarray(), "ndarray");
}
