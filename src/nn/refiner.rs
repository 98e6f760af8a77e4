//! PoseRefineNet (DenseFusion's iterative refiner, unchanged in MaskedFusion): the points moved
//! into the current estimate's object frame plus the PoseNet's gathered embedding → one pose
//! correction per crop.
//!
//! Layout as in `lib/network.py`: [`PointFusion`] in pooled mode (conv5 on
//! `[pointfeat_1, pointfeat_2]`), then two Linear heads `global → h₁ → h₂ → objects·k` with ReLU,
//! object selected last.

use super::config::RefinerConfig;
use super::fusion::{GlobalInput, PointFusion};
use super::reference::select_object_vector;
use crate::error::{Error, Result};
use burn::nn::{Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::relu;

/// One Linear head: `conv1 → ReLU → conv2 → ReLU → conv3` (the reference names them `conv*`).
#[derive(Module, Debug)]
pub struct LinearHead {
    pub conv1: Linear,
    pub conv2: Linear,
    pub conv3: Linear,
}

impl LinearHead {
    fn new(input: usize, hidden: [usize; 2], output: usize, device: &Device) -> Self {
        Self {
            conv1: LinearConfig::new(input, hidden[0]).init(device),
            conv2: LinearConfig::new(hidden[0], hidden[1]).init(device),
            conv3: LinearConfig::new(hidden[1], output).init(device),
        }
    }

    fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let x = relu(self.conv1.forward(x));
        let x = relu(self.conv2.forward(x));
        self.conv3.forward(x)
    }
}

/// Refiner outputs for the selected object.
#[derive(Debug, Clone)]
pub struct RefinerOutput {
    /// Quaternion correction (w, x, y, z), **not normalised**: `[b, 4]`.
    pub rotation: Tensor<2>,
    /// Translation correction (m, in the current estimate's object frame): `[b, 3]`.
    pub translation: Tensor<2>,
}

/// DenseFusion's `PoseRefineNet`.
#[derive(Module, Debug)]
pub struct PoseRefineNet {
    pub feat: PointFusion,
    pub r: LinearHead,
    pub t: LinearHead,
    pub num_objects: usize,
    pub embedding: usize,
}

impl PoseRefineNet {
    /// Builds the network with lazily initialised (random) parameters; load weights before use.
    pub fn new(config: &RefinerConfig, device: &Device) -> Result<Self> {
        config.validate()?;
        let objects = config.num_objects;
        let global = config.global[1];
        Ok(Self {
            feat: PointFusion::new(
                config.embedding,
                config.geometry,
                config.colour,
                config.global,
                GlobalInput::Both,
                device,
            ),
            r: LinearHead::new(global, config.head, 4 * objects, device),
            t: LinearHead::new(global, config.head, 3 * objects, device),
            num_objects: objects,
            embedding: config.embedding,
        })
    }

    /// `points [b, n, 3]` (in the current estimate's object frame), `embedding [b, e, n]` (the
    /// PoseNet's), `obj [b]` → the pose correction. Shapes are checked; `obj` values are the
    /// caller's contract.
    pub fn forward(&self, points: Tensor<3>, embedding: Tensor<3>, obj: Tensor<1, Int>) -> Result<RefinerOutput> {
        let colour = self.colour(embedding)?;
        self.forward_with(points, &colour, obj)
    }

    /// The embedding's share of every iteration ([`PointFusion::pooled_colour`]), for
    /// [`PoseRefineNet::forward_with`]: the estimate loop computes it once per crop.
    pub fn colour(&self, embedding: Tensor<3>) -> Result<RefinerColour> {
        let [b, e, n] = embedding.dims();
        if e != self.embedding || n == 0 {
            return Err(Error::SizeMismatch(format!(
                "refiner embedding must be [b, {}, n] with n > 0, got {:?}",
                self.embedding,
                [b, e, n]
            )));
        }
        Ok(RefinerColour { conv5: self.feat.pooled_colour(embedding), batch: b, points: n })
    }

    /// [`PoseRefineNet::forward`] with the embedding's share computed beforehand.
    pub fn forward_with(&self, points: Tensor<3>, colour: &RefinerColour, obj: Tensor<1, Int>) -> Result<RefinerOutput> {
        let [b, n, three] = points.dims();
        let [ob] = obj.dims();
        if three != 3 || n == 0 || [b, n] != [colour.batch, colour.points] || ob != b {
            return Err(Error::SizeMismatch(format!(
                "refiner inputs disagree: points {:?}, embedding [{}, {}, {}] (expected [{b}, {}, {n}]), obj {:?}",
                [b, n, three],
                colour.batch,
                self.embedding,
                colour.points,
                self.embedding,
                [ob]
            )));
        }
        let global = self.feat.pooled_with(points.swap_dims(1, 2), colour.conv5.clone());
        let rotation = self.r.forward(global.clone());
        let translation = self.t.forward(global);
        Ok(RefinerOutput {
            rotation: select_object_vector(rotation, obj.clone(), 4),
            translation: select_object_vector(translation, obj, 3),
        })
    }
}

/// [`PoseRefineNet::colour`]: `conv5`'s colour-block product plus its bias, `[b, global₀, n]`.
#[derive(Debug, Clone)]
pub struct RefinerColour {
    conv5: Tensor<3>,
    batch: usize,
    points: usize,
}
