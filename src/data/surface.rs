//! Exact point-to-mesh distances: how far back-projected depth lies from the posed model
//! *surface* (not its vertices, whose spacing of 1–2 mm would swamp sub-millimetre errors).
//! Triangles are binned in a uniform grid; a query visits rings of cells around the point until
//! no unvisited cell can hold anything closer, so the answer is the true minimum.

use crate::error::{Error, Result};
use crate::mesh::Mesh;
use crate::pose::Pose;

type V3 = [f64; 3];

fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn cross(a: V3, b: V3) -> V3 {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

fn point_segment_distance2(p: V3, a: V3, b: V3) -> f64 {
    let ab = sub(b, a);
    let len2 = dot(ab, ab);
    let t = if len2 > 0.0 { (dot(sub(p, a), ab) / len2).clamp(0.0, 1.0) } else { 0.0 };
    let q = [a[0] + t * ab[0], a[1] + t * ab[1], a[2] + t * ab[2]];
    let d = sub(p, q);
    dot(d, d)
}

/// Euclidean distance from `p` to the closed triangle `abc`. If the projection of `p` onto the
/// triangle's plane falls inside, it is the distance to the plane; otherwise the closest point
/// lies on an edge. Degenerate triangles reduce to their edges.
pub fn point_triangle_distance(p: V3, a: V3, b: V3, c: V3) -> f64 {
    let n = cross(sub(b, a), sub(c, a));
    let n2 = dot(n, n);
    if n2 > 0.0 {
        // Inside test: p's projection is on the inner side of all three edges.
        let inside = [(a, b), (b, c), (c, a)].iter().all(|&(u, v)| dot(cross(sub(v, u), sub(p, u)), n) >= 0.0);
        if inside {
            return dot(sub(p, a), n).abs() / n2.sqrt();
        }
    }
    point_segment_distance2(p, a, b).min(point_segment_distance2(p, b, c)).min(point_segment_distance2(p, c, a)).sqrt()
}

/// A triangle mesh indexed for nearest-surface queries.
#[derive(Debug, Clone)]
pub struct SurfaceIndex {
    vertices: Vec<V3>,
    faces: Vec<[u32; 3]>,
    origin: V3,
    cell: f64,
    dims: [usize; 3],
    /// `cells[i]..cells[i + 1]` indexes `items` (CSR layout).
    cells: Vec<u32>,
    items: Vec<u32>,
}

/// Caps the grid's memory for very large or very uneven meshes.
const MAX_CELLS: usize = 2_000_000;

impl SurfaceIndex {
    /// Indexes `faces` over `vertices` (any unit; distances come out in the same unit).
    pub fn new(vertices: Vec<V3>, faces: Vec<[u32; 3]>) -> Result<Self> {
        if faces.is_empty() {
            return Err(Error::InvalidArgument("surface index: mesh has no faces".into()));
        }
        if faces.iter().flatten().any(|&i| i as usize >= vertices.len()) {
            return Err(Error::InvalidArgument("surface index: face index out of range".into()));
        }
        if vertices.iter().flatten().any(|v| !v.is_finite()) {
            return Err(Error::InvalidArgument("surface index: non-finite vertex".into()));
        }
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        let mut edge_sum = 0.0;
        for f in &faces {
            let [a, b, c] = f.map(|i| vertices[i as usize]);
            for v in [a, b, c] {
                for k in 0..3 {
                    lo[k] = lo[k].min(v[k]);
                    hi[k] = hi[k].max(v[k]);
                }
            }
            edge_sum += dot(sub(b, a), sub(b, a)).sqrt() + dot(sub(c, b), sub(c, b)).sqrt() + dot(sub(a, c), sub(a, c)).sqrt();
        }
        let extent = (0..3).map(|k| hi[k] - lo[k]).fold(0.0f64, f64::max).max(1e-12);
        let mut cell = (2.0 * edge_sum / (3.0 * faces.len() as f64)).max(extent * 1e-4);
        let dims_for = |cell: f64| [0, 1, 2].map(|k| (((hi[k] - lo[k]) / cell).floor() as usize + 1).max(1));
        let mut dims = dims_for(cell);
        while dims[0] * dims[1] * dims[2] > MAX_CELLS {
            cell *= 1.5;
            dims = dims_for(cell);
        }
        let index = |p: V3, k: usize| (((p[k] - lo[k]) / cell).floor().max(0.0) as usize).min(dims[k] - 1);
        let ranges: Vec<[[usize; 2]; 3]> = faces
            .iter()
            .map(|f| {
                let vs = f.map(|i| vertices[i as usize]);
                [0, 1, 2].map(|k| {
                    let a = vs.iter().map(|v| index(*v, k)).min().unwrap_or(0);
                    let b = vs.iter().map(|v| index(*v, k)).max().unwrap_or(0);
                    [a, b]
                })
            })
            .collect();
        let flat = |x: usize, y: usize, z: usize| (z * dims[1] + y) * dims[0] + x;
        let mut counts = vec![0u32; dims[0] * dims[1] * dims[2] + 1];
        for r in &ranges {
            for z in r[2][0]..=r[2][1] {
                for y in r[1][0]..=r[1][1] {
                    for x in r[0][0]..=r[0][1] {
                        counts[flat(x, y, z) + 1] += 1;
                    }
                }
            }
        }
        for i in 1..counts.len() {
            counts[i] += counts[i - 1];
        }
        let mut fill = counts.clone();
        let mut items = vec![0u32; *counts.last().unwrap_or(&0) as usize];
        for (t, r) in ranges.iter().enumerate() {
            for z in r[2][0]..=r[2][1] {
                for y in r[1][0]..=r[1][1] {
                    for x in r[0][0]..=r[0][1] {
                        let c = flat(x, y, z);
                        items[fill[c] as usize] = t as u32;
                        fill[c] += 1;
                    }
                }
            }
        }
        Ok(Self { vertices, faces, origin: lo, cell, dims, cells: counts, items })
    }

    /// The mesh's surface under `pose` (the mesh in metres gives distances in metres).
    pub fn posed(mesh: &Mesh, pose: &Pose) -> Result<Self> {
        let v = mesh.vertices.iter().map(|v| pose.transform_point(v.map(|x| x as f64))).collect();
        Self::new(v, mesh.faces.clone())
    }

    fn triangle_distance(&self, p: V3, t: u32) -> f64 {
        let [a, b, c] = self.faces[t as usize].map(|i| self.vertices[i as usize]);
        point_triangle_distance(p, a, b, c)
    }

    /// Distance from `p` to the nearest point of the surface.
    pub fn distance(&self, p: V3) -> f64 {
        let d = self.dims;
        let cell_of = |k: usize| ((((p[k] - self.origin[k]) / self.cell).floor()).clamp(0.0, (d[k] - 1) as f64)) as i64;
        let c = [cell_of(0), cell_of(1), cell_of(2)];
        // p's distance to the grid box: every cell is at least this far away.
        let outside: f64 = (0..3)
            .map(|k| {
                let lo = self.origin[k];
                let hi = lo + d[k] as f64 * self.cell;
                (lo - p[k]).max(p[k] - hi).max(0.0).powi(2)
            })
            .sum::<f64>()
            .sqrt();
        let max_ring = d.iter().copied().max().unwrap_or(1) as i64;
        let mut best = f64::INFINITY;
        for r in 0..=max_ring {
            for z in (c[2] - r).max(0)..=(c[2] + r).min(d[2] as i64 - 1) {
                for y in (c[1] - r).max(0)..=(c[1] + r).min(d[1] as i64 - 1) {
                    let on_shell_zy = (z - c[2]).abs() == r || (y - c[1]).abs() == r;
                    let xs: Vec<i64> = if on_shell_zy {
                        ((c[0] - r).max(0)..=(c[0] + r).min(d[0] as i64 - 1)).collect()
                    } else {
                        [c[0] - r, c[0] + r].into_iter().filter(|&x| x >= 0 && x < d[0] as i64).collect()
                    };
                    for x in xs {
                        let i = ((z as usize * d[1]) + y as usize) * d[0] + x as usize;
                        for &t in &self.items[self.cells[i] as usize..self.cells[i + 1] as usize] {
                            best = best.min(self.triangle_distance(p, t));
                        }
                    }
                }
            }
            // Cells of ring r + 1 are at least r whole cells (plus the gap to the box) away.
            if best <= (r as f64 * self.cell).max(outside) {
                break;
            }
        }
        best
    }

    /// Mean of [`SurfaceIndex::distance`] over `points` (`Err` when empty).
    pub fn mean_distance(&self, points: &[V3]) -> Result<f64> {
        if points.is_empty() {
            return Err(Error::InvalidArgument("no points to measure".into()));
        }
        Ok(points.iter().map(|&p| self.distance(p)).sum::<f64>() / points.len() as f64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn triangle_distance_regions() {
        let (a, b, c) = ([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]);
        assert!((point_triangle_distance([0.2, 0.2, 0.5], a, b, c) - 0.5).abs() < 1e-12);
        assert!((point_triangle_distance([-1.0, 0.0, 0.0], a, b, c) - 1.0).abs() < 1e-12);
        assert!((point_triangle_distance([1.0, 1.0, 0.0], a, b, c) - 0.5f64.sqrt()).abs() < 1e-12);
        assert!((point_triangle_distance([2.0, -1.0, 0.0], a, b, c) - 2.0f64.sqrt()).abs() < 1e-12);
        // Degenerate triangle: distance to the segment.
        assert!((point_triangle_distance([0.5, 1.0, 0.0], a, b, b) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn grid_matches_brute_force() {
        // A bumpy sheet of triangles plus one far triangle.
        let n = 12;
        let mut v = Vec::new();
        for j in 0..=n {
            for i in 0..=n {
                let (x, y) = (i as f64 / n as f64, j as f64 / n as f64);
                v.push([x, y, 0.1 * (7.0 * x).sin() * (5.0 * y).cos()]);
            }
        }
        let mut f = Vec::new();
        for j in 0..n {
            for i in 0..n {
                let k = (j * (n + 1) + i) as u32;
                f.push([k, k + 1, k + n as u32 + 2]);
                f.push([k, k + n as u32 + 2, k + n as u32 + 1]);
            }
        }
        let base = v.len() as u32;
        v.extend([[3.0, 3.0, 3.0], [3.1, 3.0, 3.0], [3.0, 3.1, 3.0]]);
        f.push([base, base + 1, base + 2]);
        let idx = SurfaceIndex::new(v.clone(), f.clone()).unwrap();
        let mut s = 12345u64;
        let mut rnd = || {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        for _ in 0..300 {
            let p = [rnd() * 5.0 - 1.0, rnd() * 5.0 - 1.0, rnd() * 5.0 - 1.0];
            let brute = f
                .iter()
                .map(|t| point_triangle_distance(p, v[t[0] as usize], v[t[1] as usize], v[t[2] as usize]))
                .fold(f64::INFINITY, f64::min);
            assert!((idx.distance(p) - brute).abs() < 1e-12, "{p:?}");
        }
    }
}
