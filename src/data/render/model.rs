//! Objects prepared for rendering: vertex normals and albedo for shading, and the stable resting
//! orientations used to place them on the ground plane.

use crate::data::models::{ModelInfo, ObjectModel};
use crate::error::{Error, Result};

type V3 = [f64; 3];

fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn cross(a: V3, b: V3) -> V3 {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}
fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
pub(crate) fn mat_vec(r: &[[f64; 3]; 3], v: V3) -> V3 {
    [dot(r[0], v), dot(r[1], v), dot(r[2], v)]
}

/// One way an object can rest on a horizontal plane (world z up).
#[derive(Debug, Clone, PartialEq)]
pub struct RestPose {
    /// Model → "resting" frame: the model rotated so that this face points down (−z).
    pub rotation: [[f64; 3]; 3],
    /// Height of the model origin above the plane (= −min z of the rotated vertices), metres.
    pub lift: f64,
    /// Largest horizontal distance of a rotated vertex from the origin (yaw-invariant
    /// footprint radius), metres.
    pub radius: f64,
    /// Height of the object in this pose, metres.
    pub height: f64,
    /// Relative probability: support area over centre-of-mass height (flat, low poses are the
    /// likely outcome of dropping an object).
    pub weight: f64,
}

/// An object ready to draw.
#[derive(Debug, Clone)]
pub struct PreparedModel {
    pub obj_id: u32,
    pub info: ModelInfo,
    /// Vertices in metres (model frame).
    pub vertices: Vec<V3>,
    pub faces: Vec<[u32; 3]>,
    /// Area-weighted vertex normals (unit; model frame).
    pub normals: Vec<V3>,
    /// Linear RGB albedo in [0, 1] (vertex colours / 255; mid grey without colours).
    pub albedo: Vec<[f32; 3]>,
    pub rest_poses: Vec<RestPose>,
}

/// Planar convex hull (monotone chain), counter-clockwise.
fn convex_hull(mut pts: Vec<[f64; 2]>) -> Vec<[f64; 2]> {
    pts.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    pts.dedup();
    if pts.len() < 3 {
        return pts;
    }
    let turn = |o: [f64; 2], a: [f64; 2], b: [f64; 2]| (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]);
    let mut hull: Vec<[f64; 2]> = Vec::with_capacity(pts.len() * 2);
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &[f64; 2]>> = if pass == 0 { Box::new(pts.iter()) } else { Box::new(pts.iter().rev()) };
        for &p in iter {
            while hull.len() >= start + 2 && turn(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0.0 {
                hull.pop();
            }
            hull.push(p);
        }
        hull.pop();
    }
    hull
}

fn polygon_area(poly: &[[f64; 2]]) -> f64 {
    let n = poly.len();
    (0..n).map(|i| poly[i][0] * poly[(i + 1) % n][1] - poly[(i + 1) % n][0] * poly[i][1]).sum::<f64>() / 2.0
}

/// Signed distance of `p` inside a counter-clockwise convex polygon (negative outside).
fn inside_margin(poly: &[[f64; 2]], p: [f64; 2]) -> f64 {
    let n = poly.len();
    let mut m = f64::INFINITY;
    for i in 0..n {
        let (a, b) = (poly[i], poly[(i + 1) % n]);
        let (ex, ey) = (b[0] - a[0], b[1] - a[1]);
        let len = (ex * ex + ey * ey).sqrt();
        if len > 0.0 {
            m = m.min((ex * (p[1] - a[1]) - ey * (p[0] - a[0])) / len);
        }
    }
    m
}

/// Centre of mass of the enclosed volume (uniform density), else the area-weighted surface
/// centroid for open meshes.
fn centre_of_mass(v: &[V3], faces: &[[u32; 3]]) -> V3 {
    let (mut vol, mut c) = (0.0, [0.0; 3]);
    let (mut area, mut ca) = (0.0, [0.0; 3]);
    for f in faces {
        let [a, b, d] = f.map(|i| v[i as usize]);
        let t = dot(a, cross(b, d)) / 6.0;
        let s = 0.5 * dot(cross(sub(b, a), sub(d, a)), cross(sub(b, a), sub(d, a))).sqrt();
        for k in 0..3 {
            c[k] += t * (a[k] + b[k] + d[k]) / 4.0;
            ca[k] += s * (a[k] + b[k] + d[k]) / 3.0;
        }
        vol += t;
        area += s;
    }
    let extent = v.iter().map(|p| dot(*p, *p).sqrt()).fold(0.0, f64::max);
    if vol.abs() > 1e-3 * extent.powi(3) {
        c.map(|x| x / vol)
    } else if area > 0.0 {
        ca.map(|x| x / area)
    } else {
        [0.0; 3]
    }
}

impl PreparedModel {
    pub fn new(model: &ObjectModel) -> Result<Self> {
        let mesh = &model.mesh;
        if mesh.faces.is_empty() {
            return Err(Error::InvalidArgument(format!("object {}: mesh has no faces", model.obj_id)));
        }
        if mesh.faces.iter().flatten().any(|&i| i as usize >= mesh.vertices.len()) {
            return Err(Error::InvalidArgument(format!("object {}: face index out of range", model.obj_id)));
        }
        if mesh.colors.as_ref().is_some_and(|c| c.len() != mesh.vertices.len()) {
            return Err(Error::InvalidArgument(format!("object {}: colour count differs from vertex count", model.obj_id)));
        }
        if mesh.vertices.iter().flatten().any(|v| !v.is_finite()) {
            return Err(Error::InvalidArgument(format!("object {}: non-finite vertex", model.obj_id)));
        }
        let vertices: Vec<V3> = mesh.points_f64();
        let mut normals = vec![[0.0; 3]; vertices.len()];
        for f in &mesh.faces {
            let [a, b, c] = f.map(|i| vertices[i as usize]);
            let n = cross(sub(b, a), sub(c, a)); // length = 2 × area: area weighting
            for &i in f {
                let acc = &mut normals[i as usize];
                for k in 0..3 {
                    acc[k] += n[k];
                }
            }
        }
        for n in &mut normals {
            let len = dot(*n, *n).sqrt();
            *n = if len > 0.0 { n.map(|x| x / len) } else { [0.0, 0.0, 1.0] };
        }
        let albedo = match &mesh.colors {
            Some(c) => c.iter().map(|c| c.map(|x| x as f32 / 255.0)).collect(),
            None => vec![[0.6; 3]; vertices.len()],
        };
        let rest_poses = rest_poses(&vertices, &mesh.faces);
        Ok(Self { obj_id: model.obj_id, info: model.info.clone(), vertices, faces: mesh.faces.clone(), normals, albedo, rest_poses })
    }
}

/// Rotation whose third row is `−down`: it maps the model direction `down` to world −z.
fn rotation_down(down: V3) -> [[f64; 3]; 3] {
    let r3 = down.map(|x| -x);
    let helper = if r3[0].abs() < 0.9 { [1.0, 0.0, 0.0] } else { [0.0, 1.0, 0.0] };
    let r1 = cross(helper, r3);
    let l = dot(r1, r1).sqrt();
    let r1 = r1.map(|x| x / l);
    let r2 = cross(r3, r1);
    [r1, r2, r3]
}

/// The six "face-down" orientations of the model's axes that are statically stable: the centre
/// of mass projects inside the support polygon (vertices within a small tolerance of the lowest
/// point) with a margin. Unstable ones are dropped; if none qualifies, all six are kept.
fn rest_poses(v: &[V3], faces: &[[u32; 3]]) -> Vec<RestPose> {
    let com = centre_of_mass(v, faces);
    let mut out = Vec::new();
    let mut all = Vec::new();
    for axis in 0..3 {
        for s in [-1.0, 1.0] {
            let mut down = [0.0; 3];
            down[axis] = s;
            let r = rotation_down(down);
            let rv: Vec<V3> = v.iter().map(|p| mat_vec(&r, *p)).collect();
            let zmin = rv.iter().map(|p| p[2]).fold(f64::INFINITY, f64::min);
            let zmax = rv.iter().map(|p| p[2]).fold(f64::NEG_INFINITY, f64::max);
            let height = zmax - zmin;
            let radius = rv.iter().map(|p| (p[0] * p[0] + p[1] * p[1]).sqrt()).fold(0.0, f64::max);
            let tol = (0.01 * height).max(0.001);
            let support = convex_hull(rv.iter().filter(|p| p[2] <= zmin + tol).map(|p| [p[0], p[1]]).collect());
            let c = mat_vec(&r, com);
            let area = if support.len() >= 3 { polygon_area(&support) } else { 0.0 };
            let margin = if support.len() >= 3 { inside_margin(&support, [c[0], c[1]]) } else { -1.0 };
            let com_height = (c[2] - zmin).max(1e-4);
            let pose = RestPose { rotation: r, lift: -zmin, radius, height, weight: area.max(1e-8) / com_height };
            if margin > 0.05 * radius {
                out.push(pose.clone());
            }
            all.push(pose);
        }
    }
    if out.is_empty() { all } else { out }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 0.2 × 0.1 × 0.02 m box (closed, outward winding).
    pub(crate) fn slab() -> ObjectModel {
        let (x, y, z) = (0.1f32, 0.05f32, 0.01f32);
        let vertices = vec![[-x, -y, -z], [x, -y, -z], [x, y, -z], [-x, y, -z], [-x, -y, z], [x, -y, z], [x, y, z], [-x, y, z]];
        let faces = vec![
            [0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4],
            [1, 2, 6], [1, 6, 5], [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7],
        ];
        let mesh = crate::mesh::Mesh { vertices, colors: None, faces };
        let info = ModelInfo::from_mesh(&mesh).unwrap();
        ObjectModel { obj_id: 1, name: None, mesh, info }
    }

    #[test]
    fn a_slab_rests_on_its_large_faces_most_often() {
        let m = PreparedModel::new(&slab()).unwrap();
        assert!(!m.rest_poses.is_empty());
        for p in &m.rest_poses {
            let r = p.rotation;
            let det = dot(r[0], cross(r[1], r[2]));
            assert!((det - 1.0).abs() < 1e-12, "proper rotation");
            // The lowest rotated vertex sits at −lift.
            let zmin = m.vertices.iter().map(|v| mat_vec(&r, *v)[2]).fold(f64::INFINITY, f64::min);
            assert!((zmin + p.lift).abs() < 1e-12);
        }
        let best = m.rest_poses.iter().max_by(|a, b| a.weight.total_cmp(&b.weight)).unwrap();
        assert!((best.height - 0.02).abs() < 1e-6, "lying flat is the likeliest pose");
        // Normals of a box corner point outwards.
        let n = m.normals[6];
        assert!(n.iter().all(|&c| c > 0.0));
        assert!((centre_of_mass(&m.vertices, &m.faces)[0]).abs() < 1e-9);
    }
}
