//! A dependency-free loss-curve PNG from a training `log.csv` (column 3 = loss, column 4 =
//! distance): per-point values are averaged in windows, drawn as two polylines.

use crate::error::{Error, Result};
use std::path::Path;

const W: u32 = 640;
const H: u32 = 360;
const MARGIN: u32 = 30;

fn line(img: &mut image::RgbImage, (x0, y0): (f32, f32), (x1, y1): (f32, f32), c: [u8; 3]) {
    let n = ((x1 - x0).abs().max((y1 - y0).abs()).ceil() as usize).max(1);
    for i in 0..=n {
        let t = i as f32 / n as f32;
        let (x, y) = (x0 + (x1 - x0) * t, y0 + (y1 - y0) * t);
        if x >= 0.0 && y >= 0.0 && (x as u32) < W && (y as u32) < H {
            img.put_pixel(x as u32, y as u32, image::Rgb(c));
        }
    }
}

fn smooth(v: &[f64], buckets: usize) -> Vec<f64> {
    if v.is_empty() {
        return Vec::new();
    }
    let size = v.len().div_ceil(buckets).max(1);
    v.chunks(size).map(|c| c.iter().sum::<f64>() / c.len() as f64).collect()
}

/// Draws loss (blue) and distance (orange), each scaled to its own range, to `png`.
pub fn loss_curve(csv: &Path, png: &Path) -> Result<()> {
    let text = std::fs::read_to_string(csv).map_err(|e| Error::Io(format!("{}: {e}", csv.display())))?;
    let mut loss = Vec::new();
    let mut dis = Vec::new();
    for l in text.lines().skip(1) {
        let f: Vec<&str> = l.split(',').collect();
        if let (Some(a), Some(b)) = (f.get(2).and_then(|s| s.parse::<f64>().ok()), f.get(3).and_then(|s| s.parse::<f64>().ok())) {
            if a.is_finite() && b.is_finite() {
                loss.push(a);
                dis.push(b);
            }
        }
    }
    let mut img = image::RgbImage::from_pixel(W, H, image::Rgb([255, 255, 255]));
    line(&mut img, (MARGIN as f32, (H - MARGIN) as f32), ((W - MARGIN) as f32, (H - MARGIN) as f32), [0, 0, 0]);
    line(&mut img, (MARGIN as f32, MARGIN as f32), (MARGIN as f32, (H - MARGIN) as f32), [0, 0, 0]);
    for (series, colour) in [(smooth(&loss, 300), [31, 119, 180]), (smooth(&dis, 300), [255, 127, 14])] {
        if series.len() < 2 {
            continue;
        }
        let (lo, hi) = series.iter().fold((f64::MAX, f64::MIN), |(a, b), &v| (a.min(v), b.max(v)));
        let span = (hi - lo).max(1e-12);
        let pts: Vec<(f32, f32)> = series
            .iter()
            .enumerate()
            .map(|(i, &v)| {
                let x = MARGIN as f32 + (W - 2 * MARGIN) as f32 * i as f32 / (series.len() - 1) as f32;
                let y = (H - MARGIN) as f32 - (H - 2 * MARGIN) as f32 * ((v - lo) / span) as f32;
                (x, y)
            })
            .collect();
        for p in pts.windows(2) {
            line(&mut img, p[0], p[1], colour);
        }
    }
    img.save(png).map_err(|e| Error::Io(format!("{}: {e}", png.display())))
}
