//! The fuzzed entry points, one function per target: each takes arbitrary bytes and must return
//! (any typed error is fine) without panicking, hanging or allocating without bound. Shared by
//! the libFuzzer targets (`fuzz/fuzz_targets/`) and by the stable-toolchain replay of the inputs
//! that once failed (`tests/fuzz_regressions.rs`, inputs in `tests/data/fuzz/<target>/`).
#![allow(dead_code)]

use burn::prelude::*;
use maskedfusion::bundle::{Bundle, ClassInfo};
use maskedfusion::camera::{Intrinsics, Viewport, parse_intrinsics_json};
use maskedfusion::frame::{DepthImage, RgbImage, RgbdFrame};
use maskedfusion::nn::{NetConfig, PoseNet, PoseRefineNet};
use maskedfusion::pipeline::{EstimateOptions, Estimator, ObjectMask, ProvidedMasks};
use maskedfusion::preprocess::Mask;
use std::sync::OnceLock;

/// Every target by name.
pub const TARGETS: [(&str, fn(&[u8])); 6] = [
    ("rgb_image", rgb_image),
    ("depth_image", depth_image),
    ("intrinsics", intrinsics),
    ("bundle", bundle),
    ("pth", pth),
    ("preprocess", preprocess),
];

/// 8-bit RGB(A) PNG / JPEG decoding.
pub fn rgb_image(data: &[u8]) {
    if let Ok(img) = RgbImage::decode(data) {
        assert_eq!(img.data.len(), img.width as usize * img.height as usize * 3);
    }
}

const SCALES: [f32; 8] = [0.001, 0.0001, 1.0, 0.0, -0.001, f32::NAN, f32::INFINITY, 1e30];

/// 16-bit depth PNG decoding; the first byte picks the depth scale (also zero, negative, NaN, huge).
pub fn depth_image(data: &[u8]) {
    let Some((&pick, png)) = data.split_first() else { return };
    let scale = SCALES[pick as usize % SCALES.len()];
    if let Ok(d) = DepthImage::decode_png(png, scale) {
        assert_eq!(d.data.len(), d.width as usize * d.height as usize);
        assert!(d.data.iter().all(|v| v.is_finite() && *v >= 0.0), "decoded depth must be finite metres");
    }
}

fn floats(data: &[u8]) -> Vec<f32> {
    data.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect()
}

/// Intrinsics JSON ({fx, fy, cx, cy}, {K}, {cam_K}, BOP scene_camera.json), K as 9 floats, and a
/// WebGL / WebXR projection matrix with its viewport (16 + 4 floats).
pub fn intrinsics(data: &[u8]) {
    if let Ok(text) = std::str::from_utf8(data) {
        for key in [None, Some("0"), Some("1")] {
            if let Ok((k, _)) = parse_intrinsics_json(text, key) {
                assert!(k.fx.is_finite() && k.fx > 0.0 && k.fy.is_finite() && k.fy > 0.0);
            }
        }
    }
    let f = floats(data);
    if f.len() >= 9 {
        let k: Vec<f64> = f[..9].iter().map(|&v| v as f64).collect();
        let _ = Intrinsics::from_k(&k);
    }
    if f.len() >= 20 {
        let viewport = Viewport { x: f[16] as f64, y: f[17] as f64, width: f[18] as f64, height: f[19] as f64 };
        if let Ok(k) = Intrinsics::from_gl_projection(&f[..16], viewport) {
            assert!(k.fx.is_finite() && k.fx > 0.0 && k.cx.is_finite());
        }
    }
}

/// Model bundles; one that parses must also load into an estimator or fail with a typed error.
pub fn bundle(data: &[u8]) {
    if let Ok(bundle) = Bundle::from_bytes(data) {
        let _ = Estimator::from_bundle(&bundle, Device::flex());
    }
}

/// PyTorch checkpoints (zip and legacy pickle formats) read into a state dict.
pub fn pth(data: &[u8]) {
    let _ = maskedfusion::weights::pth::read_state_dict_bytes(data);
}

fn estimator() -> &'static Estimator {
    static EST: OnceLock<Estimator> = OnceLock::new();
    EST.get_or_init(|| {
        let mut config = NetConfig::lite();
        config.posenet.num_objects = 1;
        config.refiner.num_objects = 1;
        let d = Device::flex();
        let posenet = PoseNet::new(&config.posenet, &d).unwrap();
        let refiner = PoseRefineNet::new(&config.refiner, &d).unwrap();
        let class = ClassInfo { obj_id: 1, name: "object".into(), label: 1, diameter: 0.1, symmetric: false };
        let n = config.posenet.num_points;
        Estimator::from_parts(d, config, vec![class], n, None, posenet, Some(refiner)).unwrap()
    })
}

/// A frame and mask of any small size and content through the whole pose pipeline with a caller
/// mask (mask filtering, boxes, masked crop, point selection, back-projection, the untrained lite
/// PoseNet and refiner). Header bytes: width, height, fx, cx, depth scale, refiner iterations.
pub fn preprocess(data: &[u8]) {
    if data.len() < 6 {
        return;
    }
    let w = 1 + (data[0] as u32 % 96);
    let h = 1 + (data[1] as u32 % 96);
    let fx = 1.0 + data[2] as f64 * 4.0;
    let cx = data[3] as f64 * 0.5;
    let scale = [0.001f32, 0.0001, 1.0, 10.0][data[4] as usize % 4];
    let refine = (data[5] % 3) as usize;
    let body = &data[6..];
    let n = (w * h) as usize;
    let byte = |i: usize| body.get(i % body.len().max(1)).copied().unwrap_or(0);
    let rgb: Vec<u8> = (0..n * 3).map(|i| byte(i).wrapping_mul(31)).collect();
    // Depth: raw 16-bit values (0 = missing) times the scale.
    let depth: Vec<f32> = (0..n).map(|i| u16::from_le_bytes([byte(2 * i + 1), byte(2 * i + 7)]) as f32 * scale).collect();
    let mask: Vec<u8> = (0..n).map(|i| if byte(i + 3) & 1 == 1 { 255 } else { 0 }).collect();
    let Ok(k) = Intrinsics::new(fx, fx, cx, cx * h as f64 / w as f64) else { return };
    let (Ok(rgb), Ok(depth)) = (RgbImage::from_interleaved(w, h, 3, &rgb), DepthImage::from_metres(w, h, depth)) else { return };
    let Ok(frame) = RgbdFrame::new(rgb, depth, k) else { return };
    let Ok(mask) = Mask::new(w as usize, h as usize, mask) else { return };
    let options = EstimateOptions { refine_iterations: refine, ..Default::default() };
    if let Ok(r) = estimator().estimate_poses_blocking(&frame, &ProvidedMasks(vec![ObjectMask { class: 0, mask }]), &options) {
        for o in &r.objects {
            assert!(o.pose.translation.iter().all(|v| v.is_finite()), "non-finite translation");
            assert!(o.quaternion.iter().all(|v| v.is_finite()), "non-finite quaternion");
        }
    }
}
