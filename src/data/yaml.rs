//! A minimal YAML reader for the two files of the DenseFusion LineMOD release, `gt.yml` and
//! `models_info.yml` (no YAML crate is in the dependency tree). It understands block mappings,
//! block sequences (also at the parent key's indentation, as `gt.yml` writes them), flow
//! sequences `[…]`, flow mappings `{…}` and plain or quoted scalars — not anchors, tags,
//! multi-line strings or multiple documents. Output is a `serde_json::Value` (keys as strings).

use crate::error::{Error, Result};
use serde_json::{Map, Value};

fn err(line: usize, m: &str) -> Error {
    Error::InvalidArgument(format!("YAML line {}: {m}", line + 1))
}

/// Parses a document.
pub fn parse(text: &str) -> Result<Value> {
    let mut lines: Vec<(usize, usize, String)> = Vec::new(); // (line number, indent, content)
    for (n, raw) in text.lines().enumerate() {
        let trimmed = raw.trim_end();
        let content = trimmed.trim_start();
        if content.is_empty() || content.starts_with('#') || content == "---" {
            continue;
        }
        if raw.starts_with('\t') {
            return Err(err(n, "tabs are not allowed for indentation"));
        }
        lines.push((n, trimmed.len() - content.len(), content.to_string()));
    }
    if lines.is_empty() {
        return Ok(Value::Null);
    }
    let mut i = 0;
    let indent = lines[0].1;
    let v = block(&mut lines, &mut i, indent)?;
    if i < lines.len() {
        return Err(err(lines[i].0, "unexpected indentation"));
    }
    Ok(v)
}

/// Splits `key: rest` (outside brackets and quotes); `None` when the line is not a mapping entry.
fn split_key(s: &str) -> Option<(String, &str)> {
    let mut depth = 0i32;
    let mut quote: Option<char> = None;
    for (i, ch) in s.char_indices() {
        match (quote, ch) {
            (Some(q), c) if c == q => quote = None,
            (Some(_), _) => {}
            (None, '"' | '\'') if i == 0 => quote = Some(ch),
            (None, '[' | '{') => depth += 1,
            (None, ']' | '}') => depth -= 1,
            (None, ':') if depth == 0 => {
                let rest = &s[i + 1..];
                if rest.is_empty() || rest.starts_with(' ') {
                    let key = s[..i].trim().trim_matches(|c| c == '"' || c == '\'').to_string();
                    return Some((key, rest.trim()));
                }
            }
            _ => {}
        }
    }
    None
}

fn block(lines: &mut Vec<(usize, usize, String)>, i: &mut usize, indent: usize) -> Result<Value> {
    let (n, _, first) = lines[*i].clone();
    if first == "-" || first.starts_with("- ") {
        let mut seq = Vec::new();
        while *i < lines.len() && lines[*i].1 == indent && (lines[*i].2 == "-" || lines[*i].2.starts_with("- ")) {
            let rest = lines[*i].2[1..].trim_start().to_string();
            if rest.is_empty() {
                *i += 1;
                if *i < lines.len() && lines[*i].1 > indent {
                    let inner = lines[*i].1;
                    seq.push(block(lines, i, inner)?);
                } else {
                    seq.push(Value::Null);
                }
            } else if split_key(&rest).is_some() || rest == "-" || rest.starts_with("- ") {
                // `- key: v` opens a mapping whose later keys sit under `key`: re-read the
                // remainder as a line of its own at that column.
                let col = indent + (lines[*i].2.len() - rest.len());
                lines[*i].1 = col;
                lines[*i].2 = rest;
                seq.push(block(lines, i, col)?);
            } else {
                seq.push(scalar_or_flow(&rest, lines[*i].0)?);
                *i += 1;
            }
        }
        return Ok(Value::Array(seq));
    }
    if split_key(&first).is_none() {
        *i += 1;
        return scalar_or_flow(&first, n);
    }
    let mut map = Map::new();
    while *i < lines.len() && lines[*i].1 == indent {
        let (ln, _, text) = lines[*i].clone();
        let Some((key, rest)) = split_key(&text) else {
            return Err(err(ln, "expected `key: value`"));
        };
        *i += 1;
        let value = if !rest.is_empty() {
            scalar_or_flow(rest, ln)?
        } else if *i < lines.len()
            && (lines[*i].1 > indent
                || (lines[*i].1 == indent && (lines[*i].2 == "-" || lines[*i].2.starts_with("- "))))
        {
            let inner = lines[*i].1;
            block(lines, i, inner)?
        } else {
            Value::Null
        };
        map.insert(key, value);
    }
    Ok(Value::Object(map))
}

fn scalar_or_flow(s: &str, line: usize) -> Result<Value> {
    let mut p = Flow { s: s.as_bytes(), pos: 0, line };
    let v = p.value()?;
    p.ws();
    if p.pos != p.s.len() {
        return Err(err(line, &format!("trailing characters in `{s}`")));
    }
    Ok(v)
}

struct Flow<'a> {
    s: &'a [u8],
    pos: usize,
    line: usize,
}

impl Flow<'_> {
    fn ws(&mut self) {
        while self.pos < self.s.len() && self.s[self.pos] == b' ' {
            self.pos += 1;
        }
    }

    fn value(&mut self) -> Result<Value> {
        self.ws();
        match self.s.get(self.pos) {
            Some(b'[') => {
                self.pos += 1;
                let mut items = Vec::new();
                loop {
                    self.ws();
                    if self.s.get(self.pos) == Some(&b']') {
                        self.pos += 1;
                        return Ok(Value::Array(items));
                    }
                    items.push(self.value()?);
                    self.ws();
                    match self.s.get(self.pos) {
                        Some(b',') => self.pos += 1,
                        Some(b']') => {}
                        _ => return Err(err(self.line, "expected `,` or `]`")),
                    }
                }
            }
            Some(b'{') => {
                self.pos += 1;
                let mut map = Map::new();
                loop {
                    self.ws();
                    if self.s.get(self.pos) == Some(&b'}') {
                        self.pos += 1;
                        return Ok(Value::Object(map));
                    }
                    let key = self.plain(true)?;
                    self.ws();
                    if self.s.get(self.pos) != Some(&b':') {
                        return Err(err(self.line, "expected `:` in a flow mapping"));
                    }
                    self.pos += 1;
                    let v = self.value()?;
                    map.insert(key, v);
                    self.ws();
                    match self.s.get(self.pos) {
                        Some(b',') => self.pos += 1,
                        Some(b'}') => {}
                        _ => return Err(err(self.line, "expected `,` or `}`")),
                    }
                }
            }
            Some(b'"' | b'\'') => Ok(Value::String(self.plain(false)?)),
            Some(_) => Ok(plain_scalar(&self.plain(false)?)),
            None => Err(err(self.line, "missing value")),
        }
    }

    /// A quoted string, or plain text up to a flow delimiter (`:` too when reading a key).
    fn plain(&mut self, key: bool) -> Result<String> {
        if let Some(&q @ (b'"' | b'\'')) = self.s.get(self.pos) {
            let start = self.pos + 1;
            let end = self.s[start..].iter().position(|&c| c == q).ok_or_else(|| err(self.line, "unclosed quote"))?;
            self.pos = start + end + 1;
            return Ok(String::from_utf8_lossy(&self.s[start..start + end]).into_owned());
        }
        let start = self.pos;
        while let Some(&c) = self.s.get(self.pos) {
            if c == b',' || c == b']' || c == b'}' || (key && c == b':') {
                break;
            }
            self.pos += 1;
        }
        Ok(String::from_utf8_lossy(&self.s[start..self.pos]).trim().to_string())
    }
}

fn plain_scalar(s: &str) -> Value {
    match s {
        "null" | "~" | "" => return Value::Null,
        "true" => return Value::Bool(true),
        "false" => return Value::Bool(false),
        _ => {}
    }
    if let Ok(i) = s.parse::<i64>() {
        return Value::from(i);
    }
    match s.parse::<f64>() {
        Ok(f) if f.is_finite() => Value::from(f),
        _ => Value::String(s.to_string()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_linemod_gt_and_models_info() {
        let gt = "0:\n- cam_R_m2c: [0.0963063, 0.99404401, 0.0510079, 0.57332098, -0.013701, -0.81922001, -0.81365103, 0.108453, -0.57120699]\n  cam_t_m2c: [-105.3577515, -117.52119142, 1014.8770132]\n  obj_bb: [244, 150, 44, 58]\n  obj_id: 1\n1:\n- cam_R_m2c: [1, 0, 0, 0, 1, 0, 0, 0, 1]\n  cam_t_m2c: [1, 2, 3]\n  obj_bb: [1, 2, 3, 4]\n  obj_id: 5\n- cam_R_m2c: [1, 0, 0, 0, 1, 0, 0, 0, 1]\n  cam_t_m2c: [4, 5, 6e2]\n  obj_bb: [1, 2, 3, 4]\n  obj_id: 2\n";
        let v = parse(gt).unwrap();
        assert_eq!(v["0"][0]["obj_id"], 1);
        assert_eq!(v["0"][0]["obj_bb"][3], 58);
        assert!((v["0"][0]["cam_t_m2c"][2].as_f64().unwrap() - 1014.8770132).abs() < 1e-9);
        assert_eq!(v["1"].as_array().unwrap().len(), 2);
        assert_eq!(v["1"][1]["cam_t_m2c"][2].as_f64(), Some(600.0));
        let info = "1: {diameter: 102.09865663, min_x: -37.9343, min_y: -38.7996, min_z: -45.8845, size_x: 75.8686, size_y: 77.5992, size_z: 91.769}\n2: {diameter: 247.50624233, min_x: -107.83, min_y: -60.9279, min_z: -109.705, size_x: 215.682, size_y: 121.907, size_z: 219.4}\n";
        let v = parse(info).unwrap();
        assert_eq!(v["2"]["size_z"].as_f64(), Some(219.4));
        assert_eq!(v["1"]["min_x"].as_f64(), Some(-37.9343));
    }

    #[test]
    fn nested_blocks_and_errors() {
        let v = parse("a:\n  b: 1\n  c:\n    - x\n    - [1, {k: 'v: w'}]\n    -\n      d: true\nz: ~\n").unwrap();
        assert_eq!(v["a"]["b"], 1);
        assert_eq!(v["a"]["c"][0], "x");
        assert_eq!(v["a"]["c"][1][1]["k"], "v: w");
        assert_eq!(v["a"]["c"][2]["d"], true);
        assert!(v["z"].is_null());
        assert!(parse("a: [1, 2\n").is_err());
        assert!(parse("a: 1\n   b: 2\n").is_err());
        assert!(parse("a: \"open\n").is_err());
    }
}
