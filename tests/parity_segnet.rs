//! SegNet parity with the reference PyTorch code on every CPU backend: logits within 5e-4
//! absolute, labels equal wherever the reference's top-1/top-2 margin exceeds 1e-3.
#![cfg(all(feature = "native", not(target_arch = "wasm32")))]

mod nn_common;

use maskedfusion::nn::SegNet;
use maskedfusion::weights::segnet_from_state_dict;
use nn_common::*;

const MARGIN: f32 = 1e-3;

#[test]
fn segnet_matches_reference() {
    let case = Case::load("segnet");
    let dict = state_dict("segnet");
    let config = reference_config(None, Some(&dict));
    let input = case.f32("input");
    let labels = case.i64("labels");
    let margin = case.f32("label_margin");
    for (backend, device) in devices() {
        let _conv = conv_path(backend);
        let net = segnet_from_state_dict(dict.clone(), &config.segnet, &device).expect("import");
        let start = std::time::Instant::now();
        let logits = net.forward(tensor::<4>(&input, &device)).expect("forward");
        let got_labels: Vec<i64> =
            SegNet::labels(logits.clone()).into_data().try_into_vec_as::<i64>().expect("labels readback");
        let logits = values(logits);
        println!("segnet first forward [{backend}]: {:.0} ms", start.elapsed().as_secs_f64() * 1e3);
        check("segnet.logits", backend, &logits, &case.f32("logits"), 5e-4);
        let mut compared = 0;
        for (i, (&got, &want)) in got_labels.iter().zip(&labels.data).enumerate() {
            if margin.data[i] > MARGIN {
                compared += 1;
                assert_eq!(got, want, "label of pixel {i} [{backend}] (margin {})", margin.data[i]);
            }
        }
        assert_eq!(got_labels.len(), labels.len());
        println!("segnet.labels [{backend}]: {compared} of {} pixels compared, all equal", labels.len());
    }
}

#[test]
fn segnet_rejects_sizes_not_divisible_by_32() {
    let device = burn::prelude::Device::flex();
    let net = SegNet::new(&maskedfusion::nn::NetConfig::lite().segnet, &device).unwrap();
    let err = net.forward(burn::prelude::Tensor::zeros([1, 3, 48, 64], &device)).unwrap_err();
    assert_eq!(err.code(), "SIZE_MISMATCH", "{err}");
}
