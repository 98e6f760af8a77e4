//! Network sizes as data: one serialisable [`NetConfig`] with the [`NetConfig::reference`] preset
//! (the released MaskedFusion / DenseFusion widths, loads their checkpoints) and the
//! [`NetConfig::lite`] preset (same architecture, smaller widths, for a browser on CPU).
//!
//! Every width of every network is a field, so a preset is a value and never a code path.

use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};

/// Bounds that keep a config (e.g. read from a hostile model file) from asking for unbounded
/// activations at the first forward pass.
pub const MAX_POINTS: usize = 10_000;
pub const MAX_PYRAMID_SIZE: usize = 64;
pub const MAX_INPUT_SIDE: usize = 1024;

/// Widths of the PSPNet colour CNN (dilated ResNet-18 backbone, pyramid pooling, three ×2
/// upsampling blocks, 1×1 projection to the embedding).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct CnnConfig {
    /// Input channels: 3 for the image (and the reference's shared mask pass), 1 for the
    /// paper's separate mask encoder.
    pub in_channels: usize,
    /// Output channels of ResNet-18's `layer1..layer4`; the 7×7 stem has `layers[0]`.
    pub layers: [usize; 4],
    /// Pyramid pooling output sizes (the reference's `(1, 2, 3, 6)`).
    pub pyramid_sizes: Vec<usize>,
    /// Output channels of the pyramid bottleneck (1×1 conv + ReLU).
    pub bottleneck: usize,
    /// Output channels of the three upsampling blocks `up_1`, `up_2`, `up_3`.
    pub up: [usize; 3],
    /// Channels of the per-pixel embedding (log-probabilities after the final 1×1 conv).
    pub embedding: usize,
}

/// How the MaskedFusion mask enters the PoseNet.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum MaskEncoder {
    /// DenseFusion: no mask input at all.
    None,
    /// The released MaskedFusion code: the mask (3 identical channels, 0/255) goes through the
    /// *same* CNN (same weights) as the image. Its embedding has the image embedding's width.
    SharedCnn,
    /// The paper's description: a separate CNN (own weights, here 1 input channel) encodes the
    /// mask. No reference checkpoint exists for it.
    Separate(CnnConfig),
}

/// PoseNet sizes (PointNet-style fusion of points, colour embedding and mask embedding).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct PoseNetConfig {
    /// The colour CNN.
    pub cnn: CnnConfig,
    /// How the mask is encoded (DenseFusion: [`MaskEncoder::None`]).
    pub mask: MaskEncoder,
    /// Number of objects (heads output `4·num_objects`, `3·num_objects`, `num_objects` channels).
    pub num_objects: usize,
    /// Points per crop the network was trained with (the reference's `num_points`). The global
    /// feature averages over the points actually given.
    pub num_points: usize,
    /// Geometry branch widths (`feat.conv1`, `feat.conv2`).
    pub geometry: [usize; 2],
    /// Embedding branch widths (`feat.e_conv1`, `feat.e_conv2`).
    pub colour: [usize; 2],
    /// Global feature widths (`feat.conv5`, `feat.conv6`).
    pub global: [usize; 2],
    /// Hidden widths of the three heads (`conv1_*`, `conv2_*`, `conv3_*`).
    pub head: [usize; 3],
    /// CNN input size `[h, w]`: the masked crop is resampled to it (area average; the mask by
    /// majority) and `choose` is mapped onto it, so the CNN's cost no longer grows with the
    /// object's size on screen and crops batch in training. `None` (the released code): the crop
    /// at its own resolution. Both sides must be positive multiples of 8.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub input_size: Option<[usize; 2]>,
}

/// PoseRefineNet sizes.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RefinerConfig {
    /// Width of the embedding it consumes (the PoseNet CNN's `embedding`).
    pub embedding: usize,
    /// Number of objects.
    pub num_objects: usize,
    /// Points per crop the network was trained with.
    pub num_points: usize,
    /// Geometry branch widths (`feat.conv1`, `feat.conv2`).
    pub geometry: [usize; 2],
    /// Embedding branch widths (`feat.e_conv1`, `feat.e_conv2`).
    pub colour: [usize; 2],
    /// Global feature widths (`feat.conv5`, `feat.conv6`).
    pub global: [usize; 2],
    /// Hidden widths of the two Linear heads (`conv1_*`, `conv2_*`).
    pub head: [usize; 2],
}

/// SegNet sizes (VGG-16-style encoder/decoder).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct SegNetConfig {
    /// Input channels (3: normalised RGB).
    pub in_channels: usize,
    /// Output labels (22 in the released YCB model: background + 21 objects).
    pub num_labels: usize,
    /// Channels of the five encoder stages (2, 2, 3, 3, 3 convs each).
    pub stages: [usize; 5],
}

/// All network sizes of one model set.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct NetConfig {
    /// Preset name (informative).
    pub name: String,
    pub posenet: PoseNetConfig,
    pub refiner: RefinerConfig,
    pub segnet: SegNetConfig,
}

impl CnnConfig {
    /// The released PSPNet with its ResNet-18 backbone.
    pub fn reference() -> Self {
        Self {
            in_channels: 3,
            layers: [64, 128, 256, 512],
            pyramid_sizes: vec![1, 2, 3, 6],
            bottleneck: 1024,
            up: [256, 64, 64],
            embedding: 32,
        }
    }

    /// The lite PSPNet: channel widths / 4, 16-d embedding.
    pub fn lite() -> Self {
        Self {
            in_channels: 3,
            layers: [16, 32, 64, 128],
            pyramid_sizes: vec![1, 2, 3, 6],
            bottleneck: 256,
            up: [64, 16, 16],
            embedding: 16,
        }
    }

    /// Checks that every width is positive.
    pub fn validate(&self) -> Result<()> {
        let widths = [self.in_channels, self.bottleneck, self.embedding];
        if widths.iter().chain(&self.layers).chain(&self.up).any(|&w| w == 0)
            || self.pyramid_sizes.is_empty()
            || self.pyramid_sizes.contains(&0)
        {
            return Err(Error::InvalidArgument(format!("CNN config has a zero width or pyramid size: {self:?}")));
        }
        if self.pyramid_sizes.iter().any(|&p| p > MAX_PYRAMID_SIZE) {
            return Err(Error::InvalidArgument(format!("CNN pyramid sizes must be at most {MAX_PYRAMID_SIZE}: {:?}", self.pyramid_sizes)));
        }
        Ok(())
    }
}

impl PoseNetConfig {
    /// Channels of the fused per-point feature before the mask channels:
    /// `[pointfeat_1, pointfeat_2, global]` (1408 in the reference).
    pub fn fused_channels(&self) -> usize {
        self.geometry[0] + self.colour[0] + self.geometry[1] + self.colour[1] + self.global[1]
    }

    /// Planes of the mask *input* (3 identical planes through the shared CNN, the separate
    /// encoder's own count), or `None` for DenseFusion, which takes no mask.
    pub fn mask_input_channels(&self) -> Option<usize> {
        match &self.mask {
            MaskEncoder::None => None,
            MaskEncoder::SharedCnn => Some(self.cnn.in_channels),
            MaskEncoder::Separate(cnn) => Some(cnn.in_channels),
        }
    }

    /// Channels of the mask embedding appended after the fused feature (0 for DenseFusion).
    pub fn mask_channels(&self) -> usize {
        match &self.mask {
            MaskEncoder::None => 0,
            MaskEncoder::SharedCnn => self.cnn.embedding,
            MaskEncoder::Separate(cnn) => cnn.embedding,
        }
    }

    /// Checks that every width is positive.
    pub fn validate(&self) -> Result<()> {
        self.cnn.validate()?;
        if let MaskEncoder::Separate(cnn) = &self.mask {
            cnn.validate()?;
        }
        let widths = [self.num_objects, self.num_points];
        if widths
            .iter()
            .chain(&self.geometry)
            .chain(&self.colour)
            .chain(&self.global)
            .chain(&self.head)
            .any(|&w| w == 0)
        {
            return Err(Error::InvalidArgument(format!("PoseNet config has a zero width: {self:?}")));
        }
        if self.num_points > MAX_POINTS {
            return Err(Error::InvalidArgument(format!("PoseNet num_points {} exceeds {MAX_POINTS}", self.num_points)));
        }
        if let Some([h, w]) = self.input_size {
            if h == 0 || w == 0 || h % 8 != 0 || w % 8 != 0 || h > MAX_INPUT_SIDE || w > MAX_INPUT_SIDE {
                return Err(Error::InvalidArgument(format!(
                    "PoseNet input_size must be positive multiples of 8 up to {MAX_INPUT_SIDE}, got {h}×{w}"
                )));
            }
        }
        Ok(())
    }
}

impl RefinerConfig {
    /// Checks that every width is positive.
    pub fn validate(&self) -> Result<()> {
        let widths = [self.embedding, self.num_objects, self.num_points];
        if widths
            .iter()
            .chain(&self.geometry)
            .chain(&self.colour)
            .chain(&self.global)
            .chain(&self.head)
            .any(|&w| w == 0)
        {
            return Err(Error::InvalidArgument(format!("refiner config has a zero width: {self:?}")));
        }
        if self.num_points > MAX_POINTS {
            return Err(Error::InvalidArgument(format!("refiner num_points {} exceeds {MAX_POINTS}", self.num_points)));
        }
        Ok(())
    }
}

impl SegNetConfig {
    /// Checks that every width is positive and that the input is RGB (3 channels) or RGB +
    /// surface normals (6, [`crate::preprocess::normals`]).
    pub fn validate(&self) -> Result<()> {
        if self.in_channels == 0 || self.num_labels == 0 || self.stages.contains(&0) {
            return Err(Error::InvalidArgument(format!("SegNet config has a zero width: {self:?}")));
        }
        use crate::preprocess::normals::{RGBN_CHANNELS, RGB_CHANNELS};
        if ![RGB_CHANNELS, RGBN_CHANNELS].contains(&self.in_channels) {
            return Err(Error::InvalidArgument(format!(
                "SegNet takes {RGB_CHANNELS} (RGB) or {RGBN_CHANNELS} (RGB + normals) input channels, not {}",
                self.in_channels
            )));
        }
        Ok(())
    }
}

impl NetConfig {
    /// The released MaskedFusion code's widths: ResNet-18 PSPNet with a 32-d embedding, 500
    /// points, 13 LineMOD objects, the mask through the shared CNN; SegNet with 22 labels.
    pub fn reference() -> Self {
        let posenet = PoseNetConfig {
            cnn: CnnConfig::reference(),
            mask: MaskEncoder::SharedCnn,
            num_objects: 13,
            num_points: 500,
            geometry: [64, 128],
            colour: [64, 128],
            global: [512, 1024],
            head: [640, 256, 128],
            input_size: None,
        };
        let refiner = RefinerConfig {
            embedding: 32,
            num_objects: 13,
            num_points: 500,
            geometry: [64, 128],
            colour: [64, 128],
            global: [512, 1024],
            head: [512, 128],
        };
        let segnet = SegNetConfig { in_channels: 3, num_labels: 22, stages: [64, 128, 256, 512, 512] };
        Self { name: "reference".into(), posenet, refiner, segnet }
    }

    /// The reference widths with DenseFusion's PoseNet (no mask input).
    pub fn reference_densefusion() -> Self {
        let mut config = Self::reference();
        config.name = "reference-densefusion".into();
        config.posenet.mask = MaskEncoder::None;
        config
    }

    /// The same architecture with smaller widths, sized for a browser on CPU: the colour CNN at
    /// channels / 4 with a 16-d embedding, the paper's separate 1-channel mask encoder at
    /// channels / 8, crops resampled to 64×64 before the CNNs, 256 points, SegNet at / 8.
    pub fn lite() -> Self {
        let cnn = CnnConfig::lite();
        let embedding = cnn.embedding;
        let mask_cnn = CnnConfig {
            in_channels: 1,
            layers: [8, 16, 32, 64],
            pyramid_sizes: vec![1, 2, 3, 6],
            bottleneck: 128,
            up: [32, 16, 16],
            embedding: 16,
        };
        let posenet = PoseNetConfig {
            cnn,
            mask: MaskEncoder::Separate(mask_cnn),
            num_objects: 13,
            num_points: 256,
            geometry: [16, 32],
            colour: [16, 32],
            global: [128, 256],
            head: [160, 64, 32],
            input_size: Some([64, 64]),
        };
        let refiner = RefinerConfig {
            embedding,
            num_objects: 13,
            num_points: 256,
            geometry: [16, 32],
            colour: [16, 32],
            global: [128, 256],
            head: [128, 32],
        };
        let segnet = SegNetConfig { in_channels: 3, num_labels: 22, stages: [8, 16, 32, 64, 64] };
        Self { name: "lite".into(), posenet, refiner, segnet }
    }

    /// Checks every width, and that the refiner consumes the PoseNet's embedding width.
    pub fn validate(&self) -> Result<()> {
        self.posenet.validate()?;
        self.refiner.validate()?;
        self.segnet.validate()?;
        if self.refiner.embedding != self.posenet.cnn.embedding {
            return Err(Error::InvalidArgument(format!(
                "refiner embedding width {} differs from the PoseNet CNN's {}",
                self.refiner.embedding, self.posenet.cnn.embedding
            )));
        }
        if self.refiner.num_objects != self.posenet.num_objects {
            return Err(Error::InvalidArgument(format!(
                "refiner has {} objects, PoseNet {}",
                self.refiner.num_objects, self.posenet.num_objects
            )));
        }
        Ok(())
    }

    /// JSON form (what a model bundle stores next to the weights).
    pub fn to_json(&self) -> Result<String> {
        serde_json::to_string_pretty(self).map_err(|e| Error::InvalidArgument(format!("config to JSON: {e}")))
    }

    /// Parses and validates a JSON config.
    pub fn from_json(json: &str) -> Result<Self> {
        let config: Self =
            serde_json::from_str(json).map_err(|e| Error::InvalidArgument(format!("bad network config JSON: {e}")))?;
        config.validate()?;
        Ok(config)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_are_valid_and_round_trip_through_json() {
        for config in [NetConfig::reference(), NetConfig::reference_densefusion(), NetConfig::lite()] {
            config.validate().unwrap();
            let back = NetConfig::from_json(&config.to_json().unwrap()).unwrap();
            assert_eq!(back, config);
        }
        assert_eq!(NetConfig::reference().posenet.fused_channels(), 1408);
        assert_eq!(NetConfig::reference().posenet.mask_channels(), 32);
    }

    #[test]
    fn segnet_input_is_rgb_or_rgb_and_normals() {
        let mut config = NetConfig::lite();
        for (channels, ok) in [(3, true), (6, true), (1, false), (4, false), (0, false)] {
            config.segnet.in_channels = channels;
            let result = config.validate();
            assert_eq!(result.is_ok(), ok, "{channels} channels: {result:?}");
            if let Err(e) = result {
                assert!(matches!(e, Error::InvalidArgument(_)));
            }
        }
    }
}
