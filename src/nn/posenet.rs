//! PoseNet: DenseFusion's dense per-point pose regression, and MaskedFusion's variant with mask
//! features (`lib/network.py` of both repositories).
//!
//! Data flow for one crop of `n` points:
//! 1. the PSPNet maps the normalised crop to per-pixel log-probabilities, which are gathered at
//!    the `choose` pixels (`[b, e, n]`, the returned `embedding`);
//! 2. [`PointFusion`] fuses them with the points (`[b, 1408, n]` in the reference);
//! 3. MaskedFusion: the mask goes through a CNN (the **same** PSPNet in the released code, or a
//!    separate one, see [`MaskEncoder`]), is gathered with the same `choose`, appended after the
//!    fused channels, and mixed by the 1×1 `test` conv + ReLU back to the fused width;
//! 4. three heads (r, t, c) of 1×1 convs with ReLU, sigmoid on c; the object is selected last.

use super::config::{MaskEncoder, PoseNetConfig};
use super::fusion::{GlobalInput, PointFusion, conv1x1};
use super::ops::{Channels, pointwise, pointwise_blocks};
use super::psp::PspNet;
use super::reference::select_object;
use crate::error::{Error, Result};
use burn::nn::conv::Conv1d;
use burn::prelude::*;
use burn::tensor::activation::{relu, sigmoid};

/// The CNN output stride: crops must have sides divisible by it so that the embedding has the
/// crop's resolution and `choose` indexes it row-major.
pub const CNN_STRIDE: usize = 8;

/// Which mask pathway a [`PoseNet`] was built with (its config's [`MaskEncoder`], minus widths).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MaskMode {
    None,
    SharedCnn,
    Separate,
}

/// One head: `conv1 → ReLU → conv2 → ReLU → conv3 → ReLU → conv4`.
#[derive(Module, Debug)]
pub struct Head {
    pub conv1: Conv1d,
    pub conv2: Conv1d,
    pub conv3: Conv1d,
    pub conv4: Conv1d,
}

impl Head {
    fn new(input: usize, hidden: [usize; 3], output: usize, device: &Device) -> Self {
        Self {
            conv1: conv1x1(input, hidden[0], device),
            conv2: conv1x1(hidden[0], hidden[1], device),
            conv3: conv1x1(hidden[1], hidden[2], device),
            conv4: conv1x1(hidden[2], output, device),
        }
    }

    /// The head on the concatenation of `blocks` (`[b, in, n]` → `[b, out, n]`, see
    /// [`pointwise_blocks`]).
    fn forward_blocks(&self, blocks: Vec<Channels>) -> Tensor<3> {
        let x = relu(pointwise_blocks(&self.conv1, blocks));
        let x = relu(pointwise(&self.conv2, x));
        let x = relu(pointwise(&self.conv3, x));
        pointwise(&self.conv4, x)
    }
}

/// PoseNet outputs for the selected object, in the reference's layouts.
#[derive(Debug, Clone)]
pub struct PoseNetOutput {
    /// Per-point quaternion (w, x, y, z), **not normalised**: `[b, n, 4]`.
    pub rotation: Tensor<3>,
    /// Per-point translation offset (m); the candidate translation is `point + offset`: `[b, n, 3]`.
    pub translation: Tensor<3>,
    /// Per-point confidence (after sigmoid): `[b, n, 1]`.
    pub confidence: Tensor<3>,
    /// Gathered **image** embedding (log-probabilities) `[b, e, n]`; the refiner consumes it.
    pub embedding: Tensor<3>,
}

/// DenseFusion / MaskedFusion PoseNet.
///
/// Field names follow the checkpoint keys (`weights::reference_keys` maps the rest).
#[derive(Module, Debug)]
pub struct PoseNet {
    pub cnn: PspNet,
    /// The paper's separate mask encoder ([`MaskEncoder::Separate`]); `None` otherwise.
    pub mask_cnn: Option<PspNet>,
    pub feat: PointFusion,
    pub r: Head,
    pub t: Head,
    pub c: Head,
    /// MaskedFusion's fusion conv (`fused + mask` → `fused` channels); `None` for DenseFusion.
    pub test: Option<Conv1d>,
    #[module(skip)]
    pub mask_mode: MaskMode,
    pub num_objects: usize,
    pub cnn_in_channels: usize,
    pub mask_in_channels: usize,
}

impl PoseNet {
    /// Builds the network with lazily initialised (random) parameters; load weights before use.
    pub fn new(config: &PoseNetConfig, device: &Device) -> Result<Self> {
        config.validate()?;
        let embedding = config.cnn.embedding;
        let fused = config.fused_channels();
        let (mask_mode, mask_cnn, mask_in_channels) = match &config.mask {
            MaskEncoder::None => (MaskMode::None, None, 0),
            MaskEncoder::SharedCnn => (MaskMode::SharedCnn, None, config.cnn.in_channels),
            MaskEncoder::Separate(cnn) => (MaskMode::Separate, Some(PspNet::new(cnn, device)), cnn.in_channels),
        };
        let test = (mask_mode != MaskMode::None).then(|| conv1x1(fused + config.mask_channels(), fused, device));
        let objects = config.num_objects;
        Ok(Self {
            cnn: PspNet::new(&config.cnn, device),
            mask_cnn,
            feat: PointFusion::new(
                embedding,
                config.geometry,
                config.colour,
                config.global,
                GlobalInput::Second,
                device,
            ),
            r: Head::new(fused, config.head, 4 * objects, device),
            t: Head::new(fused, config.head, 3 * objects, device),
            c: Head::new(fused, config.head, objects, device),
            test,
            mask_mode,
            num_objects: objects,
            cnn_in_channels: config.cnn.in_channels,
            mask_in_channels,
        })
    }

    /// Whether this network expects a mask input.
    pub fn uses_mask(&self) -> bool {
        self.mask_mode != MaskMode::None
    }

    /// Runs the network.
    ///
    /// * `image`: normalised crop `[b, 3, h, w]` (`reference::normalize_rgb`), sides multiples of 8;
    /// * `mask`: MaskedFusion only, `[b, c, h, w]` of 0/255 (`reference::mask_planes`);
    /// * `points`: `[b, n, 3]` (m, camera frame); `choose`: `[b, n]` row-major crop pixel indices;
    /// * `obj`: `[b]` 0-based object indices.
    ///
    /// Shapes are checked here; index *values* (choose < h·w, obj < objects) are the caller's
    /// contract (the estimate API checks them on the host, where they come from).
    pub fn forward(
        &self,
        image: Tensor<4>,
        mask: Option<Tensor<4>>,
        points: Tensor<3>,
        choose: Tensor<2, Int>,
        obj: Tensor<1, Int>,
    ) -> Result<PoseNetOutput> {
        let [b, c, h, w] = image.dims();
        let [pb, n, three] = points.dims();
        let [cb, cn] = choose.dims();
        let [ob] = obj.dims();
        if c != self.cnn_in_channels || h == 0 || w == 0 || h % CNN_STRIDE != 0 || w % CNN_STRIDE != 0 {
            return Err(Error::SizeMismatch(format!(
                "PoseNet image must be [b, {}, h, w] with h, w positive multiples of {CNN_STRIDE}, got {:?}",
                self.cnn_in_channels,
                [b, c, h, w]
            )));
        }
        if pb != b || three != 3 || n == 0 || [cb, cn] != [b, n] || ob != b {
            return Err(Error::SizeMismatch(format!(
                "PoseNet inputs disagree: image batch {b}, points {:?}, choose {:?}, obj {:?}",
                [pb, n, three],
                [cb, cn],
                [ob]
            )));
        }
        let mask = match (self.mask_mode, mask) {
            (MaskMode::None, None) => None,
            (MaskMode::None, Some(_)) => {
                return Err(Error::InvalidArgument("this PoseNet (DenseFusion) takes no mask".into()));
            }
            (_, None) => {
                return Err(Error::InvalidArgument("this PoseNet (MaskedFusion) needs a mask".into()));
            }
            (_, Some(mask)) => {
                let dims = mask.dims();
                if dims != [b, self.mask_in_channels, h, w] {
                    return Err(Error::SizeMismatch(format!(
                        "PoseNet mask must be {:?}, got {dims:?}",
                        [b, self.mask_in_channels, h, w]
                    )));
                }
                Some(mask)
            }
        };

        // The released MaskedFusion runs the mask through the image CNN: one batch of 2b crops
        // computes both maps (the same per-crop computation as two passes, with less per-layer
        // overhead: ~15 % faster on flex).
        // Both CNNs are evaluated at the `choose` pixels only (`PspNet::forward_at`): the
        // reference's full maps followed by `torch.gather`, without the unused pixels.
        let (embedding, mask_embedding) = match (mask, &self.mask_cnn) {
            (Some(mask), None) => {
                let both = self.cnn.forward_at(Tensor::cat(vec![image, mask], 0), Tensor::cat(vec![choose.clone(), choose], 0));
                (both.clone().narrow(0, 0, b), Some(both.narrow(0, b, b)))
            }
            (Some(mask), Some(mask_cnn)) => (self.cnn.forward_at(image, choose.clone()), Some(mask_cnn.forward_at(mask, choose))),
            (None, _) => (self.cnn.forward_at(image, choose), None),
        };
        // The fused features [pointfeat_1, pointfeat_2, global] repeat the global vector at every
        // point; the next layer (`test`, or the heads' first layer in DenseFusion) takes it as
        // one column (`pointwise_blocks`).
        let (local, global) = self.feat.per_point(points.swap_dims(1, 2), embedding.clone());
        let fused = match (mask_embedding, &self.test) {
            (Some(mask_embedding), Some(test)) => vec![Channels::PerPoint(relu(pointwise_blocks(
                test,
                vec![Channels::PerPoint(local), Channels::Shared(global), Channels::PerPoint(mask_embedding)],
            )))],
            _ => vec![Channels::PerPoint(local), Channels::Shared(global)],
        };

        let rotation = self.r.forward_blocks(fused.clone());
        let translation = self.t.forward_blocks(fused.clone());
        let confidence = sigmoid(self.c.forward_blocks(fused));
        Ok(PoseNetOutput {
            rotation: select_object(rotation, obj.clone(), 4).swap_dims(1, 2),
            translation: select_object(translation, obj.clone(), 3).swap_dims(1, 2),
            confidence: select_object(confidence, obj, 1).swap_dims(1, 2),
            embedding,
        })
    }
}

