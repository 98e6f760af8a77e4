//! Reading PyTorch `.pth` checkpoints (native only): the zip container of PyTorch ≥ 1.6 and the
//! legacy pickle stream of the released 2019 checkpoints, optionally gzipped (`.pth.gz`).
//!
//! The container is parsed by burn's `pytorch-reader`; it reads from a file, so in-memory and
//! gzipped input goes through a temporary file that is removed before returning.

use super::{StateDict, StateTensor, StateValues};
use crate::error::{Error, Result};
use crate::nn::{PoseNet, PoseNetConfig, PoseRefineNet, RefinerConfig, SegNet, SegNetConfig};
use burn::prelude::Device;
use burn::store::pytorch_reader::{DType, PytorchReader};
use std::io::Read;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

const GZIP_MAGIC: [u8; 2] = [0x1f, 0x8b];

/// Reads a checkpoint file (`.pth`, or gzip of one) into a [`StateDict`].
pub fn read_state_dict(path: &Path) -> Result<StateDict> {
    let mut head = [0u8; 2];
    let is_gzip = std::fs::File::open(path)
        .and_then(|mut f| f.read_exact(&mut head))
        .map(|_| head == GZIP_MAGIC)
        .map_err(|e| Error::Io(format!("cannot read {}: {e}", path.display())))?;
    if is_gzip {
        let bytes = std::fs::read(path).map_err(|e| Error::Io(format!("cannot read {}: {e}", path.display())))?;
        read_state_dict_bytes(&bytes)
    } else {
        parse(path)
    }
}

/// Reads checkpoint bytes (`.pth`, or gzip of one) into a [`StateDict`].
pub fn read_state_dict_bytes(bytes: &[u8]) -> Result<StateDict> {
    let raw;
    let bytes = if bytes.starts_with(&GZIP_MAGIC) {
        raw = gunzip(bytes)?;
        &raw[..]
    } else {
        bytes
    };
    let temp = TempFile::create(bytes)?;
    parse(&temp.path)
}

fn gunzip(bytes: &[u8]) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    flate2::read::GzDecoder::new(bytes)
        .read_to_end(&mut out)
        .map_err(|e| Error::InvalidWeights(format!("corrupt gzip checkpoint: {e}")))?;
    Ok(out)
}

/// A file in the temp dir, deleted on drop.
struct TempFile {
    path: PathBuf,
}

impl TempFile {
    fn create(bytes: &[u8]) -> Result<Self> {
        static COUNTER: AtomicU64 = AtomicU64::new(0);
        let nanos =
            std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_nanos()).unwrap_or(0);
        let name =
            format!("maskedfusion-{}-{nanos}-{}.pth", std::process::id(), COUNTER.fetch_add(1, Ordering::Relaxed));
        let path = std::env::temp_dir().join(name);
        std::fs::write(&path, bytes).map_err(|e| Error::Io(format!("cannot write {}: {e}", path.display())))?;
        Ok(Self { path })
    }
}

impl Drop for TempFile {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

/// Native-endian bytes of `dtype` as f32 values (`None` for non-float dtypes).
fn to_f32(dtype: DType, bytes: &[u8]) -> Option<Vec<f32>> {
    let chunks = |n: usize| bytes.chunks_exact(n);
    Some(match dtype {
        DType::F32 => chunks(4).map(|c| f32::from_ne_bytes([c[0], c[1], c[2], c[3]])).collect(),
        DType::F64 => {
            chunks(8).map(|c| f64::from_ne_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]) as f32).collect()
        }
        DType::F16 => chunks(2).map(|c| half::f16::from_ne_bytes([c[0], c[1]]).to_f32()).collect(),
        DType::BF16 => chunks(2).map(|c| half::bf16::from_ne_bytes([c[0], c[1]]).to_f32()).collect(),
        _ => return None,
    })
}

fn parse(path: &Path) -> Result<StateDict> {
    let reader = PytorchReader::new(path)
        .map_err(|e| Error::InvalidWeights(format!("not a readable PyTorch checkpoint: {e}")))?;
    if reader.is_empty() {
        return Err(Error::InvalidWeights("the checkpoint holds no tensors (not a state_dict?)".into()));
    }
    let mut dict = StateDict::default();
    for (key, tensor) in reader.into_tensors() {
        let dtype = tensor.dtype();
        let shape = tensor.shape().to_vec();
        let values = match dtype {
            DType::F32 | DType::F64 | DType::F16 | DType::BF16 => {
                let bytes = tensor.read().map_err(|e| {
                    Error::InvalidWeights(format!("cannot read tensor `{key}` (truncated or corrupt checkpoint?): {e}"))
                })?;
                let values = to_f32(dtype, &bytes)
                    .ok_or_else(|| Error::InvalidWeights(format!("tensor `{key}` has unsupported dtype {dtype:?}")))?;
                if values.len() != shape.iter().product::<usize>() {
                    return Err(Error::InvalidWeights(format!(
                        "tensor `{key}` holds {} values for shape {shape:?}",
                        values.len()
                    )));
                }
                StateValues::F32(values)
            }
            other => StateValues::Other(format!("{other:?}")),
        };
        dict.tensors.insert(key, StateTensor { shape, values });
    }
    Ok(dict)
}

/// A reference PoseNet from a `.pth` / `.pth.gz` file.
pub fn import_posenet(path: &Path, config: &PoseNetConfig, device: &Device) -> Result<PoseNet> {
    super::posenet_from_state_dict(read_state_dict(path)?, config, device)
}

/// A reference PoseRefineNet from a `.pth` / `.pth.gz` file.
pub fn import_refiner(path: &Path, config: &RefinerConfig, device: &Device) -> Result<PoseRefineNet> {
    super::refiner_from_state_dict(read_state_dict(path)?, config, device)
}

/// A reference SegNet from a `.pth` / `.pth.gz` file.
pub fn import_segnet(path: &Path, config: &SegNetConfig, device: &Device) -> Result<SegNet> {
    super::segnet_from_state_dict(read_state_dict(path)?, config, device)
}
