//! Network parity with the reference PyTorch code inside wasm32 in headless Chromium, on every
//! backend a page can use: burn-flex and burn-ndarray compiled to wasm32 (the CPU fallback) and
//! WebGPU. Same tolerances as the native tests (`tests/parity_*.rs`): 1e-4 absolute for PoseNet,
//! refiner and poses (and `which_max` identical), SegNet logits 5e-4 and labels equal wherever the
//! reference's top-1/top-2 margin exceeds 1e-3. Shapes and counts come from the fixture files and
//! the converted checkpoints' configs, never from constants.
//!
//! The checkpoints are converted natively to burnpack at test time (`scripts/test.sh` runs
//! `maskedfusion convert … X.bpk.gz` into `MF_CONVERTED_FIXTURES`, default `.work/fixtures-bpk`)
//! and embedded with `include_bytes!`; a missing file fails the build.
//!
//! WebGPU runs on SwiftShader in CI (a CPU emulation: ~90 s for one DenseFusion PoseNet); every
//! case runs on every backend, WebGPU included (the browser suite takes ~6 min).
#![cfg(target_arch = "wasm32")]

#[macro_use]
mod web_common;

use maskedfusion::nn::{EstimateInput, Refinement, SegNet, estimate_async};
use maskedfusion::tensorfile::Array;
use wasm_bindgen_test::{wasm_bindgen_test, wasm_bindgen_test_configure};
use web_common::*;

// A dedicated worker, as the SDK's worker mode: a CPU forward pass is one synchronous call
// (burn-ndarray in wasm32 takes ~30 s for the MaskedFusion PoseNet), which on the page's main
// thread would starve the test runner's WebDriver polling (chromedriver gives up after 30 s).
wasm_bindgen_test_configure!(run_in_dedicated_worker);

const TOL: f32 = 1e-4;
const SEG_TOL: f32 = 5e-4;
const MARGIN: f32 = 1e-3;

static MASKEDFUSION: Converted = converted!("maskedfusion_posenet");
static DENSEFUSION: Converted = converted!("densefusion_posenet");
static REFINER: Converted = converted!("refiner");
static SEGNET: Converted = converted!("segnet");

async fn refiner_matches_reference(backend: Backend) {
    let case = Case::new("refiner", fixture!("refiner.safetensors"));
    let device = backend.device().await;
    let net = REFINER.refiner(&device);
    let start = now_ms();
    let out = net
        .forward(
            tensor::<3>(&case.f32("new_points"), &device),
            tensor::<3>(&case.f32("emb"), &device),
            int_tensor(&case.i64("obj"), [1], &device),
        )
        .expect("forward");
    let r = values(out.rotation).await;
    let t = values(out.translation).await;
    log(&format!("refiner first forward [{}]: {:.0} ms", backend.name(), now_ms() - start));
    check("refiner.pred_r", backend, &r, &case.f32("pred_r"), TOL);
    check("refiner.pred_t", backend, &t, &case.f32("pred_t"), TOL);
}

async fn segnet_matches_reference(backend: Backend) {
    let case = Case::new("segnet", fixture!("segnet.safetensors"));
    let device = backend.device().await;
    let net = SEGNET.segnet(&device);
    let labels = case.i64("labels");
    let margin = case.f32("label_margin");
    let start = now_ms();
    let logits = net.forward(tensor::<4>(&case.f32("input"), &device)).expect("forward");
    let got_labels = int_values(SegNet::labels(logits.clone())).await;
    let logits = values(logits).await;
    log(&format!("segnet first forward [{}]: {:.0} ms", backend.name(), now_ms() - start));
    check("segnet.logits", backend, &logits, &case.f32("logits"), SEG_TOL);
    assert_eq!(got_labels.len(), labels.len(), "label count [{}]", backend.name());
    let mut compared = 0;
    for (i, (&got, &want)) in got_labels.iter().zip(&labels.data).enumerate() {
        if margin.data[i] > MARGIN {
            compared += 1;
            assert_eq!(got, want, "label of pixel {i} [{}] (margin {})", backend.name(), margin.data[i]);
        }
    }
    log(&format!("segnet.labels [{}]: {compared} of {} pixels compared, all equal", backend.name(), labels.len()));
}

async fn posenet_matches_reference(backend: Backend, case: Case, weights: &Converted) {
    let device = backend.device().await;
    let net = weights.posenet(&device);
    let points = case.f32("points");
    let n = points.shape[1];
    let mask = net.uses_mask().then(|| tensor::<4>(&case.f32("mask"), &device));
    let start = now_ms();
    let out = net
        .forward(
            tensor::<4>(&case.f32("img"), &device),
            mask,
            tensor::<3>(&points, &device),
            int_tensor(&case.i64("choose"), [1, n], &device),
            int_tensor(&case.i64("obj"), [1], &device),
        )
        .expect("forward");
    let r = values(out.rotation).await;
    let t = values(out.translation).await;
    let c = values(out.confidence).await;
    let e = values(out.embedding).await;
    let name = case.name;
    log(&format!("{name} first forward [{}]: {:.0} ms", backend.name(), now_ms() - start));
    check(&format!("{name}.pred_r"), backend, &r, &case.f32("pred_r"), TOL);
    check(&format!("{name}.pred_t"), backend, &t, &case.f32("pred_t"), TOL);
    check(&format!("{name}.pred_c"), backend, &c, &case.f32("pred_c"), TOL);
    check(&format!("{name}.emb"), backend, &e, &case.f32("emb"), TOL);
}

fn pose_values(q: [f64; 4], t: [f64; 3]) -> Vec<f32> {
    q.iter().chain(&t).map(|&v| v as f32).collect()
}

fn row(a: &Array<f32>, i: usize) -> Array<f32> {
    let width: usize = a.shape[1..].iter().product();
    Array { shape: a.shape[1..].to_vec(), data: a.data[i * width..(i + 1) * width].to_vec() }
}

/// The released LineMOD evaluation loop (MaskedFusion PoseNet + the fixture's number of refiner
/// iterations) through `estimate_async`, as the browser pipeline runs it.
async fn full_estimate_matches_reference(backend: Backend) {
    let case = Case::new("full_estimate", fixture!("full_estimate.safetensors"));
    let device = backend.device().await;
    let posenet = MASKEDFUSION.posenet(&device);
    let refiner = REFINER.refiner(&device);
    let points = case.f32("points");
    let choose = case.i64("choose");
    let refined = case.f32("poses_refined");
    let iterations = refined.shape[0];
    let input = EstimateInput {
        image: tensor::<4>(&case.f32("img"), &device),
        mask: Some(tensor::<4>(&case.f32("mask"), &device)),
        points: &points.data,
        choose: &choose.data,
        obj: case.i64("obj").data[0] as usize,
    };
    let start = now_ms();
    let est = estimate_async(&posenet, Some(Refinement { refiner: &refiner, iterations }), &input)
        .await
        .expect("estimate");
    let b = backend.name();
    log(&format!("full estimate [{b}]: {:.0} ms ({iterations} refiner iterations)", now_ms() - start));
    assert_eq!(est.which_max, case.i64("which_max").data[0] as usize, "which_max [{b}]");
    let p = est.posenet_pose;
    check("pose_posenet", backend, &pose_values(p.q, p.t), &case.f32("pose_posenet"), TOL);
    assert_eq!(est.iterations.len(), iterations);
    let (new_points, refiner_r, refiner_t) = (case.f32("new_points"), case.f32("refiner_r"), case.f32("refiner_t"));
    for (i, step) in est.iterations.iter().enumerate() {
        check(&format!("new_points[{i}]"), backend, &step.new_points, &row(&new_points, i), TOL);
        check(&format!("refiner_r[{i}]"), backend, &step.correction_q, &row(&refiner_r, i), TOL);
        check(&format!("refiner_t[{i}]"), backend, &step.correction_t, &row(&refiner_t, i), TOL);
        check(&format!("poses_refined[{i}]"), backend, &pose_values(step.pose.q, step.pose.t), &row(&refined, i), TOL);
    }
    let last = est.pose();
    check("final_q", backend, &pose_values(last.q, [0.0; 3])[..4], &case.f32("final_q"), TOL);
    check("final_t", backend, &last.t.map(|v| v as f32), &case.f32("final_t"), TOL);
}

fn maskedfusion_case() -> Case {
    Case::new("maskedfusion_posenet", fixture!("maskedfusion_posenet.safetensors"))
}

fn densefusion_case() -> Case {
    Case::new("densefusion_posenet", fixture!("densefusion_posenet.safetensors"))
}

// Refiner: every backend.

#[wasm_bindgen_test]
async fn refiner_flex() {
    refiner_matches_reference(Backend::Flex).await;
}

#[wasm_bindgen_test]
async fn refiner_ndarray() {
    refiner_matches_reference(Backend::Ndarray).await;
}

#[wasm_bindgen_test]
async fn refiner_webgpu() {
    refiner_matches_reference(Backend::WebGpu).await;
}

// SegNet: every backend (WebGPU: the comparison-based max-unpool of `nn::ops`).

#[wasm_bindgen_test]
async fn segnet_flex() {
    segnet_matches_reference(Backend::Flex).await;
}

/// burn-flex with the host paths off (burn's own convolutions), as the native parity tests also
/// run it: the two flex paths must each match the reference.
#[wasm_bindgen_test]
async fn segnet_flex_burn_conv() {
    let _off = maskedfusion::nn::winograd::ModeGuard::new(maskedfusion::nn::winograd::Mode::Off);
    segnet_matches_reference(Backend::Flex).await;
}

#[wasm_bindgen_test]
async fn segnet_ndarray() {
    segnet_matches_reference(Backend::Ndarray).await;
}

#[wasm_bindgen_test]
async fn segnet_webgpu() {
    segnet_matches_reference(Backend::WebGpu).await;
}

// MaskedFusion PoseNet and the full estimate: the wasm CPU backends.

#[wasm_bindgen_test]
async fn maskedfusion_posenet_flex() {
    posenet_matches_reference(Backend::Flex, maskedfusion_case(), &MASKEDFUSION).await;
}

#[wasm_bindgen_test]
async fn maskedfusion_posenet_ndarray() {
    posenet_matches_reference(Backend::Ndarray, maskedfusion_case(), &MASKEDFUSION).await;
}

#[wasm_bindgen_test]
async fn full_estimate_flex() {
    full_estimate_matches_reference(Backend::Flex).await;
}

#[wasm_bindgen_test]
async fn full_estimate_ndarray() {
    full_estimate_matches_reference(Backend::Ndarray).await;
}

// DenseFusion PoseNet: every backend (on WebGPU it is the PoseNet run: PSPNet, fusion, heads).

#[wasm_bindgen_test]
async fn densefusion_posenet_flex() {
    posenet_matches_reference(Backend::Flex, densefusion_case(), &DENSEFUSION).await;
}

#[wasm_bindgen_test]
async fn densefusion_posenet_ndarray() {
    posenet_matches_reference(Backend::Ndarray, densefusion_case(), &DENSEFUSION).await;
}

#[wasm_bindgen_test]
async fn densefusion_posenet_webgpu() {
    posenet_matches_reference(Backend::WebGpu, densefusion_case(), &DENSEFUSION).await;
}

// MaskedFusion PoseNet and the full estimate on WebGPU: ~1.5 min each on SwiftShader.

#[wasm_bindgen_test]
async fn maskedfusion_posenet_webgpu() {
    posenet_matches_reference(Backend::WebGpu, maskedfusion_case(), &MASKEDFUSION).await;
}

#[wasm_bindgen_test]
async fn full_estimate_webgpu() {
    full_estimate_matches_reference(Backend::WebGpu).await;
}
