//! Refiner training (DenseFusion recipe): PoseNet is frozen; from its most confident pose, each
//! of `iterations` refiner passes gets the cloud and the ground-truth model points moved into the
//! current estimate's frame, its own ADD / ADD-S loss and backward pass, and the estimate is
//! composed with its (detached) correction for the next pass. Same run-folder layout as PoseNet
//! training (`refiner.bpk`, ...).

use super::examples::{Augment, PoseExample};
use super::loss::refiner_loss;
use super::pose::{PoseData, TrainState, epoch_order, example_tensors};
use crate::bundle::{POSENET, REFINER};
use crate::data::progress::Progress;
use crate::error::{Error, Result};
use crate::nn::{PoseNet, PoseRefineNet};
use crate::pose::{quaternion_from_matrix, quaternion_matrix};
use crate::preprocess::crop::SplitMix64;
use crate::weights;
use burn::module::Module;
use super::parallel::{DataParallel, ShareOutput, ShareResult, inference_output, module_device, split_shares, train_output};
use burn::optim::{GradientsAccumulator, GradientsParams};
use burn::prelude::*;
use burn::train::{InferenceStep, TrainOutput, TrainStep};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct RefineTrainConfig {
    pub data: Vec<PathBuf>,
    pub objects: PathBuf,
    /// Bundle with a trained PoseNet (and the refiner to start from).
    pub init: PathBuf,
    pub epochs: usize,
    pub lr: f64,
    /// The learning rate over the run ([`super::LrSchedule`]; `lr` is its base rate).
    pub lr_schedule: super::LrSchedule,
    pub batch: usize,
    pub seed: u64,
    /// Refiner passes per example (DenseFusion trains with 2).
    pub iterations: usize,
    pub model_points: usize,
    pub min_visib: f64,
    pub max_items_per_epoch: Option<usize>,
    pub checkpoint_every: usize,
    /// `flex` (CPU, default), `ndarray`, a GPU backend of the build, or several comma-separated
    /// (data-parallel, see `training_devices`).
    pub device: String,
    pub augment: Augment,
    /// A fresh run (not a resume) starts the refiner at the identity correction
    /// ([`PoseRefineNet::with_identity_output`]) instead of the init bundle's heads as they are.
    /// Off by default, as in DenseFusion's recipe.
    pub identity_start: bool,
}

impl Default for RefineTrainConfig {
    fn default() -> Self {
        Self {
            data: Vec::new(),
            objects: PathBuf::new(),
            init: PathBuf::new(),
            epochs: 10,
            lr: 1e-4,
            lr_schedule: super::LrSchedule::Constant,
            batch: 8,
            seed: 1,
            iterations: 2,
            model_points: 500,
            min_visib: 0.1,
            max_items_per_epoch: None,
            device: "flex".into(),
            checkpoint_every: 200,
            augment: Augment::default(),
            identity_start: false,
        }
    }
}

fn vec_of<const D: usize>(t: Tensor<D>) -> Result<Vec<f32>> {
    t.into_data().try_to_vec::<f32>().map_err(|e| Error::Backend(format!("{e:?}")))
}

/// `(p − t)·R` for row points (into the frame of the pose `R, t`).
fn into_frame(points: &[f32], r: &[[f64; 3]; 3], t: &[f64; 3]) -> Vec<f32> {
    points
        .chunks_exact(3)
        .flat_map(|p| {
            let d = [p[0] as f64 - t[0], p[1] as f64 - t[1], p[2] as f64 - t[2]];
            [0, 1, 2].map(|j| (d[0] * r[0][j] + d[1] * r[1][j] + d[2] * r[2][j]) as f32)
        })
        .collect()
}

/// One example: PoseNet (frozen) then `iterations` refiner passes; returns the losses and grads.
pub fn refine_step(
    posenet: &PoseNet,
    refiner: &PoseRefineNet,
    ex: &PoseExample,
    iterations: usize,
    device: &Device,
) -> Result<(Vec<f32>, Vec<GradientsParams>)> {
    let (image, mask, points, choose, obj) = example_tensors(ex, device);
    let out = posenet.forward(image, mask, points, choose, obj.clone())?;
    let rot = vec_of(out.rotation.detach())?;
    let tra = vec_of(out.translation.detach())?;
    let conf = vec_of(out.confidence.detach())?;
    let emb = out.embedding.detach();
    let best = conf.iter().enumerate().fold(0, |b, (i, &v)| if v > conf[b] { i } else { b });
    let q: Vec<f64> = rot[4 * best..4 * best + 4].iter().map(|&v| v as f64).collect();
    let mut r = quaternion_matrix([q[0], q[1], q[2], q[3]]);
    let mut t: [f64; 3] = std::array::from_fn(|j| (ex.points[3 * best + j] + tra[3 * best + j]) as f64);
    let n = ex.choose.len();
    let m = ex.model_points.len() / 3;
    let model_points = Tensor::from_data(TensorData::new(ex.model_points.clone(), [m, 3]), device);
    let (mut losses, mut grads) = (Vec::new(), Vec::new());
    for _ in 0..iterations {
        let new_points = into_frame(&ex.points, &r, &t);
        let new_target = into_frame(&ex.target, &r, &t);
        let p = Tensor::from_data(TensorData::new(new_points, [1, n, 3]), device);
        let o = refiner.forward(p, emb.clone(), obj.clone())?;
        let target = Tensor::from_data(TensorData::new(new_target, [m, 3]), device);
        let loss = refiner_loss(o.rotation.clone(), o.translation.clone(), model_points.clone(), target, ex.symmetric)?.mean();
        let value = vec_of(loss.clone())?[0];
        if !value.is_finite() {
            return Err(Error::Backend("training diverged: non-finite refiner loss".into()));
        }
        losses.push(value);
        grads.push(GradientsParams::from_grads(loss.backward(), refiner));
        // Compose with the detached correction: [R|t]·[R₂|t₂].
        let rq = vec_of(o.rotation.detach())?;
        let rt = vec_of(o.translation.detach())?;
        let r2 = quaternion_matrix([rq[0] as f64, rq[1] as f64, rq[2] as f64, rq[3] as f64]);
        let mut nr = [[0.0; 3]; 3];
        let mut nt = t;
        for i in 0..3 {
            for j in 0..3 {
                nr[i][j] = (0..3).map(|k| r[i][k] * r2[k][j]).sum();
            }
            nt[i] += (0..3).map(|k| r[i][k] * rt[k] as f64).sum::<f64>();
        }
        // Re-orthonormalise through the quaternion, as the reference's matrix → quaternion step does.
        r = quaternion_matrix(quaternion_from_matrix(nr));
        t = nt;
    }
    Ok((losses, grads))
}

/// What the refiner trains: the refiner, and the frozen PoseNet whose poses and embeddings it
/// refines (it gets no gradients: its outputs are detached). One module, so burn's multi-device
/// step forks both onto each worker's device.
#[derive(Module, Debug)]
pub struct RefinerTraining {
    pub refiner: PoseRefineNet,
    pub posenet: PoseNet,
}

/// One device's share of a refiner training step (see [`super::parallel`]).
pub struct RefineShare {
    /// Position of the share in the batch.
    pub index: usize,
    pub examples: Vec<PoseExample>,
    /// Refiner passes per example.
    pub iterations: usize,
}

impl RefinerTraining {
    /// Runs the share; with `backward`, also the summed gradients of every pass of every example
    /// (DenseFusion's refiner training sums them, so any split of a batch gives the same sum).
    fn run(&self, share: &RefineShare, backward: bool) -> ShareResult<GradientsParams> {
        let device = module_device(&self.refiner)?;
        let mut accum = GradientsAccumulator::<RefinerTraining>::new();
        let (mut last, mut passes) = (Vec::new(), Vec::new());
        for ex in &share.examples {
            let (losses, grads) = refine_step(&self.posenet, &self.refiner, ex, share.iterations, &device)?;
            if backward {
                for g in grads {
                    accum.accumulate(self, g);
                }
            }
            last.push(losses.last().copied().unwrap_or(f32::NAN));
            passes.push(losses.len() as f32);
        }
        Ok((last, passes, accum.grads()))
    }
}

impl TrainStep for RefinerTraining {
    type Input = RefineShare;
    type Output = ShareOutput;

    fn step(&self, share: RefineShare) -> TrainOutput<ShareOutput> {
        train_output(share.index, self.run(&share, true))
    }
}

impl InferenceStep for RefinerTraining {
    type Input = RefineShare;
    type Output = ShareOutput;

    /// The share's last-pass losses (gradients are still computed per pass, then dropped).
    fn step(&self, share: RefineShare) -> ShareOutput {
        inference_output(share.index, self.run(&share, false).map(|(l, m, _)| (l, m, ())))
    }
}

pub fn train_refiner(config: &RefineTrainConfig, out: &Path, progress: bool) -> Result<TrainState> {
    config.lr_schedule.validate_with(config.lr)?;
    let mut run = super::RunFolder::open(out, config, &config.init, "refiner.bpk", REFINER, "epoch,step,loss,dis_m,iterations,seconds")?;
    let header = run.header.clone();
    let parallel = DataParallel::<RefinerTraining>::new(super::training_devices(&config.device)?)?;
    let device = parallel.main_device().clone();
    let posenet_bytes = run.bundle()?.section(POSENET).ok_or_else(|| Error::InvalidWeights("init bundle has no PoseNet".into()))?.to_vec();
    // Frozen: its forward pass records no autodiff graph, and it never gets gradients.
    let posenet = weights::load_bytes(PoseNet::new(&header.config.posenet, &device)?, &posenet_bytes)?.freeze();
    let mut refiner = weights::load_bytes(PoseRefineNet::new(&header.config.refiner, &device)?, &run.start_weights()?)?;
    if config.identity_start && !run.resumed() {
        refiner = refiner.with_identity_output();
    }
    let refiner = refiner.train();
    let mut model = RefinerTraining { refiner, posenet };
    let mut optim = run.optimizer()?;
    let mut data = PoseData::open(&config.data, &config.objects, &header, config.model_points, config.min_visib)?;
    let per_epoch = config.max_items_per_epoch.map_or(data.items.len(), |m| m.min(data.items.len()));
    while run.state.epoch < config.epochs {
        let mut order = epoch_order(&data.items, &mut SplitMix64::new(config.seed ^ (run.state.epoch as u64 + 3).wrapping_mul(0xA24B_AED4_963E_E407)));
        order.truncate(per_epoch);
        let mut bar = Progress::new(&format!("refiner epoch {}/{}", run.state.epoch + 1, config.epochs), per_epoch as u64, progress);
        bar.advance(run.state.position as u64);
        let mut pending: Vec<PoseExample> = Vec::with_capacity(config.batch);
        while run.state.position < per_epoch {
            let item = order[run.state.position];
            let mut rng = SplitMix64::new(config.seed ^ ((run.state.epoch * per_epoch + run.state.position) as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
            run.state.position += 1;
            bar.advance(1);
            pending.extend(data.example(item, &header, &config.augment, &mut rng)?);
            // A step per `batch` crops, and one at the epoch's end for the rest: checkpoints
            // only ever fall between steps, so a resumed run loses no gradient.
            if pending.is_empty() || (pending.len() < config.batch.max(1) && run.state.position < per_epoch) {
                continue;
            }
            let shares = split_shares(std::mem::take(&mut pending), parallel.devices().len())
                .into_iter()
                .enumerate()
                .map(|(index, examples)| RefineShare { index, examples, iterations: config.iterations })
                .collect();
            let (outputs, grads) = parallel.step(&model, shares)?;
            let lr = config.lr_schedule.rate(config.lr, super::run_progress(run.state.epoch, run.state.position, config.epochs, per_epoch));
            model = optim.step(lr, model, grads);
            let (epoch, steps, seconds) = (run.state.epoch, run.state.steps, run.seconds());
            for (last, passes) in outputs.iter().flat_map(|o| o.losses.iter().zip(&o.metrics)) {
                run.log(format_args!("{epoch},{steps},{last:.6},{last:.6},{passes},{seconds:.1}"))?;
            }
            run.state.steps += 1;
            if run.state.steps % config.checkpoint_every.max(1) == 0 {
                run.checkpoint(&weights::save_bytes(&model.refiner.valid())?, &optim)?;
            }
        }
        run.end_epoch(&weights::save_bytes(&model.refiner.valid())?, &optim)?;
    }
    Ok(run.state)
}
