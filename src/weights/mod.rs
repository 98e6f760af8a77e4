//! Loading and saving network weights.
//!
//! * [`StateDict`] + [`apply_state_dict`]: a strict, key-by-key load of PyTorch-style named
//!   tensors into a module, through the reference key names of [`reference_keys`]. Missing,
//!   unexpected, non-float or wrongly shaped keys are [`Error::InvalidWeights`] naming the key.
//!   Works on every target (only *reading* `.pth` files is native: [`pth`]).
//! * [`save_bytes`] / [`load_bytes`]: burn's own record format (burnpack, `burn::store`), from and
//!   to memory, so the browser can load converted weights.
//! * [`posenet_from_state_dict`], [`refiner_from_state_dict`], [`segnet_from_state_dict`]: the
//!   three reference networks from a state dict.

pub mod reference_keys;

#[cfg(all(feature = "native", not(target_arch = "wasm32")))]
pub mod pth;

use crate::error::{Error, Result};
use crate::nn::{PoseNet, PoseNetConfig, PoseRefineNet, RefinerConfig, SegNet, SegNetConfig};
use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::prelude::*;
use std::collections::BTreeMap;

/// The values of one state-dict entry.
#[derive(Debug, Clone, PartialEq)]
pub enum StateValues {
    /// Floating-point values (f64/f16/bf16 checkpoints are converted to f32 on read).
    F32(Vec<f32>),
    /// A non-float tensor (e.g. BatchNorm's int64 `num_batches_tracked`), by dtype name; no
    /// network parameter can be loaded from it.
    Other(String),
}

/// One named tensor of a checkpoint.
#[derive(Debug, Clone, PartialEq)]
pub struct StateTensor {
    pub shape: Vec<usize>,
    pub values: StateValues,
}

/// PyTorch-style `state_dict`: reference key → tensor.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StateDict {
    pub tensors: BTreeMap<String, StateTensor>,
}

impl StateDict {
    /// Adds an f32 tensor (row-major `values`, checked against `shape`).
    pub fn insert_f32(&mut self, key: impl Into<String>, shape: Vec<usize>, values: Vec<f32>) -> Result<()> {
        let key = key.into();
        if shape.iter().product::<usize>() != values.len() {
            return Err(Error::InvalidWeights(format!(
                "tensor `{key}` has {} values for shape {shape:?}",
                values.len()
            )));
        }
        self.tensors.insert(key, StateTensor { shape, values: StateValues::F32(values) });
        Ok(())
    }

    /// Number of entries.
    pub fn len(&self) -> usize {
        self.tensors.len()
    }

    /// True when the dict holds no entry.
    pub fn is_empty(&self) -> bool {
        self.tensors.is_empty()
    }
}

/// How one network's module paths translate into checkpoint keys.
pub trait KeyMap {
    /// The checkpoint key of the parameter at burn module `path` (dotted; the last segment
    /// already renamed to PyTorch's, see [`pytorch_param_name`]).
    fn key(&self, path: &str) -> String;
    /// Checkpoint keys the network legitimately does not use.
    fn ignored(&self, key: &str) -> bool;
}

/// PyTorch's name for a parameter field of a burn layer: BatchNorm `gamma`/`beta` are
/// `weight`/`bias`; PReLU's `alpha` is `weight`. Everything else has the same name.
fn pytorch_param_name<'a>(container: &str, field: &'a str) -> &'a str {
    match (container, field) {
        ("Struct:BatchNorm", "gamma") => "weight",
        ("Struct:BatchNorm", "beta") => "bias",
        ("Struct:PRelu", "alpha") => "weight",
        _ => field,
    }
}

/// Module path stack shared by the visitor and the mapper.
#[derive(Default)]
struct PathStack {
    names: Vec<String>,
    containers: Vec<String>,
}

impl PathStack {
    fn enter(&mut self, name: &str, container: &str) {
        self.names.push(name.to_string());
        self.containers.push(container.to_string());
    }

    fn exit(&mut self) {
        self.names.pop();
        self.containers.pop();
    }

    /// `(checkpoint key, is a Linear weight)` of the current parameter.
    fn key(&self, keys: &dyn KeyMap) -> (String, bool) {
        let container = self.containers.last().map(String::as_str).unwrap_or("");
        let field = self.names.last().map(String::as_str).unwrap_or("");
        let mut names: Vec<&str> = self.names.iter().map(String::as_str).collect();
        if let Some(last) = names.last_mut() {
            *last = pytorch_param_name(container, field);
        }
        let linear_weight = container == "Struct:Linear" && field == "weight";
        (keys.key(&names.join(".")), linear_weight)
    }
}

/// Lists the checkpoint keys (and PyTorch shapes) a module expects.
struct KeyLister<'a> {
    stack: PathStack,
    keys: &'a dyn KeyMap,
    out: Vec<(String, Vec<usize>)>,
}

impl ModuleVisitor for KeyLister<'_> {
    fn enter_module(&mut self, name: &str, container: &str) {
        self.stack.enter(name, container);
    }
    fn exit_module(&mut self, _name: &str, _container: &str) {
        self.stack.exit();
    }
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let (key, linear_weight) = self.stack.key(self.keys);
        let mut shape = param.lazy_shape().to_vec();
        if linear_weight {
            shape.reverse();
        }
        self.out.push((key, shape));
    }
}

/// The checkpoint keys and PyTorch shapes `module` loads, in module order.
pub fn expected_keys<M: Module>(module: &M, keys: &dyn KeyMap) -> Vec<(String, Vec<usize>)> {
    let mut lister = KeyLister { stack: PathStack::default(), keys, out: Vec::new() };
    module.visit(&mut lister);
    lister.out
}

/// Replaces every float parameter with its state-dict tensor, collecting problems.
struct Loader<'a> {
    stack: PathStack,
    keys: &'a dyn KeyMap,
    dict: BTreeMap<String, StateTensor>,
    problems: Vec<String>,
}

impl Loader<'_> {
    fn take(&mut self, expected: &[usize]) -> Option<Vec<f32>> {
        let (key, linear_weight) = self.stack.key(self.keys);
        let Some(entry) = self.dict.remove(&key) else {
            self.problems.push(format!("missing key `{key}`"));
            return None;
        };
        // PyTorch Linear weights are [out, in]; burn's are [in, out].
        let torch_shape: Vec<usize> =
            if linear_weight { expected.iter().rev().copied().collect() } else { expected.to_vec() };
        if entry.shape != torch_shape {
            self.problems.push(format!("key `{key}` has shape {:?}, expected {torch_shape:?}", entry.shape));
            return None;
        }
        match entry.values {
            StateValues::F32(values) if linear_weight => {
                let (out, input) = (torch_shape[0], torch_shape[1]);
                let mut t = vec![0.0f32; values.len()];
                for o in 0..out {
                    for i in 0..input {
                        t[i * out + o] = values[o * input + i];
                    }
                }
                Some(t)
            }
            StateValues::F32(values) => Some(values),
            StateValues::Other(dtype) => {
                self.problems.push(format!("key `{key}` has dtype {dtype}, expected a float tensor"));
                None
            }
        }
    }
}

impl ModuleMapper for Loader<'_> {
    fn enter_module(&mut self, name: &str, container: &str) {
        self.stack.enter(name, container);
    }
    fn exit_module(&mut self, _name: &str, _container: &str) {
        self.stack.exit();
    }
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let shape = param.lazy_shape().to_vec();
        match self.take(&shape) {
            Some(values) => {
                let device = param.lazy_device();
                let tensor = Tensor::<D>::from_data(TensorData::new(values, shape), &device);
                let id = param.id;
                param.transform_for_load(tensor, id)
            }
            None => param,
        }
    }
}

/// Lists at most a few names, then how many more.
fn summarise(items: &[String]) -> String {
    const SHOWN: usize = 8;
    let mut s = items.iter().take(SHOWN).cloned().collect::<Vec<_>>().join("; ");
    if items.len() > SHOWN {
        s.push_str(&format!("; … and {} more", items.len() - SHOWN));
    }
    s
}

/// Loads `dict` into `module` strictly: every parameter must find its key with the right
/// shape and a float dtype, and every key must be used or [`KeyMap::ignored`].
pub fn apply_state_dict<M: Module>(module: M, dict: StateDict, keys: &dyn KeyMap) -> Result<M> {
    let mut loader = Loader { stack: PathStack::default(), keys, dict: dict.tensors, problems: Vec::new() };
    let module = module.map(&mut loader);
    let mut problems = loader.problems;
    problems.extend(loader.dict.keys().filter(|k| !keys.ignored(k)).map(|k| format!("unexpected key `{k}`")));
    if problems.is_empty() {
        Ok(module)
    } else {
        let count = match problems.len() {
            1 => "1 problem".to_string(),
            n => format!("{n} problems"),
        };
        Err(Error::InvalidWeights(format!("checkpoint does not match the network ({count}): {}", summarise(&problems))))
    }
}

/// A reference PoseNet (DenseFusion or MaskedFusion per `config.mask`) from its state dict.
pub fn posenet_from_state_dict(dict: StateDict, config: &PoseNetConfig, device: &Device) -> Result<PoseNet> {
    apply_state_dict(PoseNet::new(config, device)?, dict, &reference_keys::PoseNetKeys)
}

/// A reference PoseRefineNet from its state dict.
pub fn refiner_from_state_dict(dict: StateDict, config: &RefinerConfig, device: &Device) -> Result<PoseRefineNet> {
    apply_state_dict(PoseRefineNet::new(config, device)?, dict, &reference_keys::RefinerKeys)
}

/// A reference SegNet from its state dict.
pub fn segnet_from_state_dict(dict: StateDict, config: &SegNetConfig, device: &Device) -> Result<SegNet> {
    apply_state_dict(SegNet::new(config, device)?, dict, &reference_keys::SegNetKeys)
}

/// A module's parameters in burn's record format (burnpack), in memory.
pub fn save_bytes<M: Module>(module: &M) -> Result<Vec<u8>> {
    let bytes = module
        .clone()
        .into_record()
        .into_bytes()
        .map_err(|e| Error::InvalidWeights(format!("cannot serialise the weights: {e}")))?;
    Ok(bytes.to_vec())
}

/// Loads burnpack `bytes` (from [`save_bytes`]) into `module`, which must have the same
/// architecture (build it from the same config). Missing, unused or misshaped tensors fail.
pub fn load_bytes<M: Module>(module: M, bytes: &[u8]) -> Result<M> {
    let record = burn::store::ModuleRecord::from_bytes(burn::tensor::Bytes::from_bytes_vec(bytes.to_vec()))
        .map_err(|e| Error::InvalidWeights(format!("not a burn weight record: {e}")))?;
    module
        .try_load_record(record)
        .map_err(|e| Error::InvalidWeights(format!("weight record does not match the network: {e}")))
}
