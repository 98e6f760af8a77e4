//! Depth-based pose polishing: trimmed ICP of an object's model points against the observed points
//! of its mask (point-to-plane where the model points have normals, point-to-point otherwise).
//!
//! Not part of MaskedFusion; an optional last step after PoseNet (and the refiner), off by default
//! (`EstimateOptions::icp_iterations`). It only moves a pose locally: it corrects small rotation
//! and translation errors where the surface is already close (PoseNet's frequent case), and
//! cannot repair a pose that is far off. Each iteration pairs every observed point with its
//! nearest model point (a k-d tree over the model points, in the model frame), keeps the pairs
//! within a threshold that shrinks with the fit (three times the median pair distance, within
//! `[min_distance, max_distance]`), and moves the model to fit those pairs: with model normals
//! ([`KdTree::with_normals`]) one Gauss-Newton step of the point-to-plane distance (the observed
//! point's distance to the model point's tangent plane, linearised about the observed points'
//! centroid), which slides along flat parts instead of crawling; without, the best rigid motion
//! of the pairs in closed form (Horn's quaternion method). The result is kept only if it fits
//! the observed points better than the input pose does (truncated point-to-point cost).

use crate::pose::{Pose, quaternion_matrix};

type V3 = [f64; 3];

/// ICP settings. Distances in metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IcpOptions {
    pub iterations: usize,
    /// Largest pair distance ever accepted (and the first iteration's threshold).
    pub max_distance: f64,
    /// The threshold never shrinks below this (sensor noise).
    pub min_distance: f64,
    /// Stop when an iteration moves the pose by less than this (metres and radians).
    pub tolerance: f64,
    /// Fewer pairs than this: give up and keep the input pose.
    pub min_pairs: usize,
}

impl IcpOptions {
    /// Settings for an object of `diameter` metres: pairs up to 10 % of it (the ADD threshold),
    /// at least 2 mm.
    pub fn for_diameter(iterations: usize, diameter: f64) -> Self {
        Self { iterations, max_distance: (0.1 * diameter).max(0.005), min_distance: 0.002, tolerance: 1e-6, min_pairs: 12 }
    }
}

/// What a run did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IcpResult {
    pub pose: Pose,
    /// Iterations run.
    pub iterations: usize,
    /// RMS pair distance of the input and of the returned pose, over the pairs within
    /// `max_distance` (metres), and how many pairs that was for the returned pose.
    pub rmse_before: f64,
    pub rmse_after: f64,
    pub pairs: usize,
    /// Whether the ICP pose was kept (it fits better than the input).
    pub improved: bool,
}

/// A static 3-d tree over points (median splits on the widest axis), for nearest-neighbour
/// queries.
#[derive(Debug, Clone)]
pub struct KdTree {
    points: Vec<V3>,
    /// Unit normal of each point (same order), or empty.
    normals: Vec<V3>,
    /// Implicit tree over `points` (reordered): node = (range, split axis and value).
    nodes: Vec<Node>,
}

#[derive(Debug, Clone, Copy)]
struct Node {
    start: usize,
    end: usize,
    axis: usize,
    /// The split value on `axis`: the left child's points are ≤ it, the right child's ≥ it.
    split: f64,
    left: u32,
    right: u32,
}

const LEAF: usize = 8;
const NONE: u32 = u32::MAX;

impl KdTree {
    /// Builds the tree; non-finite points are dropped.
    pub fn new(points: &[V3]) -> Self {
        Self::build_from(points).0
    }

    /// The tree and, for each of its points, the index of the input point it is.
    fn build_from(points: &[V3]) -> (Self, Vec<usize>) {
        let mut items: Vec<(V3, usize)> = points.iter().copied().enumerate().filter(|(_, p)| p.iter().all(|v| v.is_finite())).map(|(i, p)| (p, i)).collect();
        let mut nodes = Vec::new();
        if !items.is_empty() {
            let n = items.len();
            build(&mut items, 0, n, &mut nodes);
        }
        let order = items.iter().map(|&(_, i)| i).collect();
        (Self { points: items.into_iter().map(|(p, _)| p).collect(), normals: Vec::new(), nodes }, order)
    }

    /// A tree whose points carry unit normals (`normals[i]` for `points[i]`), for point-to-plane
    /// ICP. Points with a non-finite or zero normal are dropped with the non-finite points; `None`
    /// when the lengths differ.
    pub fn with_normals(points: &[V3], normals: &[V3]) -> Option<Self> {
        if points.len() != normals.len() {
            return None;
        }
        let unit = |n: V3| {
            let l = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
            (l > 0.0 && l.is_finite()).then(|| n.map(|v| v / l))
        };
        let (kept, units): (Vec<V3>, Vec<V3>) = points.iter().zip(normals).filter_map(|(&p, &n)| unit(n).map(|u| (p, u))).unzip();
        let (mut tree, order) = Self::build_from(&kept);
        tree.normals = order.into_iter().map(|i| units[i]).collect();
        Some(tree)
    }

    /// Whether the points carry normals.
    pub fn has_normals(&self) -> bool {
        !self.normals.is_empty()
    }

    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// The points (in the tree's order, not the input's).
    pub fn points(&self) -> &[V3] {
        &self.points
    }

    /// The nearest point to `q` and its squared distance; `None` for an empty tree.
    pub fn nearest(&self, q: V3) -> Option<(V3, f64)> {
        self.nearest_index(q).map(|(i, d2)| (self.points[i], d2))
    }

    /// The index (in [`Self::points`]) of the nearest point to `q` and its squared distance.
    fn nearest_index(&self, q: V3) -> Option<(usize, f64)> {
        if self.nodes.is_empty() {
            return None;
        }
        let mut best = (0usize, f64::INFINITY);
        self.search(0, q, &mut best);
        Some(best)
    }

    fn search(&self, node: u32, q: V3, best: &mut (usize, f64)) {
        let n = self.nodes[node as usize];
        if n.left == NONE {
            for i in n.start..n.end {
                let d = dist2(self.points[i], q);
                if d < best.1 {
                    *best = (i, d);
                }
            }
            return;
        }
        let diff = q[n.axis] - n.split;
        let (near, far) = if diff < 0.0 { (n.left, n.right) } else { (n.right, n.left) };
        self.search(near, q, best);
        if diff * diff < best.1 {
            self.search(far, q, best);
        }
    }
}

fn build(pts: &mut [(V3, usize)], start: usize, end: usize, nodes: &mut Vec<Node>) -> u32 {
    let id = nodes.len() as u32;
    nodes.push(Node { start, end, axis: 0, split: 0.0, left: NONE, right: NONE });
    if end - start <= LEAF {
        return id;
    }
    let slice = &mut pts[start..end];
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for (p, _) in slice.iter() {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    let axis = (0..3).max_by(|&a, &b| (hi[a] - lo[a]).total_cmp(&(hi[b] - lo[b]))).unwrap_or(0);
    let mid = slice.len() / 2;
    slice.select_nth_unstable_by(mid, |a, b| a.0[axis].total_cmp(&b.0[axis]));
    // Left: [start, start + mid) holds values ≤ the split; the split point starts the right half.
    // The value is kept here: building the right child reorders its points, so the point at
    // `start + mid` is no longer the split afterwards (reading it there pruned branches that
    // held the nearest point).
    let split = slice[mid].0[axis];
    let left = build(pts, start, start + mid, nodes);
    let right = build(pts, start + mid, end, nodes);
    nodes[id as usize] = Node { start, end, axis, split, left, right };
    id
}

fn dist2(a: V3, b: V3) -> f64 {
    (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)
}

/// Pairs of each observed point (camera frame) with its nearest model point (model frame) under
/// `pose`, as (observed, index of the model point in `tree.points()`, distance).
fn pairs(tree: &KdTree, cloud: &[V3], pose: &Pose) -> Vec<(V3, usize, f64)> {
    let inv = pose.inverse();
    cloud
        .iter()
        .filter_map(|&p| {
            let (i, d2) = tree.nearest_index(inv.transform_point(p))?;
            Some((p, i, d2.sqrt()))
        })
        .collect()
}

fn rms(pairs: &[(V3, usize, f64)], threshold: f64) -> (f64, usize) {
    let (mut s, mut n) = (0.0, 0usize);
    for &(_, _, d) in pairs {
        if d <= threshold {
            s += d * d;
            n += 1;
        }
    }
    if n == 0 { (f64::INFINITY, 0) } else { ((s / n as f64).sqrt(), n) }
}

/// Mean over the observed points of the squared pair distance, capped at `cap`² (a point without
/// a pair costs the cap).
fn truncated_cost(pairs: &[(V3, usize, f64)], cloud: &[V3], cap: f64) -> f64 {
    let capped: f64 = pairs.iter().map(|p| p.2.min(cap).powi(2)).sum();
    let unpaired = cloud.len().saturating_sub(pairs.len()) as f64 * cap * cap;
    (capped + unpaired) / cloud.len().max(1) as f64
}

/// The share of the observed points `cloud` (camera frame) whose nearest model point under
/// `pose` lies within `threshold` metres: how much of what the camera sees the posed model
/// explains. 0 for an empty cloud or tree.
pub fn inlier_fraction(tree: &KdTree, cloud: &[V3], pose: &Pose, threshold: f64) -> f64 {
    if cloud.is_empty() || tree.is_empty() {
        return 0.0;
    }
    let inliers = pairs(tree, cloud, pose).iter().filter(|p| p.2 <= threshold).count();
    inliers as f64 / cloud.len() as f64
}

/// The turns of a model by `k / steps` of a full turn (`k = 1 .. steps`) about each of its three
/// principal axes through its centroid (model frame), axis by axis: `3 (steps − 1)` poses. With
/// `steps = 2` these are the half-turns, which map the model onto itself where the shape is
/// symmetric about that axis and onto its mirror-image placement elsewhere; `pose.compose(&turn)`
/// is a pose a local fit cannot reach from `pose` when PoseNet put the object the wrong way
/// round (a can's spout on the wrong side) or turned about an axis of near-symmetry (a
/// holepuncher about its long side). `None` for fewer than 3 points, non-finite ones or
/// `steps < 2`.
pub fn principal_turns(points: &[V3], steps: usize) -> Option<Vec<Pose>> {
    if points.len() < 3 || steps < 2 || points.iter().flatten().any(|v| !v.is_finite()) {
        return None;
    }
    let n = points.len() as f64;
    let c: V3 = std::array::from_fn(|i| points.iter().map(|p| p[i]).sum::<f64>() / n);
    let mut cov = [[0.0; 3]; 3];
    for p in points {
        let d = [p[0] - c[0], p[1] - c[1], p[2] - c[2]];
        for (i, row) in cov.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v += d[i] * d[j] / n;
            }
        }
    }
    let (_, axes) = crate::pose::symmetric_eigen(cov)?;
    let eye = |i: usize, j: usize| f64::from(u8::from(i == j));
    let mut turns = Vec::with_capacity(3 * (steps - 1));
    for k in 0..3 {
        let u = [axes[0][k], axes[1][k], axes[2][k]];
        // Rodrigues: R = cos·I + sin·[u]× + (1 − cos)·uuᵀ; t = c − R·c keeps the centroid in place.
        let cross = [[0.0, -u[2], u[1]], [u[2], 0.0, -u[0]], [-u[1], u[0], 0.0]];
        for step in 1..steps {
            let angle = std::f64::consts::TAU * step as f64 / steps as f64;
            let (sin, cos) = angle.sin_cos();
            let r: [[f64; 3]; 3] = std::array::from_fn(|i| std::array::from_fn(|j| cos * eye(i, j) + sin * cross[i][j] + (1.0 - cos) * u[i] * u[j]));
            let t = std::array::from_fn(|i| c[i] - (0..3).map(|j| r[i][j] * c[j]).sum::<f64>());
            turns.push(Pose { rotation: r, translation: t });
        }
    }
    Some(turns)
}

/// Refines `init` (model → camera) so that the model points `tree` fit the observed points
/// `cloud` (camera frame, metres). Never fails: degenerate input returns `init` unchanged, with
/// `improved: false`.
pub fn refine(tree: &KdTree, cloud: &[V3], init: Pose, options: &IcpOptions) -> IcpResult {
    let cloud: Vec<V3> = cloud.iter().copied().filter(|p| p.iter().all(|v| v.is_finite())).collect();
    // `ps`: the pairs of the current pose (the input's first; each fit's after it).
    let init_pairs = pairs(tree, &cloud, &init);
    let mut ps = init_pairs.clone();
    let (rmse_before, n_before) = rms(&ps, options.max_distance);
    let unchanged = |iterations| IcpResult { pose: init, iterations, rmse_before, rmse_after: rmse_before, pairs: n_before, improved: false };
    if tree.is_empty() || n_before < options.min_pairs {
        return unchanged(0);
    }
    let mut pose = init;
    let mut done = 0;
    for _ in 0..options.iterations {
        done += 1;
        let mut ds: Vec<f64> = ps.iter().map(|p| p.2).filter(|&d| d <= options.max_distance).collect();
        if ds.len() < options.min_pairs {
            break;
        }
        let mid = ds.len() / 2;
        let median = *ds.select_nth_unstable_by(mid, f64::total_cmp).1;
        let threshold = (3.0 * median).clamp(options.min_distance, options.max_distance);
        let kept: Vec<&(V3, usize, f64)> = ps.iter().filter(|p| p.2 <= threshold).collect();
        let plane = if tree.has_normals() {
            let planes: Vec<(V3, V3, V3)> = kept.iter().map(|p| (p.0, tree.points[p.1], tree.normals[p.1])).collect();
            point_to_plane_step(&planes, &pose)
        } else {
            None
        };
        let Some(next) = plane.or_else(|| fit_rigid(&kept.iter().map(|p| (p.0, tree.points[p.1])).collect::<Vec<_>>())) else { break };
        let step = next.translation.iter().zip(pose.translation).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max) + next.rotation_angle_to(&pose);
        pose = next;
        ps = pairs(tree, &cloud, &pose);
        if step < options.tolerance {
            break;
        }
    }
    let (rmse_after, n_after) = rms(&ps, options.max_distance);
    // Better means a lower truncated cost: each observed point costs its squared distance, capped
    // at `max_distance`'s. A pose that fits a few points closely by drifting off the rest is not
    // better; one that fits nearly all of them much more closely is, even if a stray point or
    // two fell out of reach (requiring no fewer pairs in reach rejected such fits: 1 pair less
    // of 1,036 kept a can 8 mm off its 4.5 mm fit).
    if truncated_cost(&ps, &cloud, options.max_distance) < truncated_cost(&init_pairs, &cloud, options.max_distance) {
        IcpResult { pose, iterations: done, rmse_before, rmse_after, pairs: n_after, improved: true }
    } else {
        unchanged(done)
    }
}

/// One Gauss-Newton step of point-to-plane ICP from `pose`: the small rotation ω (about the
/// observed points' centroid c) and translation δ minimising `Σ ((R·m + t − o)·(R·n))²` over
/// `(o, m, n)` (observed point, model point, its unit normal; the normal turns with the model, so
/// the rotation's Jacobian is `(o − c) × n`). `None` for fewer than 6 pairs or a singular system
/// (a plane or a cylinder leaves directions unconstrained: point-to-point takes that step).
fn point_to_plane_step(pairs: &[(V3, V3, V3)], pose: &Pose) -> Option<Pose> {
    use glam::{DMat3, DVec3};
    if pairs.len() < 6 {
        return None;
    }
    let r = pose.mat3();
    let c = pairs.iter().fold(DVec3::ZERO, |a, (o, _, _)| a + DVec3::from_array(*o)) / pairs.len() as f64;
    let (mut a, mut b) = ([[0.0f64; 6]; 6], [0.0f64; 6]);
    for (o, m, nm) in pairs {
        let n = r * DVec3::from_array(*nm);
        let o = DVec3::from_array(*o);
        let residual = (DVec3::from_array(pose.transform_point(*m)) - o).dot(n);
        let w = (o - c).cross(n);
        let j = [w.x, w.y, w.z, n.x, n.y, n.z];
        for (i, row) in a.iter_mut().enumerate() {
            for (k, v) in row.iter_mut().enumerate() {
                *v += j[i] * j[k];
            }
            b[i] -= j[i] * residual;
        }
    }
    let x = solve6(a, b)?;
    let w = DVec3::new(x[0], x[1], x[2]);
    let angle = w.length();
    let turn = if angle > 1e-12 { DMat3::from_axis_angle(w / angle, angle) } else { DMat3::IDENTITY };
    let t = turn * (DVec3::from_array(pose.translation) - c) + c + DVec3::new(x[3], x[4], x[5]);
    let rotation = (turn * r).transpose().to_cols_array_2d();
    (rotation.iter().flatten().chain(t.as_ref()).all(|v| v.is_finite())).then_some(Pose { rotation, translation: t.to_array() })
}

/// `x` with `a·x = b` (Gaussian elimination, partial pivoting); `None` when `a` is singular
/// relative to its largest diagonal entry.
fn solve6(mut a: [[f64; 6]; 6], mut b: [f64; 6]) -> Option<[f64; 6]> {
    let scale = (0..6).map(|i| a[i][i]).fold(0.0, f64::max);
    if !(scale > 0.0 && scale.is_finite()) {
        return None;
    }
    for col in 0..6 {
        let pivot = (col..6).max_by(|&x, &y| a[x][col].abs().total_cmp(&a[y][col].abs()))?;
        if a[pivot][col].abs() < 1e-9 * scale {
            return None;
        }
        a.swap(col, pivot);
        b.swap(col, pivot);
        for row in col + 1..6 {
            let f = a[row][col] / a[col][col];
            for k in col..6 {
                a[row][k] -= f * a[col][k];
            }
            b[row] -= f * b[col];
        }
    }
    let mut x = [0.0; 6];
    for i in (0..6).rev() {
        let s: f64 = (i + 1..6).map(|k| a[i][k] * x[k]).sum();
        x[i] = (b[i] - s) / a[i][i];
    }
    Some(x)
}

/// The rigid motion `(R, t)` minimising `Σ |R·m + t − o|²` over pairs `(o, m)` (Horn 1987: the
/// rotation is the top eigenvector of a symmetric 4×4 matrix built from the cross-covariance).
/// `None` for fewer than 3 pairs.
pub fn fit_rigid(pairs: &[(V3, V3)]) -> Option<Pose> {
    if pairs.len() < 3 {
        return None;
    }
    let n = pairs.len() as f64;
    let mut co = [0.0; 3];
    let mut cm = [0.0; 3];
    for (o, m) in pairs {
        for k in 0..3 {
            co[k] += o[k] / n;
            cm[k] += m[k] / n;
        }
    }
    // S[a][b] = Σ (m − cm)[a] · (o − co)[b]
    let mut s = [[0.0; 3]; 3];
    for (o, m) in pairs {
        for a in 0..3 {
            for b in 0..3 {
                s[a][b] += (m[a] - cm[a]) * (o[b] - co[b]);
            }
        }
    }
    let [[sxx, sxy, sxz], [syx, syy, syz], [szx, szy, szz]] = s;
    let nmat = [
        [sxx + syy + szz, syz - szy, szx - sxz, sxy - syx],
        [syz - szy, sxx - syy - szz, sxy + syx, szx + sxz],
        [szx - sxz, sxy + syx, -sxx + syy - szz, syz + szy],
        [sxy - syx, szx + sxz, syz + szy, -sxx - syy + szz],
    ];
    let q = crate::pose::top_eigenvector(nmat)?;
    let rotation = quaternion_matrix(q);
    let rc = crate::pose::Pose { rotation, translation: [0.0; 3] }.transform_point(cm);
    let translation = [co[0] - rc[0], co[1] - rc[1], co[2] - rc[2]];
    Some(Pose { rotation, translation })
}


#[cfg(test)]
mod tests {
    use super::*;
    use glam::DVec3;

    fn rng(seed: &mut u64) -> f64 {
        *seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((*seed >> 11) as f64) / ((1u64 << 53) as f64)
    }

    /// Points on the surface of an asymmetric box (10 × 6 × 3 cm) with a bump, model frame.
    fn model(n: usize) -> Vec<V3> {
        let mut s = 7u64;
        let half = [0.05, 0.03, 0.015];
        (0..n)
            .map(|i| {
                let face = i % 6;
                let (a, b) = (rng(&mut s) * 2.0 - 1.0, rng(&mut s) * 2.0 - 1.0);
                let axis = face / 2;
                let sign = if face % 2 == 0 { 1.0 } else { -1.0 };
                let mut p = [0.0; 3];
                let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
                p[axis] = sign * half[axis];
                p[u] = a * half[u];
                p[v] = b * half[v];
                if axis == 2 && sign > 0.0 && p[0] > 0.02 {
                    p[2] += 0.01; // a step on the top face: no symmetry left
                }
                p
            })
            .collect()
    }

    fn pose(axis: V3, angle: f64, t: V3) -> Pose {
        let n = (axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2]).sqrt();
        let (s, c) = (angle / 2.0).sin_cos();
        Pose { rotation: quaternion_matrix([c, s * axis[0] / n, s * axis[1] / n, s * axis[2] / n]), translation: t }
    }

    #[test]
    fn half_turns_are_about_the_principal_axes_through_the_centroid() {
        // A symmetric 10 × 6 × 3 cm box surface (no bump), rotated and moved off the origin:
        // each of its half-turns must map it onto itself, keep its centroid, and turn by 180°
        // about one of the box's rotated edges.
        let placed = pose([1.0, 2.0, -0.5], 0.7, [0.01, -0.02, 0.005]);
        let mut s = 3u64;
        let half = [0.05, 0.03, 0.015];
        let mut local = Vec::new();
        for axis in 0..3 {
            let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
            for sign in [1.0, -1.0] {
                for _ in 0..400 {
                    let mut p = [0.0; 3];
                    p[axis] = sign * half[axis];
                    p[u] = (rng(&mut s) * 2.0 - 1.0) * half[u];
                    p[v] = (rng(&mut s) * 2.0 - 1.0) * half[v];
                    // Mirror every point through the box's three planes, so the sample is as
                    // symmetric as the box.
                    for m in 0..4u8 {
                        let mut q = p;
                        if m & 1 == 1 {
                            q[u] = -q[u];
                        }
                        if m & 2 == 2 {
                            q[v] = -q[v];
                        }
                        local.push(q);
                        let mut r = q;
                        r[axis] = -r[axis];
                        local.push(r);
                    }
                }
            }
        }
        let points: Vec<V3> = local.iter().map(|&p| placed.transform_point(p)).collect();
        let tree = KdTree::new(&points);
        let turns = principal_turns(&points, 2).expect("a box has principal axes");
        assert_eq!(turns.len(), 3);
        let centre = placed.translation;
        let mut found = [false; 3];
        for turn in &turns {
            let moved = turn.transform_point(centre);
            assert!(moved.iter().zip(centre).all(|(a, b)| (a - b).abs() < 1e-9), "centroid moved: {moved:?}");
            // acos near π resolves only to about 1e-8.
            assert!((turn.rotation_angle_to(&Pose::IDENTITY) - std::f64::consts::PI).abs() < 1e-6);
            let worst = points.iter().map(|&p| tree.nearest(turn.transform_point(p)).expect("tree").1).fold(0.0, f64::max);
            assert!(worst < 1e-9, "a half-turn does not map the box onto itself: {worst}");
            // The axis (fixed by the turn) is one of the box's edges, rotated.
            for (k, f) in found.iter_mut().enumerate() {
                let mut e = [0.0; 3];
                e[k] = 1.0;
                let edge = placed.mat3() * DVec3::from_array(e);
                if (turn.mat3() * edge - edge).length() < 1e-6 {
                    *f = true;
                }
            }
        }
        assert_eq!(found, [true; 3]);
        assert!(principal_turns(&points[..2], 2).is_none());
        assert!(principal_turns(&points, 1).is_none());
        assert!(principal_turns(&[[0.0, 0.0, f64::NAN], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], 2).is_none());
    }

    #[test]
    fn quarter_turns_map_a_square_prism_onto_itself_about_its_long_axis_only() {
        // The surface of a 4 × 4 × 12 cm square prism (4-fold symmetric about its long axis, the
        // one principal axis its covariance fixes), placed off the origin. Its turns in quarter
        // steps: 3 per axis, by 90°, 180° and 270°, each fixing the centroid; the three about the
        // long axis map it onto itself, no quarter turn about another axis does.
        let placed = pose([0.3, -1.0, 0.4], 1.1, [0.02, 0.01, 0.3]);
        let half = [0.02, 0.02, 0.06];
        let mut local = Vec::new();
        let steps = 24;
        for axis in 0..3 {
            let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
            for sign in [1.0, -1.0] {
                for i in 0..=steps {
                    for j in 0..=steps {
                        let mut p = [0.0; 3];
                        p[axis] = sign * half[axis];
                        p[u] = (2.0 * i as f64 / steps as f64 - 1.0) * half[u];
                        p[v] = (2.0 * j as f64 / steps as f64 - 1.0) * half[v];
                        local.push(p);
                    }
                }
            }
        }
        let points: Vec<V3> = local.iter().map(|&p| placed.transform_point(p)).collect();
        let tree = KdTree::new(&points);
        let turns = principal_turns(&points, 4).expect("a prism has principal axes");
        assert_eq!(turns.len(), 9);
        let long = placed.mat3() * DVec3::Z;
        let centre = placed.translation;
        let mut about_long = 0;
        for (i, turn) in turns.iter().enumerate() {
            let moved = turn.transform_point(centre);
            assert!(moved.iter().zip(centre).all(|(a, b)| (a - b).abs() < 1e-9), "centroid moved: {moved:?}");
            // Steps 1, 2, 3 of each axis: 90°, 180°, 270° (an angle of 90° the other way).
            let expected = [90.0f64, 180.0, 90.0][i % 3].to_radians();
            assert!((turn.rotation_angle_to(&Pose::IDENTITY) - expected).abs() < 1e-6, "turn {i}");
            // Farthest distance (metres) of a turned point from the prism's surface sample.
            let worst = points.iter().map(|&p| tree.nearest(turn.transform_point(p)).expect("tree").1.sqrt()).fold(0.0, f64::max);
            if (turn.mat3() * long - long).length() < 1e-6 {
                about_long += 1;
                assert!(worst < 1e-9, "turn {i} about the long axis does not map the prism onto itself: {worst} m");
            } else if i % 3 != 1 {
                assert!(worst > 0.01, "quarter turn {i} about a short axis maps the prism onto itself: {worst} m");
            }
        }
        assert_eq!(about_long, 3);
    }

    #[test]
    fn kd_tree_finds_the_brute_force_nearest() {
        let pts = model(2000);
        let tree = KdTree::new(&pts);
        let mut s = 3u64;
        // Queries in the box around the model, and near its surface (where ICP's queries are and
        // where a wrongly pruned branch shows: the nearest point is close to the splits).
        let mut queries: Vec<V3> = (0..300).map(|_| [rng(&mut s) * 0.2 - 0.1, rng(&mut s) * 0.2 - 0.1, rng(&mut s) * 0.2 - 0.1]).collect();
        queries.extend(pts.iter().step_by(2).map(|p| p.map(|v| v + (rng(&mut s) - 0.5) * 0.004)));
        for q in queries {
            let (_, d) = tree.nearest(q).unwrap();
            let brute = pts.iter().map(|&p| dist2(p, q)).fold(f64::INFINITY, f64::min);
            assert_eq!(d, brute, "query {q:?}");
        }
        assert!(KdTree::new(&[]).nearest([0.0; 3]).is_none());
        assert_eq!(KdTree::new(&[[f64::NAN, 0.0, 0.0], [1.0, 2.0, 3.0]]).len(), 1);
    }

    #[test]
    fn fit_rigid_recovers_an_exact_motion() {
        let m = model(200);
        let truth = pose([0.3, -1.0, 0.4], 0.9, [0.1, -0.05, 0.7]);
        let pairs: Vec<(V3, V3)> = m.iter().map(|&p| (truth.transform_point(p), p)).collect();
        let fit = fit_rigid(&pairs).unwrap();
        assert!(fit.rotation_angle_to(&truth) < 1e-9, "{}", fit.rotation_angle_to(&truth));
        assert!(fit.translation.iter().zip(truth.translation).all(|(a, b)| (a - b).abs() < 1e-9));
        // Rotations by more than 90° too (the eigenvector, not a small-angle linearisation).
        let far = pose([0.0, 0.0, 1.0], 3.0, [0.0; 3]);
        let pairs: Vec<(V3, V3)> = m.iter().map(|&p| (far.transform_point(p), p)).collect();
        assert!(fit_rigid(&pairs).unwrap().rotation_angle_to(&far) < 1e-9);
        assert!(fit_rigid(&pairs[..2]).is_none());
    }

    /// The observed points: the model's camera-facing half under the true pose, with noise and
    /// 15 % outliers (background points within a few cm).
    fn observed(truth: &Pose, m: &[V3]) -> Vec<V3> {
        let mut s = 11u64;
        let mut out: Vec<V3> = m
            .iter()
            .map(|&p| truth.transform_point(p))
            .filter(|p| p[2] < truth.translation[2])
            .map(|p| p.map(|v| v + (rng(&mut s) - 0.5) * 0.002))
            .collect();
        let n = out.len() * 15 / 100;
        for _ in 0..n {
            let c = truth.translation;
            out.push([c[0] + (rng(&mut s) - 0.5) * 0.3, c[1] + (rng(&mut s) - 0.5) * 0.3, c[2] + 0.05 + rng(&mut s) * 0.1]);
        }
        out
    }

    #[test]
    fn icp_corrects_a_small_error_despite_noise_and_outliers() {
        let m = model(2000);
        let tree = KdTree::new(&m);
        let truth = pose([0.2, 1.0, 0.3], 0.7, [0.05, 0.02, 0.8]);
        let cloud = observed(&truth, &model(3000));
        // 12° and 1.5 cm off: beyond the ADD threshold of this 12 cm object (12 mm).
        let init = truth.compose(&pose([1.0, 0.5, -0.2], 12f64.to_radians(), [0.0; 3]));
        let init = Pose { translation: [init.translation[0] + 0.012, init.translation[1] - 0.008, init.translation[2] + 0.005], ..init };
        let add = |p: &Pose| m.iter().map(|&x| dist2(p.transform_point(x), truth.transform_point(x)).sqrt()).sum::<f64>() / m.len() as f64;
        let r = refine(&tree, &cloud, init, &IcpOptions::for_diameter(30, 0.12));
        assert!(r.improved && r.rmse_after < r.rmse_before);
        assert!(add(&init) > 0.012 && add(&r.pose) < 0.002, "ADD {} -> {}", add(&init), add(&r.pose));
        assert!(r.pose.rotation_angle_to(&truth) < 1.5f64.to_radians());
    }

    /// The box of `model` with each point's face normal (the step's top face: +z).
    fn model_normals(m: &[V3]) -> Vec<V3> {
        let half = [0.05, 0.03, 0.015];
        m.iter()
            .map(|p| {
                // The face a point lies on: the coordinate at its half size (the step's top at +z).
                let axis = (0..3).find(|&k| (p[k].abs() - half[k]).abs() < 1e-9).unwrap_or(2);
                let mut n = [0.0; 3];
                n[axis] = p[axis].signum();
                n
            })
            .collect()
    }

    #[test]
    fn point_to_plane_converges_in_few_iterations() {
        // The noisy, outlier-laden view of the first ICP test, from the same start 12° and 1.5 cm
        // off: with normals 10 iterations reach the pose closely; without, the same 10 leave it
        // farther (point-to-point crawls along the faces).
        let m = model(2000);
        let truth = pose([0.2, 1.0, 0.3], 0.7, [0.05, 0.02, 0.8]);
        let cloud = observed(&truth, &model(3000));
        let init = truth.compose(&pose([1.0, 0.5, -0.2], 12f64.to_radians(), [0.0; 3]));
        let init = Pose { translation: [init.translation[0] + 0.012, init.translation[1] - 0.008, init.translation[2] + 0.005], ..init };
        let add = |p: &Pose| m.iter().map(|&x| dist2(p.transform_point(x), truth.transform_point(x)).sqrt()).sum::<f64>() / m.len() as f64;
        let planes = KdTree::with_normals(&m, &model_normals(&m)).unwrap();
        assert!(planes.has_normals() && planes.len() == m.len());
        let options = IcpOptions::for_diameter(10, 0.12);
        let plane = refine(&planes, &cloud, init, &options);
        let point = refine(&KdTree::new(&m), &cloud, init, &options);
        assert!(plane.improved && add(&plane.pose) < 0.001, "ADD {}", add(&plane.pose));
        assert!(plane.pose.rotation_angle_to(&truth) < 0.5f64.to_radians());
        assert!(add(&plane.pose) < add(&point.pose), "{} vs {}", add(&plane.pose), add(&point.pose));
        // Mismatched lengths are refused; zero normals drop their points.
        assert!(KdTree::with_normals(&m, &model_normals(&m)[..10]).is_none());
        let mut zero = model_normals(&m);
        zero[0] = [0.0; 3];
        assert_eq!(KdTree::with_normals(&m, &zero).unwrap().len(), m.len() - 1);
    }

    #[test]
    fn icp_keeps_a_much_closer_fit_that_loses_a_stray_point() {
        // The observed surface without noise, and one stray point that is within reach
        // (`max_distance`, 12 mm for this object) of the model at the starting pose but not at
        // the true one: converging loses its pair. The fit must still count as better.
        let m = model(2000);
        let tree = KdTree::new(&m);
        let truth = pose([0.2, 1.0, 0.3], 0.7, [0.05, 0.02, 0.8]);
        let init = truth.compose(&pose([1.0, 0.5, -0.2], 4f64.to_radians(), [0.004, -0.003, 0.002]));
        let options = IcpOptions::for_diameter(30, 0.12);
        let mut cloud: Vec<V3> = m.iter().map(|&p| truth.transform_point(p)).filter(|p| p[2] < truth.translation[2]).collect();
        let reach = |pose: &Pose, q: V3| tree.nearest(pose.inverse().transform_point(q)).expect("tree").1.sqrt();
        // Outward from the object's centre through each of its points at the starting pose.
        let centre = DVec3::from_array(init.translation);
        let stray = m
            .iter()
            .flat_map(|&p| {
                let q = DVec3::from_array(init.transform_point(p));
                (1..40).map(move |k| (centre + (q - centre) * (1.0 + 0.004 * f64::from(k))).to_array())
            })
            .find(|&q| reach(&init, q) < options.max_distance - 0.001 && reach(&truth, q) > options.max_distance + 0.001)
            .expect("a point in reach of the start only");
        cloud.push(stray);
        let r = refine(&tree, &cloud, init, &options);
        assert!(r.improved, "{r:?}");
        assert!(r.pose.rotation_angle_to(&truth) < 0.5f64.to_radians());
        assert!(r.pose.translation.iter().zip(truth.translation).all(|(a, b)| (a - b).abs() < 5e-4), "{r:?}");
        assert!(reach(&r.pose, stray) > options.max_distance, "the case must lose the stray point's pair");
    }

    #[test]
    fn icp_keeps_the_input_when_it_cannot_help() {
        let m = model(500);
        let tree = KdTree::new(&m);
        let truth = pose([0.0, 1.0, 0.0], 0.4, [0.0, 0.0, 0.6]);
        // Nothing observed near the pose, too few points, and no iterations.
        let away: Vec<V3> = (0..100).map(|i| [1.0 + i as f64 * 1e-3, 1.0, 2.0]).collect();
        for (cloud, iterations) in [(away, 10), (observed(&truth, &m)[..5].to_vec(), 10), (observed(&truth, &m), 0)] {
            let r = refine(&tree, &cloud, truth, &IcpOptions::for_diameter(iterations, 0.12));
            assert!(!r.improved);
            assert_eq!(r.pose, truth);
        }
        // NaN points are ignored, an empty model changes nothing.
        let mut cloud = observed(&truth, &m);
        cloud.push([f64::NAN, 0.0, 0.0]);
        let r = refine(&tree, &cloud, truth, &IcpOptions::for_diameter(10, 0.12));
        assert!(r.rmse_after.is_finite() && r.pose.rotation_angle_to(&truth) < 0.01);
        assert_eq!(refine(&KdTree::new(&[]), &cloud, truth, &IcpOptions::for_diameter(10, 0.12)).pose, truth);
    }
}
