//! PoseRefineNet parity with the reference PyTorch code on every CPU backend (1e-4 absolute).
#![cfg(all(feature = "native", not(target_arch = "wasm32")))]

mod nn_common;

use maskedfusion::weights::refiner_from_state_dict;
use nn_common::*;

#[test]
fn refiner_matches_reference() {
    let case = Case::load("refiner");
    let dict = state_dict("refiner");
    let mut config = reference_config(None, None);
    config.refiner.num_objects = dict.tensors.get("conv3_t.bias").map(|t| t.shape[0] / 3).expect("conv3_t.bias");
    let points = case.f32("new_points");
    let emb = case.f32("emb");
    let obj = case.i64("obj");
    for (backend, device) in devices() {
        let _conv = conv_path(backend);
        let net = refiner_from_state_dict(dict.clone(), &config.refiner, &device).expect("import");
        let out = net
            .forward(tensor::<3>(&points, &device), tensor::<3>(&emb, &device), int_tensor(&obj, [1], &device))
            .expect("forward");
        check("refiner.pred_r", backend, &values(out.rotation), &case.f32("pred_r"), 1e-4);
        check("refiner.pred_t", backend, &values(out.translation), &case.f32("pred_t"), 1e-4);
    }
}
