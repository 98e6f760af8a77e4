//! Fixture checks shared by the native tests (`tests/preprocess.rs`, `tests/metrics.rs`) and
//! the browser tests (`tests/web.rs`): each takes a fixture file's bytes and asserts parity.
//! Shapes are always read from the file.
#![allow(dead_code)]

use maskedfusion::camera::Intrinsics;
use maskedfusion::metrics;
use maskedfusion::pose::Pose;
use maskedfusion::preprocess::{self, BBox, DepthConvention, Mask};
use maskedfusion::tensorfile::TensorFile;

fn bbox4(v: &[i64]) -> BBox {
    BBox { rmin: v[0], rmax: v[1], cmin: v[2], cmax: v[3] }
}

/// mask_ops: median, both dilations, and both box helpers, all exact.
pub fn check_mask_ops(bytes: &[u8]) {
    let f = TensorFile::from_bytes(bytes).expect("mask_ops.safetensors");
    let masks = f.u8("masks").unwrap();
    let (n, h, w) = (masks.shape[0], masks.shape[1], masks.shape[2]);
    let median = f.u8("median").unwrap();
    let dilated = f.u8("dilated").unwrap();
    let callss = f.u8("dilated_callss").unwrap();
    let ycb_m = f.i64("ycb_bbox_masks").unwrap();
    let ycb_d = f.i64("ycb_bbox_dilated").unwrap();
    let lm_rect = f.i64("lm_mask_to_bbox_masks").unwrap();
    let lm_m = f.i64("lm_bbox_masks").unwrap();
    let lm_d = f.i64("lm_bbox_dilated").unwrap();
    let px = h * w;
    for i in 0..n {
        let m = Mask::new(w, h, masks.data[i * px..(i + 1) * px].to_vec()).unwrap();
        let med = preprocess::median_3x3(&m);
        let diff = med.data().iter().zip(&median.data[i * px..(i + 1) * px]).filter(|(a, b)| a != b).count();
        assert_eq!(diff, 0, "median of mask {i}: {diff} pixels differ");
        let dil = preprocess::dilate_5x5(&med);
        let diff = dil.data().iter().zip(&dilated.data[i * px..(i + 1) * px]).filter(|(a, b)| a != b).count();
        assert_eq!(diff, 0, "5×5 dilation of mask {i}: {diff} pixels differ");
        let cs = preprocess::dilate_2x1_callss(&med);
        let diff = cs.data().iter().zip(&callss.data[i * px..(i + 1) * px]).filter(|(a, b)| a != b).count();
        assert_eq!(diff, 0, "callSS dilation of mask {i}: {diff} pixels differ");
        assert_eq!(preprocess::postprocess(&m), dil);

        assert_eq!(preprocess::ycb_bbox(&m).unwrap().to_array(), ycb_m.data[i * 4..i * 4 + 4], "ycb box of mask {i}");
        assert_eq!(preprocess::ycb_bbox(&dil).unwrap().to_array(), ycb_d.data[i * 4..i * 4 + 4], "ycb box of dilated {i}");
        let rect = preprocess::linemod_mask_to_bbox(&m);
        assert_eq!(rect, lm_rect.data[i * 4..i * 4 + 4], "mask_to_bbox of mask {i}");
        assert_eq!(preprocess::linemod_bbox(rect, h, w).to_array(), lm_m.data[i * 4..i * 4 + 4], "lm box of mask {i}");
        let rect_d = preprocess::linemod_mask_to_bbox(&dil);
        assert_eq!(preprocess::linemod_bbox(rect_d, h, w).to_array(), lm_d.data[i * 4..i * 4 + 4], "lm box of dilated {i}");
    }
    let rects = f.i64("rects").unwrap();
    let lm_r = f.i64("lm_bbox_rects").unwrap();
    let ycb_r = f.i64("ycb_bbox_rects").unwrap();
    for j in 0..rects.shape[0] {
        let r: [i64; 4] = rects.data[j * 4..j * 4 + 4].try_into().unwrap();
        assert_eq!(preprocess::linemod_bbox(r, h, w).to_array(), lm_r.data[j * 4..j * 4 + 4], "lm box of rect {j} {r:?}");
        // The YCB helper sees a label image holding that rectangle, clipped to the image.
        let mut label = vec![0u8; px];
        let (r0, r1) = (r[1].max(0) as usize, ((r[1] + r[3]).min(h as i64)).max(0) as usize);
        let (c0, c1) = (r[0].max(0) as usize, ((r[0] + r[2]).min(w as i64)).max(0) as usize);
        for rr in r0..r1 {
            for cc in c0..c1 {
                label[rr * w + cc] = 1;
            }
        }
        let m = Mask::new(w, h, label).unwrap();
        assert_eq!(preprocess::ycb_bbox(&m).unwrap().to_array(), ycb_r.data[j * 4..j * 4 + 4], "ycb box of rect {j} {r:?}");
    }
}

fn k4(v: &[f32]) -> Intrinsics {
    Intrinsics::new(v[0] as f64, v[1] as f64, v[2] as f64, v[3] as f64).unwrap()
}

fn assert_cloud(got: &[[f32; 3]], want: &[f32], max_ulp: u32, what: &str) {
    assert_eq!(got.len() * 3, want.len(), "{what}: point count");
    let mut worst = 0u32;
    for (g, w) in got.iter().flatten().zip(want) {
        let ulp = (g.to_bits() as i64 - w.to_bits() as i64).unsigned_abs() as u32;
        worst = worst.max(if g == w { 0 } else { ulp });
    }
    assert!(worst <= max_ulp, "{what}: differs by {worst} ulp (allowed {max_ulp})");
}

/// backproject: LineMOD and YCB clouds from the fixture's depth, box and choose.
pub fn check_backproject(bytes: &[u8]) {
    let f = TensorFile::from_bytes(bytes).expect("backproject.safetensors");
    // LineMOD
    let depth = f.u16("lm_depth").unwrap();
    let w = depth.shape[1];
    let d: Vec<f32> = depth.data.iter().map(|&v| v as f32).collect();
    let k = k4(&f.f32("lm_K").unwrap().data);
    let bbox = bbox4(&f.i64("lm_bbox").unwrap().data);
    let choose: Vec<usize> = f.i64("lm_choose").unwrap().data.iter().map(|&c| c as usize).collect();
    let cloud = preprocess::backproject(&d, w, &k, &bbox, &choose, DepthConvention::LineModMillimetres).unwrap();
    assert_cloud(&cloud, &f.f32("lm_cloud").unwrap().data, 0, "LineMOD cloud");
    // YCB, both float paths.
    let depth = f.u16("ycb_depth").unwrap();
    let w = depth.shape[1];
    let d: Vec<f32> = depth.data.iter().map(|&v| v as f32).collect();
    let k = k4(&f.f32("ycb_K").unwrap().data);
    let factor = f.f32("ycb_factor_depth").unwrap().data[0];
    let bbox = bbox4(&f.i64("ycb_bbox").unwrap().data);
    let choose: Vec<usize> = f.i64("ycb_choose").unwrap().data.iter().map(|&c| c as usize).collect();
    let cloud = preprocess::backproject(&d, w, &k, &bbox, &choose, DepthConvention::Ycb { factor_depth: factor }).unwrap();
    assert_cloud(&cloud, &f.f32("ycb_cloud").unwrap().data, 0, "YCB cloud (f32 path)");
    let cloud64 =
        preprocess::backproject(&d, w, &k, &bbox, &choose, DepthConvention::YcbF64 { factor_depth: factor as f64 }).unwrap();
    assert_cloud(&cloud64, &f.f32("ycb_cloud_f64path").unwrap().data, 0, "YCB cloud (f64 path)");
}

fn mat3(v: &[f32]) -> [[f64; 3]; 3] {
    let v: Vec<f64> = v.iter().map(|&x| x as f64).collect();
    [[v[0], v[1], v[2]], [v[3], v[4], v[5]], [v[6], v[7], v[8]]]
}

fn rel_close(a: f64, b: f64, rtol: f64, what: &str) {
    let tol = rtol * b.abs().max(1e-12);
    assert!((a - b).abs() <= tol.max(1e-9), "{what}: {a} vs reference {b}");
}

/// metrics: ADD, ADD-S both ways (with the NN indices), LineMOD pass, YCB AUC and < 2 cm.
pub fn check_metrics(bytes: &[u8]) {
    let f = TensorFile::from_bytes(bytes).expect("metrics.safetensors");
    let mp = f.f32("model_points").unwrap();
    let (nm, np) = (mp.shape[0], mp.shape[1]);
    let dia = f.f32("diameter").unwrap().data;
    let (rg, re) = (f.f32("R_gt").unwrap(), f.f32("R_est").unwrap());
    let (tg, te) = (f.f32("t_gt").unwrap().data, f.f32("t_est").unwrap().data);
    let npairs = rg.shape[1];
    let add_ref = f.f32("add").unwrap().data;
    let adds_ref = f.f32("adds").unwrap().data;
    let e2g_ref = f.f32("adds_est2gt").unwrap().data;
    let nn_ref = f.i64("adds_est2gt_nn").unwrap().data;
    let pass_add = f.i64("lm_pass_add").unwrap().data;
    let pass_adds = f.i64("lm_pass_adds").unwrap().data;
    let mut all_add = Vec::new();
    let mut all_adds = Vec::new();
    let aucs = f.f32("ycb_auc_adds").unwrap().data;
    let auc_add = f.f32("ycb_auc_add").unwrap().data;
    let lt_adds = f.f32("ycb_lt2cm_adds").unwrap().data;
    let lt_add = f.f32("ycb_lt2cm_add").unwrap().data;
    for m in 0..nm {
        let pts: Vec<[f64; 3]> =
            (0..np).map(|i| [0, 1, 2].map(|k| mp.data[(m * np + i) * 3 + k] as f64)).collect();
        let d_ref = dia[m] as f64;
        let d_ours = metrics::diameter(&pts);
        rel_close(d_ours, d_ref, 1e-6, "diameter");
        let (mut adds_m, mut add_m) = (Vec::new(), Vec::new());
        for p in 0..npairs {
            let i = m * npairs + p;
            let gt = Pose { rotation: mat3(&rg.data[i * 9..i * 9 + 9]), translation: [0, 1, 2].map(|k| tg[i * 3 + k] as f64) };
            let est = Pose { rotation: mat3(&re.data[i * 9..i * 9 + 9]), translation: [0, 1, 2].map(|k| te[i * 3 + k] as f64) };
            let a = metrics::add(&pts, &gt, &est).unwrap();
            rel_close(a, add_ref[i] as f64, 1e-6, &format!("ADD model {m} pair {p}"));
            let s = metrics::adds(&pts, &gt, &est).unwrap();
            rel_close(s, adds_ref[i] as f64, 1e-6, &format!("ADD-S model {m} pair {p}"));
            let (e, nn) = metrics::adds_est2gt(&pts, &gt, &est).unwrap();
            rel_close(e, e2g_ref[i] as f64, 1e-6, &format!("ADD-S est→gt model {m} pair {p}"));
            let nn_want: Vec<usize> = nn_ref[i * np..(i + 1) * np].iter().map(|&v| v as usize).collect();
            assert_eq!(nn, nn_want, "nearest GT points, model {m} pair {p}");
            assert_eq!(metrics::linemod_pass(a, d_ref) as i64, pass_add[i], "LineMOD ADD pass model {m} pair {p}");
            assert_eq!(metrics::linemod_pass(e, d_ref) as i64, pass_adds[i], "LineMOD ADD-S pass model {m} pair {p}");
            adds_m.push(s);
            add_m.push(a);
        }
        rel_close(metrics::vocap_auc(&adds_m, metrics::YCB_AUC_MAX), aucs[m] as f64, 1e-6, "AUC ADD-S");
        rel_close(metrics::vocap_auc(&add_m, metrics::YCB_AUC_MAX), auc_add[m] as f64, 1e-6, "AUC ADD");
        rel_close(metrics::fraction_below(&adds_m, metrics::YCB_LT_THRESHOLD), lt_adds[m] as f64, 1e-6, "<2cm ADD-S");
        rel_close(metrics::fraction_below(&add_m, metrics::YCB_LT_THRESHOLD), lt_add[m] as f64, 1e-6, "<2cm ADD");
        all_adds.extend(adds_m);
        all_add.extend(add_m);
    }
    // The last entry pools all pairs.
    let pooled = aucs.len() - 1;
    rel_close(metrics::vocap_auc(&all_adds, metrics::YCB_AUC_MAX), aucs[pooled] as f64, 1e-6, "pooled AUC ADD-S");
    rel_close(metrics::vocap_auc(&all_add, metrics::YCB_AUC_MAX), auc_add[pooled] as f64, 1e-6, "pooled AUC ADD");
    rel_close(metrics::fraction_below(&all_adds, 0.02), lt_adds[pooled] as f64, 1e-6, "pooled <2cm ADD-S");
    rel_close(metrics::fraction_below(&all_add, 0.02), lt_add[pooled] as f64, 1e-6, "pooled <2cm ADD");
}
