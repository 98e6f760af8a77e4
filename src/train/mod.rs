//! Training (native): DenseFusion's losses and the training loops of the networks.

pub mod examples;
pub mod loss;
pub mod parallel;
pub mod plot;
pub mod pose;
pub mod refine;
pub mod seg;

use crate::bundle::{Bundle, Header};
use crate::error::{Error, Result};
use burn::optim::{AdamConfig, ModuleOptimizer};
use burn::prelude::Device;
use std::io::Write;
use std::path::{Path, PathBuf};

/// The autodiff training devices of `spec`: one name, or several comma-separated for
/// data-parallel training ([`parallel::DataParallel`], the first is the main device). Names:
/// `flex` (CPU, default), `ndarray`, and in builds with that cargo feature `cuda` / `cuda:N` and
/// `vulkan` / `vulkan:N` (the N-th discrete GPU).
pub fn training_devices(spec: &str) -> Result<Vec<Device>> {
    let spec = if spec.trim().is_empty() { "flex" } else { spec };
    spec.split(',').map(|name| training_device(name.trim())).collect()
}

/// One autodiff training device by name (see [`training_devices`]).
pub fn training_device(name: &str) -> Result<Device> {
    let (kind, index) = match name.split_once(':') {
        Some((k, i)) => {
            let i: usize = i.parse().map_err(|_| Error::InvalidArgument(format!("training device `{name}`: bad device index")))?;
            (k, Some(i))
        }
        None => (name, None),
    };
    #[allow(deprecated)]
    let device = match (kind, index) {
        ("flex" | "", None) => Device::flex(),
        ("ndarray", None) => Device::ndarray(),
        #[cfg(feature = "vulkan")]
        ("vulkan", i) => Device::vulkan(i.map_or(burn::tensor::DeviceKind::DefaultDevice, burn::tensor::DeviceKind::DiscreteGpu)),
        #[cfg(feature = "cuda")]
        ("cuda", i) => Device::cuda(i.map_or(burn::tensor::DeviceIndex::Default, burn::tensor::DeviceIndex::Specified)),
        _ => {
            return Err(Error::InvalidArgument(format!(
                "training device `{name}` is not available in this build (flex, ndarray; vulkan[:N] and cuda[:N] need the cargo features of that name)"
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

/// A training run's folder, shared by the three training loops: `config.json` (the run's
/// config), the init bundle, `state.json` + `WEIGHTS.bpk` + `optimizer.bpk` (the last checkpoint,
/// resumed from), `log.csv` (appended to), `loss.png` and `bundle.mfb` (the init bundle with the
/// trained section swapped in).
pub struct RunFolder {
    out: PathBuf,
    weights_file: &'static str,
    section: &'static str,
    init_bytes: Vec<u8>,
    /// The init bundle's header (config, classes, point count).
    pub header: Header,
    /// Where the run stands; the loops advance it, [`Self::checkpoint`] saves it.
    pub state: pose::TrainState,
    resume: bool,
    log: std::fs::File,
    start: std::time::Instant,
    base_seconds: f64,
}

impl RunFolder {
    /// Opens (or starts) the run in `out` training section `section` of the bundle `init`,
    /// checkpointed as `weights_file`; `csv_header` starts a new `log.csv`.
    pub fn open(
        out: &Path,
        config: &impl serde::Serialize,
        init: &Path,
        weights_file: &'static str,
        section: &'static str,
        csv_header: &str,
    ) -> Result<Self> {
        let io = |p: &Path, e: std::io::Error| Error::Io(format!("{}: {e}", p.display()));
        std::fs::create_dir_all(out).map_err(|e| io(out, e))?;
        let config_json = serde_json::to_string_pretty(config).map_err(|e| Error::InvalidArgument(e.to_string()))?;
        std::fs::write(out.join("config.json"), config_json).map_err(|e| io(out, e))?;
        let init_bytes = std::fs::read(init).map_err(|e| io(init, e))?;
        let header = Bundle::from_bytes(&init_bytes)?.header;
        let state: pose::TrainState = match std::fs::read_to_string(out.join("state.json")) {
            Ok(s) => serde_json::from_str(&s).map_err(|e| Error::InvalidArgument(format!("state.json: {e}")))?,
            Err(_) => pose::TrainState::default(),
        };
        let resume = out.join(weights_file).is_file();
        let log_path = out.join("log.csv");
        let new_log = !log_path.is_file();
        let mut log = std::fs::OpenOptions::new().create(true).append(true).open(&log_path).map_err(|e| io(&log_path, e))?;
        if new_log {
            writeln!(log, "{csv_header}").map_err(|e| io(&log_path, e))?;
        }
        let base_seconds = state.seconds;
        Ok(Self { out: out.to_path_buf(), weights_file, section, init_bytes, header, state, resume, log, start: std::time::Instant::now(), base_seconds })
    }

    /// The init bundle.
    pub fn bundle(&self) -> Result<Bundle> {
        Bundle::from_bytes(&self.init_bytes)
    }

    /// The weights to start from: the checkpoint when resuming, else the init bundle's section.
    pub fn start_weights(&self) -> Result<Vec<u8>> {
        if self.resume {
            let p = self.out.join(self.weights_file);
            return std::fs::read(&p).map_err(|e| Error::Io(format!("{}: {e}", p.display())));
        }
        let bundle = self.bundle()?;
        let bytes = bundle.section(self.section).ok_or_else(|| Error::InvalidWeights(format!("init bundle has no {} section", self.section)))?;
        Ok(bytes.to_vec())
    }

    /// A fresh Adam optimiser, or the checkpointed one when resuming.
    pub fn optimizer(&self) -> Result<ModuleOptimizer> {
        let optim = AdamConfig::new().init();
        let p = self.out.join("optimizer.bpk");
        if !(self.resume && p.is_file()) {
            return Ok(optim);
        }
        let bytes = std::fs::read(&p).map_err(|e| Error::Io(format!("{}: {e}", p.display())))?;
        optim
            .from_bytes(burn::tensor::Bytes::from_bytes_vec(bytes))
            .map_err(|e| Error::InvalidWeights(format!("optimizer checkpoint: {e:?}")))
    }

    /// Seconds trained, this process and the runs it resumes.
    pub fn seconds(&self) -> f64 {
        self.base_seconds + self.start.elapsed().as_secs_f64()
    }

    /// Appends one row to `log.csv`.
    pub fn log(&mut self, row: std::fmt::Arguments<'_>) -> Result<()> {
        writeln!(self.log, "{row}").map_err(|e| Error::Io(format!("{}: {e}", self.out.join("log.csv").display())))
    }

    /// Saves a checkpoint of `weights` (the trained network, burnpack) and `optim` with the
    /// current state.
    pub fn checkpoint(&mut self, weights: &[u8], optim: &ModuleOptimizer) -> Result<()> {
        self.state.seconds = self.seconds();
        save_checkpoint(&self.out, self.weights_file, self.section, weights, optim, &self.state, &self.init_bytes)
    }

    /// Ends an epoch: the state moves to the next one, and a checkpoint is saved.
    pub fn end_epoch(&mut self, weights: &[u8], optim: &ModuleOptimizer) -> Result<()> {
        self.state.epoch += 1;
        self.state.position = 0;
        self.checkpoint(weights, optim)
    }

    pub fn out(&self) -> &Path {
        &self.out
    }
}
