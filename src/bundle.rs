//! The model bundle: one versioned file holding everything an estimator needs — the preset
//! config, the class table, the SegNet / PoseNet / refiner weights (burn records) and decimated
//! object meshes for display — with a SHA-256 per section, verified on load.
//!
//! Layout (little-endian):
//! ```text
//! b"MFBUNDLE"  u32 format version  u32 header length  header (JSON)  payload
//! ```
//! The header lists each section's name, offset (from the payload start), length and SHA-256.
//! A foreign, truncated, corrupted or mismatched file is an [`Error::InvalidWeights`] naming what
//! is wrong; nothing is allocated from a declared size before it is checked against the file.

use crate::error::{Error, Result};
use crate::mesh::Mesh;
use crate::nn::NetConfig;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

/// First bytes of every bundle.
pub const MAGIC: &[u8; 8] = b"MFBUNDLE";
/// The largest SegNet input downscale factor a bundle may declare ([`Header::segmentation_downscale`]).
pub const MAX_SEGMENTATION_DOWNSCALE: usize = 16;
/// The format version this build reads and writes.
pub const FORMAT_VERSION: u32 = 1;
/// Section names.
pub const SEGNET: &str = "segnet";
pub const POSENET: &str = "posenet";
pub const REFINER: &str = "refiner";
const MESH_PREFIX: &str = "mesh/";
/// Largest header accepted (the JSON is a few kB).
const MAX_HEADER: usize = 16 << 20;
// Largest point count per object cloud (the released models use 500 and 1000); the network
// configs are bounded by `NetConfig::validate`.
use crate::nn::config::MAX_POINTS;

/// One object class the bundle's networks know.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClassInfo {
    /// The dataset's object id (LineMOD / BOP `obj_id`).
    pub obj_id: u32,
    /// Human-readable name.
    pub name: String,
    /// The value of this class in SegNet's label map (0 is background).
    pub label: u32,
    /// Largest distance between two model points, metres (ADD threshold: 0.1 × diameter).
    pub diameter: f64,
    /// Whether the object has a symmetry (then ADD-S applies).
    pub symmetric: bool,
}

/// Where one section lies in the payload.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SectionInfo {
    pub name: String,
    pub offset: u64,
    pub length: u64,
    /// Lower-case hex SHA-256 of the section's bytes.
    pub sha256: String,
}

/// The bundle header.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Header {
    pub format: u32,
    /// Network widths and sizes (the preset).
    pub config: NetConfig,
    /// Class `i` is PoseNet's object index `i`.
    pub classes: Vec<ClassInfo>,
    /// Points per object cloud the networks were trained with.
    pub num_points: usize,
    /// SegNet runs on the frame downscaled by this integer factor (1 = full resolution); its
    /// labels are upsampled back (nearest). Lite models segment at half resolution.
    #[serde(default = "one")]
    pub segmentation_downscale: usize,
    /// Free-form description (training data, date, ...).
    pub description: String,
    pub sections: Vec<SectionInfo>,
}

/// A parsed, checksum-verified bundle.
#[derive(Debug, Clone)]
pub struct Bundle {
    pub header: Header,
    payload: Vec<u8>,
}

fn one() -> usize {
    1
}

fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes).iter().map(|b| format!("{b:02x}")).collect()
}

fn bad(msg: impl Into<String>) -> Error {
    Error::InvalidWeights(msg.into())
}

impl Bundle {
    /// Parses and verifies a bundle.
    pub fn from_bytes(bytes: &[u8]) -> Result<Bundle> {
        if bytes.len() < 16 || &bytes[..8] != MAGIC {
            return Err(bad("not a maskedfusion model bundle (wrong magic bytes)"));
        }
        let version = u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]);
        if version != FORMAT_VERSION {
            return Err(bad(format!("bundle format {version} is not supported (this build reads {FORMAT_VERSION})")));
        }
        let header_len = u32::from_le_bytes([bytes[12], bytes[13], bytes[14], bytes[15]]) as usize;
        if header_len > MAX_HEADER || 16 + header_len > bytes.len() {
            return Err(bad(format!(
                "bundle truncated: header declares {header_len} bytes, the file has {}",
                bytes.len().saturating_sub(16)
            )));
        }
        let header: Header = serde_json::from_slice(&bytes[16..16 + header_len])
            .map_err(|e| bad(format!("bundle header is not valid: {e}")))?;
        if !(1..=MAX_SEGMENTATION_DOWNSCALE).contains(&header.segmentation_downscale) {
            return Err(bad(format!("segmentation downscale must be 1..={MAX_SEGMENTATION_DOWNSCALE}")));
        }
        if header.format != FORMAT_VERSION {
            return Err(bad("bundle header and file disagree on the format version"));
        }
        header.config.validate().map_err(|e| match e {
            Error::InvalidArgument(m) => bad(format!("bundle config is not valid: {m}")),
            other => other,
        })?;
        if header.num_points == 0 || header.num_points > MAX_POINTS {
            return Err(bad(format!("bundle declares {} points per cloud (1..={MAX_POINTS})", header.num_points)));
        }
        if header.classes.is_empty() || header.classes.len() != header.config.posenet.num_objects {
            return Err(bad(format!(
                "bundle lists {} classes but its PoseNet knows {} objects",
                header.classes.len(),
                header.config.posenet.num_objects
            )));
        }
        let payload = &bytes[16 + header_len..];
        for s in &header.sections {
            let end = s.offset.checked_add(s.length).ok_or_else(|| bad("section size overflows"))?;
            if end > payload.len() as u64 {
                return Err(bad(format!("bundle truncated: section `{}` ends past the end of the file", s.name)));
            }
            let data = &payload[s.offset as usize..end as usize];
            if sha256_hex(data) != s.sha256 {
                return Err(bad(format!("bundle corrupted: checksum of section `{}` does not match", s.name)));
            }
        }
        for required in [POSENET] {
            if !header.sections.iter().any(|s| s.name == required) {
                return Err(bad(format!("bundle has no `{required}` section")));
            }
        }
        Ok(Bundle { header, payload: payload.to_vec() })
    }

    /// The bytes of section `name`, if present.
    pub fn section(&self, name: &str) -> Option<&[u8]> {
        let s = self.header.sections.iter().find(|s| s.name == name)?;
        self.payload.get(s.offset as usize..(s.offset + s.length) as usize)
    }

    /// The display mesh of object `obj_id` (metres), if the bundle carries one.
    pub fn mesh(&self, obj_id: u32) -> Option<Result<Mesh>> {
        self.section(&format!("{MESH_PREFIX}{obj_id}")).map(decode_mesh)
    }

    /// The class whose SegNet label is `label`.
    pub fn class_by_label(&self, label: u32) -> Option<(usize, &ClassInfo)> {
        self.header.classes.iter().enumerate().find(|(_, c)| c.label == label)
    }
}


/// Assembles a bundle (training and `convert` write these).
#[derive(Debug, Clone)]
pub struct BundleBuilder {
    header: Header,
    payload: Vec<u8>,
}

impl BundleBuilder {
    pub fn new(config: NetConfig, classes: Vec<ClassInfo>, num_points: usize, description: impl Into<String>) -> Self {
        let header = Header {
            format: FORMAT_VERSION,
            config,
            classes,
            num_points,
            segmentation_downscale: 1,
            description: description.into(),
            sections: Vec::new(),
        };
        Self { header, payload: Vec::new() }
    }

    /// Sets the SegNet input downscale factor (see [`Header::segmentation_downscale`]).
    pub fn segmentation_downscale(mut self, factor: usize) -> Self {
        self.header.segmentation_downscale = factor.max(1);
        self
    }

    /// Adds (or replaces nothing: names must be unique) a section.
    pub fn section(mut self, name: &str, data: &[u8]) -> Result<Self> {
        if self.header.sections.iter().any(|s| s.name == name) {
            return Err(Error::InvalidArgument(format!("section `{name}` added twice")));
        }
        self.header.sections.push(SectionInfo {
            name: name.to_string(),
            offset: self.payload.len() as u64,
            length: data.len() as u64,
            sha256: sha256_hex(data),
        });
        self.payload.extend_from_slice(data);
        Ok(self)
    }

    /// Adds the display mesh of `obj_id` (metres).
    pub fn mesh(self, obj_id: u32, mesh: &Mesh) -> Result<Self> {
        let data = encode_mesh(mesh);
        self.section(&format!("{MESH_PREFIX}{obj_id}"), &data)
    }

    pub fn to_bytes(&self) -> Result<Vec<u8>> {
        let header = serde_json::to_vec(&self.header).map_err(|e| Error::InvalidArgument(e.to_string()))?;
        let mut out = Vec::with_capacity(16 + header.len() + self.payload.len());
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        out.extend_from_slice(&(header.len() as u32).to_le_bytes());
        out.extend_from_slice(&header);
        out.extend_from_slice(&self.payload);
        Ok(out)
    }
}

/// `u32 vertices, u32 faces, u8 has_colours, f32×3 per vertex, [u8×3 per vertex], u32×3 per face`.
fn encode_mesh(mesh: &Mesh) -> Vec<u8> {
    let mut out = Vec::new();
    out.extend_from_slice(&(mesh.vertices.len() as u32).to_le_bytes());
    out.extend_from_slice(&(mesh.faces.len() as u32).to_le_bytes());
    out.push(mesh.colors.is_some() as u8);
    for v in &mesh.vertices {
        for x in v {
            out.extend_from_slice(&x.to_le_bytes());
        }
    }
    if let Some(c) = &mesh.colors {
        for rgb in c {
            out.extend_from_slice(rgb);
        }
    }
    for f in &mesh.faces {
        for i in f {
            out.extend_from_slice(&i.to_le_bytes());
        }
    }
    out
}

fn decode_mesh(b: &[u8]) -> Result<Mesh> {
    let u32_at = |o: usize| b.get(o..o + 4).map(|s| u32::from_le_bytes([s[0], s[1], s[2], s[3]]));
    let (nv, nf) = match (u32_at(0), u32_at(4), b.get(8)) {
        (Some(nv), Some(nf), Some(_)) => (nv as usize, nf as usize),
        _ => return Err(bad("mesh section truncated")),
    };
    let has_colors = b[8] != 0;
    let need = 9usize
        .checked_add(nv.checked_mul(12 + if has_colors { 3 } else { 0 }).ok_or_else(|| bad("mesh too large"))?)
        .and_then(|n| n.checked_add(nf.checked_mul(12)?))
        .ok_or_else(|| bad("mesh too large"))?;
    if b.len() != need {
        return Err(bad("mesh section has the wrong size"));
    }
    let f32_at = |o: usize| f32::from_le_bytes([b[o], b[o + 1], b[o + 2], b[o + 3]]);
    let mut o = 9;
    let vertices: Vec<[f32; 3]> = (0..nv).map(|i| [0, 1, 2].map(|k| f32_at(o + i * 12 + k * 4))).collect();
    o += nv * 12;
    let colors = if has_colors {
        let c = (0..nv).map(|i| [b[o + 3 * i], b[o + 3 * i + 1], b[o + 3 * i + 2]]).collect();
        o += nv * 3;
        Some(c)
    } else {
        None
    };
    let faces: Vec<[u32; 3]> = (0..nf).map(|i| [0, 1, 2].map(|k| u32_at(o + i * 12 + k * 4).unwrap_or(0))).collect();
    if faces.iter().flatten().any(|&i| i as usize >= nv) {
        return Err(bad("mesh face index out of range"));
    }
    Ok(Mesh { vertices, colors, faces })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn classes(n: usize) -> Vec<ClassInfo> {
        (0..n)
            .map(|i| ClassInfo { obj_id: i as u32 + 1, name: format!("o{i}"), label: i as u32 + 1, diameter: 0.1, symmetric: false })
            .collect()
    }

    fn sample() -> Vec<u8> {
        let config = NetConfig::lite();
        let n = config.posenet.num_objects;
        let mesh = Mesh { vertices: vec![[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], colors: Some(vec![[1, 2, 3]; 3]), faces: vec![[0, 1, 2]] };
        BundleBuilder::new(config, classes(n), 256, "test")
            .section(POSENET, b"posenet-bytes")
            .unwrap()
            .mesh(1, &mesh)
            .unwrap()
            .to_bytes()
            .unwrap()
    }

    #[test]
    fn round_trip_and_checks() {
        let bytes = sample();
        let b = Bundle::from_bytes(&bytes).unwrap();
        assert_eq!(b.section(POSENET).unwrap(), b"posenet-bytes");
        assert_eq!(b.mesh(1).unwrap().unwrap().faces, vec![[0, 1, 2]]);
        assert!(b.mesh(2).is_none());
        // Truncated, corrupted, foreign, wrong version.
        for cut in [0, 10, 17, bytes.len() - 1] {
            assert_eq!(Bundle::from_bytes(&bytes[..cut]).unwrap_err().code(), "INVALID_WEIGHTS", "cut {cut}");
        }
        let mut corrupt = bytes.clone();
        let last = corrupt.len() - 1;
        corrupt[last] ^= 1;
        assert!(Bundle::from_bytes(&corrupt).unwrap_err().to_string().contains("checksum"));
        assert!(Bundle::from_bytes(b"PK\x03\x04 a zip file, not a bundle").unwrap_err().to_string().contains("magic"));
        let mut v2 = bytes.clone();
        v2[8] = 2;
        assert!(Bundle::from_bytes(&v2).unwrap_err().to_string().contains("format"));
        let mut huge = bytes;
        huge[12..16].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(Bundle::from_bytes(&huge).unwrap_err().to_string().contains("truncated"));
    }

    #[test]
    fn hostile_configs_are_invalid_weights() {
        let build = |config: NetConfig, points: usize| {
            let n = config.posenet.num_objects;
            BundleBuilder::new(config, classes(n), points, "test").section(POSENET, b"x").unwrap().to_bytes().unwrap()
        };
        let mut zero = NetConfig::lite();
        zero.posenet.geometry[0] = 0;
        let mut pyramid = NetConfig::lite();
        pyramid.posenet.cnn.pyramid_sizes = vec![1, 2, 3, 100_000];
        for (bytes, what) in [(build(zero, 256), "config is not valid"), (build(pyramid, 256), "pyramid sizes must be at most 64"), (build(NetConfig::lite(), 10_000_000), "points")] {
            let e = Bundle::from_bytes(&bytes).unwrap_err();
            assert_eq!(e.code(), "INVALID_WEIGHTS", "{what}: {e}");
            assert!(e.to_string().contains(what), "{what}: {e}");
        }
    }
}
