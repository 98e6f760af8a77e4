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

use maskedfusion::nn::{Refinement, SegNet, estimate_async};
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

/// The released LineMOD evaluation loop (MaskedFusion PoseNet + the fixture's number of refiner
/// iterations) through `estimate_async`, as the browser pipeline runs it.
async fn full_estimate_matches_reference(backend: Backend) {
    let case = full_estimate_case();
    let device = backend.device().await;
    let posenet = MASKEDFUSION.posenet(&device);
    let refiner = REFINER.refiner(&device);
    let iterations = case.iterations();
    let input = case.input(&device);
    let start = now_ms();
    let est = estimate_async(&posenet, Some(Refinement { refiner: &refiner, iterations }), &input)
        .await
        .expect("estimate");
    log(&format!("full estimate [{}]: {:.0} ms ({iterations} refiner iterations)", backend.name(), now_ms() - start));
    case.compare(&est, backend.name(), |what, got, want| {
        check(what, backend, got, want, TOL);
    });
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
