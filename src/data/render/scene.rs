//! Random scene layouts: which objects, how they rest on the ground plane, and per image the
//! camera, lights and background. World frame: the ground plane is z = 0, z up, metres.

use super::RenderConfig;
use super::model::{PreparedModel, mat_vec};
use super::texture::{Texture, image_background, rotation};
use crate::data::rng::Rng;
use crate::frame::RgbImage;
use crate::pose::Pose;
use std::sync::Arc;

/// One object standing on the plane.
#[derive(Debug, Clone)]
pub struct Placement {
    /// Index into the prepared models.
    pub model: usize,
    /// Model → world.
    pub world_pose: Pose,
    /// Footprint circle: centre (x, y) and radius on the plane, metres.
    pub centre: [f64; 2],
    pub radius: f64,
    pub height: f64,
    /// A distractor: rendered (it occludes and has depth) but not annotated, labelled background.
    pub distractor: bool,
}

/// The table: a rectangle of the plane z = 0 (beyond it, the background shows, without depth).
#[derive(Debug, Clone)]
pub struct Table {
    pub centre: [f64; 2],
    pub half_size: [f64; 2],
    pub texture: Texture,
}

/// The static part of a scene, shared by all its images (like a BOP scene: objects fixed,
/// camera moving).
#[derive(Debug, Clone)]
pub struct SceneLayout {
    pub placements: Vec<Placement>,
    pub table: Option<Table>,
}

/// A point light (no fall-off), world frame.
#[derive(Debug, Clone, Copy)]
pub struct Light {
    pub position: [f64; 3],
    /// Colour × intensity, linear RGB.
    pub colour: [f32; 3],
}

/// What changes per image.
#[derive(Debug, Clone)]
pub struct View {
    pub world_to_camera: Pose,
    pub lights: Vec<Light>,
    pub ambient: [f32; 3],
    pub background: Texture,
    /// Per-object specular strength and shininess (index = placement).
    pub materials: Vec<(f32, f32)>,
}

/// Approximate sRGB white points of a black body (K → 0–255), from published blackbody tables.
const BLACKBODY: [(f64, [f64; 3]); 12] = [
    (2500.0, [255.0, 161.0, 72.0]),
    (3000.0, [255.0, 180.0, 107.0]),
    (3500.0, [255.0, 196.0, 137.0]),
    (4000.0, [255.0, 209.0, 163.0]),
    (4500.0, [255.0, 219.0, 186.0]),
    (5000.0, [255.0, 228.0, 206.0]),
    (5500.0, [255.0, 236.0, 224.0]),
    (6000.0, [255.0, 243.0, 239.0]),
    (6500.0, [255.0, 249.0, 253.0]),
    (7000.0, [245.0, 243.0, 255.0]),
    (8000.0, [227.0, 233.0, 255.0]),
    (9000.0, [214.0, 225.0, 255.0]),
];

/// The tint of a light of colour temperature `kelvin`, normalised to mean 1 (so temperature
/// changes hue, not brightness).
pub fn colour_temperature(kelvin: f64) -> [f32; 3] {
    let k = kelvin.clamp(BLACKBODY[0].0, BLACKBODY[BLACKBODY.len() - 1].0);
    let i = BLACKBODY.iter().position(|e| e.0 >= k).unwrap_or(BLACKBODY.len() - 1).max(1);
    let (a, b) = (BLACKBODY[i - 1], BLACKBODY[i]);
    let t = (k - a.0) / (b.0 - a.0);
    let c = [0, 1, 2].map(|j| a.1[j] + t * (b.1[j] - a.1[j]));
    let mean = (c[0] + c[1] + c[2]) / 3.0;
    c.map(|x| (x / mean) as f32)
}

fn rot_z(yaw: f64) -> [[f64; 3]; 3] {
    let (s, c) = yaw.sin_cos();
    [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
}

fn mat_mul(a: &[[f64; 3]; 3], b: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let mut m = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            m[i][j] = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    m
}

/// Distinct objects, each in a random stable rest pose and yaw, at random positions whose
/// footprint circles do not overlap (so the meshes cannot intersect), on a table textured
/// procedurally or (half the time, when photos are given) with a photo. Models with object id 0
/// are distractors: `cfg.distractors_per_image` of them (drawn with repetition) join the objects.
pub fn sample_layout(models: &[PreparedModel], cfg: &RenderConfig, backgrounds: &[Arc<RgbImage>], rng: &mut Rng) -> SceneLayout {
    let (targets, distractors): (Vec<usize>, Vec<usize>) = (0..models.len()).partition(|&m| models[m].obj_id != 0);
    let hi = cfg.objects_per_image.1.min(targets.len()).max(1);
    let lo = cfg.objects_per_image.0.clamp(1, hi);
    let n = rng.int(lo, hi);
    let mut order = targets;
    rng.shuffle(&mut order);
    order.truncate(n);
    // Only drawn when there are distractors, so layouts without them stay as they were.
    if !distractors.is_empty() && cfg.distractors_per_image.1 > 0 {
        let k = rng.int(cfg.distractors_per_image.0, cfg.distractors_per_image.1);
        order.extend((0..k).map(|_| distractors[rng.int(0, distractors.len() - 1)]));
    }
    let chosen: Vec<(usize, usize)> = order
        .iter()
        .map(|&m| {
            let w: Vec<f64> = models[m].rest_poses.iter().map(|p| p.weight).collect();
            (m, rng.weighted(&w))
        })
        .collect();
    // Region side from the footprints' total area and a random clutter density.
    let area: f64 = chosen.iter().map(|&(m, p)| std::f64::consts::PI * models[m].rest_poses[p].radius.powi(2)).sum();
    let mut half = (area * rng.range(1.6, 3.5)).sqrt() / 2.0;
    let mut placed: Vec<Placement> = Vec::new();
    'retry: loop {
        placed.clear();
        for &(m, p) in &chosen {
            let rest = &models[m].rest_poses[p];
            let gap = rng.range(0.0, 0.01);
            let mut spot = None;
            for _ in 0..200 {
                let c = [rng.range(-half, half), rng.range(-half, half)];
                let free = placed.iter().all(|o| {
                    let d = ((o.centre[0] - c[0]).powi(2) + (o.centre[1] - c[1]).powi(2)).sqrt();
                    d > o.radius + rest.radius + gap
                });
                if free {
                    spot = Some(c);
                    break;
                }
            }
            let Some(c) = spot else {
                half *= 1.15;
                continue 'retry;
            };
            let yaw = rng.range(0.0, std::f64::consts::TAU);
            let rotation = mat_mul(&rot_z(yaw), &rest.rotation);
            placed.push(Placement {
                model: m,
                world_pose: Pose { rotation, translation: [c[0], c[1], rest.lift] },
                centre: c,
                radius: rest.radius,
                height: rest.height,
                distractor: models[m].obj_id == 0,
            });
        }
        break;
    }
    let table = cfg.ground_plane.then(|| Table {
        centre: [rng.range(-0.2, 0.2), rng.range(-0.2, 0.2)],
        half_size: [half + rng.range(0.25, 1.2), half + rng.range(0.25, 1.2)],
        texture: if !backgrounds.is_empty() && rng.chance(0.5) {
            let image = backgrounds[rng.int(0, backgrounds.len() - 1)].clone();
            let offset = [rng.range(0.0, image.width as f64), rng.range(0.0, image.height as f64)];
            // 0.4–2 mm per photo pixel: a 640-pixel photo spans 0.25–1.3 m of table.
            Texture::Image { image, scale: rng.range(0.0004, 0.002), offset, rot: rotation(rng.range(0.0, std::f64::consts::TAU)) }
        } else {
            Texture::random_procedural(rng, 0.002)
        },
    });
    SceneLayout { placements: placed, table }
}

/// World → camera for a camera at `eye` looking at `target` (world z up), rolled about its
/// optical axis. OpenCV axes: x right, y down, z forward.
pub fn look_at(eye: [f64; 3], target: [f64; 3], roll: f64) -> Pose {
    let norm = |v: [f64; 3]| {
        let l = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        v.map(|x| x / l)
    };
    let cross = |a: [f64; 3], b: [f64; 3]| [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
    let f = norm([target[0] - eye[0], target[1] - eye[1], target[2] - eye[2]]);
    let r = norm(cross(f, [0.0, 0.0, 1.0]));
    let d = cross(f, r);
    let (s, c) = roll.sin_cos();
    let r2 = [0, 1, 2].map(|k| c * r[k] + s * d[k]);
    let d2 = [0, 1, 2].map(|k| -s * r[k] + c * d[k]);
    let rotation = [r2, d2, f];
    let t = mat_vec(&rotation, eye).map(|x| -x);
    Pose { rotation, translation: t }
}

/// Camera, lights and background of one image. The camera looks at a jittered point of the
/// layout (jitter truncates objects at the border) from a random elevation, azimuth and
/// distance; it is re-drawn (up to 50 times) until some object centre falls inside the image and
/// the camera is clear of every object.
pub fn sample_view(
    layout: &SceneLayout,
    cfg: &RenderConfig,
    backgrounds: &[Arc<RgbImage>],
    rng: &mut Rng,
) -> View {
    // The camera aims at the annotated objects; distractors only have to stay clear of it.
    let targets = || layout.placements.iter().filter(|p| !p.distractor);
    let n = targets().count().max(1) as f64;
    let mid = [0, 1].map(|k| targets().map(|p| p.centre[k]).sum::<f64>() / n);
    let spread = targets().map(|p| (p.centre[0] - mid[0]).hypot(p.centre[1] - mid[1]) + p.radius).fold(0.05, f64::max);
    let k = cfg.intrinsics;
    let mut world_to_camera = Pose::IDENTITY;
    for attempt in 0..50 {
        let jitter = spread * cfg.target_jitter;
        let target = [mid[0] + jitter * rng.normal(), mid[1] + jitter * rng.normal(), rng.range(0.0, 0.08)];
        let el = rng.range(cfg.elevation_deg.0, cfg.elevation_deg.1).to_radians();
        let az = rng.range(0.0, std::f64::consts::TAU);
        let dist = rng.range(cfg.camera_distance.0, cfg.camera_distance.1);
        let eye = [target[0] + dist * el.cos() * az.cos(), target[1] + dist * el.cos() * az.sin(), target[2] + dist * el.sin()];
        let roll = (rng.normal() * cfg.roll_deg).to_radians();
        world_to_camera = look_at(eye, target, roll);
        let clear = layout.placements.iter().all(|p| {
            let d = (eye[0] - p.centre[0]).hypot(eye[1] - p.centre[1]);
            d > p.radius + 0.1 || eye[2] > p.height + 0.1
        });
        let visible = targets().any(|p| {
            let c = [p.centre[0], p.centre[1], p.height / 2.0];
            let c = world_to_camera.transform_point(c);
            k.project(c).is_some_and(|[u, v]| u >= 0.0 && v >= 0.0 && u < cfg.width as f64 && v < cfg.height as f64)
        });
        if (clear && visible) || attempt == 49 {
            break;
        }
    }
    let kelvin = rng.range(cfg.colour_temperature.0, cfg.colour_temperature.1);
    let tint = colour_temperature(kelvin);
    let n_lights = rng.int(cfg.lights.0, cfg.lights.1);
    let lights = (0..n_lights)
        .map(|i| {
            let el = rng.range(25.0f64, 85.0).to_radians();
            let az = rng.range(0.0, std::f64::consts::TAU);
            let dist = rng.range(0.8, 3.0);
            let intensity = if i == 0 { rng.range(0.55, 1.0) } else { rng.range(0.1, 0.45) } as f32;
            let own = colour_temperature(kelvin + rng.range(-600.0, 600.0));
            Light {
                position: [mid[0] + dist * el.cos() * az.cos(), mid[1] + dist * el.cos() * az.sin(), dist * el.sin()],
                colour: [0, 1, 2].map(|c| own[c] * intensity),
            }
        })
        .collect();
    let ambient_level = rng.range(0.15, 0.45) as f32;
    let background = if !backgrounds.is_empty() && rng.chance(0.8) {
        let img = backgrounds[rng.int(0, backgrounds.len() - 1)].clone();
        image_background(rng, img, cfg.width as usize, cfg.height as usize)
    } else {
        Texture::random_procedural(rng, 1.0)
    };
    let materials = layout.placements.iter().map(|_| (rng.range(0.0, 0.35) as f32, rng.range(8.0, 64.0) as f32)).collect();
    View { world_to_camera, lights, ambient: tint.map(|c| c * ambient_level), background, materials }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn look_at_points_the_optical_axis_at_the_target() {
        let eye = [1.0, -0.5, 0.8];
        let target = [0.1, 0.2, 0.0];
        let p = look_at(eye, target, 0.3);
        let t = p.transform_point(target);
        assert!(t[0].abs() < 1e-12 && t[1].abs() < 1e-12 && t[2] > 0.0);
        assert!(p.transform_point(eye).iter().all(|v| v.abs() < 1e-12));
        // Without roll, world up maps to image up (−y).
        let q = look_at(eye, target, 0.0);
        let up = q.transform_point([target[0], target[1], 0.1]);
        assert!(up[1] < 0.0 && up[0].abs() < 1e-12);
        assert!(Pose::from_rotation(p.rotation, p.translation).is_ok());
    }

    #[test]
    fn temperatures_tint_without_dimming() {
        let warm = colour_temperature(2700.0);
        let cool = colour_temperature(8500.0);
        assert!(warm[0] > warm[2] && cool[2] > cool[0]);
        for c in [warm, cool, colour_temperature(6500.0)] {
            assert!(((c[0] + c[1] + c[2]) / 3.0 - 1.0).abs() < 1e-5);
        }
    }
}
