//! Deterministic mutation fuzzing of every parser a user's bytes reach: RGB and depth image
//! decoding, intrinsics JSON, model bundles and `.pth` checkpoints. Valid inputs are mutated
//! (bit flips, "interesting" bytes and 32-bit lengths, truncation, duplication, insertion) with a
//! seeded generator, so every run tries the same cases and a failure names its seed. Each case
//! must return `Ok` or a typed `Err` — never panic. (Coverage-guided fuzzing with `cargo fuzz`
//! drives the same entry points; this suite keeps them honest in every CI run.)
#![cfg(not(target_arch = "wasm32"))]

mod common;

use maskedfusion::bundle::{Bundle, BundleBuilder, POSENET};
use maskedfusion::camera::parse_intrinsics_json;
use maskedfusion::frame::{DepthImage, RgbImage};
use maskedfusion::nn::NetConfig;
use maskedfusion::preprocess::crop::SplitMix64;
use std::io::Read;
use std::panic::{AssertUnwindSafe, catch_unwind};

const INTERESTING_32: [u32; 8] = [0, 1, 0x7F, 0x80, 0xFFFF, 0x7FFF_FFFF, 0x8000_0000, 0xFFFF_FFFF];

/// One mutation of `input` (never empty unless `input` is).
fn mutate(input: &[u8], rng: &mut SplitMix64) -> Vec<u8> {
    let mut v = input.to_vec();
    let ops = 1 + (rng.next_u64() % 4) as usize;
    for _ in 0..ops {
        if v.is_empty() {
            break;
        }
        let at = (rng.next_u64() % v.len() as u64) as usize;
        match rng.next_u64() % 7 {
            0 => v[at] ^= 1 << (rng.next_u64() % 8),
            1 => v[at] = [0u8, 0xFF, 0x7F, 0x80, b'{', b'"', b'9'][(rng.next_u64() % 7) as usize],
            2 => {
                let x = INTERESTING_32[(rng.next_u64() % 8) as usize].to_le_bytes();
                for (i, b) in x.iter().enumerate() {
                    if at + i < v.len() {
                        v[at + i] = *b;
                    }
                }
            }
            3 => v.truncate(at),
            4 => {
                let len = ((rng.next_u64() % 64) as usize).min(v.len() - at);
                let chunk = v[at..at + len].to_vec();
                v.splice(at..at, chunk);
            }
            5 => {
                let n = (rng.next_u64() % 16) as usize;
                let bytes: Vec<u8> = (0..n).map(|_| rng.next_u64() as u8).collect();
                v.splice(at..at, bytes);
            }
            _ => {
                v.remove(at);
            }
        }
    }
    v
}

/// Runs `parse` on `cases` mutations of `seed_input`; panics (failing the test) naming the first
/// case that panicked. Returns how many mutated inputs were accepted.
fn fuzz(name: &str, seed_input: &[u8], cases: u64, parse: impl Fn(&[u8]) -> bool) -> usize {
    let mut accepted = 0;
    for case in 0..cases {
        let mut rng = SplitMix64::new(0xF0F0 ^ case.wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let input = mutate(seed_input, &mut rng);
        match catch_unwind(AssertUnwindSafe(|| parse(&input))) {
            Ok(ok) => accepted += ok as usize,
            Err(_) => {
                let path = std::env::temp_dir().join(format!("mf-mutation-{name}-{case}.bin"));
                let _ = std::fs::write(&path, &input);
                panic!("{name}: case {case} panicked (input written to {})", path.display());
            }
        }
    }
    eprintln!("{name}: {cases} mutations, {accepted} accepted, none panicked");
    accepted
}

fn png(width: u32, height: u32, sixteen: bool) -> Vec<u8> {
    let mut out = std::io::Cursor::new(Vec::new());
    if sixteen {
        let img = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(width, height, |x, y| image::Luma([(500 + 7 * x + 3 * y) as u16]));
        img.write_to(&mut out, image::ImageFormat::Png).unwrap();
    } else {
        let img = image::RgbImage::from_fn(width, height, |x, y| image::Rgb([x as u8, y as u8, (x ^ y) as u8]));
        img.write_to(&mut out, image::ImageFormat::Png).unwrap();
    }
    out.into_inner()
}

#[test]
fn image_decoders_never_panic() {
    let rgb = png(24, 16, false);
    let depth = png(24, 16, true);
    assert!(RgbImage::decode(&rgb).is_ok() && DepthImage::decode_png(&depth, 0.001).is_ok(), "the seeds decode");
    fuzz("rgb-png", &rgb, 4000, |b| RgbImage::decode(b).is_ok());
    fuzz("depth-png", &depth, 4000, |b| DepthImage::decode_png(b, 0.001).is_ok());
    // Each decoder fed the other's format, and garbage.
    fuzz("depth-as-rgb", &depth, 300, |b| RgbImage::decode(b).is_ok());
    fuzz("rgb-as-depth", &rgb, 300, |b| DepthImage::decode_png(b, 0.001).is_ok());
}

#[test]
fn intrinsics_json_never_panics() {
    let seeds = [
        r#"{"fx": 572.4114, "fy": 573.57043, "cx": 325.2611, "cy": 242.04899}"#.to_string(),
        r#"{"cam_K": [572.4114, 0.0, 325.2611, 0.0, 573.57043, 242.04899, 0.0, 0.0, 1.0], "depth_scale": 1.0}"#.to_string(),
        r#"{"0": {"cam_K": [572.4, 0, 325.2, 0, 573.5, 242.0, 0, 0, 1], "depth_scale": 0.1}, "1": {"K": [1, 0, 0, 0, 1, 0, 0, 0, 1]}}"#.to_string(),
    ];
    for (i, s) in seeds.iter().enumerate() {
        assert!(parse_intrinsics_json(s, None).is_ok(), "seed {i} parses");
        fuzz(&format!("intrinsics-{i}"), s.as_bytes(), 5000, |b| match std::str::from_utf8(b) {
            Ok(text) => {
                let r = parse_intrinsics_json(text, Some("1"));
                // Whatever is accepted is a usable camera.
                if let Ok((k, _)) = &r {
                    assert!(k.fx.is_finite() && k.fx > 0.0 && k.fy.is_finite() && k.fy > 0.0 && k.cx.is_finite() && k.cy.is_finite());
                }
                r.is_ok()
            }
            Err(_) => false,
        });
    }
}

#[test]
fn bundles_never_panic() {
    // A small but complete bundle: a real header (config, classes) and a checksummed section.
    let config = NetConfig::lite();
    let classes = maskedfusion::cli::bop_classes(&std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/objects/lm"))
        .expect("shared object models (../shared/objects/lm)");
    let mut config = config;
    config.posenet.num_objects = classes.len();
    config.refiner.num_objects = classes.len();
    let payload: Vec<u8> = (0..4096u32).map(|i| (i * 31 % 251) as u8).collect();
    let n = config.posenet.num_points;
    let bytes = BundleBuilder::new(config, classes, n, "mutation seed").section(POSENET, &payload).unwrap().to_bytes().unwrap();
    assert!(Bundle::from_bytes(&bytes).is_ok());
    // Mutations anywhere (the checksums must catch payload damage) ...
    let accepted = fuzz("bundle", &bytes, 4000, |b| Bundle::from_bytes(b).is_ok());
    assert!(accepted < 4000, "mutations were not detected");
    // ... and concentrated on the binary preamble and the JSON header.
    let head = bytes[..bytes.len().min(2048)].to_vec();
    fuzz("bundle-head", &head, 4000, |b| {
        let mut whole = b.to_vec();
        whole.extend_from_slice(&bytes[head.len().min(bytes.len())..]);
        Bundle::from_bytes(&whole).is_ok()
    });
}

#[test]
fn checkpoints_never_panic() {
    let gz = common::read_fixture("refiner_legacy_format.pth.gz");
    let mut legacy = Vec::new();
    flate2::read::GzDecoder::new(&gz[..]).read_to_end(&mut legacy).unwrap();
    assert!(maskedfusion::weights::pth::read_state_dict_bytes(&legacy).is_ok());
    // The legacy pickle format: the pickle stream and the storage table are at the front.
    let head_len = legacy.len().min(64 * 1024);
    fuzz("pth-legacy", &legacy[..head_len], 400, |b| {
        let mut whole = b.to_vec();
        whole.extend_from_slice(&legacy[head_len..]);
        maskedfusion::weights::pth::read_state_dict_bytes(&whole).is_ok()
    });
    let gz = common::read_fixture("refiner.pth.gz");
    let mut zip = Vec::new();
    flate2::read::GzDecoder::new(&gz[..]).read_to_end(&mut zip).unwrap();
    // The zip format: the central directory is at the end.
    let tail_at = zip.len().saturating_sub(4096);
    fuzz("pth-zip", &zip[tail_at..], 400, |b| {
        let mut whole = zip[..tail_at].to_vec();
        whole.extend_from_slice(b);
        maskedfusion::weights::pth::read_state_dict_bytes(&whole).is_ok()
    });
}
