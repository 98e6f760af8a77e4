//! `.pth` import: both container formats, the strict key mapping against the reference
//! `state_dict` listings, clear errors for corrupted / truncated / foreign checkpoints, and the
//! round trip through burn's own format.
#![cfg(all(feature = "native", not(target_arch = "wasm32")))]

mod nn_common;

use burn::prelude::*;
use maskedfusion::nn::{NetConfig, PoseNet, PoseRefineNet, SegNet};
use maskedfusion::weights::pth::{read_state_dict, read_state_dict_bytes};
use maskedfusion::weights::reference_keys::{PoseNetKeys, RefinerKeys, SegNetKeys};
use maskedfusion::weights::{
    KeyMap, StateValues, expected_keys, load_bytes, posenet_from_state_dict, refiner_from_state_dict, save_bytes,
};
use nn_common::*;

/// `key → shape` of a `*_state_dict.txt` listing (`key<TAB>[shape]<TAB>dtype`).
fn listing(name: &str) -> Vec<(String, Vec<usize>)> {
    let text = String::from_utf8(read_fixture(&format!("{name}_state_dict.txt"))).unwrap();
    text.lines()
        .filter(|l| !l.trim().is_empty())
        .map(|line| {
            let mut cols = line.split('\t');
            let key = cols.next().unwrap().to_string();
            let shape = cols.next().unwrap().trim_matches(|c| c == '[' || c == ']');
            let shape = shape.split(',').filter(|s| !s.trim().is_empty()).map(|s| s.trim().parse().unwrap()).collect();
            (key, shape)
        })
        .collect()
}

fn assert_keys_match(name: &str, mut expected: Vec<(String, Vec<usize>)>, keys: &dyn KeyMap) {
    let mut reference: Vec<_> = listing(name).into_iter().filter(|(k, _)| !keys.ignored(k)).collect();
    expected.sort();
    reference.sort();
    assert_eq!(expected, reference, "{name}: module keys vs the reference state_dict");
}

#[test]
fn module_keys_are_the_reference_state_dict_keys() {
    let device = Device::flex();
    let config = NetConfig::reference();
    let mf = PoseNet::new(&config.posenet, &device).unwrap();
    assert_keys_match("maskedfusion_posenet", expected_keys(&mf, &PoseNetKeys), &PoseNetKeys);
    let df = PoseNet::new(&NetConfig::reference_densefusion().posenet, &device).unwrap();
    assert_keys_match("densefusion_posenet", expected_keys(&df, &PoseNetKeys), &PoseNetKeys);
    let refiner = PoseRefineNet::new(&config.refiner, &device).unwrap();
    assert_keys_match("refiner", expected_keys(&refiner, &RefinerKeys), &RefinerKeys);
    let segnet = SegNet::new(&config.segnet, &device).unwrap();
    assert_keys_match("segnet", expected_keys(&segnet, &SegNetKeys), &SegNetKeys);
}

#[test]
fn zip_and_legacy_containers_read_the_same_weights() {
    let zip = state_dict("refiner");
    let legacy = state_dict("refiner_legacy_format");
    assert_eq!(zip.len(), 24);
    assert_eq!(zip, legacy);
    // And from memory, gzipped or not.
    let gz = read_fixture("refiner_legacy_format.pth.gz");
    assert_eq!(read_state_dict_bytes(&gz).unwrap(), legacy);
    let mut raw = Vec::new();
    std::io::Read::read_to_end(&mut flate2::read::GzDecoder::new(&gz[..]), &mut raw).unwrap();
    assert_eq!(read_state_dict_bytes(&raw).unwrap(), legacy);
}

#[test]
fn segnet_batch_counters_are_int_and_ignored() {
    let dict = state_dict("segnet");
    let counter = dict.tensors.get("bn11.num_batches_tracked").expect("counter");
    assert!(matches!(counter.values, StateValues::Other(_)));
    assert!(SegNetKeys.ignored("bn11.num_batches_tracked"));
}

fn raw_checkpoint(name: &str) -> Vec<u8> {
    let gz = read_fixture(&format!("{name}.pth.gz"));
    let mut raw = Vec::new();
    std::io::Read::read_to_end(&mut flate2::read::GzDecoder::new(&gz[..]), &mut raw).unwrap();
    raw
}

/// Asserts an `INVALID_WEIGHTS` error and returns its message.
fn invalid<T>(r: maskedfusion::Result<T>, what: &str) -> String {
    let err = r.err().unwrap_or_else(|| panic!("{what}: accepted"));
    assert_eq!(err.code(), "INVALID_WEIGHTS", "{what}: {err}");
    println!("{what}: {err}");
    err.to_string()
}

#[test]
fn corrupted_truncated_and_foreign_checkpoints_fail_clearly() {
    let device = Device::flex();
    let config = NetConfig::reference();
    // Truncated zip and truncated legacy stream.
    for name in ["refiner", "refiner_legacy_format"] {
        let raw = raw_checkpoint(name);
        for cut in [raw.len() / 2, raw.len() - 100, 64] {
            let r =
                read_state_dict_bytes(&raw[..cut]).and_then(|d| refiner_from_state_dict(d, &config.refiner, &device));
            invalid(r, &format!("{name} truncated to {cut} bytes"));
        }
    }
    // Corrupted bytes inside the tensor data of a zip (CRC) and a legacy stream.
    for name in ["refiner", "refiner_legacy_format"] {
        let mut raw = raw_checkpoint(name);
        let at = raw.len() * 3 / 4;
        for b in &mut raw[at..at + 64] {
            *b ^= 0x5a;
        }
        let r = read_state_dict_bytes(&raw).and_then(|d| refiner_from_state_dict(d, &config.refiner, &device));
        // A flipped legacy storage byte is not detectable (no checksum); it must at least not panic.
        if name == "refiner" {
            invalid(r, "zip with corrupted data");
        }
    }
    // Truncated gzip.
    let gz = read_fixture("refiner.pth.gz");
    invalid(read_state_dict_bytes(&gz[..gz.len() / 2]), "truncated gzip");
    // Not a checkpoint at all.
    invalid(read_state_dict_bytes(&read_fixture("refiner.safetensors")), "a safetensors file");
    invalid(read_state_dict_bytes(b"definitely not a checkpoint"), "text");
    // A foreign checkpoint: the refiner's weights for the PoseNet, and MaskedFusion's for DenseFusion.
    let refiner_dict = state_dict("refiner");
    let msg = invalid(posenet_from_state_dict(refiner_dict.clone(), &config.posenet, &device), "refiner as PoseNet");
    assert!(msg.contains("missing key `cnn.model.module.feats.conv1.weight`"), "{msg}");
    let mf = state_dict("maskedfusion_posenet");
    let msg = invalid(
        posenet_from_state_dict(mf.clone(), &NetConfig::reference_densefusion().posenet, &device),
        "MaskedFusion as DenseFusion",
    );
    assert!(msg.contains("unexpected key `test.weight`"), "{msg}");
    // One wrongly shaped key, one missing key, one unexpected key: each named.
    let mut dict = refiner_dict.clone();
    dict.insert_f32("conv3_r.bias", vec![51], vec![0.0; 51]).unwrap();
    let msg = invalid(refiner_from_state_dict(dict, &config.refiner, &device), "wrong shape");
    assert!(msg.contains("conv3_r.bias") && msg.contains("[51]"), "{msg}");
    let mut dict = refiner_dict.clone();
    dict.tensors.remove("feat.conv5.weight");
    let msg = invalid(refiner_from_state_dict(dict, &config.refiner, &device), "missing key");
    assert!(msg.contains("missing key `feat.conv5.weight`"), "{msg}");
    let mut dict = refiner_dict;
    dict.insert_f32("extra.weight", vec![1], vec![0.0]).unwrap();
    let msg = invalid(refiner_from_state_dict(dict, &config.refiner, &device), "unexpected key");
    assert!(msg.contains("unexpected key `extra.weight`"), "{msg}");
    // A missing file is an I/O error, not a panic.
    let err = read_state_dict(std::path::Path::new("/nonexistent/model.pth")).unwrap_err();
    assert_eq!(err.code(), "IO");
}

#[test]
#[allow(deprecated)] // Device::ndarray
fn burn_format_round_trip_gives_identical_outputs() {
    let case = Case::load("refiner");
    let config = reference_config(None, None);
    let device = Device::flex();
    let imported = refiner_from_state_dict(state_dict("refiner"), &config.refiner, &device).unwrap();
    let bytes = save_bytes(&imported).unwrap();
    let loaded = load_bytes(PoseRefineNet::new(&config.refiner, &device).unwrap(), &bytes).unwrap();
    let run = |net: &PoseRefineNet| {
        let out = net
            .forward(
                tensor::<3>(&case.f32("new_points"), &device),
                tensor::<3>(&case.f32("emb"), &device),
                int_tensor(&case.i64("obj"), [1], &device),
            )
            .unwrap();
        (values(out.rotation), values(out.translation))
    };
    assert_eq!(run(&imported), run(&loaded));
    // A different device (ndarray) loads the same bytes.
    let ndarray = Device::ndarray();
    let on_ndarray = load_bytes(PoseRefineNet::new(&config.refiner, &ndarray).unwrap(), &bytes).unwrap();
    assert_eq!(save_bytes(&on_ndarray).unwrap().len(), bytes.len());

    // The MaskedFusion PoseNet too (the shipped-model path).
    let mf = posenet_from_state_dict(state_dict("maskedfusion_posenet"), &config.posenet, &device).unwrap();
    let bytes = save_bytes(&mf).unwrap();
    let back = load_bytes(PoseNet::new(&config.posenet, &device).unwrap(), &bytes).unwrap();
    let posenet_case = Case::load("maskedfusion_posenet");
    let n = posenet_case.f32("points").shape[1];
    let run = |net: &PoseNet| {
        let out = net
            .forward(
                tensor::<4>(&posenet_case.f32("img"), &device),
                Some(tensor::<4>(&posenet_case.f32("mask"), &device)),
                tensor::<3>(&posenet_case.f32("points"), &device),
                int_tensor(&posenet_case.i64("choose"), [1, n], &device),
                int_tensor(&posenet_case.i64("obj"), [1], &device),
            )
            .unwrap();
        (values(out.rotation), values(out.translation), values(out.confidence), values(out.embedding))
    };
    assert_eq!(run(&mf), run(&back));
}

#[test]
fn burn_format_rejects_garbage_and_other_architectures() {
    let device = Device::flex();
    let config = NetConfig::reference();
    let fresh = || PoseRefineNet::new(&config.refiner, &device).unwrap();
    assert_eq!(load_bytes(fresh(), b"garbage").unwrap_err().code(), "INVALID_WEIGHTS");
    let bytes = save_bytes(&fresh()).unwrap();
    assert_eq!(load_bytes(fresh(), &bytes[..bytes.len() / 2]).unwrap_err().code(), "INVALID_WEIGHTS");
    // The lite refiner's record does not fit the reference refiner.
    let lite = PoseRefineNet::new(&NetConfig::lite().refiner, &device).unwrap();
    let err = load_bytes(fresh(), &save_bytes(&lite).unwrap()).unwrap_err();
    assert_eq!(err.code(), "INVALID_WEIGHTS", "{err}");
}
