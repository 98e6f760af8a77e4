//! Depth-based pose polishing: trimmed point-to-point ICP of an object's model points against the
//! observed points of its mask.
//!
//! Not part of MaskedFusion; an optional last step after PoseNet (and the refiner), off by default
//! (`EstimateOptions::icp_iterations`). It only moves a pose locally: it corrects small rotation
//! and translation errors where the surface is already close (PoseNet's frequent case), and
//! cannot repair a pose that is far off. Each iteration pairs every observed point with its
//! nearest model point (a k-d tree over the model points, in the model frame), keeps the pairs
//! within a threshold that shrinks with the fit (three times the median pair distance, within
//! `[min_distance, max_distance]`), and solves the best rigid motion of those pairs in closed form
//! (Horn's quaternion method). The result is kept only if it fits the observed points better than
//! the input pose does, measured on the same terms.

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
    /// Implicit tree over `points` (reordered): node = (range, split axis).
    nodes: Vec<Node>,
}

#[derive(Debug, Clone, Copy)]
struct Node {
    start: usize,
    end: usize,
    axis: usize,
    left: u32,
    right: u32,
}

const LEAF: usize = 8;
const NONE: u32 = u32::MAX;

impl KdTree {
    /// Builds the tree; non-finite points are dropped.
    pub fn new(points: &[V3]) -> Self {
        let mut pts: Vec<V3> = points.iter().copied().filter(|p| p.iter().all(|v| v.is_finite())).collect();
        let mut nodes = Vec::new();
        if !pts.is_empty() {
            let n = pts.len();
            build(&mut pts, 0, n, &mut nodes);
        }
        Self { points: pts, nodes }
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
        if self.nodes.is_empty() {
            return None;
        }
        let mut best = (0usize, f64::INFINITY);
        self.search(0, q, &mut best);
        Some((self.points[best.0], best.1))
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
        let mid = (n.start + n.end) / 2;
        let split = self.points[mid][n.axis];
        let diff = q[n.axis] - split;
        let (near, far) = if diff < 0.0 { (n.left, n.right) } else { (n.right, n.left) };
        self.search(near, q, best);
        if diff * diff < best.1 {
            self.search(far, q, best);
        }
    }
}

fn build(pts: &mut [V3], start: usize, end: usize, nodes: &mut Vec<Node>) -> u32 {
    let id = nodes.len() as u32;
    nodes.push(Node { start, end, axis: 0, left: NONE, right: NONE });
    if end - start <= LEAF {
        return id;
    }
    let slice = &mut pts[start..end];
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in slice.iter() {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    let axis = (0..3).max_by(|&a, &b| (hi[a] - lo[a]).total_cmp(&(hi[b] - lo[b]))).unwrap_or(0);
    let mid = slice.len() / 2;
    slice.select_nth_unstable_by(mid, |a, b| a[axis].total_cmp(&b[axis]));
    // Left: [start, start + mid) holds values ≤ the split; the split point starts the right half.
    let left = build(pts, start, start + mid, nodes);
    let right = build(pts, start + mid, end, nodes);
    nodes[id as usize] = Node { start, end, axis, left, right };
    id
}

fn dist2(a: V3, b: V3) -> f64 {
    (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)
}

/// Pairs of each observed point (camera frame) with its nearest model point (model frame) under
/// `pose`, as (observed, model, distance).
fn pairs(tree: &KdTree, cloud: &[V3], pose: &Pose) -> Vec<(V3, V3, f64)> {
    let inv = pose.inverse();
    cloud
        .iter()
        .filter_map(|&p| {
            let (q, d2) = tree.nearest(inv.transform_point(p))?;
            Some((p, q, d2.sqrt()))
        })
        .collect()
}

fn rms(pairs: &[(V3, V3, f64)], threshold: f64) -> (f64, usize) {
    let (mut s, mut n) = (0.0, 0usize);
    for &(_, _, d) in pairs {
        if d <= threshold {
            s += d * d;
            n += 1;
        }
    }
    if n == 0 { (f64::INFINITY, 0) } else { ((s / n as f64).sqrt(), n) }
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

/// Refines `init` (model → camera) so that the model points `tree` fit the observed points
/// `cloud` (camera frame, metres). Never fails: degenerate input returns `init` unchanged, with
/// `improved: false`.
pub fn refine(tree: &KdTree, cloud: &[V3], init: Pose, options: &IcpOptions) -> IcpResult {
    let cloud: Vec<V3> = cloud.iter().copied().filter(|p| p.iter().all(|v| v.is_finite())).collect();
    // `ps`: the pairs of the current pose (the input's first; each fit's after it).
    let mut ps = pairs(tree, &cloud, &init);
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
        let kept: Vec<(V3, V3)> = ps.iter().filter(|p| p.2 <= threshold).map(|p| (p.0, p.1)).collect();
        let Some(next) = fit_rigid(&kept) else { break };
        let step = next.translation.iter().zip(pose.translation).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max) + next.rotation_angle_to(&pose);
        pose = next;
        ps = pairs(tree, &cloud, &pose);
        if step < options.tolerance {
            break;
        }
    }
    let (rmse_after, n_after) = rms(&ps, options.max_distance);
    // Better means: a lower RMS over at least as many pairs within reach (a pose that fits a few
    // points closely by drifting off the rest is not better).
    if n_after >= n_before && rmse_after < rmse_before {
        IcpResult { pose, iterations: done, rmse_before, rmse_after, pairs: n_after, improved: true }
    } else {
        unchanged(done)
    }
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
    fn kd_tree_finds_the_brute_force_nearest() {
        let pts = model(500);
        let tree = KdTree::new(&pts);
        let mut s = 3u64;
        for _ in 0..300 {
            let q = [rng(&mut s) * 0.2 - 0.1, rng(&mut s) * 0.2 - 0.1, rng(&mut s) * 0.2 - 0.1];
            let (_, d) = tree.nearest(q).unwrap();
            let brute = pts.iter().map(|&p| dist2(p, q)).fold(f64::INFINITY, f64::min);
            assert_eq!(d, brute);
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
