//! Training (native): DenseFusion's losses and the training loops of the networks.

pub mod examples;
pub mod loss;
pub mod plot;
pub mod pose;
pub mod refine;
pub mod seg;

use crate::error::{Error, Result};
use burn::prelude::Device;
use std::path::Path;

/// The autodiff device a run trains on: `flex` (default, CPU), `ndarray` (CPU), and, in builds
/// with the cargo feature of the same name, `vulkan` or `cuda` (the GPU backends burn offers;
/// e.g. `cargo run --release --features cuda -- train pose --config run.json` with
/// `"device": "cuda"` on a GPU box).
pub fn training_device(name: &str) -> Result<Device> {
    #[allow(deprecated)]
    let device = match name {
        "flex" | "" => Device::flex(),
        "ndarray" => Device::ndarray(),
        #[cfg(feature = "vulkan")]
        "vulkan" => Device::vulkan(burn::tensor::DeviceKind::DefaultDevice),
        #[cfg(feature = "cuda")]
        "cuda" => Device::cuda(burn::tensor::DeviceIndex::Default),
        other => {
            return Err(Error::InvalidArgument(format!(
                "training device `{other}` is not available in this build (flex, ndarray; vulkan and cuda need the cargo features of that name)"
            )));
        }
    };
    Ok(device.autodiff())
}

/// Writes `data` to `dir/name` through a temporary file and a rename, so an interrupted run
/// never leaves a torn checkpoint.
pub fn write_atomic(dir: &Path, name: &str, data: &[u8]) -> Result<()> {
    let tmp = dir.join(format!("{name}.tmp"));
    std::fs::write(&tmp, data).map_err(|e| Error::Io(format!("{}: {e}", tmp.display())))?;
    std::fs::rename(&tmp, dir.join(name)).map_err(|e| Error::Io(format!("{}: {e}", dir.display())))
}

/// Saves a run's checkpoint: the network's weights (`weights_file`), the optimiser state,
/// `state.json`, the bundle with section `section` replaced, and the loss curve.
pub fn save_checkpoint(
    out: &Path,
    weights_file: &str,
    section: &str,
    weights: &[u8],
    optim: &burn::optim::ModuleOptimizer,
    state: &pose::TrainState,
    init_bundle: &[u8],
) -> Result<()> {
    write_atomic(out, weights_file, weights)?;
    let ob = optim.into_bytes().map_err(|e| Error::InvalidWeights(format!("optimizer state: {e:?}")))?;
    write_atomic(out, "optimizer.bpk", &ob)?;
    let st = serde_json::to_string_pretty(state).map_err(|e| Error::InvalidArgument(e.to_string()))?;
    write_atomic(out, "state.json", st.as_bytes())?;
    write_atomic(out, "bundle.mfb", &pose::replace_section(init_bundle, section, weights)?)?;
    plot::loss_curve(&out.join("log.csv"), &out.join("loss.png"))
}
