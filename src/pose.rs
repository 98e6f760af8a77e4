//! Rigid poses `x_cam = R·x_model + t` (metres) and quaternions in the **(w, x, y, z)** order of
//! the reference code's `lib/transformations.py`.
//!
//! [`quaternion_matrix`] and [`quaternion_from_matrix`] reproduce that module's semantics exactly
//! (the refiner's pose composition in the released evaluation depends on them): the
//! `2/‖q‖²`-scaled outer-product form, and the trace branch of `isprecise=True` followed by the
//! canonical sign flip `w ≥ 0`.

use crate::error::{Error, Result};
use glam::{DMat3, DVec3};
use serde::{Deserialize, Serialize};

/// Quaternions with squared norm below this are treated as zero (the reference's `4·ε`).
const QUATERNION_EPS: f64 = f64::EPSILON * 4.0;

/// Eigenvalues and unit eigenvectors (the columns of the second matrix) of a symmetric N×N
/// matrix, by cyclic Jacobi rotations; `None` for a non-finite matrix.
pub(crate) fn symmetric_eigen<const N: usize>(mut a: [[f64; N]; N]) -> Option<([f64; N], [[f64; N]; N])> {
    if a.iter().flatten().any(|v| !v.is_finite()) {
        return None;
    }
    let mut v = [[0.0; N]; N];
    for (i, row) in v.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    for _sweep in 0..50 {
        let off: f64 = (0..N).flat_map(|i| (0..N).filter(move |&j| j != i).map(move |j| (i, j))).map(|(i, j)| a[i][j] * a[i][j]).sum();
        if off < 1e-30 {
            break;
        }
        for p in 0..N {
            for q in p + 1..N {
                if a[p][q].abs() < 1e-300 {
                    continue;
                }
                let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
                // signum(0) is 1: a zero angle still rotates by 45°, which zeroes a[p][q].
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for row in a.iter_mut() {
                    let (akp, akq) = (row[p], row[q]);
                    row[p] = c * akp - s * akq;
                    row[q] = s * akp + c * akq;
                }
                let (rp, rq) = (a[p], a[q]);
                for k in 0..N {
                    a[p][k] = c * rp[k] - s * rq[k];
                    a[q][k] = s * rp[k] + c * rq[k];
                }
                for row in v.iter_mut() {
                    let (vp, vq) = (row[p], row[q]);
                    row[p] = c * vp - s * vq;
                    row[q] = s * vp + c * vq;
                }
            }
        }
    }
    Some((std::array::from_fn(|i| a[i][i]), v))
}

/// Unit eigenvector of the largest eigenvalue of a symmetric 4×4 matrix, sign chosen so that its
/// first component is ≥ 0; `None` for a non-finite matrix.
pub(crate) fn top_eigenvector(a: [[f64; 4]; 4]) -> Option<[f64; 4]> {
    let (values, v) = symmetric_eigen(a)?;
    let best = (0..4).max_by(|&i, &j| values[i].total_cmp(&values[j]))?;
    let q = [v[0][best], v[1][best], v[2][best], v[3][best]];
    let norm = q.iter().map(|x| x * x).sum::<f64>().sqrt();
    (norm > 0.0 && norm.is_finite()).then(|| {
        let s = if q[0] < 0.0 { -1.0 } else { 1.0 } / norm;
        q.map(|x| x * s)
    })
}

/// The weighted mean rotation of quaternions (w, x, y, z) (Markley et al. 2007, "Averaging
/// Quaternions"): the unit eigenvector of `Σ wᵢ q̂ᵢ q̂ᵢᵀ` (q̂ᵢ = qᵢ/‖qᵢ‖) with the largest
/// eigenvalue, the rotation that minimises `Σ wᵢ ‖R(q) − R(qᵢ)‖²_F`. A quaternion and its negative
/// count alike; the result has `w ≥ 0`. `None` when the lengths differ, a weight is negative or
/// not finite, the weights sum to zero, or a quaternion is zero or not finite.
pub fn quaternion_mean(quaternions: &[[f64; 4]], weights: &[f64]) -> Option<[f64; 4]> {
    if quaternions.len() != weights.len() || weights.iter().any(|w| !w.is_finite() || *w < 0.0) {
        return None;
    }
    if !(weights.iter().sum::<f64>() > 0.0) {
        return None;
    }
    let mut m = [[0.0f64; 4]; 4];
    for (q, &w) in quaternions.iter().zip(weights) {
        let n2 = q.iter().map(|v| v * v).sum::<f64>();
        if !(n2 >= QUATERNION_EPS) || !n2.is_finite() {
            return None;
        }
        for i in 0..4 {
            for j in 0..4 {
                m[i][j] += w * q[i] * q[j] / n2;
            }
        }
    }
    top_eigenvector(m)
}

/// Row-major 3×3 rotation matrix of a quaternion (w, x, y, z); need not be normalised.
/// A (near-)zero quaternion gives the identity, as in the reference.
pub fn quaternion_matrix(q: [f64; 4]) -> [[f64; 3]; 3] {
    let n = q.iter().map(|v| v * v).sum::<f64>();
    if n < QUATERNION_EPS {
        return [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    }
    let s = (2.0 / n).sqrt();
    let q = q.map(|v| v * s);
    let o = |i: usize, j: usize| q[i] * q[j];
    [
        [1.0 - o(2, 2) - o(3, 3), o(1, 2) - o(3, 0), o(1, 3) + o(2, 0)],
        [o(1, 2) + o(3, 0), 1.0 - o(1, 1) - o(3, 3), o(2, 3) - o(1, 0)],
        [o(1, 3) - o(2, 0), o(2, 3) + o(1, 0), 1.0 - o(1, 1) - o(2, 2)],
    ]
}

/// Quaternion (w, x, y, z) of a row-major rotation matrix, as the reference's
/// `quaternion_from_matrix(M, isprecise=True)` on the homogeneous 4×4 `[R|t]` (so `M[3][3] = 1`):
/// the trace branch when `trace(M) > M[3][3]`, else the largest-diagonal branch; then the sign is
/// flipped so that `w ≥ 0`.
pub fn quaternion_from_matrix(m: [[f64; 3]; 3]) -> [f64; 4] {
    let m33 = 1.0;
    let t = m[0][0] + m[1][1] + m[2][2] + m33;
    let (mut q, t) = if t > m33 {
        ([t, m[2][1] - m[1][2], m[0][2] - m[2][0], m[1][0] - m[0][1]], t)
    } else {
        let (mut i, mut j, mut k) = (0, 1, 2);
        if m[1][1] > m[0][0] {
            (i, j, k) = (1, 2, 0);
        }
        if m[2][2] > m[i][i] {
            (i, j, k) = (2, 0, 1);
        }
        let t = m[i][i] - (m[j][j] + m[k][k]) + m33;
        let mut v = [0.0; 4]; // (x, y, z, w) as indexed by the reference before its reorder
        v[i] = t;
        v[j] = m[i][j] + m[j][i];
        v[k] = m[k][i] + m[i][k];
        v[3] = m[k][j] - m[j][k];
        ([v[3], v[0], v[1], v[2]], t)
    };
    let s = 0.5 / (t * m33).sqrt();
    for v in &mut q {
        *v *= s;
    }
    if q[0] < 0.0 {
        q = q.map(|v| -v);
    }
    q
}

/// A rigid transform from the object (model) frame to the camera frame: `x_cam = R·x_model + t`.
/// Translation in metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Row-major rotation matrix.
    pub rotation: [[f64; 3]; 3],
    /// Translation, metres.
    pub translation: [f64; 3],
}

impl Default for Pose {
    fn default() -> Self {
        Self::IDENTITY
    }
}

impl Pose {
    pub const IDENTITY: Pose = Pose {
        rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        translation: [0.0; 3],
    };

    /// From a quaternion (w, x, y, z; normalised by [`quaternion_matrix`]) and a translation.
    pub fn from_quaternion(q: [f64; 4], t: [f64; 3]) -> Result<Self> {
        if q.iter().chain(t.iter()).any(|v| !v.is_finite()) {
            return Err(Error::InvalidPose("quaternion or translation is not finite".into()));
        }
        if q.iter().map(|v| v * v).sum::<f64>() < QUATERNION_EPS {
            return Err(Error::InvalidPose("zero quaternion".into()));
        }
        Ok(Self { rotation: quaternion_matrix(q), translation: t })
    }

    /// From a row-major rotation and a translation; the rotation must be orthonormal with
    /// determinant +1 to 1e-2: annotated rotations are not exactly orthonormal (LM-O's deviate by up to 2e-3).
    /// The matrix is kept as given, as the reference metrics use it.
    pub fn from_rotation(rotation: [[f64; 3]; 3], translation: [f64; 3]) -> Result<Self> {
        let pose = Self { rotation, translation };
        if rotation.iter().flatten().chain(translation.iter()).any(|v| !v.is_finite()) {
            return Err(Error::InvalidPose("rotation or translation is not finite".into()));
        }
        let r = pose.mat3();
        let err = (r * r.transpose() - DMat3::IDENTITY).to_cols_array().iter().fold(0.0f64, |a, v| a.max(v.abs()));
        if err > 1e-2 || (r.determinant() - 1.0).abs() > 1e-2 {
            return Err(Error::InvalidPose(format!("not a rotation matrix (orthogonality error {err:.2e})")));
        }
        Ok(pose)
    }

    /// The canonical quaternion (w, x, y, z) with w ≥ 0.
    pub fn quaternion(&self) -> [f64; 4] {
        quaternion_from_matrix(self.rotation)
    }

    /// The rotation as a glam matrix.
    pub fn mat3(&self) -> DMat3 {
        DMat3::from_cols_array_2d(&self.rotation).transpose()
    }

    /// `self ∘ other`: first `other`, then `self` (the 4×4 product `[R|t]·[R₂|t₂]`).
    pub fn compose(&self, other: &Pose) -> Pose {
        let r = self.mat3() * other.mat3();
        let t = self.mat3() * DVec3::from_array(other.translation) + DVec3::from_array(self.translation);
        Pose { rotation: r.transpose().to_cols_array_2d(), translation: t.to_array() }
    }

    /// The inverse transform (camera → model).
    pub fn inverse(&self) -> Pose {
        let rt = self.mat3().transpose();
        let t = -(rt * DVec3::from_array(self.translation));
        Pose { rotation: rt.transpose().to_cols_array_2d(), translation: t.to_array() }
    }

    /// Applies the pose to a model-frame point.
    pub fn transform_point(&self, p: [f64; 3]) -> [f64; 3] {
        (self.mat3() * DVec3::from_array(p) + DVec3::from_array(self.translation)).to_array()
    }

    /// Column-major 4×4 model matrix (OpenCV camera frame), as WebGL and three.js expect.
    pub fn to_column_major(&self) -> [f64; 16] {
        let r = &self.rotation;
        let t = &self.translation;
        [
            r[0][0], r[1][0], r[2][0], 0.0, r[0][1], r[1][1], r[2][1], 0.0, r[0][2], r[1][2], r[2][2], 0.0, t[0], t[1],
            t[2], 1.0,
        ]
    }

    /// Column-major 4×4 model matrix in the **GL camera frame** (y up, looking down −z), i.e.
    /// `diag(1, −1, −1, 1)·M`: what a three.js object under a camera at the origin needs.
    pub fn to_gl_column_major(&self) -> [f64; 16] {
        let mut m = self.to_column_major();
        for c in 0..4 {
            m[c * 4 + 1] = -m[c * 4 + 1];
            m[c * 4 + 2] = -m[c * 4 + 2];
        }
        m
    }

    /// Rotation angle (radians) between two poses' rotations.
    pub fn rotation_angle_to(&self, other: &Pose) -> f64 {
        let d = self.mat3().transpose() * other.mat3();
        (((d.x_axis.x + d.y_axis.y + d.z_axis.z) - 1.0) / 2.0).clamp(-1.0, 1.0).acos()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: &[f64], b: &[f64], tol: f64) -> bool {
        a.iter().zip(b).all(|(x, y)| (x - y).abs() <= tol)
    }

    /// Unit quaternion (w, x, y, z) of `angle` (rad) about the unit `axis`, by glam.
    fn axis_angle(axis: [f64; 3], angle: f64) -> [f64; 4] {
        wxyz(glam::DQuat::from_axis_angle(DVec3::from(axis), angle))
    }

    fn wxyz(q: glam::DQuat) -> [f64; 4] {
        [q.w, q.x, q.y, q.z]
    }

    fn frobenius2(a: [[f64; 3]; 3], b: [[f64; 3]; 3]) -> f64 {
        (0..3).flat_map(|i| (0..3).map(move |j| (i, j))).map(|(i, j)| (a[i][j] - b[i][j]).powi(2)).sum()
    }

    #[test]
    fn quaternion_mean_of_symmetric_spreads_is_their_centre_whatever_the_signs() {
        let centre = axis_angle([0.0, 0.6, 0.8], 2.5);
        let axes = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        // ±20° about three axes around `centre`, each pair equally weighted; half given as −q and
        // scaled (the mean normalises and is sign-free).
        let mut qs = Vec::new();
        let mut ws = Vec::new();
        for (k, axis) in axes.iter().enumerate() {
            for (j, angle) in [0.35f64, -0.35].iter().enumerate() {
                let q = wxyz(glam::DQuat::from_xyzw(centre[1], centre[2], centre[3], centre[0]) * glam::DQuat::from_axis_angle(DVec3::from(*axis), *angle));
                let sign = if (k + j) % 2 == 0 { 1.0 } else { -3.0 };
                qs.push(q.map(|v| v * sign));
                ws.push(1.0 + k as f64);
            }
        }
        let mean = quaternion_mean(&qs, &ws).unwrap();
        assert!(close(&mean, &centre, 1e-12), "{mean:?} vs {centre:?}");
        assert!(mean[0] >= 0.0);
    }

    #[test]
    fn quaternion_mean_minimises_the_weighted_chordal_distance() {
        // Two rotations about one axis, 0 and 100°, weights 3 : 1. The mean lies on that axis; a
        // brute-force search of Σ wᵢ ‖R(φ) − Rᵢ‖²_F over φ is the independent truth.
        let axis = [0.0, 0.0, 1.0];
        let (a, b) = (axis_angle(axis, 0.0), axis_angle(axis, 100f64.to_radians()));
        let (wa, wb) = (3.0, 1.0);
        let mean = quaternion_mean(&[a, b], &[wa, wb]).unwrap();
        let cost = |q: [f64; 4]| {
            let r = quaternion_matrix(q);
            wa * frobenius2(r, quaternion_matrix(a)) + wb * frobenius2(r, quaternion_matrix(b))
        };
        let (best_phi, _) = (0..=100_000)
            .map(|i| 100f64.to_radians() * i as f64 / 100_000.0)
            .map(|phi| (phi, cost(axis_angle(axis, phi))))
            .min_by(|x, y| x.1.total_cmp(&y.1))
            .unwrap();
        let got = 2.0 * mean[3].atan2(mean[0]);
        assert!((got - best_phi).abs() < 1e-4, "mean at {got} rad, brute force {best_phi} rad");
        // Closer to the heavier one than the midpoint, and no other rotation does better.
        assert!(got < 50f64.to_radians());
        for probe in [axis_angle([1.0, 0.0, 0.0], 0.1), axis_angle(axis, got + 0.01), axis_angle(axis, got - 0.01)] {
            assert!(cost(probe) > cost(mean));
        }
        // One quaternion is its own mean (up to sign).
        let q = axis_angle([0.0, 1.0, 0.0], 3.0);
        assert!(close(&quaternion_mean(&[q.map(|v| -v)], &[0.2]).unwrap(), &q, 1e-12));
    }

    #[test]
    fn quaternion_mean_rejects_what_has_no_mean() {
        let q = [1.0, 0.0, 0.0, 0.0];
        assert_eq!(quaternion_mean(&[], &[]), None);
        assert_eq!(quaternion_mean(&[q], &[]), None);
        assert_eq!(quaternion_mean(&[q, q], &[0.0, 0.0]), None);
        assert_eq!(quaternion_mean(&[q, q], &[1.0, -0.5]), None);
        assert_eq!(quaternion_mean(&[q], &[f64::NAN]), None);
        assert_eq!(quaternion_mean(&[q, [0.0; 4]], &[1.0, 1.0]), None);
        assert_eq!(quaternion_mean(&[q, [f64::INFINITY, 0.0, 0.0, 0.0]], &[1.0, 1.0]), None);
        // A zero weight simply does not count.
        assert!(close(&quaternion_mean(&[q, [0.0, 1.0, 0.0, 0.0]], &[1.0, 0.0]).unwrap(), &q, 1e-12));
    }

    #[test]
    fn quaternion_round_trip_all_branches() {
        // Cover the trace branch and each largest-diagonal branch (angles near π about each axis).
        let qs = [
            [0.9, 0.1, -0.3, 0.2],
            [0.05, 0.99, 0.1, -0.05],
            [0.02, 0.1, 0.98, 0.1],
            [0.01, -0.05, 0.1, 0.99],
            [-0.7, 0.1, 0.5, 0.3],
        ];
        for q in qs {
            let n = q.iter().map(|v: &f64| v * v).sum::<f64>().sqrt();
            let mut qn = q.map(|v| v / n);
            if qn[0] < 0.0 {
                qn = qn.map(|v| -v);
            }
            let back = quaternion_from_matrix(quaternion_matrix(q));
            assert!(close(&back, &qn, 1e-12), "{back:?} vs {qn:?}");
            assert!(back[0] >= 0.0);
        }
    }

    #[test]
    fn matrix_is_rotation_and_acts_on_columns() {
        // 90° about z: x axis goes to y axis.
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let r = quaternion_matrix([h, 0.0, 0.0, h]);
        let p = Pose { rotation: r, translation: [0.0; 3] };
        assert!(close(&p.transform_point([1.0, 0.0, 0.0]), &[0.0, 1.0, 0.0], 1e-12));
        assert!(Pose::from_rotation(r, [0.0; 3]).is_ok());
        assert_eq!(quaternion_matrix([0.0; 4]), Pose::IDENTITY.rotation);
    }

    #[test]
    fn compose_and_inverse() {
        let a = Pose::from_quaternion([0.9, 0.1, -0.3, 0.2], [0.1, -0.2, 0.7]).unwrap();
        let b = Pose::from_quaternion([0.3, 0.8, 0.1, -0.2], [-0.05, 0.02, 0.1]).unwrap();
        let x = [0.03, -0.01, 0.02];
        let ab = a.compose(&b);
        assert!(close(&ab.transform_point(x), &a.transform_point(b.transform_point(x)), 1e-12));
        let id = a.compose(&a.inverse());
        assert!(close(&id.transform_point(x), &x, 1e-12));
        assert!(a.rotation_angle_to(&a) < 1e-6);
    }

    #[test]
    fn gl_matrix_flips_y_and_z() {
        let a = Pose::from_quaternion([0.9, 0.1, -0.3, 0.2], [0.1, -0.2, 0.7]).unwrap();
        let m = a.to_gl_column_major();
        let x = a.transform_point([0.01, 0.02, 0.03]);
        let p = [0.01, 0.02, 0.03, 1.0];
        let y = |r: usize| (0..4).map(|c| m[c * 4 + r] * p[c]).sum::<f64>();
        assert!(close(&[y(0), y(1), y(2)], &[x[0], -x[1], -x[2]], 1e-12));
    }

    #[test]
    fn rejects_bad_poses() {
        assert!(Pose::from_quaternion([0.0; 4], [0.0; 3]).is_err());
        assert!(Pose::from_quaternion([f64::NAN, 0.0, 0.0, 1.0], [0.0; 3]).is_err());
        assert!(Pose::from_rotation([[2.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], [0.0; 3]).is_err());
        assert!(Pose::from_rotation([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]], [0.0; 3]).is_err());
    }
}
