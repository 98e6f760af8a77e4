//! Triangle meshes from PLY files (ASCII and binary little/big endian; vertex positions, optional
//! normals and colours; triangle faces). Units are whatever the file holds: BOP/LineMOD models are
//! in millimetres — convert with [`Mesh::scaled`] at the boundary.

use crate::error::{Error, Result};

/// A triangle mesh.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Mesh {
    pub vertices: Vec<[f32; 3]>,
    /// Per-vertex RGB colours, when the file has them.
    pub colors: Option<Vec<[u8; 3]>>,
    pub faces: Vec<[u32; 3]>,
}

/// Guards allocations against hostile headers.
const MAX_ELEMENTS: usize = 50_000_000;

#[derive(Debug, Clone, Copy, PartialEq)]
enum Format {
    Ascii,
    BinaryLe,
    BinaryBe,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(s: &str) -> Result<Self> {
        Ok(match s {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            other => return Err(Error::InvalidArgument(format!("PLY: unknown scalar type `{other}`"))),
        })
    }
    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }
}

#[derive(Debug, Clone)]
enum Property {
    Scalar(String, Scalar),
    List(String, Scalar, Scalar),
}

#[derive(Debug, Clone)]
struct Element {
    name: String,
    count: usize,
    props: Vec<Property>,
}

/// Reads values of one element row from ASCII tokens or binary bytes.
struct Cursor<'a> {
    format: Format,
    bytes: &'a [u8],
    pos: usize,
    tokens: std::str::SplitAsciiWhitespace<'a>,
}

impl Cursor<'_> {
    fn read(&mut self, t: Scalar) -> Result<f64> {
        let eof = || Error::InvalidArgument("PLY: unexpected end of data".into());
        if self.format == Format::Ascii {
            let tok = self.tokens.next().ok_or_else(eof)?;
            return tok.parse::<f64>().map_err(|_| Error::InvalidArgument(format!("PLY: bad number `{tok}`")));
        }
        let n = t.size();
        let b = self.bytes.get(self.pos..self.pos + n).ok_or_else(eof)?;
        self.pos += n;
        let mut a = [0u8; 8];
        a[..n].copy_from_slice(b);
        if self.format == Format::BinaryBe {
            a[..n].reverse();
        }
        Ok(match t {
            Scalar::I8 => a[0] as i8 as f64,
            Scalar::U8 => a[0] as f64,
            Scalar::I16 => i16::from_le_bytes([a[0], a[1]]) as f64,
            Scalar::U16 => u16::from_le_bytes([a[0], a[1]]) as f64,
            Scalar::I32 => i32::from_le_bytes([a[0], a[1], a[2], a[3]]) as f64,
            Scalar::U32 => u32::from_le_bytes([a[0], a[1], a[2], a[3]]) as f64,
            Scalar::F32 => f32::from_le_bytes([a[0], a[1], a[2], a[3]]) as f64,
            Scalar::F64 => f64::from_le_bytes(a),
        })
    }
}

impl Mesh {
    /// Parses a PLY file.
    pub fn from_ply(bytes: &[u8]) -> Result<Mesh> {
        let bad = |m: &str| Error::InvalidArgument(format!("PLY: {m}"));
        let end = find_header_end(bytes).ok_or_else(|| bad("no `end_header`"))?;
        let header = std::str::from_utf8(&bytes[..end.0]).map_err(|_| bad("header is not text"))?;
        let mut lines = header.lines();
        if lines.next().map(str::trim) != Some("ply") {
            return Err(bad("missing `ply` magic"));
        }
        let mut format = None;
        let mut elements: Vec<Element> = Vec::new();
        for line in lines {
            let words: Vec<&str> = line.split_whitespace().collect();
            match words.as_slice() {
                ["format", f, _] => {
                    format = Some(match *f {
                        "ascii" => Format::Ascii,
                        "binary_little_endian" => Format::BinaryLe,
                        "binary_big_endian" => Format::BinaryBe,
                        _ => return Err(bad("unknown format")),
                    })
                }
                ["element", name, count] => {
                    let count: usize = count.parse().map_err(|_| bad("bad element count"))?;
                    if count > MAX_ELEMENTS {
                        return Err(bad("element count too large"));
                    }
                    elements.push(Element { name: name.to_string(), count, props: Vec::new() });
                }
                ["property", "list", ct, it, name] => {
                    let e = elements.last_mut().ok_or_else(|| bad("property before element"))?;
                    e.props.push(Property::List(name.to_string(), Scalar::parse(ct)?, Scalar::parse(it)?));
                }
                ["property", t, name] => {
                    let e = elements.last_mut().ok_or_else(|| bad("property before element"))?;
                    e.props.push(Property::Scalar(name.to_string(), Scalar::parse(t)?));
                }
                _ => {}
            }
        }
        let format = format.ok_or_else(|| bad("missing format line"))?;
        let body = &bytes[end.1..];
        let text = if format == Format::Ascii { std::str::from_utf8(body).map_err(|_| bad("body is not text"))? } else { "" };
        let mut cur = Cursor { format, bytes: body, pos: 0, tokens: text.split_ascii_whitespace() };
        let mut mesh = Mesh::default();
        for e in &elements {
            let idx = |n: &str| {
                e.props.iter().position(|p| matches!(p, Property::Scalar(name, _) if name == n))
            };
            let (ix, iy, iz) = (idx("x"), idx("y"), idx("z"));
            let (ir, ig, ib) = (idx("red"), idx("green"), idx("blue"));
            let is_vertex = e.name == "vertex";
            if is_vertex && (ix.is_none() || iy.is_none() || iz.is_none()) {
                return Err(bad("vertex element lacks x, y or z"));
            }
            let has_color = is_vertex && ir.is_some() && ig.is_some() && ib.is_some();
            let mut colors = Vec::new();
            let mut row = Vec::with_capacity(e.props.len());
            for _ in 0..e.count {
                row.clear();
                let mut face: Option<Vec<u32>> = None;
                for p in &e.props {
                    match p {
                        Property::Scalar(_, t) => row.push(cur.read(*t)?),
                        Property::List(name, ct, it) => {
                            let n = cur.read(*ct)? as usize;
                            if n > 1024 {
                                return Err(bad("face with too many vertices"));
                            }
                            let mut v = Vec::with_capacity(n);
                            for _ in 0..n {
                                v.push(cur.read(*it)?);
                            }
                            if e.name == "face" && (name == "vertex_indices" || name == "vertex_index") {
                                face = Some(v.iter().map(|&x| x as u32).collect());
                            }
                            row.push(0.0);
                        }
                    }
                }
                if is_vertex {
                    let g = |i: Option<usize>| i.map(|i| row[i]).unwrap_or(0.0);
                    mesh.vertices.push([g(ix) as f32, g(iy) as f32, g(iz) as f32]);
                    if has_color {
                        colors.push([g(ir) as u8, g(ig) as u8, g(ib) as u8]);
                    }
                }
                if let Some(f) = face {
                    // Fan-triangulate polygons.
                    for k in 1..f.len().saturating_sub(1) {
                        mesh.faces.push([f[0], f[k], f[k + 1]]);
                    }
                }
            }
            if has_color {
                mesh.colors = Some(colors);
            }
        }
        let nv = mesh.vertices.len() as u32;
        if mesh.faces.iter().flatten().any(|&i| i >= nv) {
            return Err(bad("face index out of range"));
        }
        if mesh.vertices.iter().flatten().any(|v| !v.is_finite()) {
            return Err(bad("non-finite vertex"));
        }
        Ok(mesh)
    }

    /// The mesh with every vertex multiplied by `s` (e.g. 0.001 for mm → m).
    pub fn scaled(mut self, s: f32) -> Mesh {
        for v in &mut self.vertices {
            *v = v.map(|x| x * s);
        }
        self
    }

    /// Vertices as f64.
    pub fn points_f64(&self) -> Vec<[f64; 3]> {
        self.vertices.iter().map(|v| v.map(|x| x as f64)).collect()
    }

    /// Up to `n` vertices, evenly strided (deterministic; the reference LineMOD eval samples 500).
    pub fn subsample(&self, n: usize) -> Vec<[f32; 3]> {
        if n == 0 || self.vertices.is_empty() {
            return Vec::new();
        }
        if self.vertices.len() <= n {
            return self.vertices.clone();
        }
        (0..n).map(|i| self.vertices[i * self.vertices.len() / n]).collect()
    }
}

impl Mesh {
    /// Vertex-clustering decimation: vertices are merged per cubic cell of side `cell` (mesh
    /// units), faces that collapse are dropped. Keeps display meshes small for the web.
    pub fn decimated(&self, cell: f32) -> Mesh {
        if !(cell > 0.0) || self.vertices.is_empty() {
            return self.clone();
        }
        let key = |v: &[f32; 3]| v.map(|x| (x / cell).floor() as i64);
        let mut index: std::collections::HashMap<[i64; 3], u32> = std::collections::HashMap::new();
        let mut sums: Vec<([f64; 3], [f64; 3], f64)> = Vec::new();
        let mut remap = Vec::with_capacity(self.vertices.len());
        for (i, v) in self.vertices.iter().enumerate() {
            let k = key(v);
            let id = *index.entry(k).or_insert_with(|| {
                sums.push(([0.0; 3], [0.0; 3], 0.0));
                (sums.len() - 1) as u32
            });
            let s = &mut sums[id as usize];
            for a in 0..3 {
                s.0[a] += v[a] as f64;
                if let Some(c) = &self.colors {
                    s.1[a] += c[i][a] as f64;
                }
            }
            s.2 += 1.0;
            remap.push(id);
        }
        let vertices = sums.iter().map(|s| s.0.map(|x| (x / s.2) as f32)).collect();
        let colors = self.colors.as_ref().map(|_| sums.iter().map(|s| s.1.map(|x| (x / s.2).round() as u8)).collect());
        let mut seen = std::collections::HashSet::new();
        let mut faces = Vec::new();
        for f in &self.faces {
            let g = f.map(|i| remap[i as usize]);
            if g[0] == g[1] || g[1] == g[2] || g[0] == g[2] {
                continue;
            }
            let mut sorted = g;
            sorted.sort_unstable();
            if seen.insert(sorted) {
                faces.push(g);
            }
        }
        Mesh { vertices, colors, faces }
    }
}

/// (end of header text, start of body) — the body starts after the newline following `end_header`.
fn find_header_end(bytes: &[u8]) -> Option<(usize, usize)> {
    let pat = b"end_header";
    let limit = bytes.len().min(1 << 16);
    let i = bytes[..limit].windows(pat.len()).position(|w| w == pat)?;
    let mut j = i + pat.len();
    if bytes.get(j) == Some(&b'\r') {
        j += 1;
    }
    if bytes.get(j) == Some(&b'\n') {
        j += 1;
    }
    Some((i, j))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ascii_and_binary_agree() {
        let ascii = b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0 255 0 0\n1 0 0 0 255 0\n0 1 0 0 0 255\n3 0 1 2\n";
        let m = Mesh::from_ply(ascii).unwrap();
        assert_eq!(m.vertices, vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]);
        assert_eq!(m.faces, vec![[0, 1, 2]]);
        assert_eq!(m.colors.as_ref().unwrap()[2], [0, 0, 255]);
        let mut bin = b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n".to_vec();
        for (v, c) in m.vertices.iter().zip(m.colors.as_ref().unwrap()) {
            for x in v {
                bin.extend_from_slice(&x.to_le_bytes());
            }
            bin.extend_from_slice(c);
        }
        bin.push(3);
        for i in [0i32, 1, 2] {
            bin.extend_from_slice(&i.to_le_bytes());
        }
        assert_eq!(Mesh::from_ply(&bin).unwrap(), m);
        assert!(Mesh::from_ply(&bin[..bin.len() - 2]).is_err());
        assert!(Mesh::from_ply(b"not a ply").is_err());
        assert!(Mesh::from_ply(b"ply\nformat ascii 1.0\nelement vertex 99999999999\nend_header\n").is_err());
    }
}
