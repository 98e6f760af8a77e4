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
use burn_pack::DType;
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

/// Loads burnpack `bytes` (from [`save_bytes`] or [`to_half_bytes`]) into `module`, which must
/// have the same architecture (build it from the same config). Missing, unused or misshaped
/// tensors fail; tensors stored in another float type (f16, bf16, f64) are read as f32, the
/// networks' type.
pub fn load_bytes<M: Module>(module: M, bytes: &[u8]) -> Result<M> {
    // The cast happens in the record, before burn compares shapes: burn's own cast to the
    // module's dtype reads each parameter first, which allocates a parameter of any size a
    // hostile config declares before the shape check can refuse it.
    let widened = recast(bytes, |dtype, _| matches!(dtype, DType::F16 | DType::BF16 | DType::F64).then_some(DType::F32))?;
    let bytes = widened.unwrap_or_else(|| bytes.to_vec());
    let record = burn::store::ModuleRecord::from_bytes(burn::tensor::Bytes::from_bytes_vec(bytes))
        .map_err(|e| Error::InvalidWeights(format!("not a burn weight record: {e}")))?;
    module
        .try_load_record(record)
        .map_err(|e| Error::InvalidWeights(format!("weight record does not match the network: {e}")))
}

/// Re-encodes burnpack `bytes` (from [`save_bytes`]) with every f32 tensor of two or more
/// dimensions (conv and linear weights, nearly all of a network's bytes) stored as IEEE half
/// precision, rounded to nearest; one-dimensional tensors (biases, BatchNorm scales and running
/// statistics, whose variances underflow in f16) stay f32. [`load_bytes`] reads the result into
/// an f32 network, so only the stored weights change, by at most 2⁻¹¹ of each value (weights
/// below f16's normal range, 6.1e-5, keep a fixed 6e-8 step). Idempotent.
pub fn to_half_bytes(bytes: &[u8]) -> Result<Vec<u8>> {
    let half = recast(bytes, |dtype, dims| (dtype == DType::F32 && dims >= 2).then_some(DType::F16))?;
    Ok(half.unwrap_or_else(|| bytes.to_vec()))
}

/// Burnpack `bytes` again, with each float tensor for which `target(dtype, dims)` names another
/// float type converted to it (names, ids, metadata and scalars kept); `None` when no tensor
/// changes.
fn recast(bytes: &[u8], target: impl Fn(DType, usize) -> Option<DType>) -> Result<Option<Vec<u8>>> {
    let bad = |e: burn_pack::Error| Error::InvalidWeights(format!("not a burn weight record: {e}"));
    let reader = burn_pack::Reader::from_bytes(burn_pack::Bytes::from_bytes_vec(bytes.to_vec())).map_err(bad)?;
    let metadata = reader.metadata().clone();
    let scalars = reader.scalars().clone();
    let (mut tensors, mut changed) = (Vec::new(), false);
    for t in reader.into_tensors().map_err(bad)? {
        let to = target(t.dtype, t.shape.num_dims()).filter(|&to| to != t.dtype);
        let Some(to) = to else {
            tensors.push(t);
            continue;
        };
        let (name, from, shape, id, data) = t.into_parts().map_err(bad)?;
        let values = floats_of(&data, from).ok_or_else(|| Error::InvalidWeights(format!("tensor `{name}`: cannot read {from:?} as floats")))?;
        let encoded: Vec<u8> = match to {
            DType::F16 => values.iter().flat_map(|&v| half::f16::from_f32(v).to_le_bytes()).collect(),
            DType::F32 => values.iter().flat_map(|v| v.to_le_bytes()).collect(),
            other => return Err(Error::InvalidWeights(format!("tensor `{name}`: cannot store as {other:?}"))),
        };
        tensors.push(burn_pack::Tensor::new(name, to, shape, id, burn_pack::Bytes::from_bytes_vec(encoded)));
        changed = true;
    }
    if !changed {
        return Ok(None);
    }
    let mut writer = burn_pack::Writer::new(tensors);
    for (k, v) in &metadata {
        writer = writer.with_metadata(k, v);
    }
    for (k, v) in scalars {
        writer = writer.with_scalar(&k, v);
    }
    Ok(Some(writer.into_bytes().map_err(bad)?.to_vec()))
}

/// The little-endian values of `data` as f32 (`None` for a non-float type or a ragged length).
fn floats_of(data: &[u8], dtype: DType) -> Option<Vec<f32>> {
    let width = match dtype {
        DType::F16 | DType::BF16 => 2,
        DType::F32 => 4,
        DType::F64 => 8,
        _ => return None,
    };
    if data.len() % width != 0 {
        return None;
    }
    Some(
        data.chunks_exact(width)
            .map(|c| match dtype {
                DType::F16 => half::f16::from_le_bytes([c[0], c[1]]).to_f32(),
                DType::BF16 => half::bf16::from_le_bytes([c[0], c[1]]).to_f32(),
                DType::F32 => f32::from_le_bytes([c[0], c[1], c[2], c[3]]),
                _ => f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]) as f32,
            })
            .collect(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::NetConfig;

    fn floats<const D: usize>(t: Tensor<D>) -> Vec<f32> {
        t.into_data().convert::<f32>().try_to_vec::<f32>().unwrap_or_default()
    }

    #[test]
    fn half_storage_rounds_weights_only_and_keeps_outputs() {
        let device = Device::flex();
        let _exact = crate::nn::winograd::ModeGuard::new(crate::nn::winograd::Mode::Off);
        // Trained-like running statistics, one mean below f16's range. A random net this narrow
        // now and then passes no signal (a layer's every ReLU off, the logits then the bias
        // alone): draw until its logits vary over the image, so that the comparison of outputs
        // below measures something.
        let x = Tensor::<4>::random([1, 3, 64, 64], burn::tensor::Distribution::Uniform(-2.0, 2.0), &device);
        let (config, net, want) = (0..8)
            .find_map(|_| {
                let (config, net) = crate::nn::segnet::small_with_statistics(&device, |i| if i == 0 { 1e-9 } else { -0.1 * i as f32 });
                let want = floats(net.forward(x.clone()).ok()?);
                let varies = want.chunks(64 * 64).any(|plane| plane.iter().any(|v| *v != plane[0]));
                varies.then_some((config, net, want))
            })
            .expect("a random SegNet that passes signal within 8 draws");
        let full = save_bytes(&net).unwrap();
        let half = to_half_bytes(&full).unwrap();
        // Two bytes saved per conv weight, give or take the container's 256-byte alignment of
        // each tensor.
        let convs: Vec<usize> = net.encoder.iter().chain(&net.decoder).flatten().map(|l| l.conv.weight.dims().iter().product()).collect();
        let weights = convs.iter().sum::<usize>() + net.classifier.weight.dims().iter().product::<usize>();
        let slack = 256 * (convs.len() + 1);
        let saved = full.len() - half.len();
        assert!(saved + slack >= 2 * weights && saved <= 2 * weights + slack, "{saved} bytes saved for {weights} weights");
        assert_eq!(to_half_bytes(&half).unwrap(), half, "re-encoding is a no-op");
        let loaded = load_bytes(SegNet::new(&config, &device).unwrap(), &half).unwrap();
        // Every conv weight: exactly the f16 rounding of the original, as f32.
        let pairs = net.encoder.iter().chain(&net.decoder).flatten().zip(loaded.encoder.iter().chain(&loaded.decoder).flatten());
        for (old, new) in pairs.map(|(a, b)| (&a.conv, &b.conv)).chain([(&net.classifier, &loaded.classifier)]) {
            assert_eq!(new.weight.val().dtype(), burn::tensor::DType::F32);
            let (a, b) = (floats(old.weight.val()), floats(new.weight.val()));
            assert!(a.iter().zip(&b).all(|(x, y)| half::f16::from_f32(*x).to_f32() == *y));
            assert!(a.iter().zip(&b).any(|(x, y)| x != y), "the weights were rounded");
        }
        // Biases and BatchNorm statistics: bit-exact, the tiny variance included.
        assert_eq!(floats(net.encoder[0][0].bn.running_mean.value()), floats(loaded.encoder[0][0].bn.running_mean.value()));
        assert_eq!(floats(net.encoder[0][0].bn.running_var.value()), floats(loaded.encoder[0][0].bn.running_var.value()));
        assert_eq!(floats(net.classifier.bias.as_ref().unwrap().val()), floats(loaded.classifier.bias.as_ref().unwrap().val()));
        // Logits move by far less than they vary.
        let got = floats(loaded.forward(x).unwrap());
        // (An untrained 26-layer net amplifies rounding more than a trained one: the shipped
        // model's f16 copy is compared with its f32 one on whole evaluations, see the card.)
        let mut diffs: Vec<f32> = got.iter().zip(&want).map(|(p, q)| (p - q).abs()).collect();
        diffs.sort_by(f32::total_cmp);
        let scale = want.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        // The median and the 99th percentile bound it: a few pixels whose pre-activations sit
        // at a ReLU's kink can swing further in an untrained net.
        let (median, p99, worst) = (diffs[diffs.len() / 2], diffs[diffs.len() * 99 / 100], diffs[diffs.len() - 1]);
        assert!(
            worst > 0.0 && p99 <= 0.1 * scale && median <= 0.01 * scale,
            "f16 logits differ by {median} (median), {p99} (99th percentile), {worst} (worst); scale {scale}"
        );
    }

    #[test]
    fn floats_of_reads_every_float_type_and_refuses_the_rest() {
        let v = [1.5f32, -2.25, 0.0, 96.0, 1024.0];
        let f16: Vec<u8> = v.iter().flat_map(|&x| half::f16::from_f32(x).to_le_bytes()).collect();
        let bf16: Vec<u8> = v.iter().flat_map(|&x| half::bf16::from_f32(x).to_le_bytes()).collect();
        let f64s: Vec<u8> = v.iter().flat_map(|&x| f64::from(x).to_le_bytes()).collect();
        let f32s: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
        for (bytes, dtype) in [(f16, DType::F16), (bf16, DType::BF16), (f64s, DType::F64), (f32s, DType::F32)] {
            assert_eq!(floats_of(&bytes, dtype).as_deref(), Some(&v[..]), "{dtype:?}");
            assert!(floats_of(&bytes[1..], dtype).is_none(), "ragged {dtype:?}");
        }
        assert!(floats_of(&[0; 8], DType::I32).is_none());
    }

    #[test]
    fn half_storage_of_posenet_loads_and_truncation_is_an_error() {
        let device = Device::flex();
        let config = NetConfig::lite();
        let net = PoseNet::new(&config.posenet, &device).unwrap();
        let half = to_half_bytes(&save_bytes(&net).unwrap()).unwrap();
        assert!(load_bytes(PoseNet::new(&config.posenet, &device).unwrap(), &half).is_ok());
        let cut = &half[..half.len() - 100];
        assert!(matches!(load_bytes(PoseNet::new(&config.posenet, &device).unwrap(), cut), Err(Error::InvalidWeights(_))));
        assert!(matches!(to_half_bytes(b"MFBUNDLE not a weight record"), Err(Error::InvalidWeights(_))));
        // A record of another network does not load, f16 or not.
        let seg = SegNet::new(&config.segnet, &device).unwrap();
        assert!(matches!(load_bytes(seg, &half), Err(Error::InvalidWeights(_))));
    }
}
