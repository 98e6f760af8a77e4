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

    /// The same network with the last layer of both heads zeroed and the rotation head's bias set
    /// to the identity quaternion (1, 0, 0, 0) for every object: it then returns "no correction"
    /// for any input, so refining with it leaves the pose as it is. A start for training (the
    /// refiner's job is a residual; a random start first rotates every estimate away from
    /// PoseNet's): the zeroed layers' inputs are not zero, so their gradients are not either, and
    /// the earlier layers get gradients as soon as those layers move.
    pub fn with_identity_output(mut self) -> Self {
        fn zeroed(layer: &mut Linear, bias: Tensor<1>) {
            let weight = layer.weight.val();
            layer.weight = burn::module::Param::from_tensor(weight.zeros_like());
            layer.bias = Some(burn::module::Param::from_tensor(bias));
        }
        let device = self.r.conv3.weight.val().device();
        let identity: Vec<f32> = (0..self.num_objects).flat_map(|_| [1.0, 0.0, 0.0, 0.0]).collect();
        zeroed(&mut self.r.conv3, Tensor::from_data(TensorData::new(identity, [4 * self.num_objects]), &device));
        zeroed(&mut self.t.conv3, Tensor::zeros([3 * self.num_objects], &device));
        self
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::NetConfig;

    #[test]
    fn identity_output_returns_no_correction_for_every_object() {
        let device = Device::flex();
        let mut config = NetConfig::lite().refiner;
        config.num_objects = 3;
        let refiner = PoseRefineNet::new(&config, &device).unwrap();
        let n = 40;
        let points = Tensor::<3>::random([3, n, 3], burn::tensor::Distribution::Uniform(-0.1, 0.1), &device);
        let embedding = Tensor::<3>::random([3, config.embedding, n], burn::tensor::Distribution::Uniform(-1.0, 1.0), &device);
        let obj = Tensor::<1, Int>::from_data(TensorData::new(vec![0i64, 1, 2], [3]), &device);
        let values = |t: Tensor<2>| t.into_data().try_to_vec::<f32>().unwrap();
        // A random refiner corrects: its rotation is no identity.
        let random = refiner.forward(points.clone(), embedding.clone(), obj.clone()).unwrap();
        assert!(values(random.rotation).chunks(4).all(|q| q[1..].iter().any(|v| v.abs() > 1e-4)));
        let identity = refiner.with_identity_output().forward(points, embedding, obj).unwrap();
        assert_eq!(values(identity.rotation), [1.0, 0.0, 0.0, 0.0].repeat(3));
        assert_eq!(values(identity.translation), vec![0.0; 9]);
    }
}
