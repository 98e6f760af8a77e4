//! Post-hoc calibration of SegNet's class decisions: one additive offset per label on its logits,
//! chosen on a validation split to maximise the mean per-class IoU of the argmax labels, then
//! folded into the classifier's bias ([`SegNet::with_logit_offsets`]), so that the bundle format
//! and the inference code stay as they are.
//!
//! Trained with class balancing, a small SegNet puts the boundaries between its classes where the
//! balancing weights moved them, not where the test images need them: an object class it ranks
//! a close second on most of its pixels (the glue) all but vanishes from the argmax. Moving each
//! class's prior by a constant is the cheapest correction, and 8 numbers fitted on thousands of
//! pixels per class do not overfit a split of 200 frames.

use super::pose::find_scenes;
use crate::bundle::{Bundle, SEGNET};
use crate::data::bop::BopScene;
use crate::error::{Error, Result};
use crate::nn::SegNet;
use crate::nn::estimate::image_tensor;
use crate::pipeline::{segnet_input, segnet_planes};
use crate::weights;
use burn::prelude::*;
use serde::Serialize;
use std::path::PathBuf;

/// SegNet's logits on a set of frames with the true labels, pixel-major (`labels` values per
/// pixel), at the network's input resolution without its padding.
#[derive(Debug, Clone, Default)]
pub struct LogitSet {
    pub labels: usize,
    pub logits: Vec<f32>,
    pub truth: Vec<u8>,
    /// Each frame's sample grid (rows, columns), in order: the pixels are frame after frame.
    pub grids: Vec<(usize, usize)>,
}

/// What the offsets are fitted to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Objective {
    /// The mean per-class IoU of the argmax labels.
    Pixels,
    /// The same after keeping, per frame and class, only the largest 8-connected blob of the
    /// class's pixels (the rest counted as background), as the pipeline's clean-up does: false
    /// positives away from the object cost only when they outgrow it.
    LargestBlob,
}

impl std::str::FromStr for Objective {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "pixels" => Ok(Self::Pixels),
            "largest-blob" => Ok(Self::LargestBlob),
            _ => Err(Error::InvalidArgument(format!("calibration objective `{s}`: pixels or largest-blob"))),
        }
    }
}

impl LogitSet {
    pub fn new(labels: usize) -> Self {
        Self { labels, ..Default::default() }
    }

    pub fn pixels(&self) -> usize {
        self.truth.len()
    }

    /// Appends one frame's logits (`[labels, h, w]`, channel-major, as SegNet returns them) and
    /// truth (`h·w` labels), every `stride`-th pixel of every `stride`-th row of the top-left
    /// `rows × cols`.
    pub fn push(&mut self, logits: &[f32], truth: &[u8], h: usize, w: usize, rows: usize, cols: usize, stride: usize) -> Result<()> {
        let l = self.labels;
        if logits.len() != l * h * w || truth.len() != h * w || rows > h || cols > w || stride == 0 {
            return Err(Error::SizeMismatch(format!("logits {} / truth {} for {l}×{h}×{w}", logits.len(), truth.len())));
        }
        for r in (0..rows).step_by(stride) {
            for c in (0..cols).step_by(stride) {
                let i = r * w + c;
                self.logits.extend((0..l).map(|k| logits[k * h * w + i]));
                self.truth.push(truth[i].min(l as u8 - 1));
            }
        }
        self.grids.push((rows.div_ceil(stride), cols.div_ceil(stride)));
        Ok(())
    }

    /// The argmax labels of the logits plus `offsets` (on a tie the lower label wins).
    pub fn predict(&self, offsets: &[f32]) -> Vec<u8> {
        let l = self.labels;
        self.logits
            .chunks_exact(l)
            .map(|px| {
                let mut best = 0;
                for k in 1..l {
                    if px[k] + offsets[k] > px[best] + offsets[best] {
                        best = k;
                    }
                }
                best as u8
            })
            .collect()
    }

    /// Confusion counts `[truth][predicted]` of the argmax of the logits plus `offsets`.
    pub fn confusion(&self, offsets: &[f32]) -> Vec<Vec<u64>> {
        self.confusion_of(&self.predict(offsets), Objective::Pixels)
    }

    /// Confusion counts of the labels `predicted` (one per pixel), as `objective` scores them.
    pub fn confusion_of(&self, predicted: &[u8], objective: Objective) -> Vec<Vec<u64>> {
        let l = self.labels;
        let mut conf = vec![vec![0u64; l]; l];
        let mut kept;
        let predicted = match objective {
            Objective::Pixels => predicted,
            Objective::LargestBlob => {
                kept = predicted.to_vec();
                keep_largest_blobs(&mut kept, &self.grids);
                &kept
            }
        };
        for (&p, &t) in predicted.iter().zip(&self.truth) {
            conf[t as usize][p as usize] += 1;
        }
        conf
    }
}

/// Per frame of `grids` (frame after frame in `labels`) and per label ≥ 1: only the largest
/// 8-connected blob keeps its label, the label's other pixels become background (0). Ties go to
/// the blob met first in row-major order.
pub fn keep_largest_blobs(labels: &mut [u8], grids: &[(usize, usize)]) {
    let mut start = 0;
    let mut comp: Vec<u32> = Vec::new();
    let mut stack: Vec<usize> = Vec::new();
    for &(rows, cols) in grids {
        let n = rows * cols;
        let Some(frame) = labels.get_mut(start..start + n) else { return };
        start += n;
        comp.clear();
        comp.resize(n, u32::MAX);
        // (label, size) of each blob; blob ids index it.
        let mut blobs: Vec<(u8, usize)> = Vec::new();
        for seed in 0..n {
            if frame[seed] == 0 || comp[seed] != u32::MAX {
                continue;
            }
            let (label, id) = (frame[seed], blobs.len() as u32);
            let mut size = 0;
            comp[seed] = id;
            stack.push(seed);
            while let Some(i) = stack.pop() {
                size += 1;
                let (r, c) = ((i / cols) as isize, (i % cols) as isize);
                for dr in -1..=1 {
                    for dc in -1..=1 {
                        let (nr, nc) = (r + dr, c + dc);
                        if nr < 0 || nc < 0 || nr >= rows as isize || nc >= cols as isize {
                            continue;
                        }
                        let j = nr as usize * cols + nc as usize;
                        if frame[j] == label && comp[j] == u32::MAX {
                            comp[j] = id;
                            stack.push(j);
                        }
                    }
                }
            }
            blobs.push((label, size));
        }
        let mut largest: [Option<(usize, u32)>; 256] = [None; 256];
        for (id, &(label, size)) in blobs.iter().enumerate() {
            let slot = &mut largest[label as usize];
            if slot.is_none_or(|(s, _)| size > s) {
                *slot = Some((size, id as u32));
            }
        }
        for (v, &id) in frame.iter_mut().zip(&comp) {
            if *v != 0 && largest[*v as usize].is_none_or(|(_, keep)| keep != id) {
                *v = 0;
            }
        }
    }
}

/// Per-label IoU of a confusion matrix (`None` where the label is neither true nor predicted).
pub fn class_ious(conf: &[Vec<u64>]) -> Vec<Option<f64>> {
    (0..conf.len())
        .map(|k| {
            let inter = conf[k][k];
            let truth: u64 = conf[k].iter().sum();
            let predicted: u64 = conf.iter().map(|row| row[k]).sum();
            let union = truth + predicted - inter;
            (union > 0).then(|| inter as f64 / union as f64)
        })
        .collect()
}

/// Mean IoU over the object labels (1..) that occur in the truth.
pub fn mean_object_iou(conf: &[Vec<u64>]) -> f64 {
    let ious = class_ious(conf);
    let present: Vec<f64> = (1..conf.len()).filter(|&k| conf[k].iter().sum::<u64>() > 0).filter_map(|k| ious[k]).collect();
    if present.is_empty() { 0.0 } else { present.iter().sum::<f64>() / present.len() as f64 }
}

/// Offsets (background's fixed at 0) by coordinate ascent on [`mean_object_iou`] as `objective`
/// counts it: each object label in turn takes the best value of `grid` with the others held,
/// `rounds` times over.
pub fn fit_offsets(set: &LogitSet, grid: &[f32], rounds: usize, objective: Objective) -> Vec<f32> {
    let l = set.labels;
    let mut offsets = vec![0.0f32; l];
    let mut best = mean_object_iou(&set.confusion_of(&set.predict(&offsets), objective));
    let mut predicted = vec![0u8; set.pixels()];
    for _ in 0..rounds {
        let mut moved = false;
        for k in 1..l {
            // Per pixel: the best other label and by how much it beats label k (without k's offset).
            let others: Vec<(u8, f32)> = set
                .logits
                .chunks_exact(l)
                .map(|px| {
                    let mut o = 0; // k ≥ 1: the background is always another label
                    for j in 0..l {
                        if j != k && px[j] + offsets[j] > px[o] + offsets[o] {
                            o = j;
                        }
                    }
                    (o as u8, px[o] + offsets[o] - px[k])
                })
                .collect();
            // The best grid value; among equals the smallest move (a greedy ascent that takes
            // the first of a plateau can park a class where the next one cannot win its pixels).
            let mut pick: Option<(f64, f32)> = None;
            for &d in grid {
                for (p, (o, margin)) in predicted.iter_mut().zip(&others) {
                    // As in `predict`: on a tie the lower label wins.
                    *p = if d > *margin || (d == *margin && k < *o as usize) { k as u8 } else { *o };
                }
                let score = mean_object_iou(&set.confusion_of(&predicted, objective));
                let better = match pick {
                    None => true,
                    Some((s, pd)) => score > s + 1e-9 || (score > s - 1e-9 && d.abs() < pd.abs()),
                };
                if better {
                    pick = Some((score, d));
                }
            }
            if let Some((score, d)) = pick.filter(|&(score, _)| score > best + 1e-9) {
                best = score;
                offsets[k] = d;
                moved = true;
            }
        }
        if !moved {
            break;
        }
    }
    offsets
}

/// What [`calibrate_segnet`] found.
#[derive(Debug, Clone, Serialize)]
pub struct Calibration {
    pub objective: Objective,
    pub frames: usize,
    pub pixels: usize,
    /// Per label (0 = background), added to the classifier's bias.
    pub offsets: Vec<f32>,
    /// Per label IoU on the calibration pixels before and after, as the objective counts it
    /// (`null`: label absent).
    pub iou_before: Vec<Option<f64>>,
    pub iou_after: Vec<Option<f64>>,
    pub mean_object_iou_before: f64,
    pub mean_object_iou_after: f64,
}

/// SegNet's logits on up to `max_frames` frames of the BOP splits `data` (every `stride`-th pixel),
/// with the truth from the annotated visible masks of the bundle's classes.
pub fn collect_logits(bundle: &Bundle, data: &[PathBuf], max_frames: usize, stride: usize) -> Result<(LogitSet, usize)> {
    let h = &bundle.header;
    let device = Device::flex();
    let bytes = bundle.section(SEGNET).ok_or_else(|| Error::InvalidWeights("bundle has no SegNet".into()))?;
    let segnet = weights::load_bytes(SegNet::new(&h.config.segnet, &device)?, bytes)?;
    let labels = h.config.segnet.num_labels;
    let factor = h.segmentation_downscale.max(1);
    let mut set = LogitSet::new(labels);
    let mut frames = 0;
    'scenes: for dir in find_scenes(data)? {
        let scene = BopScene::open(&dir)?;
        for id in scene.image_ids() {
            if frames >= max_frames {
                break 'scenes;
            }
            let sample = scene.sample(id)?;
            let (w, hh) = (sample.rgb.width as usize, sample.rgb.height as usize);
            let mut truth = vec![0u8; w * hh];
            for o in &sample.objects {
                let Some(class) = h.classes.iter().find(|c| c.obj_id == o.obj_id) else { continue };
                for (t, &m) in truth.iter_mut().zip(o.mask.data()) {
                    if m != 0 {
                        *t = class.label as u8;
                    }
                }
            }
            let (rgb, small, pw, ph) = segnet_input(&sample.rgb.data, &truth, w, hh, factor);
            let channels = segnet.in_channels;
            let planes = segnet_planes(&rgb, &sample.depth.data, w, hh, &sample.intrinsics, factor, (pw, ph), channels)?;
            let logits = segnet.forward(image_tensor(planes, channels, ph, pw, &device)?)?;
            let logits: Vec<f32> = logits.into_data().try_to_vec::<f32>().map_err(|e| Error::Backend(format!("SegNet logits: {e:?}")))?;
            set.push(&logits, &small, ph, pw, hh / factor, w / factor, stride)?;
            frames += 1;
        }
    }
    if frames == 0 {
        return Err(Error::InvalidArgument("no frames to calibrate on".into()));
    }
    Ok((set, frames))
}

/// `bundle_bytes` with `offsets` (one per label, 0 = background) added to its SegNet's logits,
/// folded into the classifier's bias as [`calibrate_segnet`] folds the offsets it fits.
pub fn apply_segnet_offsets(bundle_bytes: &[u8], offsets: &[f32]) -> Result<Vec<u8>> {
    fold_offsets(&Bundle::from_bytes(bundle_bytes)?, bundle_bytes, offsets)
}

/// [`apply_segnet_offsets`] on a `bundle` already parsed from `bundle_bytes`.
fn fold_offsets(bundle: &Bundle, bundle_bytes: &[u8], offsets: &[f32]) -> Result<Vec<u8>> {
    let device = Device::flex();
    let h = &bundle.header;
    let bytes = bundle.section(SEGNET).ok_or_else(|| Error::InvalidWeights("bundle has no SegNet".into()))?;
    let segnet = weights::load_bytes(SegNet::new(&h.config.segnet, &device)?, bytes)?.with_logit_offsets(offsets)?;
    super::pose::replace_section(bundle_bytes, SEGNET, &weights::save_bytes(&segnet)?)
}

/// `bundle` with its SegNet's logit offsets fitted on `data` (see the module docs), each within
/// ±`max_offset` in steps of 0.25.
pub fn calibrate_segnet(bundle_bytes: &[u8], data: &[PathBuf], max_frames: usize, max_offset: f32, objective: Objective) -> Result<(Vec<u8>, Calibration)> {
    if !(0.0..=16.0).contains(&max_offset) {
        return Err(Error::InvalidArgument(format!("the largest logit offset must lie in [0, 16], got {max_offset}")));
    }
    let bundle = Bundle::from_bytes(bundle_bytes)?;
    let (set, frames) = collect_logits(&bundle, data, max_frames, 2)?;
    let steps = (max_offset / 0.25).floor() as i32;
    let grid: Vec<f32> = (-steps..=steps).map(|i| i as f32 * 0.25).collect();
    let offsets = fit_offsets(&set, &grid, 3, objective);
    let score = |o: &[f32]| set.confusion_of(&set.predict(o), objective);
    let (before, after) = (score(&vec![0.0; set.labels]), score(&offsets));
    let out = fold_offsets(&bundle, bundle_bytes, &offsets)?;
    let calibration = Calibration {
        objective,
        frames,
        pixels: set.pixels(),
        iou_before: class_ious(&before),
        iou_after: class_ious(&after),
        mean_object_iou_before: mean_object_iou(&before),
        mean_object_iou_after: mean_object_iou(&after),
        offsets,
    };
    Ok((out, calibration))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Three labels; label 2 is the true one on half the pixels but loses the argmax on all of
    /// them: by 0.6 to label 1 on half, by 1.5 to the background on the other half.
    fn set() -> LogitSet {
        let mut s = LogitSet::new(3);
        for i in 0..40 {
            let (px, t): ([f32; 3], u8) = match i % 4 {
                0 => ([0.0, 2.0, 1.4], 2),
                1 => ([2.5, 0.0, 1.0], 2),
                2 => ([3.0, 0.0, 0.0], 0),
                _ => ([0.0, 3.0, 0.0], 1),
            };
            s.logits.extend(px);
            s.truth.push(t);
        }
        s
    }

    #[test]
    fn confusion_and_iou_count_the_argmax() {
        let s = set();
        let conf = s.confusion(&[0.0, 0.0, 0.0]);
        assert_eq!(conf, vec![vec![10, 0, 0], vec![0, 10, 0], vec![10, 10, 0]]);
        let iou = class_ious(&conf);
        assert_eq!(iou, vec![Some(0.5), Some(0.5), Some(0.0)]);
        assert!((mean_object_iou(&conf) - 0.25).abs() < 1e-12);
        // An offset of 1 on label 2 wins the pixels it lost by 0.6, not those lost by 1.5.
        assert_eq!(s.confusion(&[0.0, 0.0, 1.0])[2], vec![10, 0, 10]);
    }

    #[test]
    fn fitted_offsets_recover_the_lost_class() {
        let s = set();
        let grid: Vec<f32> = (-8..=8).map(|i| i as f32 * 0.25).collect();
        let offsets = fit_offsets(&s, &grid, 3, Objective::Pixels);
        assert_eq!(offsets[0], 0.0, "the background is the reference");
        let conf = s.confusion(&offsets);
        // Label 1 must give up the pixels it wins by 0.6 and keep its own (3.0); label 2 must
        // then beat the background's 1.5 margin without taking them: every pixel right. A
        // greedy ascent that moved label 1 by the first value of its plateau (−2) stays at 0.75.
        assert_eq!(conf, vec![vec![10, 0, 0], vec![0, 10, 0], vec![0, 0, 20]], "offsets {offsets:?}");
        assert!((mean_object_iou(&conf) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn largest_blobs_keep_one_blob_per_label_and_frame() {
        // Two 3×4 frames. Frame 1: label 1 in a blob of 3 (diagonal neighbours join) and a lone
        // pixel; label 2 in one blob of 2. Frame 2: label 1 twice, sizes 1 and 2.
        #[rustfmt::skip]
        let mut labels = vec![
            1, 0, 0, 1,
            0, 1, 2, 0,
            0, 1, 2, 0,

            1, 0, 1, 1,
            0, 0, 0, 0,
            0, 0, 0, 0,
        ];
        keep_largest_blobs(&mut labels, &[(3, 4), (3, 4)]);
        #[rustfmt::skip]
        let want = vec![
            1, 0, 0, 0,
            0, 1, 2, 0,
            0, 1, 2, 0,

            0, 0, 1, 1,
            0, 0, 0, 0,
            0, 0, 0, 0,
        ];
        assert_eq!(labels, want);
    }

    #[test]
    fn the_blob_objective_forgives_stray_false_positives() {
        // One 1×6 frame: label 1 truly covers pixels 0–1; its logit also wins a stray pixel 4.
        let mut s = LogitSet::new(2);
        for (i, t) in [1u8, 1, 0, 0, 0, 0].into_iter().enumerate() {
            s.logits.extend(if i < 2 || i == 4 { [0.0, 1.0] } else { [1.0, 0.0] });
            s.truth.push(t);
        }
        s.grids.push((1, 6));
        let p = s.predict(&[0.0, 0.0]);
        assert_eq!(p, vec![1, 1, 0, 0, 1, 0]);
        let ious = |o| class_ious(&s.confusion_of(&p, o))[1].unwrap();
        assert!((ious(Objective::Pixels) - 2.0 / 3.0).abs() < 1e-12);
        assert_eq!(ious(Objective::LargestBlob), 1.0, "the stray pixel is its own, smaller blob");
        assert_eq!("largest-blob".parse::<Objective>().unwrap(), Objective::LargestBlob);
        assert!("blob".parse::<Objective>().is_err());
    }

    #[test]
    fn push_checks_sizes_and_takes_pixel_major_samples() {
        let mut s = LogitSet::new(2);
        // 2 labels × 2 × 3 frame; keep the top-left 2 × 2 with stride 1.
        let logits = [0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 10.0, 11.0, 12.0, 13.0, 14.0, 15.0];
        s.push(&logits, &[0, 1, 1, 0, 0, 1], 2, 3, 2, 2, 1).unwrap();
        assert_eq!(s.logits, vec![0.0, 10.0, 1.0, 11.0, 3.0, 13.0, 4.0, 14.0]);
        assert_eq!(s.truth, vec![0, 1, 0, 0]);
        assert_eq!(s.grids, vec![(2, 2)]);
        assert!(s.push(&logits[..11], &[0; 6], 2, 3, 2, 2, 1).is_err());
        assert!(s.push(&logits, &[0; 6], 2, 3, 3, 2, 1).is_err());
    }
}
