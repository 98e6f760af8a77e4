//! DenseFusion's training losses (as MaskedFusion trains with them).
//!
//! PoseNet, per point `i` with normalised quaternion `qᵢ`, offset `tᵢ` and confidence `cᵢ`:
//! `predᵢ = R(qᵢ)·M + (pᵢ + tᵢ)` for the model points `M`, and the per-point distance
//! `dᵢ = mean_m ‖predᵢₘ − targetₘ‖` (ADD) — or, for symmetric objects, to the **nearest** target
//! point of each predicted point (ADD-S; the nearest-neighbour indices carry no gradient, as in
//! the reference's detached kNN). The loss is `mean_i (dᵢ·cᵢ − w·log cᵢ)`: confident points must
//! be accurate, and `w` keeps confidences from collapsing to 0.
//!
//! Refiner: the same distance for its single pose, in the current estimate's object frame.

use crate::error::{Error, Result};
use burn::prelude::*;
use kiddo::{ImmutableKdTree, SquaredEuclidean};

/// Rotation matrices `[.., 3, 3]` (row-major, acting on column vectors) of quaternions
/// `[.., 4]` (w, x, y, z), normalised here. Differentiable.
pub fn quaternion_to_matrix(q: Tensor<2>) -> Tensor<3> {
    let [n, _] = q.dims();
    let norm = q.clone().powi_scalar(2).sum_dim(1).sqrt();
    let q = q / norm;
    let c = |i: usize| q.clone().slice([0..n, i..i + 1]);
    let (w, x, y, z) = (c(0), c(1), c(2), c(3));
    let two = 2.0;
    let one = || Tensor::<2>::ones([n, 1], &q.device());
    let m = [
        one() - (y.clone() * y.clone() + z.clone() * z.clone()) * two,
        (x.clone() * y.clone() - w.clone() * z.clone()) * two,
        (x.clone() * z.clone() + w.clone() * y.clone()) * two,
        (x.clone() * y.clone() + w.clone() * z.clone()) * two,
        one() - (x.clone() * x.clone() + z.clone() * z.clone()) * two,
        (y.clone() * z.clone() - w.clone() * x.clone()) * two,
        (x.clone() * z.clone() - w.clone() * y.clone()) * two,
        (y.clone() * z.clone() + w.clone() * x.clone()) * two,
        one() - (x.clone() * x.clone() + y.clone() * y.clone()) * two,
    ];
    Tensor::cat(m.to_vec(), 1).reshape([n, 3, 3])
}

/// Indices (host side, no gradient) of the nearest target point of every predicted point.
fn nearest_indices(pred: &[f32], target: &[f32]) -> Result<Vec<i64>> {
    let t: Vec<[f32; 3]> = target.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
    let tree: ImmutableKdTree<f32, 3> =
        ImmutableKdTree::new_from_slice(&t).map_err(|e| Error::InvalidArgument(format!("k-d tree: {e:?}")))?;
    Ok(pred
        .chunks_exact(3)
        .map(|p| tree.query(&[p[0], p[1], p[2]]).nearest_one::<SquaredEuclidean<f32>>().execute().item as i64)
        .collect())
}

fn host(t: Tensor<3>) -> Result<Vec<f32>> {
    t.try_into_data()
        .map_err(|e| Error::Backend(format!("{e:?}")))?
        .try_into_vec_as::<f32>()
        .map_err(|e| Error::Backend(format!("{e:?}")))
}

/// Mean distance per hypothesis between `pred [h, m, 3]` and `target [m, 3]` (ADD), or to the
/// nearest target point (ADD-S) when `symmetric`. Returns `[h]`.
pub fn pose_distances(pred: Tensor<3>, target: Tensor<2>, symmetric: bool) -> Result<Tensor<1>> {
    let [h, m, _] = pred.dims();
    let target = if symmetric {
        let idx = nearest_indices(&host(pred.clone().detach())?, &host(target.clone().unsqueeze::<3>())?)?;
        let idx = Tensor::<1, Int>::from_data(TensorData::new(idx, [h * m]), &pred.device());
        target.select(0, idx).reshape([h, m, 3])
    } else {
        target.unsqueeze::<3>().expand([h, m, 3])
    };
    Ok((pred - target).powi_scalar(2).sum_dim(2).sqrt().mean_dim(1).reshape([h]))
}

/// The PoseNet loss of one crop (batch 1): `pred_r [1, n, 4]`, `pred_t [1, n, 3]`,
/// `pred_c [1, n, 1]`, `points [1, n, 3]`, `model_points [m, 3]`, `target [m, 3]` (model points
/// in the ground-truth pose, camera frame). Returns (loss, per-point distances `[n]`).
pub fn posenet_loss(
    pred_r: Tensor<3>,
    pred_t: Tensor<3>,
    pred_c: Tensor<3>,
    points: Tensor<3>,
    model_points: Tensor<2>,
    target: Tensor<2>,
    w: f32,
    symmetric: bool,
) -> Result<(Tensor<1>, Tensor<1>)> {
    let [b, n, _] = pred_r.dims();
    let [m, _] = model_points.dims();
    if b != 1 {
        return Err(Error::InvalidArgument("the PoseNet loss takes one crop at a time".into()));
    }
    let rot = quaternion_to_matrix(pred_r.reshape([n, 4])); // [n, 3, 3]
    // pred[i, j] = R_i · M_j + p_i + t_i  →  M [m,3] · R_iᵀ
    let posed = model_points.unsqueeze::<3>().expand([n, m, 3]).matmul(rot.swap_dims(1, 2));
    let offset = (points + pred_t).reshape([n, 1, 3]);
    let pred = posed + offset;
    let dis = pose_distances(pred, target, symmetric)?;
    let c = pred_c.reshape([n]);
    let loss = (dis.clone() * c.clone() - c.log() * w).mean();
    Ok((loss, dis))
}

/// The refiner loss: distance of `R(q)·M + t` (`pred_r [1, 4]`, `pred_t [1, 3]`) to `target`
/// (`[m, 3]`, in the current estimate's object frame). Returns `[1]`.
pub fn refiner_loss(pred_r: Tensor<2>, pred_t: Tensor<2>, model_points: Tensor<2>, target: Tensor<2>, symmetric: bool) -> Result<Tensor<1>> {
    let [m, _] = model_points.dims();
    let rot = quaternion_to_matrix(pred_r); // [1, 3, 3]
    let pred = model_points.unsqueeze::<3>().matmul(rot.swap_dims(1, 2)) + pred_t.reshape([1, 1, 3]);
    let _ = m;
    pose_distances(pred, target, symmetric)
}

/// The confidence weight of the released code: 0.015, decayed (×0.3) once the mean distance
/// falls below the decay margin (0.016 m on LineMOD).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ConfidenceWeight {
    pub w: f32,
    pub decay_margin: f32,
    pub decay_rate: f32,
    pub decayed: bool,
}

impl Default for ConfidenceWeight {
    fn default() -> Self {
        Self { w: 0.015, decay_margin: 0.016, decay_rate: 0.3, decayed: false }
    }
}

impl ConfidenceWeight {
    /// Applies the one-time decay when `mean_distance` (m) is below the margin.
    pub fn update(&mut self, mean_distance: f32) {
        if !self.decayed && mean_distance < self.decay_margin {
            self.w *= self.decay_rate;
            self.decayed = true;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t2(v: Vec<f32>, s: [usize; 2], d: &Device) -> Tensor<2> {
        Tensor::from_data(TensorData::new(v, s), d)
    }
    fn t3(v: Vec<f32>, s: [usize; 3], d: &Device) -> Tensor<3> {
        Tensor::from_data(TensorData::new(v, s), d)
    }
    fn scalar(t: Tensor<1>) -> f32 {
        t.into_data().try_to_vec::<f32>().unwrap()[0]
    }

    #[test]
    fn rotation_matches_pose_module() {
        let d = Device::flex();
        let q = [0.9f32, 0.1, -0.3, 0.2];
        let r = quaternion_to_matrix(t2(q.to_vec(), [1, 4], &d)).into_data().try_to_vec::<f32>().unwrap();
        let want = crate::pose::quaternion_matrix(q.map(f64::from));
        for i in 0..9 {
            assert!((r[i] as f64 - want[i / 3][i % 3]).abs() < 1e-6);
        }
    }

    #[test]
    fn analytic_losses() {
        let d = Device::flex();
        let model = vec![0.1, 0.0, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0, 0.1, -0.1, 0.0, 0.0];
        let target = model.clone(); // identity pose at the origin
        // Two points: one exact, one translated by 3 cm; confidences 0.5 each.
        let pred_r = t3(vec![1.0, 0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0], [1, 2, 4], &d);
        let points = t3(vec![0.0; 6], [1, 2, 3], &d);
        let pred_t = t3(vec![0.0, 0.0, 0.0, 0.0, 0.0, 0.03], [1, 2, 3], &d);
        let pred_c = t3(vec![0.5, 0.5], [1, 2, 1], &d);
        let w = 0.015;
        let (loss, dis) = posenet_loss(pred_r, pred_t, pred_c, points, t2(model.clone(), [4, 3], &d), t2(target, [4, 3], &d), w, false).unwrap();
        let dis = dis.into_data().try_to_vec::<f32>().unwrap();
        assert!(dis[0].abs() < 1e-7 && (dis[1] - 0.03).abs() < 1e-6);
        let want = (0.5 * 0.03 - 2.0 * w * 0.5f32.ln()) / 2.0;
        assert!((scalar(loss) - want).abs() < 1e-6);
        // A 180° flip about z maps this symmetric-ish set {±x} onto itself: ADD-S sees it, ADD does not.
        let sym = vec![0.1, 0.0, 0.0, -0.1, 0.0, 0.0];
        let flip = t2(vec![0.0, 0.0, 0.0, 1.0], [1, 4], &d);
        let zero_t = t2(vec![0.0; 3], [1, 3], &d);
        let add = refiner_loss(flip.clone(), zero_t.clone(), t2(sym.clone(), [2, 3], &d), t2(sym.clone(), [2, 3], &d), false).unwrap();
        let adds = refiner_loss(flip, zero_t, t2(sym.clone(), [2, 3], &d), t2(sym, [2, 3], &d), true).unwrap();
        assert!((scalar(add) - 0.2).abs() < 1e-6);
        assert!(scalar(adds).abs() < 1e-7);
    }

    #[test]
    fn gradients_flow_to_predictions() {
        let d = Device::flex().autodiff();
        let model = t2(vec![0.1, 0.0, 0.0, 0.0, 0.1, 0.0], [2, 3], &d);
        let target = t2(vec![0.1, 0.0, 0.05, 0.0, 0.1, 0.05], [2, 3], &d);
        let pred_t = t2(vec![0.0, 0.0, 0.0], [1, 3], &d).require_grad();
        let loss = refiner_loss(t2(vec![1.0, 0.0, 0.0, 0.0], [1, 4], &d), pred_t.clone(), model, target, false).unwrap();
        let grads = loss.mean().backward();
        let g = pred_t.grad(&grads).unwrap().into_data().try_to_vec::<f32>().unwrap();
        // d/dt_z of mean ‖(0,0,t_z − 0.05)‖ = −1 at t_z = 0.
        assert!((g[2] + 1.0).abs() < 1e-5, "{g:?}");
    }
}
