//! Pose-accuracy metrics of the paper's tables, computed in f64.
//!
//! - ADD: mean distance between corresponding model points under the two poses.
//! - ADD-S in both directions used by the literature: [`adds`] (for each **ground-truth**-posed
//!   point the nearest **estimate**-posed point — YCB's MATLAB `adi` and BOP's `adi`) and
//!   [`adds_est2gt`] (for each estimate-posed point the nearest ground-truth-posed point — the
//!   released `eval_linemod.py`). They are not symmetric.
//! - LineMOD success: distance < 0.1 × diameter (strict).
//! - YCB-Video: area under the accuracy–threshold curve up to 0.1 m ([`vocap_auc`], a port of
//!   PoseCNN's `VOCap`) and the fraction of distances < 2 cm.
//!
//! Nearest neighbours go through a k-d tree (kiddo), never an O(n²) loop.

use crate::error::{Error, Result};
use crate::pose::Pose;
use kiddo::{ImmutableKdTree, SquaredEuclidean};

/// YCB-Video's AUC threshold, metres.
pub const YCB_AUC_MAX: f64 = 0.1;
/// YCB-Video's "< 2 cm" threshold, metres.
pub const YCB_LT_THRESHOLD: f64 = 0.02;
/// LineMOD's success threshold as a fraction of the object diameter.
pub const LINEMOD_DIAMETER_FRACTION: f64 = 0.1;

/// `R·p + t` for every model point.
pub fn transform_points(points: &[[f64; 3]], pose: &Pose) -> Vec<[f64; 3]> {
    points.iter().map(|&p| pose.transform_point(p)).collect()
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

fn check(points: &[[f64; 3]]) -> Result<()> {
    if points.is_empty() {
        return Err(Error::InvalidArgument("model has no points".into()));
    }
    if points.iter().flatten().any(|v| !v.is_finite()) {
        return Err(Error::InvalidArgument("model points must be finite".into()));
    }
    if points.len() > u32::MAX as usize {
        return Err(Error::InvalidArgument("too many model points".into()));
    }
    Ok(())
}

/// ADD: mean ‖(R_e p + t_e) − (R_g p + t_g)‖ over the model points.
pub fn add(points: &[[f64; 3]], gt: &Pose, est: &Pose) -> Result<f64> {
    check(points)?;
    let s: f64 = points.iter().map(|&p| dist(est.transform_point(p), gt.transform_point(p))).sum();
    Ok(s / points.len() as f64)
}

/// ADD-S as YCB's `adi` and BOP's `adi`: for each ground-truth-posed point, the distance to the
/// nearest estimate-posed point, averaged.
pub fn adds(points: &[[f64; 3]], gt: &Pose, est: &Pose) -> Result<f64> {
    check(points)?;
    let est_pts = transform_points(points, est);
    let tree: ImmutableKdTree<f64, 3> = ImmutableKdTree::new_from_slice(&est_pts)
        .map_err(|e| Error::InvalidArgument(format!("k-d tree: {e:?}")))?;
    let s: f64 = transform_points(points, gt)
        .iter()
        .map(|q| tree.query(q).nearest_one::<SquaredEuclidean<f64>>().execute().distance.sqrt())
        .sum();
    Ok(s / points.len() as f64)
}

/// ADD-S as the released `eval_linemod.py` computes it for symmetric objects (`knn(target, pred)`):
/// for each **estimate**-posed point the nearest ground-truth-posed point. The search runs on
/// f32 coordinates like the reference's CUDA kNN; distances are then taken in f64.
/// Returns the mean distance and, per estimate point, the index of its nearest GT point.
pub fn adds_est2gt(points: &[[f64; 3]], gt: &Pose, est: &Pose) -> Result<(f64, Vec<usize>)> {
    check(points)?;
    let gt_pts = transform_points(points, gt);
    let est_pts = transform_points(points, est);
    let gt32: Vec<[f32; 3]> = gt_pts.iter().map(|p| p.map(|v| v as f32)).collect();
    let tree: ImmutableKdTree<f32, 3> = ImmutableKdTree::new_from_slice(&gt32)
        .map_err(|e| Error::InvalidArgument(format!("k-d tree: {e:?}")))?;
    let mut sum = 0.0;
    let mut nn = Vec::with_capacity(points.len());
    for p in &est_pts {
        let q = p.map(|v| v as f32);
        let i = tree.query(&q).nearest_one::<SquaredEuclidean<f32>>().execute().item as usize;
        sum += dist(*p, gt_pts[i]);
        nn.push(i);
    }
    Ok((sum / points.len() as f64, nn))
}

/// Mean distance from each point of `from` to its nearest point of `to` (k-d tree).
pub fn mean_nearest_distance(from: &[[f64; 3]], to: &[[f64; 3]]) -> Result<f64> {
    check(from)?;
    check(to)?;
    let tree: ImmutableKdTree<f64, 3> =
        ImmutableKdTree::new_from_slice(to).map_err(|e| Error::InvalidArgument(format!("k-d tree: {e:?}")))?;
    let s: f64 = from.iter().map(|q| tree.query(q).nearest_one::<SquaredEuclidean<f64>>().execute().distance.sqrt()).sum();
    Ok(s / from.len() as f64)
}

/// LineMOD success: `distance < 0.1 · diameter` (strict).
pub fn linemod_pass(distance: f64, diameter: f64) -> bool {
    distance < LINEMOD_DIAMETER_FRACTION * diameter
}

/// Area under the accuracy–threshold curve up to `max` (YCB-Video uses 0.1 m), normalised to
/// [0, 1]: a port of PoseCNN's `VOCap`. Distances above `max` count as failures. Each threshold
/// interval is weighted with the accuracy at its right end (an upper step sum; tied distances
/// take the accuracy of their first element). With no distance ≤ `max` the AUC is 0 (the MATLAB
/// original fails there).
pub fn vocap_auc(distances: &[f64], max: f64) -> f64 {
    let n = distances.len();
    if n == 0 {
        return 0.0;
    }
    let mut d: Vec<f64> = distances.iter().map(|&x| if x > max || x.is_nan() { f64::INFINITY } else { x }).collect();
    d.sort_by(|a, b| a.total_cmp(b));
    let finite: Vec<(f64, f64)> =
        d.iter().enumerate().filter(|(_, x)| x.is_finite()).map(|(i, &x)| (x, (i + 1) as f64 / n as f64)).collect();
    let Some(&(_, last_acc)) = finite.last() else {
        return 0.0;
    };
    let mut rec = vec![0.0];
    let mut prec = vec![0.0];
    for &(x, a) in &finite {
        rec.push(x);
        prec.push(a);
    }
    rec.push(max);
    prec.push(last_acc);
    for i in 1..prec.len() {
        prec[i] = prec[i].max(prec[i - 1]);
    }
    let mut ap = 0.0;
    for i in 1..rec.len() {
        if rec[i] != rec[i - 1] {
            ap += (rec[i] - rec[i - 1]) * prec[i];
        }
    }
    ap / max
}

/// Fraction of `distances` strictly below `threshold` (YCB-Video: ADD-S < 2 cm).
pub fn fraction_below(distances: &[f64], threshold: f64) -> f64 {
    if distances.is_empty() {
        return 0.0;
    }
    distances.iter().filter(|&&d| d < threshold).count() as f64 / distances.len() as f64
}

/// Largest distance between two model points (the LineMOD "diameter"), metres. Exact: O(n²)
/// over the convex hull would be faster, but this runs once per model.
pub fn diameter(points: &[[f64; 3]]) -> f64 {
    let mut best = 0.0f64;
    for (i, &a) in points.iter().enumerate() {
        for &b in &points[i + 1..] {
            best = best.max(dist(a, b));
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn analytic_cases() {
        let pts = [[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.1, 0.0]];
        let gt = Pose::IDENTITY;
        let shifted = Pose { translation: [0.0, 0.0, 0.03], ..Pose::IDENTITY };
        assert!((add(&pts, &gt, &shifted).unwrap() - 0.03).abs() < 1e-12);
        assert!((adds(&pts, &gt, &shifted).unwrap() - 0.03).abs() < 1e-12);
        // A symmetric swap: rotating a symmetric point set onto itself has ADD-S 0.
        let sym = [[0.1, 0.0, 0.0], [-0.1, 0.0, 0.0]];
        let flip = Pose { rotation: [[-1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]], translation: [0.0; 3] };
        assert!((add(&sym, &gt, &flip).unwrap() - 0.2).abs() < 1e-12);
        assert!(adds(&sym, &gt, &flip).unwrap() < 1e-12);
        assert!(adds_est2gt(&sym, &gt, &flip).unwrap().0 < 1e-12);
        assert!(linemod_pass(0.0499, 0.5) && !linemod_pass(0.05, 0.5));
        assert!(add(&[], &gt, &gt).is_err());
    }

    #[test]
    fn auc_of_uniform_distances() {
        // Perfect poses: AUC 1. All failures: 0. Half at 0, half failing: 0.5.
        assert!((vocap_auc(&[0.0; 10], 0.1) - 1.0).abs() < 1e-12);
        assert_eq!(vocap_auc(&[0.5; 4], 0.1), 0.0);
        assert!((vocap_auc(&[0.0, 0.0, 1.0, 1.0], 0.1) - 0.5).abs() < 1e-12);
        assert!((fraction_below(&[0.01, 0.02, 0.03, 0.0], 0.02) - 0.5).abs() < 1e-12);
    }
}
