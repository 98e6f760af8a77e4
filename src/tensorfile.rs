//! Typed access to safetensors files: the reference fixtures, and any tensor file a user hands us.
//!
//! Values are copied out little-endian and checked against the dtype the caller asks for,
//! so a foreign or truncated file is an [`Error::InvalidTensorFile`], never a panic.

use crate::error::{Error, Result};
use safetensors::{Dtype, SafeTensors};
use std::collections::BTreeMap;

/// A tensor's values with its shape (row-major).
#[derive(Debug, Clone, PartialEq)]
pub struct Array<T> {
    pub shape: Vec<usize>,
    pub data: Vec<T>,
}

impl<T> Array<T> {
    /// Number of elements.
    pub fn len(&self) -> usize {
        self.data.len()
    }
    /// True when the array holds no element.
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }
}

/// A parsed safetensors file.
pub struct TensorFile<'a> {
    inner: SafeTensors<'a>,
    metadata: BTreeMap<String, String>,
}

macro_rules! getter {
    ($name:ident, $ty:ty, $dtype:expr, $n:expr) => {
        #[doc = concat!("The tensor `name` as `", stringify!($ty), "` (its dtype must match exactly).")]
        pub fn $name(&self, name: &str) -> Result<Array<$ty>> {
            let view = self.view(name, $dtype)?;
            let data = view
                .data()
                .chunks_exact($n)
                .map(|c| <$ty>::from_le_bytes(c.try_into().unwrap_or([0; $n])))
                .collect();
            Ok(Array { shape: view.shape().to_vec(), data })
        }
    };
}

impl<'a> TensorFile<'a> {
    /// Parses a safetensors buffer (header and offsets are validated).
    pub fn from_bytes(bytes: &'a [u8]) -> Result<Self> {
        let (_, meta) = SafeTensors::read_metadata(bytes)
            .map_err(|e| Error::InvalidTensorFile(format!("bad safetensors header: {e}")))?;
        let metadata = meta.metadata().clone().unwrap_or_default().into_iter().collect();
        let inner = SafeTensors::deserialize(bytes)
            .map_err(|e| Error::InvalidTensorFile(format!("bad safetensors file: {e}")))?;
        Ok(Self { inner, metadata })
    }

    /// The header's free-form metadata (`seed`, notes, ...).
    pub fn metadata(&self) -> &BTreeMap<String, String> {
        &self.metadata
    }

    /// Names of all tensors in the file.
    pub fn names(&self) -> Vec<String> {
        self.inner.names().into_iter().map(str::to_string).collect()
    }

    /// True when the file holds a tensor called `name`.
    pub fn contains(&self, name: &str) -> bool {
        self.inner.tensor(name).is_ok()
    }

    fn view(&self, name: &str, dtype: Dtype) -> Result<safetensors::tensor::TensorView<'_>> {
        let view = self
            .inner
            .tensor(name)
            .map_err(|_| Error::InvalidTensorFile(format!("no tensor named `{name}`")))?;
        if view.dtype() != dtype {
            return Err(Error::InvalidTensorFile(format!(
                "tensor `{name}` has dtype {:?}, expected {dtype:?}",
                view.dtype()
            )));
        }
        Ok(view)
    }

    getter!(f32, f32, Dtype::F32, 4);
    getter!(i64, i64, Dtype::I64, 8);
    getter!(u16, u16, Dtype::U16, 2);

    /// The tensor `name` as `u8`.
    pub fn u8(&self, name: &str) -> Result<Array<u8>> {
        let view = self.view(name, Dtype::U8)?;
        Ok(Array { shape: view.shape().to_vec(), data: view.data().to_vec() })
    }
}
