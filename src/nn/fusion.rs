//! DenseFusion's per-point fusion of geometry and colour embedding (`PoseNetFeat` and
//! `PoseRefineNetFeat` of `lib/network.py`): 1×1 Conv1d layers with bias and ReLU.
//!
//! * `pointfeat_1 = [geo₁, emb₁]`, `pointfeat_2 = [geo₂, emb₂]` (in that order);
//! * PoseNet: `conv5`/`conv6` run on `pointfeat_2`, are averaged over the points and repeated,
//!   giving `[pointfeat_1, pointfeat_2, global]` per point (1408 channels in the reference);
//! * refiner: `conv5`/`conv6` run on `[pointfeat_1, pointfeat_2]` and only the averaged global
//!   vector is returned.
//!
//! The reference averages with `AvgPool1d(num_points)`; here the mean runs over the points
//! actually given, which is the same for the trained point count.

use super::ops::pointwise;
use burn::nn::conv::{Conv1d, Conv1dConfig};
use burn::prelude::*;
use burn::tensor::activation::relu;

/// Which input the global layers (`conv5`, `conv6`) see.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GlobalInput {
    /// `pointfeat_2` only (PoseNet).
    Second,
    /// `[pointfeat_1, pointfeat_2]` (refiner).
    Both,
}

/// The fusion layers (`feat.*` in both checkpoints).
#[derive(Module, Debug)]
pub struct PointFusion {
    pub conv1: Conv1d,
    pub conv2: Conv1d,
    pub e_conv1: Conv1d,
    pub e_conv2: Conv1d,
    pub conv5: Conv1d,
    pub conv6: Conv1d,
}

/// A 1×1 Conv1d with bias, the layer type of every point-wise MLP of the reference.
pub(crate) fn conv1x1(input: usize, output: usize, device: &Device) -> Conv1d {
    Conv1dConfig::new(input, output, 1).init(device)
}

/// Per-point feature maps of both fusion levels.
struct Levels {
    first: Tensor<3>,
    second: Tensor<3>,
}

impl PointFusion {
    /// `geometry`, `colour`, `global`: the widths of `(conv1, conv2)`, `(e_conv1, e_conv2)`,
    /// `(conv5, conv6)`; `embedding` the colour embedding's width.
    pub fn new(
        embedding: usize,
        geometry: [usize; 2],
        colour: [usize; 2],
        global: [usize; 2],
        input: GlobalInput,
        device: &Device,
    ) -> Self {
        let second = geometry[1] + colour[1];
        let conv5_in = match input {
            GlobalInput::Second => second,
            GlobalInput::Both => geometry[0] + colour[0] + second,
        };
        Self {
            conv1: conv1x1(3, geometry[0], device),
            conv2: conv1x1(geometry[0], geometry[1], device),
            e_conv1: conv1x1(embedding, colour[0], device),
            e_conv2: conv1x1(colour[0], colour[1], device),
            conv5: conv1x1(conv5_in, global[0], device),
            conv6: conv1x1(global[0], global[1], device),
        }
    }

    fn levels(&self, points: Tensor<3>, embedding: Tensor<3>) -> Levels {
        let x = relu(pointwise(&self.conv1, points));
        let e = relu(pointwise(&self.e_conv1, embedding));
        let first = Tensor::cat(vec![x.clone(), e.clone()], 1);
        let x = relu(pointwise(&self.conv2, x));
        let e = relu(pointwise(&self.e_conv2, e));
        let second = Tensor::cat(vec![x, e], 1);
        Levels { first, second }
    }

    fn global(&self, x: Tensor<3>) -> Tensor<3> {
        let x = relu(pointwise(&self.conv5, x));
        let x = relu(pointwise(&self.conv6, x));
        x.mean_dim(2)
    }

    /// PoseNet: `points [b, 3, n]`, `embedding [b, e, n]` → the fused features
    /// `[pointfeat_1, pointfeat_2, global]` in two parts: the per-point `[pointfeat_1,
    /// pointfeat_2]` (`[b, first + second, n]`) and the global vector `[b, global, 1]` that the
    /// reference repeats at every point. The layer after it takes them apart
    /// ([`pointwise_blocks`](super::ops::pointwise_blocks)), so the repeated block is never built.
    pub fn per_point(&self, points: Tensor<3>, embedding: Tensor<3>) -> (Tensor<3>, Tensor<3>) {
        let Levels { first, second } = self.levels(points, embedding);
        let global = self.global(second.clone());
        (Tensor::cat(vec![first, second], 1), global)
    }

    /// Refiner: `points [b, 3, n]`, `embedding [b, e, n]` → the averaged global vector `[b, global]`.
    pub fn pooled(&self, points: Tensor<3>, embedding: Tensor<3>) -> Tensor<2> {
        let Levels { first, second } = self.levels(points, embedding);
        let global = self.global(Tensor::cat(vec![first, second], 1));
        let [b, c, _] = global.dims();
        global.reshape([b, c])
    }

    /// Refiner: the colour side of [`PointFusion::pooled`] for one `embedding [b, e, n]`, which
    /// the iterations share (only the points move): `conv5`'s input is `[geo₁, emb₁, geo₂, emb₂]`,
    /// so its product splits into the geometry and colour blocks' products, and the colour part
    /// (with the bias) is computed once, `[b, global₀, n]`.
    pub fn pooled_colour(&self, embedding: Tensor<3>) -> Tensor<3> {
        let e1 = relu(pointwise(&self.e_conv1, embedding));
        let e2 = relu(pointwise(&self.e_conv2, e1.clone()));
        let [g1, c1, g2] = [self.conv1.weight.dims()[0], self.e_conv1.weight.dims()[0], self.conv2.weight.dims()[0]];
        let mut y = self.conv5_slice(g1, c1).matmul(e1) + self.conv5_slice(g1 + c1 + g2, e2.dims()[1]).matmul(e2);
        if let Some(bias) = &self.conv5.bias {
            y = y + bias.val().reshape([1, self.conv5.weight.dims()[0], 1]);
        }
        y
    }

    /// [`PointFusion::pooled`] given [`PointFusion::pooled_colour`] of its embedding (the same
    /// values up to float summation order).
    pub fn pooled_with(&self, points: Tensor<3>, colour: Tensor<3>) -> Tensor<2> {
        let x1 = relu(pointwise(&self.conv1, points));
        let x2 = relu(pointwise(&self.conv2, x1.clone()));
        let [g1, c1, g2] = [self.conv1.weight.dims()[0], self.e_conv1.weight.dims()[0], self.conv2.weight.dims()[0]];
        let x = self.conv5_slice(0, g1).matmul(x1) + self.conv5_slice(g1 + c1, g2).matmul(x2) + colour;
        let x = relu(pointwise(&self.conv6, relu(x)));
        let [b, c, _] = x.dims();
        x.mean_dim(2).reshape([b, c])
    }

    /// Input channels `offset..offset + width` of `conv5`'s weight, `[1, global₀, width]`.
    fn conv5_slice(&self, offset: usize, width: usize) -> Tensor<3> {
        let [out, input, _] = self.conv5.weight.dims();
        self.conv5.weight.val().reshape([1, out, input]).narrow(2, offset, width)
    }
}
