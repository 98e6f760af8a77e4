//! One image: geometry pass (ground plane, then the objects into a z-buffer), full silhouettes
//! for the visibility statistics, shading, and the sensor model.

use super::RenderConfig;
use super::model::{PreparedModel, mat_vec};
use super::raster::{self, GBuffer, NO_INSTANCE, PLANE_INSTANCE};
use super::scene::{SceneLayout, View};
use super::sensor;
use crate::camera::Intrinsics;
use crate::data::bop::BopBox;
use crate::data::rng::Rng;
use crate::pose::Pose;

type V3 = [f64; 3];

/// Ground truth of one placed object in one image (BOP `scene_gt` + `scene_gt_info`).
#[derive(Debug, Clone, PartialEq)]
pub struct InstanceGt {
    pub obj_id: u32,
    /// Model → camera, metres.
    pub pose: Pose,
    /// Silhouette pixels when rendered alone, counted on the 3× canvas (includes the part
    /// outside the image), and its box.
    pub px_count_all: u64,
    pub bbox_obj: Option<BopBox>,
    /// Pixels where the object is the first surface hit.
    pub px_count_visib: u64,
    /// Visible pixels that also have a (noisy) depth reading.
    pub px_count_valid: u64,
    pub bbox_visib: Option<BopBox>,
    pub visib_fract: f64,
}

/// A rendered image and its annotations.
#[derive(Debug, Clone)]
pub struct RenderedView {
    pub width: usize,
    pub height: usize,
    /// 8-bit RGB, row-major.
    pub rgb: Vec<u8>,
    /// Exact depth (camera z, metres; 0 = no surface).
    pub depth_clean: Vec<f32>,
    /// Depth after the sensor model (equal to `depth_clean` when it is off).
    pub depth: Vec<f32>,
    /// Object id of the first surface hit, 0 for plane and background.
    pub labels: Vec<u16>,
    /// Instance index + 1 per pixel (0 = none), index into `instances`.
    pub instance_map: Vec<u16>,
    pub instances: Vec<InstanceGt>,
    pub world_to_camera: Pose,
}

fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn cross(a: V3, b: V3) -> V3 {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}
fn normalize(v: V3) -> V3 {
    let l = dot(v, v).sqrt();
    if l > 0.0 { v.map(|x| x / l) } else { v }
}

/// `R·v + t` for every vertex (the matrix read once, not per vertex).
fn transform_all(pose: &Pose, vertices: &[V3]) -> Vec<V3> {
    let (r, t) = (&pose.rotation, pose.translation);
    vertices.iter().map(|&v| { let p = mat_vec(r, v); [p[0] + t[0], p[1] + t[1], p[2] + t[2]] }).collect()
}

/// Bounding box `[u_min, u_max, v_min, v_max]` of the projected vertices; `None` when some
/// vertex is in front of the near plane.
fn screen_box(k: &Intrinsics, near: f64, verts: &[V3]) -> Option<[f64; 4]> {
    let mut b = [f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY];
    for p in verts {
        if p[2] < near {
            return None;
        }
        let (u, v) = (k.fx * p[0] / p[2] + k.cx, k.fy * p[1] / p[2] + k.cy);
        b = [b[0].min(u), b[1].max(u), b[2].min(v), b[3].max(v)];
    }
    Some(b)
}

/// Draws `instances` (each a prepared model under a model → camera pose) into a fresh buffer:
/// the geometry pass alone, with instance ids `1..`. Exposed for exactness tests.
pub fn rasterize_poses(k: &Intrinsics, width: usize, height: usize, near: f64, instances: &[(&PreparedModel, Pose)]) -> GBuffer {
    let mut gb = GBuffer::new(width, height);
    for (i, (m, pose)) in instances.iter().enumerate() {
        let verts = transform_all(pose, &m.vertices);
        raster::draw_mesh(&mut gb, k, near, (i + 1) as u16, &verts, &m.faces);
    }
    gb
}

/// Renders one image of `layout` seen through `view`.
pub fn render_view(models: &[PreparedModel], layout: &SceneLayout, view: &View, cfg: &RenderConfig, rng: &mut Rng) -> RenderedView {
    let (w, h) = (cfg.width as usize, cfg.height as usize);
    let k = cfg.intrinsics;
    let w2c = view.world_to_camera;
    let c2w = w2c.inverse();
    let c2w_apply = |p: V3| {
        let q = mat_vec(&c2w.rotation, p);
        [q[0] + c2w.translation[0], q[1] + c2w.translation[1], q[2] + c2w.translation[2]]
    };
    // The ray through pixel centre (x, y) (integer coordinates, see `raster`), from per-column
    // and per-row tables; pixels are visited row-major with their index.
    let ray_x: Vec<f64> = (0..w).map(|x| (x as f64 - k.cx) / k.fx).collect();
    let ray_y: Vec<f64> = (0..h).map(|y| (y as f64 - k.cy) / k.fy).collect();
    let pixels = || (0..h).flat_map(move |y| (0..w).map(move |x| (x, y))).enumerate();

    // Ground plane (z = 0 in the world) analytically per pixel: z = d / (n·ray).
    let mut gb = GBuffer::new(w, h);
    let plane_n = mat_vec(&w2c.rotation, [0.0, 0.0, 1.0]);
    let plane_d = dot(plane_n, w2c.translation);
    if let Some(table) = &layout.table {
        for (i, (x, y)) in pixels() {
            let ray = [ray_x[x], ray_y[y], 1.0];
            let denom = dot(plane_n, ray);
            if denom == 0.0 {
                continue;
            }
            let z = plane_d / denom;
            if z > cfg.near && z < cfg.far {
                let pw = c2w_apply(ray.map(|r| r * z));
                if (pw[0] - table.centre[0]).abs() <= table.half_size[0] && (pw[1] - table.centre[1]).abs() <= table.half_size[1] {
                    gb.depth[i] = z as f32;
                    gb.instance[i] = PLANE_INSTANCE;
                }
            }
        }
    }

    // Objects: per-instance camera-space vertices once, then the z-buffer and silhouettes.
    let canvas = [-(w as i64), 2 * w as i64 - 1, -(h as i64), 2 * h as i64 - 1];
    let mut cam_vertices: Vec<Vec<V3>> = Vec::with_capacity(layout.placements.len());
    let mut instances = Vec::with_capacity(layout.placements.len());
    for (i, p) in layout.placements.iter().enumerate() {
        let m = &models[p.model];
        let pose = w2c.compose(&p.world_pose);
        let verts = transform_all(&pose, &m.vertices);
        raster::draw_mesh(&mut gb, &k, cfg.near, (i + 1) as u16, &verts, &m.faces);
        instances.push(InstanceGt {
            obj_id: m.obj_id,
            pose,
            px_count_all: 0,
            bbox_obj: None,
            px_count_visib: 0,
            px_count_valid: 0,
            bbox_visib: None,
            visib_fract: 0.0,
        });
        cam_vertices.push(verts);
    }
    // The full silhouette needs its own coverage pass only when something could hide part of
    // the object: another object's screen box overlaps it, or it leaves the image. (The plane
    // never occludes: objects stand on it, on the camera's side.) Otherwise it equals the
    // visible region, filled in below.
    let boxes: Vec<Option<[f64; 4]>> = cam_vertices.iter().map(|v| screen_box(&k, cfg.near, v)).collect();
    let alone: Vec<bool> = (0..boxes.len())
        .map(|i| {
            let Some(b) = boxes[i] else { return false };
            let inside = b[0] >= 0.0 && b[2] >= 0.0 && b[1] <= (w - 1) as f64 && b[3] <= (h - 1) as f64;
            inside
                && boxes.iter().enumerate().all(|(j, o)| {
                    j == i || o.is_some_and(|o| o[0] > b[1] + 1.0 || o[1] < b[0] - 1.0 || o[2] > b[3] + 1.0 || o[3] < b[2] - 1.0)
                })
        })
        .collect();
    for (i, g) in instances.iter_mut().enumerate() {
        if !alone[i] {
            let m = &models[layout.placements[i].model];
            let (n, ext) = raster::silhouette(&k, cfg.near, &cam_vertices[i], &m.faces, canvas);
            g.px_count_all = n;
            g.bbox_obj = ext.map(|e| BopBox::from_extremes(e[0], e[1], e[2], e[3]));
        }
    }

    // Shading: Gouraud (lit per vertex, interpolated with the pixel's barycentrics).
    let lights_cam: Vec<(V3, [f32; 3])> = view.lights.iter().map(|l| (w2c.transform_point(l.position), l.colour)).collect();
    let shaded: Vec<Vec<[f32; 3]>> = layout
        .placements
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let m = &models[p.model];
            let pose = instances[i].pose;
            let (ks, shininess) = view.materials.get(i).copied().unwrap_or((0.1, 16.0));
            cam_vertices[i]
                .iter()
                .zip(&m.normals)
                .zip(&m.albedo)
                .map(|((&pc, &n), &a)| {
                    let mut n = mat_vec(&pose.rotation, n);
                    let v = normalize(pc.map(|x| -x));
                    if dot(n, v) < 0.0 {
                        n = n.map(|x| -x); // seen from behind: light the visible side
                    }
                    let mut diffuse = view.ambient;
                    let mut spec = [0.0f32; 3];
                    for (lp, lc) in &lights_cam {
                        let l = normalize(sub(*lp, pc));
                        let nl = dot(n, l).max(0.0) as f32;
                        let hv = normalize([l[0] + v[0], l[1] + v[1], l[2] + v[2]]);
                        let s = if nl > 0.0 { ks * (dot(n, hv).max(0.0) as f32).powi(shininess as i32) } else { 0.0 };
                        for c in 0..3 {
                            diffuse[c] += lc[c] * nl;
                            spec[c] += lc[c] * s;
                        }
                    }
                    [0, 1, 2].map(|c| a[c] * diffuse[c] + spec[c])
                })
                .collect()
        })
        .collect();

    // Soft contact shadows on the plane: per light, one blob per object cast away from it.
    let blobs: Vec<Vec<([f64; 2], f64)>> = view
        .lights
        .iter()
        .map(|l| {
            layout
                .placements
                .iter()
                .filter_map(|p| {
                    let c = [p.centre[0], p.centre[1], p.height * 0.5];
                    let dz = l.position[2] - c[2];
                    (dz > 0.01).then(|| {
                        let s = c[2] / dz;
                        ([c[0] + (c[0] - l.position[0]) * s, c[1] + (c[1] - l.position[1]) * s], 0.7 * p.radius + 0.2 * p.height)
                    })
                })
                .collect()
        })
        .collect();

    let mut rgb = vec![0u8; w * h * 3];
    let mut cos = vec![1.0f32; w * h];
    let mut depth_clean = vec![0.0f32; w * h];
    let mut labels = vec![0u16; w * h];
    let mut instance_map = vec![0u16; w * h];
    let to_u8 = |c: f32| (c.clamp(0.0, 1.0) * 255.0 + 0.5) as u8;
    for (i, (x, y)) in pixels() {
        let inst = gb.instance[i];
        let ray = [ray_x[x], ray_y[y], 1.0];
        let colour = match inst {
            NO_INSTANCE => view.background.sample(x as f64, y as f64),
            PLANE_INSTANCE => {
                let z = gb.depth[i] as f64;
                let pc = ray.map(|r| r * z);
                let pw = c2w_apply(pc);
                let albedo = layout.table.as_ref().map(|t| t.texture.sample(pw[0], pw[1])).unwrap_or([0.5; 3]);
                let mut light = view.ambient;
                for (li, (lp, lc)) in lights_cam.iter().enumerate() {
                    let nl = dot(plane_n, normalize(sub(*lp, pc))).max(0.0) as f32;
                    let mut vis = 1.0f32;
                    for (c, r) in &blobs[li] {
                        let d2 = (pw[0] - c[0]).powi(2) + (pw[1] - c[1]).powi(2);
                        if d2 < 9.0 * r * r {
                            vis *= 1.0 - 0.6 * (-d2 / (r * r)).exp() as f32;
                        }
                    }
                    for c in 0..3 {
                        light[c] += lc[c] * nl * vis;
                    }
                }
                cos[i] = (dot(plane_n, normalize(ray)).abs()) as f32;
                [0, 1, 2].map(|c| albedo[c] * light[c])
            }
            id => {
                let n = (id - 1) as usize;
                let m = &models[layout.placements[n].model];
                let f = m.faces[gb.face[i] as usize].map(|v| v as usize);
                let [b1, b2] = gb.bary[i];
                let b0 = 1.0 - b1 - b2;
                let s = &shaded[n];
                let verts = &cam_vertices[n];
                let fnorm = normalize(cross(sub(verts[f[1]], verts[f[0]]), sub(verts[f[2]], verts[f[0]])));
                cos[i] = dot(fnorm, normalize(ray)).abs() as f32;
                labels[i] = m.obj_id.min(u16::MAX as u32 - 1) as u16;
                instance_map[i] = id;
                [0, 1, 2].map(|c| b0 * s[f[0]][c] + b1 * s[f[1]][c] + b2 * s[f[2]][c])
            }
        };
        if inst != NO_INSTANCE {
            depth_clean[i] = gb.depth[i];
        }
        rgb[i * 3] = to_u8(colour[0]);
        rgb[i * 3 + 1] = to_u8(colour[1]);
        rgb[i * 3 + 2] = to_u8(colour[2]);
    }

    let depth = if cfg.depth_noise { sensor::noisy_depth(&depth_clean, &cos, w, h, &cfg.noise, rng) } else { depth_clean.clone() };
    if cfg.rgb_augment {
        sensor::augment_rgb(&mut rgb, w, h, 0.4, 3.0, rng);
    }

    // Visibility statistics from the instance map (bop_toolkit `calc_gt_info` semantics).
    let mut ext = vec![(i64::MAX, i64::MIN, i64::MAX, i64::MIN); instances.len()];
    for (i, &id) in instance_map.iter().enumerate() {
        if id != 0 {
            let n = (id - 1) as usize;
            let (x, y) = ((i % w) as i64, (i / w) as i64);
            let g = &mut instances[n];
            g.px_count_visib += 1;
            if depth[i] > 0.0 {
                g.px_count_valid += 1;
            }
            let e = &mut ext[n];
            *e = (e.0.min(x), e.1.max(x), e.2.min(y), e.3.max(y));
        }
    }
    for ((g, e), alone) in instances.iter_mut().zip(ext).zip(alone) {
        if g.px_count_visib > 0 {
            g.bbox_visib = Some(BopBox::from_extremes(e.0, e.1, e.2, e.3));
        }
        if alone {
            g.px_count_all = g.px_count_visib;
            g.bbox_obj = g.bbox_visib;
        }
        g.visib_fract = if g.px_count_all > 0 { (g.px_count_visib as f64 / g.px_count_all as f64).min(1.0) } else { 0.0 };
    }
    // Distractors (object id 0) occlude and have depth but are not annotated: drop them and
    // renumber the instance map.
    if instances.iter().any(|g| g.obj_id == 0) {
        let mut remap = vec![0u16; instances.len() + 1];
        let mut kept = Vec::with_capacity(instances.len());
        for (n, g) in instances.into_iter().enumerate() {
            if g.obj_id != 0 {
                kept.push(g);
                remap[n + 1] = kept.len() as u16;
            }
        }
        instance_map.iter_mut().for_each(|id| *id = remap[*id as usize]);
        instances = kept;
    }
    RenderedView { width: w, height: h, rgb, depth_clean, depth, labels, instance_map, instances, world_to_camera: w2c }
}
