//! The reference code's conventions that released checkpoints depend on, each in one place.
//!
//! * [`normalize_rgb`]: pixels are normalised on the **0..255** scale with the ImageNet mean/std
//!   (`transforms.Normalize` applied to un-scaled float pixels): `(x − mean) / std`, no `/255`.
//! * [`mask_planes`]: the MaskedFusion mask input is `channels` identical planes of 0 / 255,
//!   float, **not** normalised.
//! * [`select_object`] / [`select_object_vector`]: head outputs are laid out **object-major**
//!   (channel `k·obj + j` for a `k`-vector per object) and the object is picked **after** all
//!   heads ran, as `torch.index_select(rx[b], 0, obj[b])` does.

use burn::prelude::*;

/// ImageNet channel means (R, G, B) used by the reference `transforms.Normalize`.
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
/// ImageNet channel standard deviations (R, G, B).
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];
/// The value of an "on" mask pixel in the MaskedFusion mask input.
pub const MASK_ON: f32 = 255.0;

/// Interleaved `H×W×3` RGB bytes → planar `3×H×W` floats normalised the reference way:
/// `(x − mean) / std` with `x` in 0..255 (f32 arithmetic, as torchvision does on f32 tensors).
///
/// Returns `None` when `rgb.len() != 3·pixels`.
pub fn normalize_rgb(rgb: &[u8], pixels: usize) -> Option<Vec<f32>> {
    if rgb.len() != 3 * pixels {
        return None;
    }
    let mut out = vec![0.0f32; 3 * pixels];
    for (p, px) in rgb.chunks_exact(3).enumerate() {
        for c in 0..3 {
            out[c * pixels + p] = (px[c] as f32 - IMAGENET_MEAN[c]) / IMAGENET_STD[c];
        }
    }
    Some(out)
}

/// A binary `H×W` mask (any nonzero byte is "on") → `channels` identical planes of 0 / 255.
pub fn mask_planes(mask: &[u8], channels: usize) -> Vec<f32> {
    let plane: Vec<f32> = mask.iter().map(|&m| if m != 0 { MASK_ON } else { 0.0 }).collect();
    plane.repeat(channels)
}

/// Object-major head output `x: [b, objects·k, n]` → the `k` channels of object `obj[i]` for
/// each batch item: `[b, k, n]`.
pub fn select_object(x: Tensor<3>, obj: Tensor<1, Int>, k: usize) -> Tensor<3> {
    let [b, channels, n] = x.dims();
    let objects = channels / k;
    let index = obj.reshape([b, 1, 1, 1]).expand([b, 1, k, n]);
    x.reshape([b, objects, k, n]).gather(1, index).reshape([b, k, n])
}

/// Object-major Linear head output `x: [b, objects·k]` → `[b, k]` for object `obj[i]`.
pub fn select_object_vector(x: Tensor<2>, obj: Tensor<1, Int>, k: usize) -> Tensor<2> {
    let [b, channels] = x.dims();
    let objects = channels / k;
    let index = obj.reshape([b, 1, 1]).expand([b, 1, k]);
    x.reshape([b, objects, k]).gather(1, index).reshape([b, k])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zero_pixels_normalise_to_the_reference_background() {
        let out = normalize_rgb(&[0, 0, 0], 1).unwrap();
        assert!((out[0] + 2.117_904).abs() < 1e-5);
        assert!((out[1] + 2.035_714).abs() < 1e-5);
        assert!((out[2] + 1.804_444).abs() < 1e-5);
        assert!(normalize_rgb(&[0, 0], 1).is_none());
    }

    #[test]
    fn mask_planes_are_0_or_255() {
        assert_eq!(mask_planes(&[0, 1, 255], 2), vec![0.0, 255.0, 255.0, 0.0, 255.0, 255.0]);
    }
}
