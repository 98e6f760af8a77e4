//! Bilinear upsampling followed by a 3×3 convolution, computed at the input's resolution.
//!
//! The PSPNet's up-blocks resize by 2 (bilinear, `align_corners=True`) and then convolve 3×3
//! (padding 1) to fewer channels. Both are linear, and the resize acts on each channel plane
//! alone, so it commutes with the convolution's channel mixing:
//!
//! `conv(U x)[o, p] = Σ_δ [p+δ inside] (U z_δ)[o, p+δ]`, with `z_δ = W_δ · x`,
//!
//! where `δ` runs over the nine kernel offsets and `W_δ` is the `[K, C]` slice of the weight at
//! that offset. So one gemm `[h·w, C] · [C, 9K]` at the **input** resolution gives every `z_δ`,
//! and each output pixel sums four bilinear taps of nine of them. That is as many multiplications
//! as a Winograd F(4×4) convolution at the output resolution for ×2 (`9/4` per output and channel
//! pair), but without its transforms, without resizing the wide input, as one large gemm with
//! plain f32 rounding: for the reference `up_1` (1024 → 256, 15×20 → 30×40, two crops) 51 → 37 ms,
//! and `up_2` (256 → 64, 30×40 → 60×80) 25 → 13 ms on a 2-core AVX2 machine.
//!
//! [`upsampled_patches_3x3`] is the same idea for `up_3` in `PspNet::forward_at`: the chosen
//! pixels' 3×3 patches of the resized map, read through the taps without resizing it.
//!
//! Only inference on burn-flex uses them ([`crate::nn::ops::upsample_conv3x3`] and
//! `PspNet::forward_at` decide); the offset-major weights are cached in the estimator's
//! [`WeightCache`](crate::nn::winograd::WeightCache).

use super::winograd::{SharedMut, for_each, gemm_into};

/// A 3×3 filter bank `[K, C, 3, 3]` rearranged as the row-major `[C, 9K]` right-hand side of the
/// low-resolution gemm: column `δ·K + o` holds `W[o, ·, ky, kx]` for `δ = 3·ky + kx`.
#[derive(Debug)]
pub struct OffsetFilters {
    channels: usize,
    outputs: usize,
    w: Vec<f32>,
}

impl OffsetFilters {
    /// Rearranges `weight: [K, C, 3, 3]` (PyTorch layout, row-major).
    pub fn new(weight: &[f32], outputs: usize, channels: usize) -> Option<Self> {
        if weight.len() != outputs * channels * 9 || outputs == 0 || channels == 0 {
            return None;
        }
        let n = 9 * outputs;
        let mut w = vec![0.0f32; channels * n];
        for o in 0..outputs {
            for c in 0..channels {
                for d in 0..9 {
                    w[c * n + d * outputs + o] = weight[(o * channels + c) * 9 + d];
                }
            }
        }
        Some(Self { channels, outputs, w })
    }
}

/// The two source indices and weights of each output of a bilinear resize along one axis (PyTorch's
/// formula; `i0 == i1` at the upper edge).
pub type Taps = [(usize, usize, f32, f32)];

/// `y = PReLU(conv3x3(resize(x)) + bias)` for `x: [b, C, h, w]` (row-major), where `resize` is
/// given by the row and column taps (`rows.len() × cols.len()` outputs), the convolution has
/// padding 1, stride 1 and no dilation, and `prelu` is the single slope of a PReLU (`None`: no
/// activation). Returns `[b, K, oh, ow]` row-major, or `None` when the shapes disagree.
pub fn upsample_conv3x3(
    x: &[f32],
    shape: [usize; 4],
    rows: &Taps,
    cols: &Taps,
    filters: &OffsetFilters,
    bias: Option<&[f32]>,
    prelu: Option<f32>,
) -> Option<Vec<f32>> {
    let [b_n, c_n, h, w] = shape;
    let k_n = filters.outputs;
    let (oh, ow) = (rows.len(), cols.len());
    if c_n != filters.channels
        || x.len() != b_n * c_n * h * w
        || bias.is_some_and(|b| b.len() != k_n)
        || b_n == 0
        || oh == 0
        || ow == 0
        || rows.iter().any(|&(i0, i1, _, _)| i0.max(i1) >= h)
        || cols.iter().any(|&(i0, i1, _, _)| i0.max(i1) >= w)
    {
        return None;
    }
    let s = h * w;
    let n = 9 * k_n;

    // z[b] = x[b]ᵀ · W: [s, C] (x read in place, column-major) times [C, 9K], split into column
    // blocks so that both threads share each image's product.
    let mut z = vec![0.0f32; b_n * s * n];
    let z_ptr = SharedMut(z.as_mut_ptr());
    let block = n.div_ceil(BLOCKS_PER_IMAGE).next_multiple_of(16).min(n);
    let blocks = n.div_ceil(block);
    let product = |task: usize| {
        let (b, j0) = (task / blocks, (task % blocks) * block);
        let width = block.min(n - j0);
        let lhs = &x[b * c_n * s..(b + 1) * c_n * s];
        // SAFETY: task (b, j0) writes columns j0..j0 + width of image b's rows only; every
        // operand index lies inside its slice for the strides given.
        unsafe { gemm_into([s, width, c_n], z_ptr.at(b * s * n + j0), n, false, lhs.as_ptr(), [1, s], filters.w.as_ptr().add(j0), n) };
    };
    for_each(b_n * blocks, b_n * s * c_n * n, &product);

    // Each output row: Σ over the nine offsets inside the map of the four taps of z_δ, over K
    // contiguous outputs; then PReLU and a transposing store into NCHW.
    let mut y = vec![0.0f32; b_n * k_n * oh * ow];
    let y_ptr = SharedMut(y.as_mut_ptr());
    let row = |task: usize| {
        let (b, oy) = (task / oh, task % oh);
        let z = &z[b * s * n..(b + 1) * s * n];
        let mut acc = vec![0.0f32; ow * k_n];
        for ox in 0..ow {
            let out = &mut acc[ox * k_n..(ox + 1) * k_n];
            if let Some(bias) = bias {
                out.copy_from_slice(bias);
            }
            for ky in 0..3 {
                let Some(&(y0, y1, wy0, wy1)) = (oy + ky).checked_sub(1).and_then(|q| rows.get(q)) else { continue };
                for kx in 0..3 {
                    let Some(&(x0, x1, wx0, wx1)) = (ox + kx).checked_sub(1).and_then(|q| cols.get(q)) else { continue };
                    let d = (3 * ky + kx) * k_n;
                    for (pixel, weight) in [(y0 * w + x0, wy0 * wx0), (y0 * w + x1, wy0 * wx1), (y1 * w + x0, wy1 * wx0), (y1 * w + x1, wy1 * wx1)] {
                        let src = &z[pixel * n + d..pixel * n + d + k_n];
                        for (a, &v) in out.iter_mut().zip(src) {
                            *a += weight * v;
                        }
                    }
                }
            }
            if let Some(slope) = prelu {
                for a in out.iter_mut() {
                    if *a < 0.0 {
                        *a *= slope;
                    }
                }
            }
        }
        for o in 0..k_n {
            // SAFETY: task (b, oy) writes row oy of every output plane of image b only.
            let dst = unsafe { std::slice::from_raw_parts_mut(y_ptr.at(((b * k_n + o) * oh + oy) * ow), ow) };
            for (ox, d) in dst.iter_mut().enumerate() {
                *d = acc[ox * k_n + o];
            }
        }
    };
    for_each_vectorised(b_n * oh, b_n * oh * ow * 36 * k_n, &row);
    Some(y)
}

/// The zero-padded 3×3 neighbourhoods, in the resized map, of the row-major pixels `choose [b, n]`
/// of that map (`rows.len() × cols.len()`), read through the bilinear taps from `x: [b, C, h, w]`
/// without resizing it: rows `[b·n, C·9]` in the `(channel, ky, kx)` order of a conv weight's last
/// three axes. `None` when the shapes disagree or a pixel lies outside the map.
pub fn upsampled_patches_3x3(x: &[f32], shape: [usize; 4], rows: &Taps, cols: &Taps, choose: &[i64], n: usize) -> Option<Vec<f32>> {
    let [b_n, c_n, h, w] = shape;
    let (oh, ow) = (rows.len(), cols.len());
    if x.len() != b_n * c_n * h * w
        || choose.len() != b_n * n
        || choose.iter().any(|&p| p < 0 || p as usize >= oh * ow)
        || rows.iter().any(|&(i0, i1, _, _)| i0.max(i1) >= h)
        || cols.iter().any(|&(i0, i1, _, _)| i0.max(i1) >= w)
    {
        return None;
    }
    let width = c_n * 9;
    let mut out = vec![0.0f32; b_n * n * width];
    let out_ptr = SharedMut(out.as_mut_ptr());
    let point = |task: usize| {
        let b = task / n;
        let (py, px) = (choose[task] as usize / ow, choose[task] as usize % ow);
        // SAFETY: task i writes row i only.
        let dst = unsafe { std::slice::from_raw_parts_mut(out_ptr.at(task * width), width) };
        for ky in 0..3 {
            let Some(&(y0, y1, wy0, wy1)) = (py + ky).checked_sub(1).and_then(|q| rows.get(q)) else { continue };
            for kx in 0..3 {
                let Some(&(x0, x1, wx0, wx1)) = (px + kx).checked_sub(1).and_then(|q| cols.get(q)) else { continue };
                for c in 0..c_n {
                    let plane = &x[(b * c_n + c) * h * w..(b * c_n + c + 1) * h * w];
                    let top = wx0 * plane[y0 * w + x0] + wx1 * plane[y0 * w + x1];
                    let bottom = wx0 * plane[y1 * w + x0] + wx1 * plane[y1 * w + x1];
                    dst[c * 9 + ky * 3 + kx] = wy0 * top + wy1 * bottom;
                }
            }
        }
    };
    for_each(b_n * n, b_n * n * width * 4, &point);
    Some(out)
}

/// Column blocks per image of the low-resolution gemm: enough for two to four threads to share
/// one image's product, few enough that each block's gemm packs a wide panel.
const BLOCKS_PER_IMAGE: usize = 4;

/// [`for_each`] with each task compiled for AVX2 + FMA where the CPU has them (the tap sums are
/// `axpy` loops over the output channels; the crate is built for baseline x86-64).
fn for_each_vectorised<F: Fn(usize) + Sync>(n: usize, work: usize, f: &F) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
            #[target_feature(enable = "avx2,fma")]
            unsafe fn wide<F: Fn(usize)>(f: &F, i: usize) {
                f(i)
            }
            // SAFETY: the CPU supports AVX2 and FMA (checked above).
            return for_each(n, work, &|i| unsafe { wide(f, i) });
        }
    }
    for_each(n, work, f)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An f64 reference: the bilinear resize (the same taps), then a direct 3×3 convolution with
    /// zero padding 1, bias and PReLU.
    fn direct(x: &[f32], [b_n, c_n, h, w]: [usize; 4], rows: &Taps, cols: &Taps, weight: &[f32], k_n: usize, bias: &[f32], slope: f32) -> Vec<f64> {
        let (oh, ow) = (rows.len(), cols.len());
        let mut up = vec![0.0f64; b_n * c_n * oh * ow];
        for bc in 0..b_n * c_n {
            for (oy, &(y0, y1, wy0, wy1)) in rows.iter().enumerate() {
                for (ox, &(x0, x1, wx0, wx1)) in cols.iter().enumerate() {
                    let at = |yy: usize, xx: usize| x[bc * h * w + yy * w + xx] as f64;
                    up[bc * oh * ow + oy * ow + ox] = wy0 as f64 * (wx0 as f64 * at(y0, x0) + wx1 as f64 * at(y0, x1))
                        + wy1 as f64 * (wx0 as f64 * at(y1, x0) + wx1 as f64 * at(y1, x1));
                }
            }
        }
        let mut y = vec![0.0f64; b_n * k_n * oh * ow];
        for b in 0..b_n {
            for o in 0..k_n {
                for oy in 0..oh {
                    for ox in 0..ow {
                        let mut acc = bias[o] as f64;
                        for c in 0..c_n {
                            for ky in 0..3 {
                                for kx in 0..3 {
                                    let (iy, ix) = (oy as isize + ky as isize - 1, ox as isize + kx as isize - 1);
                                    if iy < 0 || ix < 0 || iy >= oh as isize || ix >= ow as isize {
                                        continue;
                                    }
                                    acc += weight[((o * c_n + c) * 3 + ky) * 3 + kx] as f64
                                        * up[((b * c_n + c) * oh + iy as usize) * ow + ix as usize];
                                }
                            }
                        }
                        y[((b * k_n + o) * oh + oy) * ow + ox] = if acc < 0.0 { acc * slope as f64 } else { acc };
                    }
                }
            }
        }
        y
    }

    fn values(n: usize, seed: u64) -> Vec<f32> {
        let mut state = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (0..n)
            .map(|_| {
                state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                ((state >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
            })
            .collect()
    }

    /// Linear taps with PyTorch's formulas, written out here independently of `ops`.
    fn taps(input: usize, output: usize, align_corners: bool) -> Vec<(usize, usize, f32, f32)> {
        (0..output)
            .map(|o| {
                let src = if align_corners {
                    if output > 1 { o as f32 * (input as f32 - 1.0) / (output as f32 - 1.0) } else { 0.0 }
                } else {
                    ((o as f32 + 0.5) * input as f32 / output as f32 - 0.5).max(0.0)
                };
                let i0 = (src.floor() as usize).min(input - 1);
                let i1 = (i0 + 1).min(input - 1);
                let f = src - i0 as f32;
                (i0, i1, 1.0 - f, f)
            })
            .collect()
    }

    #[test]
    fn equals_resize_then_direct_convolution() {
        // ×2 with aligned corners (the up-blocks), a non-integer factor with half-pixel centres,
        // and a 1-pixel input (every tap on one sample), over batches of 1 and 3.
        for &([b, c, h, w], [oh, ow], align, k, slope) in &[
            ([2usize, 5usize, 4usize, 6usize], [8usize, 12usize], true, 7usize, 0.25f32),
            ([3, 3, 5, 3], [7, 8], false, 20, 1.0),
            ([1, 4, 1, 1], [2, 3], true, 33, -0.5),
        ] {
            let x = values(b * c * h * w, 1);
            let weight = values(k * c * 9, 2);
            let bias = values(k, 3);
            let (rows, cols) = (taps(h, oh, align), taps(w, ow, align));
            let filters = OffsetFilters::new(&weight, k, c).unwrap();
            let got = upsample_conv3x3(&x, [b, c, h, w], &rows, &cols, &filters, Some(&bias), Some(slope)).unwrap();
            let want = direct(&x, [b, c, h, w], &rows, &cols, &weight, k, &bias, slope);
            assert_eq!(got.len(), want.len());
            let worst = got.iter().zip(&want).map(|(&g, &v)| (g as f64 - v).abs()).fold(0.0, f64::max);
            assert!(worst < 1e-5, "{:?} → {:?}: differs from the direct convolution by {worst}", [b, c, h, w], [oh, ow]);
        }
    }

    /// The patches read through the taps equal the patches of the resized map (zero outside it).
    #[test]
    fn patches_equal_those_of_the_resized_map() {
        let ([b, c, h, w], [oh, ow]) = ([2usize, 3usize, 4usize, 5usize], [8usize, 10usize]);
        let x = values(b * c * h * w, 4);
        let (rows, cols) = (taps(h, oh, true), taps(w, ow, true));
        let mut up = vec![0.0f32; b * c * oh * ow];
        for bc in 0..b * c {
            for (oy, &(y0, y1, wy0, wy1)) in rows.iter().enumerate() {
                for (ox, &(x0, x1, wx0, wx1)) in cols.iter().enumerate() {
                    let at = |yy: usize, xx: usize| x[bc * h * w + yy * w + xx];
                    up[bc * oh * ow + oy * ow + ox] = wy0 * (wx0 * at(y0, x0) + wx1 * at(y0, x1)) + wy1 * (wx0 * at(y1, x0) + wx1 * at(y1, x1));
                }
            }
        }
        // corners, edges and an inner pixel, per image
        let picks = [0i64, 9, 70, 79, 35, 21, 1, 10];
        let n = picks.len() / b;
        let got = upsampled_patches_3x3(&x, [b, c, h, w], &rows, &cols, &picks, n).unwrap();
        assert_eq!(got.len(), b * n * c * 9);
        for (i, &p) in picks.iter().enumerate() {
            let (bi, py, px) = (i / n, p as usize / ow, p as usize % ow);
            for ch in 0..c {
                for ky in 0..3 {
                    for kx in 0..3 {
                        let (yy, xx) = (py as isize + ky as isize - 1, px as isize + kx as isize - 1);
                        let want = if yy < 0 || xx < 0 || yy >= oh as isize || xx >= ow as isize {
                            0.0
                        } else {
                            up[((bi * c + ch) * oh + yy as usize) * ow + xx as usize]
                        };
                        let value = got[i * c * 9 + ch * 9 + ky * 3 + kx];
                        assert!((value - want).abs() < 1e-6, "pixel {p} channel {ch} tap ({ky}, {kx}): {value} against {want}");
                    }
                }
            }
        }
        // out-of-range pixels and a short `choose` are refused
        assert!(upsampled_patches_3x3(&x, [b, c, h, w], &rows, &cols, &[0, 80, 1, 2], 2).is_none());
        assert!(upsampled_patches_3x3(&x, [b, c, h, w], &rows, &cols, &[0, -1, 1, 2], 2).is_none());
        assert!(upsampled_patches_3x3(&x, [b, c, h, w], &rows, &cols, &[0, 1, 2], 2).is_none());
    }

    #[test]
    fn rejects_mismatched_shapes() {
        let filters = OffsetFilters::new(&values(4 * 3 * 9, 1), 4, 3).unwrap();
        let (rows, cols) = (taps(2, 4, true), taps(2, 4, true));
        let x = values(3 * 4, 2);
        assert!(upsample_conv3x3(&x, [1, 3, 2, 2], &rows, &cols, &filters, None, None).is_some());
        // wrong channel count, wrong data length, wrong bias length, taps beyond the input
        assert!(upsample_conv3x3(&x, [1, 4, 3, 1], &rows, &cols, &filters, None, None).is_none());
        assert!(upsample_conv3x3(&x[1..], [1, 3, 2, 2], &rows, &cols, &filters, None, None).is_none());
        assert!(upsample_conv3x3(&x, [1, 3, 2, 2], &rows, &cols, &filters, Some(&[0.0; 3]), None).is_none());
        assert!(upsample_conv3x3(&x, [1, 3, 2, 2], &taps(3, 4, true), &cols, &filters, None, None).is_none());
        assert!(OffsetFilters::new(&values(10, 1), 4, 3).is_none());
    }
}
