//! Object models of a BOP dataset: `obj_NNNNNN.ply` (millimetres) and `models_info.json`
//! (diameter, bounding box, symmetries; millimetres). Both are converted to metres on read.

use super::{parse_json, read_bytes, read_text};
use crate::error::{Error, Result};
use crate::mesh::Mesh;
use crate::pose::Pose;
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::Path;

/// A continuous rotational symmetry (BOP `symmetries_continuous`): any rotation about `axis`
/// through `offset` maps the model onto itself.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContinuousSymmetry {
    /// Unit axis in the model frame.
    pub axis: [f64; 3],
    /// A point on the axis, metres.
    pub offset: [f64; 3],
}

/// One entry of `models_info.json`, in metres.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelInfo {
    /// Largest distance between two model points, metres.
    pub diameter: f64,
    /// Minimum corner of the axis-aligned bounding box (model frame), metres.
    pub min: [f64; 3],
    /// Size of the bounding box, metres.
    pub size: [f64; 3],
    /// Discrete symmetries `S` (pose P and P·S look the same); translations in metres.
    pub symmetries_discrete: Vec<Pose>,
    pub symmetries_continuous: Vec<ContinuousSymmetry>,
}

impl ModelInfo {
    /// True when the object has any symmetry (evaluate with ADD-S).
    pub fn is_symmetric(&self) -> bool {
        !self.symmetries_discrete.is_empty() || !self.symmetries_continuous.is_empty()
    }

    /// Diameter and bounding box computed from the vertices (metres), no symmetries.
    pub fn from_mesh(mesh: &Mesh) -> Result<Self> {
        if mesh.vertices.is_empty() {
            return Err(Error::InvalidArgument("model has no vertices".into()));
        }
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for v in &mesh.vertices {
            for a in 0..3 {
                lo[a] = lo[a].min(v[a] as f64);
                hi[a] = hi[a].max(v[a] as f64);
            }
        }
        Ok(Self {
            diameter: crate::metrics::diameter(&mesh.points_f64()),
            min: lo,
            size: [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]],
            symmetries_discrete: Vec::new(),
            symmetries_continuous: Vec::new(),
        })
    }
}

#[derive(Deserialize)]
struct RawContinuous {
    axis: Vec<f64>,
    offset: Vec<f64>,
}

#[derive(Deserialize)]
struct RawInfo {
    diameter: f64,
    #[serde(default)]
    min_x: f64,
    #[serde(default)]
    min_y: f64,
    #[serde(default)]
    min_z: f64,
    #[serde(default)]
    size_x: f64,
    #[serde(default)]
    size_y: f64,
    #[serde(default)]
    size_z: f64,
    #[serde(default)]
    symmetries_discrete: Vec<Vec<f64>>,
    #[serde(default)]
    symmetries_continuous: Vec<RawContinuous>,
}

/// Parses the text of a `models_info.json` (keyed by object id as a string; mm) into metres.
pub fn parse_models_info(text: &str, source: &Path) -> Result<BTreeMap<u32, ModelInfo>> {
    let raw: BTreeMap<String, RawInfo> = parse_json(text, source)?;
    let mut out = BTreeMap::new();
    for (key, r) in raw {
        let id: u32 = key
            .trim()
            .parse()
            .map_err(|_| Error::InvalidArgument(format!("{}: object id `{key}` is not a number", source.display())))?;
        let bad = |m: String| Error::InvalidArgument(format!("{}: object {id}: {m}", source.display()));
        if !(r.diameter.is_finite() && r.diameter > 0.0) {
            return Err(bad(format!("diameter must be positive, got {}", r.diameter)));
        }
        let mut discrete = Vec::new();
        for s in &r.symmetries_discrete {
            if s.len() != 16 {
                return Err(bad(format!("a discrete symmetry needs 16 numbers, got {}", s.len())));
            }
            let pose = super::pose_from_mm(&[s[0], s[1], s[2], s[4], s[5], s[6], s[8], s[9], s[10]], &[s[3], s[7], s[11]])
                .map_err(|e| bad(e.to_string()))?;
            discrete.push(pose);
        }
        let mut continuous = Vec::new();
        for c in &r.symmetries_continuous {
            if c.axis.len() != 3 || c.offset.len() != 3 {
                return Err(bad("a continuous symmetry needs a 3-vector axis and offset".into()));
            }
            let n = (c.axis.iter().map(|a| a * a).sum::<f64>()).sqrt();
            if !(n.is_finite() && n > 0.0) {
                return Err(bad("continuous symmetry axis is zero".into()));
            }
            continuous.push(ContinuousSymmetry {
                axis: [c.axis[0] / n, c.axis[1] / n, c.axis[2] / n],
                offset: [c.offset[0] / 1000.0, c.offset[1] / 1000.0, c.offset[2] / 1000.0],
            });
        }
        out.insert(
            id,
            ModelInfo {
                diameter: r.diameter / 1000.0,
                min: [r.min_x / 1000.0, r.min_y / 1000.0, r.min_z / 1000.0],
                size: [r.size_x / 1000.0, r.size_y / 1000.0, r.size_z / 1000.0],
                symmetries_discrete: discrete,
                symmetries_continuous: continuous,
            },
        );
    }
    Ok(out)
}

/// Reads a `models_info.json` file.
pub fn read_models_info(path: &Path) -> Result<BTreeMap<u32, ModelInfo>> {
    parse_models_info(&read_text(path)?, path)
}

/// `models_info.json` text (millimetres, BOP key names) for `infos`, with keys in numeric order.
pub fn models_info_json(infos: &BTreeMap<u32, ModelInfo>) -> String {
    let mm = |v: f64| v * 1000.0;
    let mut s = String::from("{\n");
    for (i, (id, m)) in infos.iter().enumerate() {
        let mut fields = vec![
            format!("\"diameter\": {}", mm(m.diameter)),
            format!("\"min_x\": {}, \"min_y\": {}, \"min_z\": {}", mm(m.min[0]), mm(m.min[1]), mm(m.min[2])),
            format!("\"size_x\": {}, \"size_y\": {}, \"size_z\": {}", mm(m.size[0]), mm(m.size[1]), mm(m.size[2])),
        ];
        if !m.symmetries_discrete.is_empty() {
            let list: Vec<String> = m
                .symmetries_discrete
                .iter()
                .map(|p| {
                    let r = &p.rotation;
                    let t = p.translation.map(mm);
                    format!(
                        "[{}, {}, {}, {}, {}, {}, {}, {}, {}, {}, {}, {}, 0.0, 0.0, 0.0, 1.0]",
                        r[0][0], r[0][1], r[0][2], t[0], r[1][0], r[1][1], r[1][2], t[1], r[2][0], r[2][1], r[2][2], t[2]
                    )
                })
                .collect();
            fields.push(format!("\"symmetries_discrete\": [{}]", list.join(", ")));
        }
        if !m.symmetries_continuous.is_empty() {
            let list: Vec<String> = m
                .symmetries_continuous
                .iter()
                .map(|c| {
                    let o = c.offset.map(mm);
                    format!("{{\"axis\": [{}, {}, {}], \"offset\": [{}, {}, {}]}}", c.axis[0], c.axis[1], c.axis[2], o[0], o[1], o[2])
                })
                .collect();
            fields.push(format!("\"symmetries_continuous\": [{}]", list.join(", ")));
        }
        let comma = if i + 1 < infos.len() { "," } else { "" };
        s.push_str(&format!("  \"{id}\": {{{}}}{comma}\n", fields.join(", ")));
    }
    s.push_str("}\n");
    s
}

/// An object model in metres with its info.
#[derive(Debug, Clone)]
pub struct ObjectModel {
    pub obj_id: u32,
    /// From `names.json` when the folder has one.
    pub name: Option<String>,
    /// The mesh, in metres.
    pub mesh: Mesh,
    pub info: ModelInfo,
}

/// Object ids of the `obj_NNNNNN.ply` files in `dir`, ascending.
pub fn model_ids(dir: &Path) -> Result<Vec<u32>> {
    let entries = std::fs::read_dir(dir).map_err(|e| Error::Io(format!("{}: {e}", dir.display())))?;
    let mut ids = Vec::new();
    for entry in entries {
        let name = entry.map_err(|e| Error::Io(e.to_string()))?.file_name();
        let name = name.to_string_lossy();
        if let Some(num) = name.strip_prefix("obj_").and_then(|s| s.strip_suffix(".ply")) {
            if let Ok(id) = num.parse::<u32>() {
                ids.push(id);
            }
        }
    }
    ids.sort_unstable();
    Ok(ids)
}

/// Loads the models of a BOP `models/` folder: every `obj_NNNNNN.ply` (or only `ids`), scaled
/// mm → m, with `models_info.json` when present (else diameter and box computed from the mesh)
/// and names from `names.json` when present.
pub fn load_models(dir: &Path, ids: Option<&[u32]>) -> Result<Vec<ObjectModel>> {
    let all = model_ids(dir)?;
    let wanted: Vec<u32> = match ids {
        Some(ids) => {
            if let Some(missing) = ids.iter().find(|i| !all.contains(i)) {
                return Err(Error::Io(format!("{}: no obj_{missing:06}.ply", dir.display())));
            }
            ids.to_vec()
        }
        None => all,
    };
    if wanted.is_empty() {
        return Err(Error::Io(format!("{}: no obj_NNNNNN.ply models", dir.display())));
    }
    let info_path = dir.join("models_info.json");
    let infos = if info_path.is_file() { read_models_info(&info_path)? } else { BTreeMap::new() };
    let names_path = dir.join("names.json");
    let names: BTreeMap<String, String> =
        if names_path.is_file() { parse_json(&read_text(&names_path)?, &names_path)? } else { BTreeMap::new() };
    let mut out = Vec::new();
    for id in wanted {
        let path = dir.join(format!("obj_{id:06}.ply"));
        let mesh = Mesh::from_ply(&read_bytes(&path)?)
            .map_err(|e| Error::InvalidArgument(format!("{}: {e}", path.display())))?
            .scaled(0.001);
        let info = match infos.get(&id) {
            Some(i) => i.clone(),
            None => ModelInfo::from_mesh(&mesh)?,
        };
        out.push(ObjectModel { obj_id: id, name: names.get(&id.to_string()).cloned(), mesh, info });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_and_writes_models_info() {
        let text = r#"{"10": {"diameter": 164.6, "min_x": -75.0, "min_y": -53.5, "min_z": -34.6, "size_x": 150.1, "size_y": 107.0, "size_z": 69.2,
            "symmetries_discrete": [[-1, 0, 0, 0.5, 0, -1, 0, 0.7, 0, 0, 1, -0.1, 0, 0, 0, 1]]},
            "2": {"diameter": 100, "symmetries_continuous": [{"axis": [0, 0, 2], "offset": [0, 0, 5]}]}}"#;
        let m = parse_models_info(text, Path::new("x.json")).unwrap();
        let e = &m[&10];
        assert!((e.diameter - 0.1646).abs() < 1e-12 && (e.min[0] + 0.075).abs() < 1e-12);
        assert_eq!(e.symmetries_discrete[0].rotation[0][0], -1.0);
        assert!((e.symmetries_discrete[0].translation[1] - 0.0007).abs() < 1e-12);
        assert_eq!(m[&2].symmetries_continuous[0].axis, [0.0, 0.0, 1.0]);
        assert!(m[&2].is_symmetric() && e.is_symmetric());
        let back = parse_models_info(&models_info_json(&m), Path::new("y.json")).unwrap();
        assert_eq!(back.len(), 2);
        assert!((back[&10].diameter - e.diameter).abs() < 1e-12);
        assert!((back[&2].symmetries_continuous[0].offset[2] - 0.005).abs() < 1e-12);
        assert!(parse_models_info(r#"{"a": {"diameter": 1}}"#, Path::new("z")).is_err());
        assert!(parse_models_info(r#"{"1": {"diameter": -1}}"#, Path::new("z")).is_err());
    }
}
