//! Forward-pass timings inside wasm32 in headless Chromium (a benchmark, not a test: it asserts
//! nothing about time, and every case is `#[ignore]`d so the parity runs skip it). Per backend
//! (burn-flex and burn-ndarray in wasm32, WebGPU): the reference MaskedFusion PoseNet on the
//! fixture's 120×160 crop, the full estimate (PoseNet + the fixture's refiner iterations), and
//! the lite preset (random weights) PoseNet at 240×320 and SegNet on a 240×320 frame (padded to
//! 256×320, as the pipeline does: SegNet takes multiples of 32); and one 1024² matmul on burn-flex
//! (`bench_flex_matmul_1024`, the gemm kernel alone); `bench_flex_host_gemm` compares the two gemms
//! of the host convolutions (`nn::winograd::HostGemm`) in one build. Each case logs one JSON line
//! (first run, which includes WebGPU's shader compilation, then the median of the timed runs):
//!
//! ```text
//! WASM_BINDGEN_TEST_TIMEOUT=3000 wasm-pack test --headless --chrome --chromedriver /usr/bin/chromedriver \
//!     --release -- --test web_bench -- --include-ignored --nocapture [bench_flex|bench_ndarray|bench_webgpu]
//! ```
//!
//! It embeds the converted checkpoints like `tests/web_nn.rs` (run `scripts/test.sh` once, or its
//! convert step). The native counterpart is `cargo bench --bench networks`.
#![cfg(target_arch = "wasm32")]

#[macro_use]
mod web_common;

use maskedfusion::nn::winograd::{HostGemm, set_host_gemm};
use maskedfusion::nn::{EstimateInput, NetConfig, PoseNet, Refinement, SegNet, estimate_async, image_tensor};
use wasm_bindgen_test::{wasm_bindgen_test, wasm_bindgen_test_configure};
use web_common::*;

// In a dedicated worker (the SDK's worker mode): a CPU forward pass is one synchronous call, and
// burn-ndarray's ~30 s MaskedFusion PoseNet on the main thread starves the runner's WebDriver polling.
wasm_bindgen_test_configure!(run_in_dedicated_worker);

static MASKEDFUSION: Converted = converted!("maskedfusion_posenet");
static REFINER: Converted = converted!("refiner");

/// Timed runs after the first: one on WebGPU, whose SwiftShader adapter is slow (~1.5 min for
/// the reference PoseNet).
fn runs(backend: Backend) -> usize {
    if backend == Backend::WebGpu { 1 } else { 3 }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn report(case: &str, backend: Backend, first: f64, timed: Vec<f64>) {
    let n = timed.len();
    let med = median(timed.clone());
    log(&format!(
        "{{\"case\":\"{case}\",\"backend\":\"{}\",\"first_ms\":{first:.0},\"median_ms\":{med:.0},\"runs\":{n},\"all_ms\":{timed:.0?}}}",
        backend.name()
    ));
}

/// `[first, timed…]` wall times (ms) of `f`.
async fn time<F, Fut>(backend: Backend, mut f: F) -> (f64, Vec<f64>)
where
    F: FnMut() -> Fut,
    Fut: std::future::Future<Output = ()>,
{
    let mut all = Vec::new();
    for _ in 0..=runs(backend) {
        let start = now_ms();
        f().await;
        all.push(now_ms() - start);
    }
    let first = all.remove(0);
    (first, all)
}

async fn reference_posenet(backend: Backend, refine: bool) {
    let case = full_estimate_case();
    let device = backend.device().await;
    let posenet = MASKEDFUSION.posenet(&device);
    let refiner = REFINER.refiner(&device);
    let iterations = case.iterations();
    let (case, device, posenet, refiner) = (&case, &device, &posenet, &refiner);
    let (first, timed) = time(backend, || async move {
        let input = case.input(device);
        let refinement = refine.then_some(Refinement { refiner, iterations });
        estimate_async(posenet, refinement, &input).await.expect("estimate");
    })
    .await;
    let [_, _, h, w] = case.img.shape[..] else { panic!("img rank") };
    let name = if refine {
        format!("full_estimate_{h}x{w}_{iterations}iter")
    } else {
        format!("reference_maskedfusion_posenet_{h}x{w}")
    };
    report(&name, backend, first, timed);
}

const LITE: [usize; 2] = [240, 320];

async fn lite_posenet(backend: Backend) {
    let device = backend.device().await;
    let config = NetConfig::lite();
    let net = PoseNet::new(&config.posenet, &device).expect("lite PoseNet");
    let [h, w] = LITE;
    let n = config.posenet.num_points;
    let image: Vec<f32> = (0..3 * h * w).map(|i| ((i * 7919) % 255) as f32 - 100.0).collect();
    let mask_channels = match &config.posenet.mask {
        maskedfusion::nn::MaskEncoder::Separate(c) => c.in_channels,
        _ => 3,
    };
    let mask: Vec<f32> =
        (0..mask_channels * h * w).map(|i| if (i % (h * w)) % 3 == 0 { 255.0 } else { 0.0 }).collect();
    let points: Vec<f32> = (0..n * 3).map(|i| 0.5 + 0.001 * ((i * 31) % 97) as f32).collect();
    let choose: Vec<i64> = (0..n).map(|i| ((i * 37) % (h * w)) as i64).collect();
    let (image, mask, points, choose, device, net) = (&image, &mask, &points, &choose, &device, &net);
    let (first, timed) = time(backend, || async move {
        let input = EstimateInput {
            image: image_tensor(image.clone(), 3, h, w, device).unwrap(),
            mask: Some(image_tensor(mask.clone(), mask_channels, h, w, device).unwrap()),
            points,
            choose,
            obj: 0,
        };
        estimate_async(net, None, &input).await.expect("estimate");
    })
    .await;
    report(&format!("lite_posenet_{h}x{w}"), backend, first, timed);
}

async fn lite_segnet(backend: Backend) {
    let device = backend.device().await;
    let net = SegNet::new(&NetConfig::lite().segnet, &device).expect("lite SegNet");
    // SegNet takes multiples of 32: the pipeline pads a 240×320 (downscaled) frame to 256×320.
    let [h, w] = LITE.map(|s| s.div_ceil(32) * 32);
    let input: Vec<f32> = (0..3 * h * w).map(|i| ((i * 13) % 255) as f32 - 100.0).collect();
    let (input, device, net) = (&input, &device, &net);
    let (first, timed) = time(backend, || async move {
        let x = image_tensor(input.clone(), 3, h, w, device).unwrap();
        let labels = SegNet::labels(net.forward(x).expect("forward"));
        labels.into_data_async().await.expect("readback");
    })
    .await;
    report(&format!("lite_segnet_{h}x{w}"), backend, first, timed);
}

/// One `[n, n] × [n, n]` matmul on burn-flex (gemm's wasm kernel, the one the CPU passes spend
/// most of their time in), against `cargo bench --bench networks -- --matmul` natively: the
/// ratio of the two is the browser's ceiling for gemm-bound passes.
#[wasm_bindgen_test]
#[ignore]
async fn bench_flex_matmul_1024() {
    let n = 1024;
    let device = Backend::Flex.device().await;
    let a: Vec<f32> = (0..n * n).map(|i| ((i * 7919) % 255) as f32 / 255.0 - 0.5).collect();
    let b: Vec<f32> = (0..n * n).map(|i| ((i * 104_729) % 255) as f32 / 255.0 - 0.5).collect();
    let (a, b, device) = (&a, &b, &device);
    let (first, timed) = time(Backend::Flex, || async move {
        let x = burn::tensor::Tensor::<2>::from_data(burn::tensor::TensorData::new(a.clone(), [n, n]), device);
        let y = burn::tensor::Tensor::<2>::from_data(burn::tensor::TensorData::new(b.clone(), [n, n]), device);
        x.matmul(y).into_data_async().await.expect("readback");
    })
    .await;
    let gmac = (n * n * n) as f64 / 1e9;
    log(&format!("{{\"case\":\"matmul_{n}\",\"gmac_per_s\":{:.1}}}", gmac / (median(timed.clone()) / 1000.0)));
    report(&format!("matmul_{n}"), Backend::Flex, first, timed);
}

/// The two gemms of the host convolutions and 1×1 layers in wasm32 ([`HostGemm`]), in one build,
/// taking turns: the reference full estimate (as `bench_flex_full_estimate`) and one 1024² product
/// through `nn::direct::matmul` (a 1×1 layer's path), 5 rounds each.
#[wasm_bindgen_test]
#[ignore]
async fn bench_flex_host_gemm() {
    let n = 1024;
    let a: Vec<f32> = (0..n * n).map(|i| ((i * 7919) % 255) as f32 / 255.0 - 0.5).collect();
    let b: Vec<f32> = (0..n * n).map(|i| ((i * 104_729) % 255) as f32 / 255.0 - 0.5).collect();
    let case = full_estimate_case();
    let device = Backend::Flex.device().await;
    let posenet = MASKEDFUSION.posenet(&device);
    let refiner = REFINER.refiner(&device);
    let iterations = case.iterations();
    let kernels = [HostGemm::Crate, HostGemm::Simd128];
    let (mut full, mut product) = (vec![Vec::new(); 2], vec![Vec::new(); 2]);
    for round in 0..6 {
        for (k, &kernel) in kernels.iter().enumerate() {
            set_host_gemm(kernel);
            let start = now_ms();
            let input = case.input(&device);
            estimate_async(&posenet, Some(Refinement { refiner: &refiner, iterations }), &input).await.expect("estimate");
            let t_full = now_ms() - start;
            let start = now_ms();
            maskedfusion::nn::direct::matmul(&a, [n, n], &b, [1, n, n]).expect("shapes");
            let t_product = now_ms() - start;
            // Round 0 warms both up.
            if round > 0 {
                full[k].push(t_full);
                product[k].push(t_product);
            }
        }
    }
    set_host_gemm(HostGemm::Simd128);
    for (k, kernel) in kernels.iter().enumerate() {
        let gmac = (n * n * n) as f64 / 1e9 / (median(product[k].clone()) / 1000.0);
        log(&format!(
            "{{\"case\":\"host_gemm\",\"kernel\":\"{kernel:?}\",\"full_estimate_median_ms\":{:.0},\"full_estimate_ms\":{:.0?},\"matmul_{n}_gmac_per_s\":{gmac:.1}}}",
            median(full[k].clone()),
            full[k]
        ));
    }
}

macro_rules! benches {
    ($($backend:ident: $posenet:ident, $full:ident, $lite_posenet:ident, $lite_segnet:ident;)*) => {$(
        #[wasm_bindgen_test]
        #[ignore]
        async fn $posenet() {
            reference_posenet(Backend::$backend, false).await;
        }

        #[wasm_bindgen_test]
        #[ignore]
        async fn $full() {
            reference_posenet(Backend::$backend, true).await;
        }

        #[wasm_bindgen_test]
        #[ignore]
        async fn $lite_posenet() {
            lite_posenet(Backend::$backend).await;
        }

        #[wasm_bindgen_test]
        #[ignore]
        async fn $lite_segnet() {
            lite_segnet(Backend::$backend).await;
        }
    )*};
}

benches! {
    Flex: bench_flex_reference_posenet, bench_flex_full_estimate, bench_flex_lite_posenet, bench_flex_lite_segnet;
    Ndarray: bench_ndarray_reference_posenet, bench_ndarray_full_estimate, bench_ndarray_lite_posenet, bench_ndarray_lite_segnet;
    WebGpu: bench_webgpu_reference_posenet, bench_webgpu_full_estimate, bench_webgpu_lite_posenet, bench_webgpu_lite_segnet;
}
