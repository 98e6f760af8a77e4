//! Training (native): DenseFusion's losses and the training loops of the networks.

pub mod calibrate;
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

/// The learning rate over a run, a function of how far the run has gone (`progress`, 0 at its
/// first crop or image, 1 after its last: items done over `epochs × items per epoch`, so a resumed
/// run picks the schedule up where it stopped). In the training configs as `lr_schedule`, e.g.
/// `{"kind": "cosine", "min_lr": 1e-5}`; the base rate is the config's `lr`.
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize, serde::Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum LrSchedule {
    /// `lr` throughout (the default).
    #[default]
    Constant,
    /// Cosine annealing from `lr` to `min_lr`, after a linear warm-up from `min_lr` over the first
    /// `warmup` of the run (a fraction, default 0).
    Cosine {
        min_lr: f64,
        #[serde(default)]
        warmup: f64,
    },
    /// `lr × gamma^k` once `k` of the fractions `at` (ascending) have been passed.
    Step { at: Vec<f64>, gamma: f64 },
}

impl LrSchedule {
    /// The rate at `progress` (clamped to 0..=1) for the base rate `lr`.
    pub fn rate(&self, lr: f64, progress: f64) -> f64 {
        let p = if progress.is_finite() { progress.clamp(0.0, 1.0) } else { 0.0 };
        match self {
            LrSchedule::Constant => lr,
            &LrSchedule::Cosine { min_lr, warmup } => {
                let warmup = warmup.clamp(0.0, 1.0);
                if p < warmup {
                    return min_lr + (lr - min_lr) * p / warmup;
                }
                let t = if warmup < 1.0 { (p - warmup) / (1.0 - warmup) } else { 1.0 };
                min_lr + (lr - min_lr) * 0.5 * (1.0 + (std::f64::consts::PI * t).cos())
            }
            LrSchedule::Step { at, gamma } => lr * gamma.powi(at.iter().filter(|&&a| p >= a).count() as i32),
        }
    }

    /// Checks the parameters (a negative or non-finite rate is a config error, not a NaN run).
    pub fn validate(&self) -> Result<()> {
        let ok = match self {
            LrSchedule::Constant => true,
            &LrSchedule::Cosine { min_lr, warmup } => min_lr.is_finite() && min_lr >= 0.0 && (0.0..=1.0).contains(&warmup),
            LrSchedule::Step { at, gamma } => {
                gamma.is_finite() && *gamma > 0.0 && at.iter().all(|a| (0.0..=1.0).contains(a)) && at.windows(2).all(|w| w[0] <= w[1])
            }
        };
        if ok { Ok(()) } else { Err(Error::InvalidArgument(format!("lr_schedule: bad parameters {self:?}"))) }
    }

    /// [`LrSchedule::validate`] and the base rate `lr` (finite, ≥ 0; 0 leaves the weights as
    /// they are).
    pub fn validate_with(&self, lr: f64) -> Result<()> {
        if !(lr.is_finite() && lr >= 0.0) {
            return Err(Error::InvalidArgument(format!("lr must be a finite rate ≥ 0, got {lr}")));
        }
        self.validate()
    }
}

/// How far a run is (see [`LrSchedule`]): `position` items into epoch `epoch` of `epochs`, each
/// of `per_epoch` items.
pub fn run_progress(epoch: usize, position: usize, epochs: usize, per_epoch: usize) -> f64 {
    let total = (epochs * per_epoch).max(1);
    (epoch * per_epoch + position) as f64 / total as f64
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

    /// Whether the run goes on from its own checkpoint (rather than from the init bundle).
    pub fn resumed(&self) -> bool {
        self.resume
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn learning_rate_schedules() {
        let (lr, min) = (1e-3, 1e-5);
        assert_eq!(LrSchedule::Constant.rate(lr, 0.7), lr);
        let cosine = LrSchedule::Cosine { min_lr: min, warmup: 0.0 };
        assert!((cosine.rate(lr, 0.0) - lr).abs() < 1e-15);
        assert!((cosine.rate(lr, 0.5) - (lr + min) / 2.0).abs() < 1e-12);
        assert!((cosine.rate(lr, 1.0) - min).abs() < 1e-15);
        // Past the end (an epoch's last step) and garbage progress stay in range.
        assert!((cosine.rate(lr, 1.3) - min).abs() < 1e-15);
        assert_eq!(cosine.rate(lr, f64::NAN), lr);
        let rates: Vec<f64> = (0..=20).map(|i| cosine.rate(lr, i as f64 / 20.0)).collect();
        assert!(rates.windows(2).all(|w| w[1] <= w[0]), "{rates:?}");
        // Warm-up: linear from min_lr to lr over the first 10 %, then the cosine over the rest.
        let warm = LrSchedule::Cosine { min_lr: min, warmup: 0.1 };
        assert!((warm.rate(lr, 0.0) - min).abs() < 1e-15);
        assert!((warm.rate(lr, 0.05) - (lr + min) / 2.0).abs() < 1e-12);
        assert!((warm.rate(lr, 0.1) - lr).abs() < 1e-15);
        assert!((warm.rate(lr, 0.55) - (lr + min) / 2.0).abs() < 1e-12);
        let step = LrSchedule::Step { at: vec![0.5, 0.75], gamma: 0.1 };
        assert_eq!(step.rate(lr, 0.49), lr);
        assert!((step.rate(lr, 0.5) - 1e-4).abs() < 1e-15);
        assert!((step.rate(lr, 0.9) - 1e-5).abs() < 1e-15);
        // Progress counts items over the whole run, so a resumed run continues the curve.
        assert_eq!(run_progress(1, 50, 4, 100), 0.375);
        assert_eq!(run_progress(0, 0, 0, 0), 0.0);
        // The config form, and its checks.
        let parsed: LrSchedule = serde_json::from_str(r#"{"kind": "cosine", "min_lr": 1e-5}"#).unwrap();
        assert_eq!(parsed, cosine);
        assert!(serde_json::from_str::<LrSchedule>(r#"{"kind": "cosine", "min": 1e-5}"#).is_err());
        assert!(serde_json::from_str::<LrSchedule>(r#"{"kind": "cosine", "min_lr": 1e-5, "warm_up": 0.1}"#).is_err());
        assert!(serde_json::from_str::<LrSchedule>(r#"{"kind": "linear"}"#).is_err());
        assert!(LrSchedule::Cosine { min_lr: -1.0, warmup: 0.0 }.validate().is_err());
        assert!(LrSchedule::Step { at: vec![0.8, 0.2], gamma: 0.1 }.validate().is_err());
        assert!(LrSchedule::Step { at: vec![0.5], gamma: 0.0 }.validate().is_err());
        assert!(cosine.validate().is_ok() && step.validate().is_ok());
        // The base rate: 0 is allowed (a run that moves nothing), negative or non-finite is not.
        assert!(cosine.validate_with(0.0).is_ok() && cosine.validate_with(1e-3).is_ok());
        for bad in [-1e-4, f64::NAN, f64::INFINITY] {
            assert_eq!(LrSchedule::Constant.validate_with(bad).unwrap_err().code(), "INVALID_ARGUMENT", "{bad}");
        }
        assert!(LrSchedule::Cosine { min_lr: -1.0, warmup: 0.0 }.validate_with(1e-3).is_err());
    }
}
