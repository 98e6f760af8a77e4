//! `maskedfusion convert` through the command line: every reference checkpoint (network detected
//! from its keys) → gzipped burnpack (the refiner also plain, with an explicit `--network`) → `weights::load_bytes` into a network built from
//! the config the command prints → outputs bit-identical to the network imported straight from
//! the `.pth`. Plus the typed failures (wrong `--network`, unknown network, not a checkpoint).
#![cfg(all(feature = "native", not(target_arch = "wasm32")))]

mod nn_common;

use burn::prelude::*;
use maskedfusion::nn::{PoseNet, PoseNetConfig, PoseRefineNet, RefinerConfig, SegNet, SegNetConfig};
use maskedfusion::weights::{load_bytes, posenet_from_state_dict, refiner_from_state_dict, segnet_from_state_dict};
use nn_common::*;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::Command;

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("maskedfusion-cli-convert-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Runs `maskedfusion convert IN OUT [--network N]`: (exit code, stdout, stderr).
fn run_convert(input: &Path, output: &Path, network: Option<&str>) -> (i32, String, String) {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_maskedfusion"));
    cmd.arg("convert").arg(input).arg(output);
    if let Some(n) = network {
        cmd.args(["--network", n]);
    }
    let out = cmd.output().expect("run maskedfusion");
    let text = |b: &[u8]| String::from_utf8_lossy(b).into_owned();
    (out.status.code().unwrap_or(-1), text(&out.stdout), text(&out.stderr))
}

/// Converts `name.pth.gz` to a gzipped burnpack (network auto-detected); returns the report and
/// the gunzipped burnpack.
fn convert(name: &str, expect_network: &str) -> (serde_json::Value, Vec<u8>) {
    let dir = scratch(name);
    let input = fixtures_dir().join(format!("{name}.pth.gz"));
    let gz_path = dir.join(format!("{name}.bpk.gz"));
    let (code, stdout, stderr) = run_convert(&input, &gz_path, None);
    assert_eq!(code, 0, "convert {name}: {stderr}");
    let report: serde_json::Value = serde_json::from_str(&stdout).unwrap_or_else(|e| panic!("{e}: {stdout}"));
    assert_eq!(report["network"], expect_network, "{report}");
    assert_eq!(report["detected"], expect_network, "{report}");
    let gz = std::fs::read(&gz_path).unwrap();
    assert_eq!(report["file_bytes"].as_u64(), Some(gz.len() as u64));
    let mut bytes = Vec::new();
    flate2::read::GzDecoder::new(&gz[..]).read_to_end(&mut bytes).unwrap();
    assert_eq!(report["burnpack_bytes"].as_u64(), Some(bytes.len() as u64));
    assert!(gz.len() * 4 < bytes.len(), "{name}: gzip {} vs {} bytes (quantised weights compress well)", gz.len(), bytes.len());
    println!("{name}: {} tensors → {} bytes burnpack, {} gzipped", report["tensors"], bytes.len(), gz.len());
    std::fs::remove_dir_all(&dir).ok();
    (report, bytes)
}

fn config<T: serde::de::DeserializeOwned>(report: &serde_json::Value) -> T {
    serde_json::from_value(report["config"].clone()).unwrap_or_else(|e| panic!("config: {e}: {report}"))
}

fn same(what: &str, a: Vec<f32>, b: Vec<f32>) {
    assert_eq!(a.len(), b.len(), "{what}");
    assert!(a == b, "{what}: converted and imported networks differ (max |Δ| {:e})", max_abs_diff(&a, &b));
}

#[test]
fn converted_refiner_gives_identical_outputs() {
    let (report, bytes) = convert("refiner", "refiner");
    let dict = state_dict("refiner");
    let case = Case::load("refiner");
    let config: RefinerConfig = config(&report);
    let device = Device::flex();
    let imported = refiner_from_state_dict(dict, &config, &device).unwrap();
    let loaded = load_bytes(PoseRefineNet::new(&config, &device).unwrap(), &bytes).unwrap();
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
    let (a, b) = (run(&imported), run(&loaded));
    check("refiner.pred_r (converted)", "flex", &b.0, &case.f32("pred_r"), 1e-4);
    same("refiner rotation", a.0.clone(), b.0);
    same("refiner translation", a.1.clone(), b.1);
    // An explicit --network and a plain (not gzipped) output: the same burnpack up to the
    // parameter ids (random per module instance), so the same outputs.
    let dir = scratch("refiner-plain");
    let plain_path = dir.join("refiner.bpk");
    let (code, _, stderr) = run_convert(&fixtures_dir().join("refiner.pth.gz"), &plain_path, Some("refiner"));
    assert_eq!(code, 0, "{stderr}");
    let plain = std::fs::read(&plain_path).unwrap();
    assert_eq!(plain.len(), bytes.len());
    let loaded = load_bytes(PoseRefineNet::new(&config, &device).unwrap(), &plain).unwrap();
    let c = run(&loaded);
    same("refiner rotation (plain)", a.0, c.0);
    same("refiner translation (plain)", a.1, c.1);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn converted_segnet_gives_identical_outputs() {
    let (report, bytes) = convert("segnet", "segnet");
    let dict = state_dict("segnet");
    let case = Case::load("segnet");
    let config: SegNetConfig = config(&report);
    assert_eq!(config, reference_config(None, Some(&dict)).segnet);
    let device = Device::flex();
    let imported = segnet_from_state_dict(dict, &config, &device).unwrap();
    let loaded = load_bytes(SegNet::new(&config, &device).unwrap(), &bytes).unwrap();
    let run = |net: &SegNet| values(net.forward(tensor::<4>(&case.f32("input"), &device)).unwrap());
    let (a, b) = (run(&imported), run(&loaded));
    check("segnet.logits (converted)", "flex", &b, &case.f32("logits"), 5e-4);
    same("segnet logits", a, b);
}

fn posenet_identical(name: &str, network: &str) {
    let (report, bytes) = convert(name, network);
    let dict = state_dict(name);
    let case = Case::load(name);
    let config: PoseNetConfig = config(&report);
    assert_eq!(config.num_objects, reference_config(Some(&dict), None).posenet.num_objects);
    let device = Device::flex();
    let imported = posenet_from_state_dict(dict, &config, &device).unwrap();
    let loaded = load_bytes(PoseNet::new(&config, &device).unwrap(), &bytes).unwrap();
    assert_eq!(loaded.uses_mask(), network == "posenet");
    let points = case.f32("points");
    let n = points.shape[1];
    let run = |net: &PoseNet| {
        let out = net
            .forward(
                tensor::<4>(&case.f32("img"), &device),
                net.uses_mask().then(|| tensor::<4>(&case.f32("mask"), &device)),
                tensor::<3>(&points, &device),
                int_tensor(&case.i64("choose"), [1, n], &device),
                int_tensor(&case.i64("obj"), [1], &device),
            )
            .unwrap();
        [values(out.rotation), values(out.translation), values(out.confidence), values(out.embedding)]
    };
    let (a, b) = (run(&imported), run(&loaded));
    check(&format!("{name}.pred_r (converted)"), "flex", &b[0], &case.f32("pred_r"), 1e-4);
    for (i, (x, y)) in a.into_iter().zip(b).enumerate() {
        same(&format!("{name} output {i}"), x, y);
    }
}

#[test]
fn converted_maskedfusion_posenet_gives_identical_outputs() {
    posenet_identical("maskedfusion_posenet", "posenet");
}

#[test]
fn converted_densefusion_posenet_gives_identical_outputs() {
    posenet_identical("densefusion_posenet", "densefusion");
}

#[test]
fn convert_fails_clearly() {
    let dir = scratch("errors");
    let out = dir.join("out.bpk");
    let refiner = fixtures_dir().join("refiner.pth.gz");
    // The wrong network for the checkpoint: a typed weight error, exit status 2, nothing written.
    let (code, _, stderr) = run_convert(&refiner, &out, Some("segnet"));
    assert_eq!(code, 2, "{stderr}");
    assert!(stderr.contains("INVALID_WEIGHTS"), "{stderr}");
    let (code, _, stderr) = run_convert(&refiner, &out, Some("posenet"));
    assert_eq!(code, 2, "{stderr}");
    assert!(stderr.contains("INVALID_WEIGHTS"), "{stderr}");
    // An unknown network name.
    let (code, _, stderr) = run_convert(&refiner, &out, Some("pointnet"));
    assert_eq!(code, 2, "{stderr}");
    assert!(stderr.contains("INVALID_ARGUMENT") && stderr.contains("pointnet"), "{stderr}");
    // Not a checkpoint.
    let (code, _, stderr) = run_convert(&fixtures_dir().join("refiner.safetensors"), &out, None);
    assert_eq!(code, 2, "{stderr}");
    assert!(stderr.contains("INVALID_WEIGHTS"), "{stderr}");
    assert!(!out.exists(), "a failed conversion wrote {}", out.display());
    std::fs::remove_dir_all(&dir).ok();
}
