//! Helpers of the browser network tests (`tests/web_nn.rs`) and timings (`tests/web_bench.rs`):
//! the backends a page can run (burn-flex and burn-ndarray compiled to wasm32, WebGPU), the
//! reference checkpoints converted to burnpack at test time and embedded in the test binary, and
//! asynchronous readback (the only kind WebGPU allows; the CPU backends accept it too).
#![allow(dead_code)]

use burn::prelude::*;
use maskedfusion::nn::{PoseNet, PoseNetConfig, PoseRefineNet, RefinerConfig, SegNet, SegNetConfig};
use maskedfusion::tensorfile::{Array, TensorFile};
use std::cell::RefCell;
use std::io::Read;

#[path = "../cases/mod.rs"]
mod cases;
pub use cases::*;

/// A reference-fixture file (`MF_FIXTURES_DIR`, resolved by `build.rs`), embedded.
macro_rules! fixture {
    ($name:literal) => {
        include_bytes!(concat!(env!("MF_FIXTURES_DIR"), "/", $name))
    };
}

/// A reference checkpoint converted by `maskedfusion convert` (`scripts/test.sh` writes
/// `<name>.bpk.gz` and the command's JSON report `<name>.json` into `MF_CONVERTED_FIXTURES_DIR`),
/// embedded. A missing file fails the build: there is no skipping.
macro_rules! converted {
    ($name:literal) => {
        $crate::web_common::Converted {
            name: $name,
            weights: include_bytes!(concat!(env!("MF_CONVERTED_FIXTURES_DIR"), "/", $name, ".bpk.gz")),
            report: include_str!(concat!(env!("MF_CONVERTED_FIXTURES_DIR"), "/", $name, ".json")),
        }
    };
}

/// One converted checkpoint: gzipped burnpack and the `convert` report (holds the config).
pub struct Converted {
    pub name: &'static str,
    pub weights: &'static [u8],
    pub report: &'static str,
}

impl Converted {
    fn config<T: serde::de::DeserializeOwned>(&self) -> T {
        let report: serde_json::Value = serde_json::from_str(self.report).expect("convert report JSON");
        serde_json::from_value(report["config"].clone()).unwrap_or_else(|e| panic!("{}: config: {e}", self.name))
    }

    fn burnpack(&self) -> Vec<u8> {
        let mut out = Vec::new();
        flate2::read::GzDecoder::new(self.weights).read_to_end(&mut out).expect("gunzip burnpack");
        out
    }

    pub fn posenet(&self, device: &Device) -> PoseNet {
        let config: PoseNetConfig = self.config();
        let net = PoseNet::new(&config, device).expect("PoseNet::new");
        maskedfusion::weights::load_bytes(net, &self.burnpack()).unwrap_or_else(|e| panic!("{}: {e}", self.name))
    }

    pub fn refiner(&self, device: &Device) -> PoseRefineNet {
        let config: RefinerConfig = self.config();
        let net = PoseRefineNet::new(&config, device).expect("PoseRefineNet::new");
        maskedfusion::weights::load_bytes(net, &self.burnpack()).unwrap_or_else(|e| panic!("{}: {e}", self.name))
    }

    pub fn segnet(&self, device: &Device) -> SegNet {
        let config: SegNetConfig = self.config();
        let net = SegNet::new(&config, device).expect("SegNet::new");
        maskedfusion::weights::load_bytes(net, &self.burnpack()).unwrap_or_else(|e| panic!("{}: {e}", self.name))
    }
}

/// The backends a page can run the networks on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backend {
    Flex,
    Ndarray,
    WebGpu,
}

impl Backend {
    pub fn name(self) -> &'static str {
        match self {
            Backend::Flex => "flex",
            Backend::Ndarray => "ndarray",
            Backend::WebGpu => "webgpu",
        }
    }

    /// The device; WebGPU is initialised once per page (burn refuses a second initialisation).
    #[allow(deprecated)] // Device::ndarray: deprecated upstream, still the product's named CPU fallback.
    pub async fn device(self) -> Device {
        // Test binaries never run the library's `start`; see `maskedfusion::web::init_runtime`.
        maskedfusion::web::init_runtime();
        match self {
            Backend::Flex => Device::flex(),
            Backend::Ndarray => Device::ndarray(),
            Backend::WebGpu => webgpu().await,
        }
    }
}

async fn webgpu() -> Device {
    thread_local! {
        static DEVICE: RefCell<Option<Device>> = const { RefCell::new(None) };
    }
    if let Some(d) = DEVICE.with(|d| d.borrow().clone()) {
        return d;
    }
    let device = Device::wgpu_options()
        .graphics_api(burn::tensor::wgpu::WgpuBackend::WebGpu)
        .init_async()
        .await
        .unwrap_or_else(|e| panic!("WebGPU initialisation failed (is Chromium run with --enable-unsafe-webgpu?): {e:?}"));
    DEVICE.with(|d| *d.borrow_mut() = Some(device.clone()));
    device
}

/// Milliseconds since the page's time origin.
pub fn now_ms() -> f64 {
    maskedfusion::clock::now_ms()
}

pub fn log(s: &str) {
    web_sys::console::log_1(&s.into());
}

/// One fixture case's parsed tensors.
pub struct Case {
    pub name: &'static str,
    file: TensorFile<'static>,
}

impl Case {
    pub fn new(name: &'static str, bytes: &'static [u8]) -> Self {
        Self { name, file: TensorFile::from_bytes(bytes).unwrap_or_else(|e| panic!("{name}: {e}")) }
    }

    pub fn f32(&self, tensor: &str) -> Array<f32> {
        self.file.f32(tensor).unwrap_or_else(|e| panic!("{}: {e}", self.name))
    }

    pub fn i64(&self, tensor: &str) -> Array<i64> {
        self.file.i64(tensor).unwrap_or_else(|e| panic!("{}: {e}", self.name))
    }
}

/// The `full_estimate` fixture case (embedded).
pub fn full_estimate_case() -> FullEstimate {
    let case = Case::new("full_estimate", fixture!("full_estimate.safetensors"));
    FullEstimate::read(case.name, &case.file)
}

/// A float tensor's values (asynchronous readback).
pub async fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    let data = t.into_data_async().await.expect("readback");
    data.try_into_vec_as::<f32>().expect("f32 values")
}

/// An Int tensor's values (asynchronous readback; WebGPU stores i32).
pub async fn int_values<const D: usize>(t: Tensor<D, Int>) -> Vec<i64> {
    let data = t.into_data_async().await.expect("readback");
    data.try_into_vec_as::<i64>().expect("int values")
}

/// Compares, logs the max difference and panics past `tol`.
pub fn check(what: &str, backend: Backend, got: &[f32], want: &Array<f32>, tol: f32) -> f32 {
    let b = backend.name();
    assert_eq!(got.len(), want.len(), "{what} [{b}]: {} values, reference {:?}", got.len(), want.shape);
    assert!(got.iter().all(|v| v.is_finite()), "{what} [{b}]: non-finite output");
    let d = max_abs_diff(got, &want.data);
    log(&format!("{what:<28} [{b:>7}] max |Δ| = {d:.3e}"));
    assert!(d <= tol, "{what} [{b}]: max abs diff {d:e} > {tol:e}");
    d
}
