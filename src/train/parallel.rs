//! Data-parallel training over several devices, the way burn's learner does it.
//!
//! burn's `SupervisedTraining` with `ExecutionStrategy::MultiDevice(devices,
//! MultiDeviceOptim::OptimMainDevice)` runs each step through `burn::train::MultiDevicesTrainStep`:
//! one worker thread per device forks the model onto its device and runs [`TrainStep::step`] on its
//! share of the batch; the gradients are moved to the first (main) device, summed there, and the
//! optimiser steps on the main device. [`DataParallel`] is that step, used by the three training
//! loops of this crate (which keep their own run folders, resume and logs): the same
//! `MultiDevicesTrainStep` and the same gradient reduction, so a run on `cuda:0,cuda:1` is burn's
//! multi-device training and not a scheme of ours. With one device it is plain single-device
//! training (one worker).
//!
//! Each share's loss is weighted by its fraction of the batch, so the summed gradient equals the
//! single-device gradient of the whole batch (tested in `tests/train.rs`), whatever the number of
//! devices. Shares are reduced in share order, so a seeded run is reproducible.

use crate::error::{Error, Result};
use burn::data::dataloader::{DataLoaderIterator, Progress};
use burn::data::dataset::DatasetError;
use burn::optim::{GradientsAccumulator, GradientsParams};
use burn::prelude::*;
use burn::train::train::MultiDevicesTrainStep;
use burn::train::{ItemLazy, LearnerModel, TrainOutput, TrainStep};

/// What one device's share of a step reports: its position in the batch, per-item values for the
/// log (loss and a metric, e.g. the distance of the most confident point), or the error that
/// stopped it. (Steps cannot return `Result`: burn's `TrainStep` is infallible.)
#[derive(Debug, Clone, Default)]
pub struct ShareOutput {
    /// The share's index in the batch (outputs are reduced in this order).
    pub index: usize,
    /// Loss per item (for the log).
    pub losses: Vec<f32>,
    /// A second value per item (for the log).
    pub metrics: Vec<f32>,
    /// The error of a failed share (its gradients are empty).
    pub error: Option<String>,
}

impl ShareOutput {
    /// The output of a share that failed with `error`.
    pub fn failed(index: usize, error: Error) -> Self {
        Self { index, error: Some(error.to_string()), ..Self::default() }
    }
}

/// A share's per-item losses and metrics, with its gradients when it trained.
pub type ShareResult<G> = Result<(Vec<f32>, Vec<f32>, G)>;

/// burn's train-step output for a share: its gradients and values, or, when it failed, no
/// gradients and the error (which [`DataParallel::step`] reports).
pub fn train_output(index: usize, result: ShareResult<GradientsParams>) -> TrainOutput<ShareOutput> {
    match result {
        Ok((losses, metrics, grads)) => TrainOutput { grads, item: ShareOutput { index, losses, metrics, error: None } },
        Err(e) => TrainOutput { grads: GradientsParams::new(), item: ShareOutput::failed(index, e) },
    }
}

/// The inference-step counterpart of [`train_output`].
pub fn inference_output(index: usize, result: ShareResult<()>) -> ShareOutput {
    match result {
        Ok((losses, metrics, ())) => ShareOutput { index, losses, metrics, error: None },
        Err(e) => ShareOutput::failed(index, e),
    }
}

impl ItemLazy for ShareOutput {
    fn sync(self) -> std::result::Result<Self, burn_std::ExecutionError> {
        Ok(self)
    }
}

/// A data-loader iterator over at most one item: the share of one worker for one step.
struct OneShare<T>(Option<T>);

impl<T> Iterator for OneShare<T> {
    type Item = std::result::Result<T, DatasetError>;
    fn next(&mut self) -> Option<Self::Item> {
        self.0.take().map(Ok)
    }
}

impl<T> DataLoaderIterator<T> for OneShare<T> {
    fn progress(&self) -> Progress {
        Progress { items_processed: usize::from(self.0.is_none()), items_total: 1, unit: None }
    }
}

/// One data-parallel training step over a fixed list of devices (the first is the main device,
/// where the model, the optimiser and the summed gradients live).
pub struct DataParallel<M: LearnerModel> {
    devices: Vec<Device>,
    step: MultiDevicesTrainStep<M>,
}

impl<M> DataParallel<M>
where
    M: LearnerModel + TrainStep<Output = ShareOutput>,
{
    /// Workers for `devices` (at least one).
    pub fn new(devices: Vec<Device>) -> Result<Self> {
        if devices.is_empty() {
            return Err(Error::InvalidArgument("training needs at least one device".into()));
        }
        let step = MultiDevicesTrainStep::new(&devices);
        Ok(Self { devices, step })
    }

    /// The devices, main device first.
    pub fn devices(&self) -> &[Device] {
        &self.devices
    }

    /// The main device (the model's and the optimiser's).
    pub fn main_device(&self) -> &Device {
        &self.devices[0]
    }

    /// Runs `shares` (at most one per device, `shares[i]` on device `i`) and returns their outputs
    /// in share order with the gradients summed on the main device.
    pub fn step(&self, model: &M, shares: Vec<<M as TrainStep>::Input>) -> Result<(Vec<ShareOutput>, GradientsParams)> {
        if shares.len() > self.devices.len() {
            return Err(Error::InvalidArgument(format!("{} shares for {} devices", shares.len(), self.devices.len())));
        }
        let mut shares = shares.into_iter();
        let mut loaders: Vec<Box<dyn DataLoaderIterator<<M as TrainStep>::Input>>> =
            (0..self.devices.len()).map(|_| Box::new(OneShare(shares.next())) as Box<dyn DataLoaderIterator<<M as TrainStep>::Input>>).collect();
        let (outputs, _progress) = self.step.step(&mut loaders, model).map_err(|e| Error::Backend(format!("training step: {e}")))?;
        let mut outputs: Vec<_> = outputs.into_iter().map(|o| o.output).collect();
        outputs.sort_by_key(|o| o.item.index);
        let mut accumulator = GradientsAccumulator::<M>::new();
        let mut items = Vec::with_capacity(outputs.len());
        for output in outputs {
            if let Some(error) = &output.item.error {
                return Err(Error::Backend(format!("training share {}: {error}", output.item.index)));
            }
            accumulator.accumulate(model, output.grads.to_device(self.main_device(), model));
            items.push(output.item);
        }
        Ok((items, accumulator.grads()))
    }
}

/// Splits `items` into at most `parts` contiguous shares whose sizes differ by at most one
/// (fewer when there are fewer items than parts; none for no items).
pub fn split_shares<T>(items: Vec<T>, parts: usize) -> Vec<Vec<T>> {
    let parts = parts.max(1).min(items.len());
    if parts == 0 {
        return Vec::new();
    }
    let (base, extra) = (items.len() / parts, items.len() % parts);
    let mut rest = items.into_iter();
    (0..parts).map(|i| rest.by_ref().take(base + usize::from(i < extra)).collect()).collect()
}

/// The device of a module's parameters (the worker's device after burn forks the model onto it).
pub fn module_device<M: burn::module::Module>(module: &M) -> Result<Device> {
    module.devices().into_iter().next().ok_or_else(|| Error::Backend("the model has no parameters on any device".into()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shares_are_contiguous_and_balanced() {
        assert_eq!(split_shares((0..7).collect(), 3), vec![vec![0, 1, 2], vec![3, 4], vec![5, 6]]);
        assert_eq!(split_shares((0..2).collect(), 4), vec![vec![0], vec![1]]);
        assert_eq!(split_shares(vec![1, 2, 3], 1), vec![vec![1, 2, 3]]);
        assert!(split_shares(Vec::<u8>::new(), 2).is_empty());
    }
}
