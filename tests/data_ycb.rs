//! The MAT-file and YCB-Video readers on fixtures written by scipy's MATLAB writer
//! (`tests/data/make_ycb_meta.py`), compressed (MATLAB's default) and plain.
#![cfg(not(target_arch = "wasm32"))]
mod data_common;

use maskedfusion::data::mat5::{self, MatValue};
use maskedfusion::data::ycb::{YcbVideo, parse_meta};
use std::path::PathBuf;

fn fixture(name: &str) -> Vec<u8> {
    std::fs::read(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/data").join(name)).unwrap()
}

#[test]
fn mat5_reads_scipy_files() {
    for name in ["ycb_meta_compressed.mat", "ycb_meta_plain.mat"] {
        let v = mat5::parse(&fixture(name)).unwrap();
        let (dims, data) = v["vertmap"].numeric().unwrap();
        assert_eq!(dims, &[6, 8, 3]);
        // numpy arange(144).reshape(6, 8, 3) / 100, element (r, c, k) = (24 r + 3 c + k) / 100.
        assert!((v["vertmap"].at(&[2, 5, 1]).unwrap() - (24.0 * 2.0 + 15.0 + 1.0) / 100.0).abs() < 1e-6);
        assert_eq!(data.len(), 144);
        assert_eq!(v["note"], MatValue::Char("fixture".into()));
        assert_eq!(v["extra"].field("a").and_then(|a| a.at(&[0, 2])), Some(3.0));
        assert_eq!(v["extra"].field("b"), Some(&MatValue::Char("text".into())));
        match &v["list"] {
            MatValue::Cell { items, .. } => {
                assert_eq!(items.len(), 2);
                assert_eq!(items[0].at(&[0, 0]), Some(7.0));
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(v["center"].at(&[0, 1]), Some(200.25));
    }
}

#[test]
fn ycb_meta_and_frame() {
    let meta = parse_meta(&fixture("ycb_meta_compressed.mat")).unwrap();
    assert_eq!(meta.cls_indexes, vec![1, 15]);
    assert_eq!(meta.factor_depth, 10000.0);
    assert_eq!((meta.intrinsics.fx, meta.intrinsics.cy), (1066.778, 241.3109));
    let (c, s) = (30f64.to_radians().cos(), 30f64.to_radians().sin());
    let (c2, s2) = (10f64.to_radians().cos(), 10f64.to_radians().sin());
    // Rz(30°)·Rx(10°), first row: (c, −s·c2, s·s2).
    let r = meta.poses[0].rotation;
    assert!((r[0][0] - c).abs() < 1e-12 && (r[0][1] + s * c2).abs() < 1e-12 && (r[0][2] - s * s2).abs() < 1e-12);
    assert_eq!(meta.poses[0].translation, [0.05, -0.02, 0.8]);
    assert_eq!(meta.poses[1].translation, [-0.1, 0.03, 1.1]);
    assert_eq!(parse_meta(&fixture("ycb_meta_plain.mat")).unwrap(), meta);

    // A 8×6 frame folder around the fixture.
    let dir = data_common::scratch("ycb_frame");
    std::fs::write(dir.join("000001-meta.mat"), fixture("ycb_meta_compressed.mat")).unwrap();
    image::RgbImage::from_pixel(8, 6, image::Rgb([10, 20, 30])).save(dir.join("000001-color.png")).unwrap();
    let depth: Vec<u16> = (0..48).map(|i| 8000 + i as u16).collect();
    image::ImageBuffer::<image::Luma<u16>, _>::from_raw(8, 6, depth).unwrap().save(dir.join("000001-depth.png")).unwrap();
    let labels: Vec<u8> = (0..48).map(|i| if i < 10 { 1 } else if i >= 40 { 15 } else { 0 }).collect();
    image::GrayImage::from_raw(8, 6, labels).unwrap().save(dir.join("000001-label.png")).unwrap();
    let video = YcbVideo::open(&dir).unwrap();
    assert_eq!(video.frames().unwrap(), vec![1]);
    let s = video.sample(1).unwrap();
    assert!((s.depth.data[0] - 0.8).abs() < 1e-6, "raw / factor_depth = metres");
    assert_eq!(s.objects.len(), 2);
    assert_eq!((s.objects[0].obj_id, s.objects[0].mask.count()), (1, 10));
    assert_eq!((s.objects[1].obj_id, s.objects[1].mask.count()), (15, 8));
    assert!(video.sample(2).is_err());
}
