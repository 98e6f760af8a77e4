//! Helpers of the network parity tests: fixture tensors on a device, reference checkpoints,
//! the backends every parity test runs on.
#![allow(dead_code)]

use burn::prelude::*;
use maskedfusion::nn::NetConfig;
use maskedfusion::tensorfile::{Array, TensorFile};
use maskedfusion::weights::StateDict;
use maskedfusion::weights::pth::read_state_dict;

#[path = "../common/mod.rs"]
mod common;
pub use common::cases::*;
pub use common::{fixtures_dir, read_fixture};

/// Every CPU execution path the parity tests cover: ndarray (deprecated upstream, but the
/// product's named CPU fallback, so it stays covered), burn-flex with the 3×3 convolutions in
/// `nn::winograd` (what the pipeline runs) and burn-flex with its own convolutions. Call
/// [`conv_path`] with the name at the top of each case.
#[allow(deprecated)]
pub fn devices() -> Vec<(&'static str, Device)> {
    vec![("ndarray", Device::ndarray()), ("flex", Device::flex()), ("flex-burn-conv", Device::flex())]
}

/// Selects the convolution path of `backend` (a [`devices`] name) on this thread until dropped.
pub fn conv_path(backend: &str) -> maskedfusion::nn::winograd::ModeGuard {
    use maskedfusion::nn::winograd::{Mode, ModeGuard};
    ModeGuard::new(if backend == "flex-burn-conv" { Mode::Off } else { Mode::Auto })
}

/// A fixture case's tensors (owns the bytes; parse with [`Case::file`]).
pub struct Case {
    pub name: String,
    bytes: Vec<u8>,
}

impl Case {
    pub fn load(name: &str) -> Self {
        Self { name: name.to_string(), bytes: read_fixture(&format!("{name}.safetensors")) }
    }

    pub fn file(&self) -> TensorFile<'_> {
        TensorFile::from_bytes(&self.bytes).unwrap_or_else(|e| panic!("{}: {e}", self.name))
    }

    pub fn f32(&self, tensor: &str) -> Array<f32> {
        self.file().f32(tensor).unwrap_or_else(|e| panic!("{}: {e}", self.name))
    }

    pub fn i64(&self, tensor: &str) -> Array<i64> {
        self.file().i64(tensor).unwrap_or_else(|e| panic!("{}: {e}", self.name))
    }
}

/// The `full_estimate` fixture case.
pub fn full_estimate_case() -> FullEstimate {
    let case = Case::load("full_estimate");
    FullEstimate::read(&case.name, &case.file())
}

/// A tensor's values (sync readback: CPU backends).
pub fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_into_vec_as::<f32>().expect("f32 readback")
}

/// Compares and reports; panics past `tol`.
pub fn check(what: &str, backend: &str, got: &[f32], want: &Array<f32>, tol: f32) -> f32 {
    assert_eq!(got.len(), want.len(), "{what} [{backend}]: {} values, reference {:?}", got.len(), want.shape);
    assert!(got.iter().all(|v| v.is_finite()), "{what} [{backend}]: non-finite output");
    let d = max_abs_diff(got, &want.data);
    println!("{what:<28} [{backend:>7}] max |Δ| = {d:.3e}");
    assert!(d <= tol, "{what} [{backend}]: max abs diff {d:e} > {tol:e}");
    d
}

/// A reference checkpoint (`<name>.pth.gz` in the fixture folder) as a state dict.
pub fn state_dict(name: &str) -> StateDict {
    let path = fixtures_dir().join(format!("{name}.pth.gz"));
    read_state_dict(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The reference config, with the object and label counts read from the checkpoints' head
/// shapes (so another fixture set with other counts runs through the same tests).
pub fn reference_config(posenet: Option<&StateDict>, segnet: Option<&StateDict>) -> NetConfig {
    let mut config = NetConfig::reference();
    if let Some(dict) = posenet {
        let objects = dict.tensors.get("conv4_c.bias").map(|t| t.shape[0]).expect("conv4_c.bias");
        config.posenet.num_objects = objects;
        config.refiner.num_objects = objects;
    }
    if let Some(dict) = segnet {
        config.segnet.num_labels = dict.tensors.get("conv11d.bias").map(|t| t.shape[0]).expect("conv11d.bias");
    }
    config
}

/// This process's CPU time (user + system, all threads) in ms, from `/proc/self/stat`
/// (Linux; 10 ms ticks). Robust to other processes competing for the cores, unlike wall time.
pub fn cpu_ms() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    // Fields after the parenthesised command name: state is field 3, utime 14, stime 15.
    let rest = stat.rsplit(')').next().unwrap_or("");
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let ticks = |i: usize| fields.get(i - 3).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    (ticks(14) + ticks(15)) * 10.0
}

/// Median wall time and median process CPU time (ms) of `runs` calls after one warm-up.
pub fn median_ms(runs: usize, mut f: impl FnMut()) -> (f64, f64) {
    f();
    let mut wall = Vec::with_capacity(runs);
    let mut cpu = Vec::with_capacity(runs);
    for _ in 0..runs {
        let (start, start_cpu) = (std::time::Instant::now(), cpu_ms());
        f();
        wall.push(start.elapsed().as_secs_f64() * 1e3);
        cpu.push(cpu_ms() - start_cpu);
    }
    let median = |mut v: Vec<f64>| {
        v.sort_by(|a, b| a.total_cmp(b));
        v[v.len() / 2]
    };
    (median(wall), median(cpu))
}
