//! The reference checkpoints' key names, as a translation from this crate's module paths.
//!
//! * Both PoseNets wrap the PSPNet as `cnn.model = nn.DataParallel(psp)`: every CNN key starts
//!   with **`cnn.model.module.`**. Inside: the downsample conv is `downsample.0`, pyramid stage
//!   `i`'s conv is `psp.stages.i.1` (index 0 is the parameterless pooling), an upsampling block
//!   is `up_k.conv.1` (conv) + `up_k.conv.2` (PReLU), the last conv is `final.0`.
//!   The unused `cnn.model.module.classifier.*` keys are accepted and ignored.
//! * The heads are `conv{1..4}_{r,t,c}` (PoseNet, Conv1d) and `conv{1..3}_{r,t}` (refiner, Linear).
//! * SegNet's layers are flat: `conv{stage}{layer}` / `bn{stage}{layer}`, the decoder's with a
//!   `d` suffix counting down (`conv53d, conv52d, conv51d, …, conv12d`), the classifier `conv11d`.
//!   BatchNorm's `num_batches_tracked` counters are accepted and ignored.
//! * The paper's separate mask encoder has no reference checkpoint; its keys are `mask_cnn.` +
//!   the PSPNet keys (no `model.module.`).

use super::KeyMap;
use crate::nn::segnet::STAGE_DEPTHS;

/// Key of a PSPNet parameter, relative to the PSPNet.
fn cnn_key(path: &str) -> String {
    let parts: Vec<&str> = path.split('.').collect();
    match parts.as_slice() {
        ["feats", layer, block, "downsample", param] => {
            format!("feats.{layer}.{block}.downsample.0.{param}")
        }
        ["psp", "stages", i, param] => format!("psp.stages.{i}.1.{param}"),
        [up, "conv", param] => format!("{up}.conv.1.{param}"),
        [up, "prelu", param] => format!("{up}.conv.2.{param}"),
        ["final_conv", param] => format!("final.0.{param}"),
        _ => path.to_string(),
    }
}

/// `r.conv2.weight` → `conv2_r.weight` (both PoseNet and refiner heads).
fn head_key(path: &str) -> Option<String> {
    let parts: Vec<&str> = path.split('.').collect();
    match parts.as_slice() {
        [head @ ("r" | "t" | "c"), conv, param] if conv.starts_with("conv") => Some(format!("{conv}_{head}.{param}")),
        _ => None,
    }
}

/// DenseFusion and MaskedFusion `PoseNet` keys.
pub struct PoseNetKeys;

impl KeyMap for PoseNetKeys {
    fn key(&self, path: &str) -> String {
        if let Some(rest) = path.strip_prefix("cnn.") {
            return format!("cnn.model.module.{}", cnn_key(rest));
        }
        if let Some(rest) = path.strip_prefix("mask_cnn.") {
            return format!("mask_cnn.{}", cnn_key(rest));
        }
        head_key(path).unwrap_or_else(|| path.to_string())
    }

    fn ignored(&self, key: &str) -> bool {
        key.starts_with("cnn.model.module.classifier.")
    }
}

/// `PoseRefineNet` keys.
pub struct RefinerKeys;

impl KeyMap for RefinerKeys {
    fn key(&self, path: &str) -> String {
        head_key(path).unwrap_or_else(|| path.to_string())
    }

    fn ignored(&self, _key: &str) -> bool {
        false
    }
}

/// MaskedFusion `SegNet` keys.
pub struct SegNetKeys;

impl KeyMap for SegNetKeys {
    fn key(&self, path: &str) -> String {
        let parts: Vec<&str> = path.split('.').collect();
        let index = |s: &str| s.parse::<usize>().ok();
        match parts.as_slice() {
            ["encoder", s, l, layer @ ("conv" | "bn"), param] => match (index(s), index(l)) {
                (Some(s), Some(l)) => format!("{layer}{}{}.{param}", s + 1, l + 1),
                _ => path.to_string(),
            },
            ["decoder", d, l, layer @ ("conv" | "bn"), param] => match (index(d), index(l)) {
                // decoder[d] mirrors encoder stage k = 5 − d; its layers count down from the depth.
                (Some(d), Some(l)) if d < STAGE_DEPTHS.len() && l < STAGE_DEPTHS[STAGE_DEPTHS.len() - 1 - d] => {
                    let k = STAGE_DEPTHS.len() - d;
                    format!("{layer}{k}{}d.{param}", STAGE_DEPTHS[k - 1] - l)
                }
                _ => path.to_string(),
            },
            ["classifier", param] => format!("conv11d.{param}"),
            _ => path.to_string(),
        }
    }

    fn ignored(&self, key: &str) -> bool {
        key.ends_with(".num_batches_tracked")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn posenet_paths_map_to_reference_keys() {
        let k = PoseNetKeys;
        assert_eq!(k.key("cnn.feats.conv1.weight"), "cnn.model.module.feats.conv1.weight");
        assert_eq!(
            k.key("cnn.feats.layer2.0.downsample.weight"),
            "cnn.model.module.feats.layer2.0.downsample.0.weight"
        );
        assert_eq!(k.key("cnn.psp.stages.3.weight"), "cnn.model.module.psp.stages.3.1.weight");
        assert_eq!(k.key("cnn.up_2.prelu.weight"), "cnn.model.module.up_2.conv.2.weight");
        assert_eq!(k.key("cnn.final_conv.bias"), "cnn.model.module.final.0.bias");
        assert_eq!(k.key("r.conv4.weight"), "conv4_r.weight");
        assert_eq!(k.key("feat.e_conv1.bias"), "feat.e_conv1.bias");
        assert_eq!(k.key("test.weight"), "test.weight");
        assert!(k.ignored("cnn.model.module.classifier.2.bias"));
    }

    #[test]
    fn segnet_paths_map_to_reference_keys() {
        let k = SegNetKeys;
        assert_eq!(k.key("encoder.0.1.bn.running_var"), "bn12.running_var");
        assert_eq!(k.key("encoder.4.2.conv.weight"), "conv53.weight");
        assert_eq!(k.key("decoder.0.0.conv.weight"), "conv53d.weight");
        assert_eq!(k.key("decoder.1.2.bn.weight"), "bn41d.weight");
        assert_eq!(k.key("decoder.4.0.conv.bias"), "conv12d.bias");
        assert_eq!(k.key("classifier.weight"), "conv11d.weight");
        assert!(k.ignored("bn11.num_batches_tracked"));
    }
}
