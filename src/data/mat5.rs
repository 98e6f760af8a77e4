//! A reader for MATLAB level-5 MAT-files (MathWorks' "MAT-File Format", the `save -v6`/`-v7`
//! layout that YCB-Video's `-meta.mat` files use): numeric arrays of every class, char arrays,
//! cells and structs, plain or zlib-compressed (`miCOMPRESSED`), either byte order.
//! Not supported (reported as [`MatValue::Unsupported`]): sparse arrays, objects, function
//! handles; v7.3 files are HDF5 and rejected.
//!
//! Numeric data is returned as f64 in MATLAB's **column-major** order, with its dimensions.

use crate::error::{Error, Result};
use std::collections::BTreeMap;
use std::io::Read;

/// One MATLAB value.
#[derive(Debug, Clone, PartialEq)]
pub enum MatValue {
    /// Numeric or logical array: `dims` and column-major `data` (real part; the imaginary part
    /// of complex arrays is dropped).
    Numeric { dims: Vec<usize>, data: Vec<f64> },
    Char(String),
    Cell { dims: Vec<usize>, items: Vec<MatValue> },
    /// Struct array: field names, and per element the values in field order.
    Struct { dims: Vec<usize>, fields: Vec<String>, elements: Vec<Vec<MatValue>> },
    /// An array class this reader does not decode (MATLAB class id).
    Unsupported(u8),
}

impl MatValue {
    /// `(dims, column-major data)` of a numeric array.
    pub fn numeric(&self) -> Option<(&[usize], &[f64])> {
        match self {
            MatValue::Numeric { dims, data } => Some((dims, data)),
            _ => None,
        }
    }

    /// The element at a multi-index of a numeric array (column-major addressing).
    pub fn at(&self, index: &[usize]) -> Option<f64> {
        let (dims, data) = self.numeric()?;
        let (mut offset, mut stride) = (0usize, 1usize);
        for (k, &i) in index.iter().enumerate() {
            let d = dims.get(k).copied().unwrap_or(1);
            if i >= d {
                return None;
            }
            offset += i * stride;
            stride *= d;
        }
        data.get(offset).copied()
    }

    /// A struct field of the first element.
    pub fn field(&self, name: &str) -> Option<&MatValue> {
        match self {
            MatValue::Struct { fields, elements, .. } => fields.iter().position(|f| f == name).and_then(|i| elements.first()?.get(i)),
            _ => None,
        }
    }
}

const MI_INT8: u32 = 1;
const MI_UINT8: u32 = 2;
const MI_INT16: u32 = 3;
const MI_UINT16: u32 = 4;
const MI_INT32: u32 = 5;
const MI_UINT32: u32 = 6;
const MI_SINGLE: u32 = 7;
const MI_DOUBLE: u32 = 9;
const MI_INT64: u32 = 12;
const MI_UINT64: u32 = 13;
const MI_MATRIX: u32 = 14;
const MI_COMPRESSED: u32 = 15;
const MI_UTF8: u32 = 16;
const MI_UTF16: u32 = 17;
const MI_UTF32: u32 = 18;

const MX_CELL: u8 = 1;
const MX_STRUCT: u8 = 2;
const MX_CHAR: u8 = 4;

/// Guards allocations against hostile files.
const MAX_ELEMENTS: usize = 200_000_000;
const MAX_INFLATED: u64 = 1 << 31;
const MAX_DEPTH: usize = 32;

fn bad(m: impl std::fmt::Display) -> Error {
    Error::InvalidArgument(format!("MAT-file: {m}"))
}

#[derive(Clone, Copy)]
struct Reader<'a> {
    b: &'a [u8],
    big: bool,
}

impl<'a> Reader<'a> {
    fn u32_at(&self, at: usize) -> Result<u32> {
        let s: [u8; 4] = self.b.get(at..at + 4).ok_or_else(|| bad("truncated"))?.try_into().map_err(|_| bad("truncated"))?;
        Ok(if self.big { u32::from_be_bytes(s) } else { u32::from_le_bytes(s) })
    }

    /// One data element at `at`: (type, payload, offset of the next element).
    fn element(&self, at: usize) -> Result<(u32, &'a [u8], usize)> {
        let first = self.u32_at(at)?;
        if first >> 16 != 0 {
            // Small data element: type and byte count share the first word, payload in the second.
            let (ty, n) = (first & 0xFFFF, (first >> 16) as usize);
            if n > 4 {
                return Err(bad("small element longer than 4 bytes"));
            }
            let payload = self.b.get(at + 4..at + 4 + n).ok_or_else(|| bad("truncated"))?;
            return Ok((ty, payload, at + 8));
        }
        let n = self.u32_at(at + 4)? as usize;
        let start = at + 8;
        let payload = self.b.get(start..start.checked_add(n).ok_or_else(|| bad("size overflow"))?).ok_or_else(|| bad("truncated"))?;
        // Compressed elements are not padded; the others are padded to 8 bytes.
        let next = if first == MI_COMPRESSED { start + n } else { start + n.div_ceil(8) * 8 };
        Ok((first, payload, next))
    }

    fn numbers(&self, ty: u32, p: &[u8]) -> Result<Vec<f64>> {
        let size = match ty {
            MI_INT8 | MI_UINT8 | MI_UTF8 => 1,
            MI_INT16 | MI_UINT16 | MI_UTF16 => 2,
            MI_INT32 | MI_UINT32 | MI_SINGLE | MI_UTF32 => 4,
            MI_DOUBLE | MI_INT64 | MI_UINT64 => 8,
            other => return Err(bad(format!("data type {other} is not numeric"))),
        };
        if p.len() % size != 0 {
            return Err(bad("data length is not a multiple of its type size"));
        }
        let big = self.big;
        Ok(p.chunks_exact(size)
            .map(|c| {
                let mut a = [0u8; 8];
                a[..size].copy_from_slice(c);
                if big {
                    a[..size].reverse();
                }
                match ty {
                    MI_INT8 => a[0] as i8 as f64,
                    MI_UINT8 | MI_UTF8 => a[0] as f64,
                    MI_INT16 => i16::from_le_bytes([a[0], a[1]]) as f64,
                    MI_UINT16 | MI_UTF16 => u16::from_le_bytes([a[0], a[1]]) as f64,
                    MI_INT32 => i32::from_le_bytes([a[0], a[1], a[2], a[3]]) as f64,
                    MI_UINT32 | MI_UTF32 => u32::from_le_bytes([a[0], a[1], a[2], a[3]]) as f64,
                    MI_SINGLE => f32::from_le_bytes([a[0], a[1], a[2], a[3]]) as f64,
                    MI_DOUBLE => f64::from_le_bytes(a),
                    MI_INT64 => i64::from_le_bytes(a) as f64,
                    _ => u64::from_le_bytes(a) as f64,
                }
            })
            .collect())
    }

    /// Decodes the payload of an `miMATRIX` element: (name, value).
    fn matrix(&self, p: &'a [u8], depth: usize) -> Result<(String, MatValue)> {
        if depth > MAX_DEPTH {
            return Err(bad("nesting too deep"));
        }
        if p.is_empty() {
            return Ok((String::new(), MatValue::Numeric { dims: vec![0, 0], data: Vec::new() })); // empty cell entry
        }
        let r = Reader { b: p, big: self.big };
        let (ty, flags, mut at) = r.element(0)?;
        if ty != MI_UINT32 || flags.len() < 8 {
            return Err(bad("missing array flags"));
        }
        let class = r.numbers(MI_UINT32, &flags[..4])?[0] as u32 as u8;
        let (ty, dims_raw, next) = r.element(at)?;
        at = next;
        let dims: Vec<usize> = r.numbers(ty, dims_raw)?.iter().map(|&d| d.max(0.0) as usize).collect();
        let count = dims.iter().try_fold(1usize, |a, &d| a.checked_mul(d)).filter(|&n| n <= MAX_ELEMENTS).ok_or_else(|| bad("array too large"))?;
        let (_, name_raw, next) = r.element(at)?;
        at = next;
        let name = String::from_utf8_lossy(name_raw).into_owned();
        let value = match class {
            MX_CELL => {
                let mut items = Vec::with_capacity(count);
                for _ in 0..count {
                    let (ty, payload, next) = r.element(at)?;
                    at = next;
                    if ty != MI_MATRIX {
                        return Err(bad("cell entry is not a matrix"));
                    }
                    items.push(r.matrix(payload, depth + 1)?.1);
                }
                MatValue::Cell { dims, items }
            }
            MX_STRUCT => {
                let (ty, len_raw, next) = r.element(at)?;
                at = next;
                let len = r.numbers(ty, len_raw)?.first().copied().unwrap_or(0.0) as usize;
                let (_, names_raw, next) = r.element(at)?;
                at = next;
                if len == 0 {
                    return Err(bad("struct field name length 0"));
                }
                let fields: Vec<String> = names_raw
                    .chunks(len)
                    .map(|c| String::from_utf8_lossy(c.split(|&b| b == 0).next().unwrap_or(&[])).into_owned())
                    .filter(|s| !s.is_empty())
                    .collect();
                let mut elements = Vec::with_capacity(count);
                for _ in 0..count {
                    let mut values = Vec::with_capacity(fields.len());
                    for _ in &fields {
                        let (ty, payload, next) = r.element(at)?;
                        at = next;
                        if ty != MI_MATRIX {
                            return Err(bad("struct field is not a matrix"));
                        }
                        values.push(r.matrix(payload, depth + 1)?.1);
                    }
                    elements.push(values);
                }
                MatValue::Struct { dims, fields, elements }
            }
            MX_CHAR => {
                let (ty, raw, _) = r.element(at)?;
                let text = if ty == MI_UTF8 {
                    String::from_utf8_lossy(raw).into_owned()
                } else {
                    r.numbers(ty, raw)?.iter().map(|&c| char::from_u32(c as u32).unwrap_or('\u{FFFD}')).collect()
                };
                MatValue::Char(text)
            }
            6..=15 => {
                let (ty, raw, _) = r.element(at)?;
                let data = r.numbers(ty, raw)?;
                if data.len() != count {
                    return Err(bad(format!("`{name}`: {} values for dimensions {dims:?}", data.len())));
                }
                MatValue::Numeric { dims, data }
            }
            other => MatValue::Unsupported(other),
        };
        Ok((name, value))
    }
}

/// Parses a level-5 MAT-file into its named variables.
pub fn parse(bytes: &[u8]) -> Result<BTreeMap<String, MatValue>> {
    if bytes.len() < 128 {
        return Err(bad("shorter than the 128-byte header"));
    }
    if bytes.starts_with(b"MATLAB 7.3") || bytes.get(512..516) == Some(b"\x89HDF") {
        return Err(bad("v7.3 (HDF5) files are not supported; save with -v7"));
    }
    let big = match &bytes[126..128] {
        b"IM" => false,
        b"MI" => true,
        _ => return Err(bad("no endian indicator: not a level-5 MAT-file")),
    };
    let r = Reader { b: bytes, big };
    let mut vars = BTreeMap::new();
    let mut at = 128;
    while at + 8 <= bytes.len() {
        let (ty, payload, next) = r.element(at)?;
        at = next;
        let (name, value) = match ty {
            MI_MATRIX => r.matrix(payload, 0)?,
            MI_COMPRESSED => {
                let mut inflated = Vec::new();
                flate2::read::ZlibDecoder::new(payload)
                    .take(MAX_INFLATED)
                    .read_to_end(&mut inflated)
                    .map_err(|e| bad(format!("bad compressed element: {e}")))?;
                let inner = Reader { b: &inflated, big };
                let (ty, p, _) = inner.element(0)?;
                if ty != MI_MATRIX {
                    continue;
                }
                let (name, value) = inner.matrix(p, 0)?;
                (name, value)
            }
            _ => continue,
        };
        vars.insert(name, value);
    }
    Ok(vars)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A hand-assembled big-endian file: a 2×2 int16 matrix and a small-element scalar.
    #[test]
    fn big_endian_and_small_elements() {
        let mut f = vec![b' '; 116];
        f.extend_from_slice(&[0; 8]);
        f.extend_from_slice(&[0x01, 0x00]);
        f.extend_from_slice(b"MI");
        let el = |ty: u32, payload: &[u8]| {
            let mut e = Vec::new();
            e.extend_from_slice(&ty.to_be_bytes());
            e.extend_from_slice(&(payload.len() as u32).to_be_bytes());
            e.extend_from_slice(payload);
            while e.len() % 8 != 0 {
                e.push(0);
            }
            e
        };
        let small = |ty: u32, payload: &[u8]| {
            let mut e = Vec::new();
            e.extend_from_slice(&(((payload.len() as u32) << 16) | ty).to_be_bytes());
            e.extend_from_slice(payload);
            e.resize(8, 0);
            e
        };
        let matrix = |name: &[u8], dims: &[i32], data: Vec<u8>, dty: u32, class: u8| {
            let mut m = el(MI_UINT32, &[0, 0, 0, class, 0, 0, 0, 0]);
            let d: Vec<u8> = dims.iter().flat_map(|x| x.to_be_bytes()).collect();
            m.extend(el(MI_INT32, &d));
            m.extend(small(MI_INT8, name));
            m.extend(if data.len() <= 4 { small(dty, &data) } else { el(dty, &data) });
            el(MI_MATRIX, &m)
        };
        let vals: Vec<u8> = [1i16, -2, 3, 4].iter().flat_map(|x| x.to_be_bytes()).collect();
        f.extend(matrix(b"m", &[2, 2], vals, MI_INT16, 6));
        f.extend(matrix(b"s", &[1, 1], vec![7], MI_UINT8, 6));
        let v = parse(&f).unwrap();
        assert_eq!(v["m"], MatValue::Numeric { dims: vec![2, 2], data: vec![1.0, -2.0, 3.0, 4.0] });
        assert_eq!(v["m"].at(&[1, 0]), Some(-2.0)); // column-major: (row 1, col 0) is the 2nd value
        assert_eq!(v["m"].at(&[0, 1]), Some(3.0));
        assert_eq!(v["s"].at(&[0, 0]), Some(7.0));
        assert!(parse(&f[..f.len() - 3]).is_err());
        assert!(parse(b"short").is_err());
    }
}
