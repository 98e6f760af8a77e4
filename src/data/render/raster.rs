//! The z-buffer triangle rasteriser, in the crate's camera convention: pixel centres at integer
//! coordinates, so pixel (u, v) samples the ray through `((u − cx)/fx, (v − cy)/fy, 1)` and its
//! depth is the camera-frame z of the first surface that ray hits — the convention of
//! `../shared/data/lmo-dev` (one sample per pixel, no anti-aliasing).
//!
//! - Coverage: bounding-box scanlines; per row the span is narrowed analytically from the three
//!   edge functions, then every candidate pixel is tested exactly.
//! - Watertight: each edge function is evaluated with its endpoints in a canonical
//!   (lexicographic) order and negated when the triangle uses the edge the other way, so the two
//!   triangles sharing an edge compute bit-identical values of opposite sign. Pixels on the edge
//!   (value exactly 0) are drawn by both; the depth test keeps the first. No cracks, no gaps.
//! - Depth: `1/z` is affine in screen space over a planar triangle, so `z = 1 / Σ λᵢ/zᵢ` with the
//!   screen-space barycentrics λ is the exact ray–plane intersection (up to rounding).
//! - Triangles crossing the near plane are clipped in camera space (Sutherland–Hodgman), keeping
//!   barycentrics relative to the original face so shading needs no special case.
//! - No back-face culling: scanned meshes are not always consistently wound.

use crate::camera::Intrinsics;

/// `instance` value of pixels that show no model (background).
pub const NO_INSTANCE: u16 = 0;
/// `instance` value of pixels that show the ground plane.
pub const PLANE_INSTANCE: u16 = u16::MAX;

/// Per-pixel results of the geometry pass (structure of arrays, row-major).
#[derive(Debug, Clone)]
pub struct GBuffer {
    pub width: usize,
    pub height: usize,
    /// Camera-frame z in metres; `f32::INFINITY` where nothing was drawn.
    pub depth: Vec<f32>,
    /// [`NO_INSTANCE`], [`PLANE_INSTANCE`], or the drawn instance's id.
    pub instance: Vec<u16>,
    /// Index of the face that owns the pixel (meshes only).
    pub face: Vec<u32>,
    /// Perspective-correct barycentrics (b₁, b₂) of the pixel centre in that face; b₀ = 1 − b₁ − b₂.
    pub bary: Vec<[f32; 2]>,
}

impl GBuffer {
    pub fn new(width: usize, height: usize) -> Self {
        let n = width * height;
        Self {
            width,
            height,
            depth: vec![f32::INFINITY; n],
            instance: vec![NO_INSTANCE; n],
            face: vec![0; n],
            bary: vec![[0.0; 2]; n],
        }
    }
}

/// `floor` / `ceil` to integers without a libm call (the baseline x86-64 target has no SSE4.1
/// rounding instruction, and these run per scanline). Saturating, NaN → 0.
#[inline(always)]
pub(crate) fn floor_i64(x: f64) -> i64 {
    let i = x as i64;
    i - ((i as f64) > x) as i64
}
#[inline(always)]
pub(crate) fn ceil_i64(x: f64) -> i64 {
    let i = x as i64;
    i + ((i as f64) < x) as i64
}

/// One edge function `F(p) = sign · ((p.y − a.y)·d.x − (p.x − a.x)·d.y)` with `a`, `d` from the
/// canonically ordered endpoints.
#[derive(Clone, Copy)]
struct Edge {
    ax: f64,
    ay: f64,
    dx: f64,
    dy: f64,
    sign: f64,
}

impl Edge {
    fn new(p: [f64; 2], q: [f64; 2]) -> Self {
        let (a, b, sign) = if (p[0], p[1]) <= (q[0], q[1]) { (p, q, 1.0) } else { (q, p, -1.0) };
        Self { ax: a[0], ay: a[1], dx: b[0] - a[0], dy: b[1] - a[1], sign }
    }
    #[inline(always)]
    fn row(&self, y: f64) -> f64 {
        (y - self.ay) * self.dx
    }
    #[inline(always)]
    fn at(&self, row: f64, x: f64) -> f64 {
        self.sign * (row - (x - self.ax) * self.dy)
    }
}

/// Calls `f(x, y, [λ₀, λ₁, λ₂])` for every pixel centre of the inclusive window
/// `[x0, x1] × [y0, y1]` covered by the screen triangle `s` (either winding).
#[inline(always)]
pub fn scan_triangle(s: [[f64; 2]; 3], window: [i64; 4], mut f: impl FnMut(i64, i64, [f64; 3])) {
    let mut e = [Edge::new(s[1], s[2]), Edge::new(s[2], s[0]), Edge::new(s[0], s[1])];
    let area = e[0].at(e[0].row(s[0][1]), s[0][0]);
    if !(area.abs() > 1e-12) {
        return; // degenerate (or NaN): covers no pixel centre robustly
    }
    if area < 0.0 {
        for edge in &mut e {
            edge.sign = -edge.sign;
        }
    }
    let inv_area = 1.0 / area.abs();
    let min = |k: usize| s[0][k].min(s[1][k]).min(s[2][k]);
    let max = |k: usize| s[0][k].max(s[1][k]).max(s[2][k]);
    let x0 = ceil_i64(min(0)).max(window[0]);
    let x1 = floor_i64(max(0)).min(window[1]);
    let y0 = ceil_i64(min(1)).max(window[2]);
    let y1 = floor_i64(max(1)).min(window[3]);
    if x0 > x1 || y0 > y1 {
        return;
    }
    for y in y0..=y1 {
        let yf = y as f64;
        let rows = [e[0].row(yf), e[1].row(yf), e[2].row(yf)];
        // Narrow the span analytically (with a pixel of slack), then test exactly.
        let (mut lo, mut hi) = (x0, x1);
        let mut empty = false;
        for (edge, &r) in e.iter().zip(&rows) {
            let sd = edge.sign * edge.dy;
            if sd == 0.0 {
                if edge.sign * r < 0.0 {
                    empty = true;
                }
            } else {
                let xc = edge.ax + r / edge.dy;
                if sd > 0.0 {
                    hi = hi.min(floor_i64(xc).saturating_add(1));
                } else {
                    lo = lo.max(ceil_i64(xc).saturating_sub(1));
                }
            }
        }
        if empty {
            continue;
        }
        for x in lo..=hi {
            let xf = x as f64;
            let w0 = e[0].at(rows[0], xf);
            let w1 = e[1].at(rows[1], xf);
            let w2 = e[2].at(rows[2], xf);
            if w0 >= 0.0 && w1 >= 0.0 && w2 >= 0.0 {
                f(x, y, [w0 * inv_area, w1 * inv_area, w2 * inv_area]);
            }
        }
    }
}

/// A camera-space vertex with its barycentrics in the original (unclipped) face.
#[derive(Clone, Copy)]
struct ClipVertex {
    p: [f64; 3],
    b: [f64; 3],
}

/// Clips a triangle to `z ≥ near`: 0, 3 or 4 vertices (a convex polygon).
fn clip_near(tri: [ClipVertex; 3], near: f64, out: &mut Vec<ClipVertex>) {
    out.clear();
    for i in 0..3 {
        let a = tri[i];
        let b = tri[(i + 1) % 3];
        let (ina, inb) = (a.p[2] >= near, b.p[2] >= near);
        if ina {
            out.push(a);
        }
        if ina != inb {
            let t = (near - a.p[2]) / (b.p[2] - a.p[2]);
            let lerp = |x: f64, y: f64| x + t * (y - x);
            out.push(ClipVertex {
                p: [lerp(a.p[0], b.p[0]), lerp(a.p[1], b.p[1]), near],
                b: [lerp(a.b[0], b.b[0]), lerp(a.b[1], b.b[1]), lerp(a.b[2], b.b[2])],
            });
        }
    }
}

const UNIT: [[f64; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

/// Visits the screen triangles of each face of a camera-space mesh (near-clipped), with the
/// face index, the screen vertices, their `1/z`, and their barycentric frames.
fn for_each_screen_triangle(
    k: &Intrinsics,
    near: f64,
    verts: &[[f64; 3]],
    faces: &[[u32; 3]],
    mut f: impl FnMut(usize, [[f64; 2]; 3], [f64; 3], Option<[[f64; 3]; 3]>),
) {
    let project = |p: [f64; 3]| [k.fx * p[0] / p[2] + k.cx, k.fy * p[1] / p[2] + k.cy];
    let screen: Vec<[f64; 2]> = verts.iter().map(|&p| if p[2] >= near { project(p) } else { [f64::NAN; 2] }).collect();
    let mut poly = Vec::with_capacity(4);
    for (fi, face) in faces.iter().enumerate() {
        let [i0, i1, i2] = face.map(|i| i as usize);
        let (p0, p1, p2) = (verts[i0], verts[i1], verts[i2]);
        if p0[2] >= near && p1[2] >= near && p2[2] >= near {
            f(fi, [screen[i0], screen[i1], screen[i2]], [1.0 / p0[2], 1.0 / p1[2], 1.0 / p2[2]], None);
            continue;
        }
        if p0[2] < near && p1[2] < near && p2[2] < near {
            continue;
        }
        let tri = [ClipVertex { p: p0, b: UNIT[0] }, ClipVertex { p: p1, b: UNIT[1] }, ClipVertex { p: p2, b: UNIT[2] }];
        clip_near(tri, near, &mut poly);
        for j in 1..poly.len().saturating_sub(1) {
            let v = [poly[0], poly[j], poly[j + 1]];
            f(
                fi,
                v.map(|c| project(c.p)),
                v.map(|c| 1.0 / c.p[2]),
                Some(v.map(|c| c.b)),
            );
        }
    }
}

/// Draws a mesh given in **camera coordinates** (metres) into `gb` with a depth test
/// (strictly nearer wins; ties keep what was drawn first).
pub fn draw_mesh(gb: &mut GBuffer, k: &Intrinsics, near: f64, instance: u16, verts: &[[f64; 3]], faces: &[[u32; 3]]) {
    let w = gb.width;
    let window = [0, w as i64 - 1, 0, gb.height as i64 - 1];
    for_each_screen_triangle(k, near, verts, faces, |fi, s, iz, frames| {
        scan_triangle(s, window, |x, y, l| {
            let inv = l[0] * iz[0] + l[1] * iz[1] + l[2] * iz[2];
            let z = 1.0 / inv;
            let i = y as usize * w + x as usize;
            let zf = z as f32;
            if zf < gb.depth[i] {
                // Perspective-correct barycentrics of this (possibly clipped) triangle …
                let b = [l[0] * iz[0] * z, l[1] * iz[1] * z, l[2] * iz[2] * z];
                // … expressed in the original face.
                let orig = match frames {
                    None => b,
                    Some(fr) => [0, 1, 2].map(|c| b[0] * fr[0][c] + b[1] * fr[1][c] + b[2] * fr[2][c]),
                };
                gb.depth[i] = zf;
                gb.instance[i] = instance;
                gb.face[i] = fi as u32;
                gb.bary[i] = [orig[1] as f32, orig[2] as f32];
            }
        });
    });
}

/// The full silhouette of a mesh rendered alone: pixel count and inclusive extremes
/// `(x_min, x_max, y_min, y_max)` over the window `[x0, x1] × [y0, y1]`, which may extend
/// beyond the image (BOP's `px_count_all` and `bbox_obj` use a 3× canvas).
pub fn silhouette(k: &Intrinsics, near: f64, verts: &[[f64; 3]], faces: &[[u32; 3]], window: [i64; 4]) -> (u64, Option<[i64; 4]>) {
    // Restrict the bitmap to the projected vertex box when the mesh lies beyond the near plane.
    let mut win = window;
    if verts.iter().all(|p| p[2] >= near) {
        let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
        for p in verts {
            let (u, v) = (k.fx * p[0] / p[2] + k.cx, k.fy * p[1] / p[2] + k.cy);
            x0 = x0.min(u);
            x1 = x1.max(u);
            y0 = y0.min(v);
            y1 = y1.max(v);
        }
        win = [win[0].max(x0.floor() as i64), win[1].min(x1.ceil() as i64), win[2].max(y0.floor() as i64), win[3].min(y1.ceil() as i64)];
    }
    if win[0] > win[1] || win[2] > win[3] {
        return (0, None);
    }
    let bw = (win[1] - win[0] + 1) as usize;
    let bh = (win[3] - win[2] + 1) as usize;
    let mut bits = vec![false; bw * bh];
    for_each_screen_triangle(k, near, verts, faces, |_, s, _, _| {
        scan_triangle(s, win, |x, y, _| bits[(y - win[2]) as usize * bw + (x - win[0]) as usize] = true);
    });
    let mut count = 0u64;
    let (mut x0, mut x1, mut y0, mut y1) = (i64::MAX, i64::MIN, i64::MAX, i64::MIN);
    for (i, _) in bits.iter().enumerate().filter(|(_, b)| **b) {
        let (x, y) = ((i % bw) as i64 + win[0], (i / bw) as i64 + win[2]);
        count += 1;
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    (count, (count > 0).then_some([x0, x1, y0, y1]))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn k() -> Intrinsics {
        Intrinsics::new(100.0, 100.0, 10.0, 10.0).unwrap()
    }

    /// A square split into two triangles covers each pixel centre once, including the pixel
    /// centres exactly on the shared diagonal and on the outer edges (inclusive rule).
    #[test]
    fn shared_edges_are_watertight() {
        let s = [[2.0, 2.0], [12.0, 2.0], [12.0, 12.0], [2.0, 12.0]];
        let mut hits = vec![0u32; 400];
        for tri in [[s[0], s[1], s[2]], [s[0], s[2], s[3]]] {
            scan_triangle(tri, [0, 19, 0, 19], |x, y, l| {
                assert!((l.iter().sum::<f64>() - 1.0).abs() < 1e-12);
                hits[(y * 20 + x) as usize] += 1;
            });
        }
        for y in 0..20 {
            for x in 0..20 {
                let inside = (2..=12).contains(&x) && (2..=12).contains(&y);
                let n = hits[y * 20 + x];
                assert_eq!(n > 0, inside, "({x}, {y})");
                assert!(n <= 1 || x == y, "only the diagonal is shared");
            }
        }
        // Random fans around a centre: every pixel of the convex hull covered, none twice
        // except on shared edges, and no pixel outside.
        let c = [9.3, 8.7];
        let ring: Vec<[f64; 2]> = (0..7)
            .map(|i| {
                let a = i as f64 * std::f64::consts::TAU / 7.0 + 0.1;
                [c[0] + 6.1 * a.cos(), c[1] + 5.3 * a.sin()]
            })
            .collect();
        let mut fan = vec![0u32; 400];
        for i in 0..7 {
            scan_triangle([c, ring[i], ring[(i + 1) % 7]], [0, 19, 0, 19], |x, y, _| fan[(y * 20 + x) as usize] += 1);
        }
        let mut hull = vec![0u32; 400];
        for i in 1..6 {
            scan_triangle([ring[0], ring[i], ring[i + 1]], [0, 19, 0, 19], |x, y, _| hull[(y * 20 + x) as usize] += 1);
        }
        for i in 0..400 {
            assert_eq!(fan[i] > 0, hull[i] > 0, "pixel {i}");
        }
    }

    /// Depth is the exact ray–plane intersection at the pixel centre, also after near clipping.
    #[test]
    fn depth_is_exact_and_clipping_keeps_it() {
        // A tilted plane z = 1 + 0.5·x through a large triangle.
        let plane = |x: f64, y: f64| [x, y, 1.0 + 0.5 * x];
        let verts = vec![plane(-1.0, -1.0), plane(1.0, -1.0), plane(0.0, 1.5)];
        let mut gb = GBuffer::new(20, 20);
        draw_mesh(&mut gb, &k(), 0.05, 7, &verts, &[[0, 1, 2]]);
        let k = k();
        let mut drawn = 0;
        for v in 0..20 {
            for u in 0..20 {
                let i = v * 20 + u;
                if gb.instance[i] == 7 {
                    drawn += 1;
                    // Ray (a, b, 1)·z meets z = 1 + 0.5·a·z.
                    let a = (u as f64 - k.cx) / k.fx;
                    let z = 1.0 / (1.0 - 0.5 * a);
                    assert!((gb.depth[i] as f64 - z).abs() < 1e-6);
                    let [b1, b2] = gb.bary[i];
                    let b0 = 1.0 - b1 - b2;
                    let x = b0 as f64 * verts[0][0] + b1 as f64 * verts[1][0] + b2 as f64 * verts[2][0];
                    assert!((x - a * z).abs() < 1e-5, "barycentrics reproduce the hit point");
                }
            }
        }
        assert!(drawn > 100);
        // Crossing the near plane: the part in front is still exact.
        let verts = vec![[-0.5, -0.5, -0.2], [0.5, -0.5, 0.6], [0.0, 0.5, 0.6]];
        let mut gb = GBuffer::new(20, 20);
        draw_mesh(&mut gb, &k, 0.05, 1, &verts, &[[0, 1, 2]]);
        let n = gb.instance.iter().filter(|&&i| i == 1).count();
        assert!(n > 0);
        for i in 0..400 {
            if gb.instance[i] == 1 {
                assert!(gb.depth[i] >= 0.05 - 1e-6);
                let [b1, b2] = gb.bary[i];
                let b0 = 1.0 - b1 - b2;
                let z = b0 as f64 * verts[0][2] + b1 as f64 * verts[1][2] + b2 as f64 * verts[2][2];
                assert!((z - gb.depth[i] as f64).abs() < 1e-5);
            }
        }
    }

    #[test]
    fn nearer_wins_and_silhouette_counts_beyond_the_image() {
        let k = k();
        let quad = |z: f64, s: f64| vec![[-s, -s, z], [s, -s, z], [s, s, z], [-s, s, z]];
        let faces = [[0u32, 1, 2], [0, 2, 3]];
        let mut gb = GBuffer::new(20, 20);
        draw_mesh(&mut gb, &k, 0.05, 1, &quad(1.0, 0.05), &faces);
        draw_mesh(&mut gb, &k, 0.05, 2, &quad(2.0, 1.0), &faces);
        assert_eq!(gb.instance[10 * 20 + 10], 1);
        assert_eq!(gb.instance[0], 2);
        // 0.05 m at 1 m with f = 100: ±5 px around (10, 10): 11 × 11 pixel centres.
        let (n, b) = silhouette(&k, 0.05, &quad(1.0, 0.05), &faces, [-20, 39, -20, 39]);
        assert_eq!((n, b), (121, Some([5, 15, 5, 15])));
        let (n, b) = silhouette(&k, 0.05, &quad(1.0, 0.3), &faces, [-20, 39, -20, 39]);
        assert_eq!((n, b), (60 * 60, Some([-20, 39, -20, 39])));
    }
}
