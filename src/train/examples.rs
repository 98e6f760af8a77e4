//! Training examples: one annotated object of a BOP image → the exact inputs the pipeline feeds
//! PoseNet at test time (post-processed mask, reference box, masked crop, `choose`, cloud), plus
//! the loss targets, with DenseFusion's augmentations (translation noise on cloud and target,
//! colour jitter on the crop).

use crate::data::bop::{Sample, SampleObject};
use crate::error::Result;
use crate::nn::config::PoseNetConfig;
use crate::pose::Pose;
use crate::preprocess::crop::SplitMix64;
use crate::preprocess::{self, BBox, DepthConvention, Mask};

/// Augmentation strengths.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Augment {
    /// Uniform translation noise (m) added to cloud and target (DenseFusion: 0.03).
    pub noise_trans: f32,
    /// Brightness / contrast / saturation jitter (fraction), hue shift (fraction of a turn).
    pub brightness: f32,
    pub contrast: f32,
    pub saturation: f32,
    pub hue: f32,
    /// Gaussian pixel noise σ (0..255 scale).
    pub pixel_noise: f32,
    /// Probability that a PoseNet example's mask is made ragged the way a SegNet at 1/4
    /// resolution makes it ([`ragged_mask`]) before the crop; 0 = the annotated masks as they are.
    /// The pipeline feeds PoseNet SegNet's masks, and MaskedFusion's CNN sees the mask itself.
    #[serde(default)]
    pub mask_noise: f32,
}

impl Default for Augment {
    fn default() -> Self {
        // DenseFusion's ColorJitter(0.2, 0.2, 0.2, 0.05) and noise_trans 0.03.
        Self { noise_trans: 0.03, brightness: 0.2, contrast: 0.2, saturation: 0.2, hue: 0.05, pixel_noise: 4.0, mask_noise: 0.0 }
    }
}

impl Augment {
    pub const NONE: Augment =
        Augment { noise_trans: 0.0, brightness: 0.0, contrast: 0.0, saturation: 0.0, hue: 0.0, pixel_noise: 0.0, mask_noise: 0.0 };
}

/// One PoseNet training input with its targets.
#[derive(Debug, Clone)]
pub struct PoseExample {
    pub class_index: usize,
    pub symmetric: bool,
    pub height: usize,
    pub width: usize,
    /// Normalised crop planes `3×h×w`.
    pub image: Vec<f32>,
    /// Mask planes `c×h×w` (0/255).
    pub mask: Vec<f32>,
    pub choose: Vec<i64>,
    /// Cloud `n×3` (m).
    pub points: Vec<f32>,
    /// Model points `m×3` (m, object frame).
    pub model_points: Vec<f32>,
    /// Model points in the (noised) ground-truth pose `m×3`.
    pub target: Vec<f32>,
    pub pose: Pose,
}

fn uniform(rng: &mut SplitMix64, a: f32) -> f32 {
    (rng.next_f64() as f32 * 2.0 - 1.0) * a
}

fn gaussian(rng: &mut SplitMix64) -> f32 {
    // Box–Muller.
    let u1 = rng.next_f64().max(1e-12);
    let u2 = rng.next_f64();
    ((-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()) as f32
}

/// Colour jitter in place (RGB bytes), as torchvision's ColorJitter in spirit: brightness,
/// contrast and saturation factors in `1 ± a`, a hue rotation, then Gaussian noise.
pub fn jitter_colours(rgb: &mut [u8], aug: &Augment, rng: &mut SplitMix64) {
    if *aug == Augment::NONE {
        return;
    }
    let b = 1.0 + uniform(rng, aug.brightness);
    let c = 1.0 + uniform(rng, aug.contrast);
    let s = 1.0 + uniform(rng, aug.saturation);
    let h = uniform(rng, aug.hue) * std::f32::consts::TAU;
    let mean = {
        let n = (rgb.len() / 3).max(1) as f32;
        rgb.chunks_exact(3).map(|p| 0.299 * p[0] as f32 + 0.587 * p[1] as f32 + 0.114 * p[2] as f32).sum::<f32>() / n
    };
    // Hue rotation about the grey axis (YIQ-style rotation matrix).
    let (cos, sin) = (h.cos(), h.sin());
    let hue = [
        [0.299 + 0.701 * cos + 0.168 * sin, 0.587 - 0.587 * cos + 0.330 * sin, 0.114 - 0.114 * cos - 0.497 * sin],
        [0.299 - 0.299 * cos - 0.328 * sin, 0.587 + 0.413 * cos + 0.035 * sin, 0.114 - 0.114 * cos + 0.292 * sin],
        [0.299 - 0.300 * cos + 1.250 * sin, 0.587 - 0.588 * cos - 1.050 * sin, 0.114 + 0.886 * cos - 0.203 * sin],
    ];
    for p in rgb.chunks_exact_mut(3) {
        if p == [0, 0, 0] {
            continue; // outside the mask (the masked crop's zeros stay zeros)
        }
        let mut v = [p[0] as f32 * b, p[1] as f32 * b, p[2] as f32 * b];
        for x in &mut v {
            *x = (*x - mean) * c + mean;
        }
        let grey = 0.299 * v[0] + 0.587 * v[1] + 0.114 * v[2];
        for x in &mut v {
            *x = grey + (*x - grey) * s;
        }
        let r = [0, 1, 2].map(|i| hue[i][0] * v[0] + hue[i][1] * v[1] + hue[i][2] * v[2]);
        for i in 0..3 {
            let noisy = r[i] + aug.pixel_noise * gaussian(rng);
            p[i] = noisy.round().clamp(1.0, 255.0) as u8;
        }
    }
}

/// Side of the blocks [`ragged_mask`] works in (SegNet's 1/4-resolution pixels).
const RAGGED_BLOCK: usize = 4;

/// `mask` as a weak SegNet at 1/4 resolution returns it: quantised to 4×4 blocks (a block is in
/// when at least half its pixels are), then a random share (0–30 %) of its blocks dropped and a
/// random share (0–30 %) of the blocks around it (within 3 blocks) added. The added blocks bring
/// the neighbourhood's depth into the crop, as a ragged mask does. An all-dropped result keeps
/// the quantised mask; that is empty only when no block is half covered (a thin sliver), and the
/// training example then keeps its annotated mask.
pub fn ragged_mask(mask: &Mask, rng: &mut SplitMix64) -> Mask {
    let (w, h) = (mask.width(), mask.height());
    let b = RAGGED_BLOCK;
    let (bw, bh) = (w.div_ceil(b), h.div_ceil(b));
    let mut blocks = vec![false; bw * bh];
    for (i, block) in blocks.iter_mut().enumerate() {
        let (r0, c0) = ((i / bw) * b, (i % bw) * b);
        let (r1, c1) = ((r0 + b).min(h), (c0 + b).min(w));
        let inside = (r0..r1).flat_map(|r| (c0..c1).map(move |c| (r, c))).filter(|&(r, c)| mask.get(r, c)).count();
        *block = 2 * inside >= (r1 - r0) * (c1 - c0) && inside > 0;
    }
    let quantised = blocks.clone();
    let (drop, add) = (0.3 * rng.next_f64(), 0.3 * rng.next_f64());
    let near = |i: usize| {
        let (r, c) = ((i / bw) as isize, (i % bw) as isize);
        (-3..=3).any(|dr| {
            (-3..=3).any(|dc| {
                let (nr, nc) = (r + dr, c + dc);
                nr >= 0 && nc >= 0 && (nr as usize) < bh && (nc as usize) < bw && quantised[nr as usize * bw + nc as usize]
            })
        })
    };
    for i in 0..blocks.len() {
        let roll = rng.next_f64();
        if quantised[i] {
            blocks[i] = roll >= drop;
        } else if near(i) {
            blocks[i] = roll < add;
        }
    }
    if !blocks.iter().any(|&v| v) {
        blocks = quantised;
    }
    let data = (0..w * h).map(|i| if blocks[(i / w / b) * bw + (i % w) / b] { 255 } else { 0 }).collect();
    // Same size as `mask`, so this cannot fail; fall back to the input all the same.
    Mask::new(w, h, data).unwrap_or_else(|_| mask.clone())
}

/// Builds the PoseNet example of `object` in `sample`; `None` when its mask has no usable pixel.
#[allow(clippy::too_many_arguments)]
pub fn pose_example(
    sample: &Sample,
    object: &SampleObject,
    class_index: usize,
    symmetric: bool,
    model_points: &[[f32; 3]],
    num_points: usize,
    posenet: &PoseNetConfig,
    aug: &Augment,
    rng: &mut SplitMix64,
) -> Result<Option<PoseExample>> {
    if object.mask.count() == 0 {
        return Ok(None);
    }
    let ragged = (aug.mask_noise > 0.0 && rng.next_f64() < aug.mask_noise as f64)
        .then(|| ragged_mask(&object.mask, rng))
        .filter(|m| m.count() > 0);
    let input = ragged.as_ref().unwrap_or(&object.mask);
    pose_example_with_mask(sample, object, input, class_index, symmetric, model_points, num_points, posenet, aug, rng)
}

/// [`pose_example`] with `input` as the object's mask before the pipeline's post-processing (a
/// segmenter's mask of the object's class, say) instead of its annotated mask; the targets stay
/// those of `object`. `None` when `input` leaves nothing to crop.
#[allow(clippy::too_many_arguments)]
pub fn pose_example_with_mask(
    sample: &Sample,
    object: &SampleObject,
    input: &Mask,
    class_index: usize,
    symmetric: bool,
    model_points: &[[f32; 3]],
    num_points: usize,
    posenet: &PoseNetConfig,
    aug: &Augment,
    rng: &mut SplitMix64,
) -> Result<Option<PoseExample>> {
    let frame = sample.frame()?;
    let (w, h) = (frame.width() as usize, frame.height() as usize);
    if input.count() == 0 || input.width() != w || input.height() != h {
        return Ok(None);
    }
    let mask = preprocess::postprocess(input);
    let bbox = preprocess::linemod_bbox(preprocess::linemod_mask_to_bbox(&mask), h, w);
    if !bbox.fits(h, w) || bbox.height() % 8 != 0 || bbox.width() % 8 != 0 {
        return Ok(None);
    }
    let mut crop = preprocess::crop_object(&frame, &mask, bbox)?;
    let valid = crop.valid_pixels();
    if valid.is_empty() {
        return Ok(None);
    }
    let choose = preprocess::choose_pixels(&valid, num_points, rng)?;
    let k = frame.intrinsics();
    let crop_k = crate::Intrinsics::new(k.fx, k.fy, k.cx - bbox.cmin as f64, k.cy - bbox.rmin as f64)?;
    let whole = BBox { rmin: 0, rmax: bbox.height(), cmin: 0, cmax: bbox.width() };
    let cloud = preprocess::backproject(&crop.depth, crop.width(), &crop_k, &whole, &choose, DepthConvention::Metres)?;
    let add_t = [uniform(rng, aug.noise_trans), uniform(rng, aug.noise_trans), uniform(rng, aug.noise_trans)];
    let points: Vec<f32> = cloud.iter().flat_map(|p| [p[0] + add_t[0], p[1] + add_t[1], p[2] + add_t[2]]).collect();
    let target: Vec<f32> = model_points
        .iter()
        .flat_map(|p| {
            let q = object.pose.transform_point(p.map(f64::from));
            [q[0] as f32 + add_t[0], q[1] as f32 + add_t[1], q[2] as f32 + add_t[2]]
        })
        .collect();
    jitter_colours(&mut crop.rgb, aug, rng);
    let cnn = crate::pipeline::posenet_input(&crop, &choose, posenet)?;
    let (mask, _) = cnn.mask.unwrap_or_default();
    Ok(Some(PoseExample {
        class_index,
        symmetric,
        height: cnn.height,
        width: cnn.width,
        image: cnn.image,
        mask,
        choose: cnn.choose,
        points,
        model_points: model_points.iter().flatten().copied().collect(),
        target,
        pose: object.pose,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ragged_masks_are_block_quantised_perturbations_of_the_mask() {
        // A 40×24 disc-ish blob in a 64×48 frame.
        let (w, h) = (64, 48);
        let data: Vec<u8> = (0..w * h)
            .map(|i| {
                let (r, c) = ((i / w) as f32 - 20.0, (i % w) as f32 - 30.0);
                if (r / 10.0).powi(2) + (c / 18.0).powi(2) <= 1.0 { 255 } else { 0 }
            })
            .collect();
        let mask = Mask::new(w, h, data).unwrap();
        let mut rng = SplitMix64::new(7);
        let mut changed = 0;
        for _ in 0..20 {
            let m = ragged_mask(&mask, &mut rng);
            assert!(m.count() > 0);
            // Constant over each 4×4 block.
            for r in 0..h {
                for c in 0..w {
                    assert_eq!(m.get(r, c), m.get(r - r % 4, c - c % 4), "({r}, {c})");
                }
            }
            // Within 3 blocks (12 px) of the original, and overlapping it.
            for r in 0..h {
                for c in 0..w {
                    if m.get(r, c) {
                        let near = (r.saturating_sub(16)..(r + 16).min(h)).any(|rr| (c.saturating_sub(16)..(c + 16).min(w)).any(|cc| mask.get(rr, cc)));
                        assert!(near, "({r}, {c}) is far from the mask");
                    }
                }
            }
            let inter = (0..h).flat_map(|r| (0..w).map(move |c| (r, c))).filter(|&(r, c)| m.get(r, c) && mask.get(r, c)).count();
            assert!(inter * 2 > mask.count(), "keeps most of the object: {inter} of {}", mask.count());
            changed += usize::from(m != mask);
        }
        assert!(changed >= 19, "perturbed: {changed} of 20");
        // An empty mask stays empty (the example is skipped before this is called).
        assert_eq!(ragged_mask(&Mask::new(8, 8, vec![0; 64]).unwrap(), &mut rng).count(), 0);
    }

    #[test]
    fn jitter_keeps_outside_pixels_and_none_is_identity() {
        let mut rng = SplitMix64::new(3);
        let mut px = vec![0, 0, 0, 100, 150, 200];
        jitter_colours(&mut px, &Augment::default(), &mut rng);
        assert_eq!(&px[..3], &[0, 0, 0]);
        assert!(px[3..].iter().all(|&v| v >= 1));
        let mut same = vec![10, 20, 30];
        jitter_colours(&mut same, &Augment::NONE, &mut rng);
        assert_eq!(same, vec![10, 20, 30]);
    }
}
