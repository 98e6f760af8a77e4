//! Forward-pass timings of the reference networks on the CPU backends (a benchmark, not a test):
//! `cargo bench --bench networks [-- ndarray|flex|flex-burn-conv] [--runs N] [--lite-only] [--no-segnet] [--crop HxW] [--seg HxW]`.
//! Same passes as the reference's `timings.json` (PyTorch 2.15 CPU, 2 threads): MaskedFusion
//! PoseNet on a 120×160 crop, the full estimate (PoseNet + 4 refiner iterations), SegNet on
//! 480×640; plus the lite preset, which the browser runs. `--crop` / `--seg` change the PoseNet
//! crop and the SegNet input size (`tests/web_bench.rs` times the lite preset at 240×320 in the
//! browser). Prints the median and the minimum of N runs after 2 warm-ups, as JSON lines. `flex` runs the 3×3
//! convolutions through `nn::winograd` (as the pipeline does), `flex-burn-conv` through burn-flex's
//! own convolution. `--winograd-layers` times instead each 3×3 layer shape of the reference
//! ResNet-18 (batch 2, 120×160 crop) through `nn::winograd` in square F4 tiles and in the tiles
//! `winograd::choose` picks, alternating the two, as JSON lines.
//! `--frame DIR --model BUNDLE` is the native side of `npm run bench:web`:
//! the pipeline's `estimate_poses` on a sample folder (`rgb.png`, `depth.png`, `camera.json`,
//! `label.png`) with its label image as the caller masks of objects 5, 8 and 9 and 2 refiner
//! iterations, warm, printing the medians of the total and of the per-object stages summed over
//! the objects (the web bench's fields). Set `RAYON_NUM_THREADS` for the thread count.
//! `--matmul` times one 1024² matmul on burn-flex (its gemm kernel alone), like the browser's
//! `bench_flex_matmul_1024` in `tests/web_bench.rs`.

use burn::prelude::*;
use maskedfusion::nn::estimate::{EstimateInput, Refinement, estimate, image_tensor};
use maskedfusion::nn::{NetConfig, PoseNet, PoseRefineNet, SegNet, winograd};
use std::time::Instant;

// As the CLI does (`maskedfusion::alloc`): glibc's malloc would fault the activations in afresh
// on every pass.
#[cfg(feature = "native")]
#[global_allocator]
static ALLOCATOR: maskedfusion::alloc::MiMalloc = maskedfusion::alloc::MiMalloc;

/// Median and minimum (ms) of `runs` timed calls after 2 warm-ups. On a shared machine the
/// minimum is the steadier figure: interference only ever adds time.
fn time(runs: usize, mut f: impl FnMut()) -> (f64, f64) {
    for _ in 0..2 {
        f();
    }
    let v: Vec<f64> = (0..runs.max(1))
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64() * 1000.0
        })
        .collect();
    median_min(v)
}

/// Median and minimum of a non-empty list of timings.
fn median_min(mut v: Vec<f64>) -> (f64, f64) {
    v.sort_by(|a, b| a.total_cmp(b));
    (v[v.len() / 2], v[0])
}

fn bench(preset: &str, config: &NetConfig, backend: &str, device: &Device, runs: usize, crop: [usize; 2], seg: Option<[usize; 2]>) {
    let [h, w] = crop;
    let n = config.posenet.num_points;
    let posenet = PoseNet::new(&config.posenet, device).unwrap();
    let refiner = PoseRefineNet::new(&config.refiner, device).unwrap();
    let segnet = SegNet::new(&config.segnet, device).unwrap();
    let image: Vec<f32> = (0..3 * h * w).map(|i| ((i * 7919) % 255) as f32 - 100.0).collect();
    let mask: Vec<f32> = (0..3 * h * w).map(|i| if (i % (h * w)) % 3 == 0 { 255.0 } else { 0.0 }).collect();
    let points: Vec<f32> = (0..n * 3).map(|i| 0.5 + 0.001 * ((i * 31) % 97) as f32).collect();
    let choose: Vec<i64> = (0..n).map(|i| ((i * 37) % (h * w)) as i64).collect();
    let mask_channels = match &config.posenet.mask {
        maskedfusion::nn::MaskEncoder::Separate(c) => c.in_channels,
        _ => 3,
    };
    let input = || EstimateInput {
        image: image_tensor(image.clone(), 3, h, w, device).unwrap(),
        mask: Some(image_tensor(mask[..mask_channels * h * w].to_vec(), mask_channels, h, w, device).unwrap()),
        points: &points,
        choose: &choose,
        obj: 0,
    };
    // As the pipeline's `Estimator` does: one Winograd filter cache for the (fixed) networks.
    let cache = winograd::WeightCache::new();
    let (posenet_ms, posenet_min) = time(runs, || {
        winograd::with_cache(&cache, || estimate(&posenet, None, &input()).unwrap());
    });
    let (full_ms, full_min) = time(runs, || {
        let refinement = Some(Refinement { refiner: &refiner, iterations: 4 });
        winograd::with_cache(&cache, || estimate(&posenet, refinement, &input()).unwrap());
    });
    // The pose vote's own cost (`PoseVote::Mean`): the weighted quaternion mean of n predictions,
    // timed over 1,000 calls (the translation's weighted sum is n·3 more additions).
    let quats: Vec<[f64; 4]> = (0..n).map(|i| [1.0, 0.01 * (i % 7) as f64, -0.02 * (i % 5) as f64, 0.003 * i as f64]).collect();
    let weights: Vec<f64> = (0..n).map(|i| 0.5 + 0.001 * i as f64).collect();
    let (vote_ms, vote_min) = time(runs, || {
        for _ in 0..1000 {
            std::hint::black_box(maskedfusion::pose::quaternion_mean(std::hint::black_box(&quats), &weights));
        }
    });
    let segnet_json = match seg {
        Some([sh, sw]) => {
            let seg_in: Vec<f32> = (0..3 * sh * sw).map(|i| ((i * 13) % 255) as f32 - 100.0).collect();
            let (seg_ms, seg_min) = time(runs.min(3), || {
                let x = image_tensor(seg_in.clone(), 3, sh, sw, device).unwrap();
                let _ = winograd::with_cache(&cache, || SegNet::labels(segnet.forward(x).unwrap()).into_data());
            });
            format!(",\"segnet_{sh}x{sw}_ms\":{seg_ms:.1},\"segnet_{sh}x{sw}_min_ms\":{seg_min:.1}")
        }
        None => String::new(),
    };
    println!(
        "{{\"preset\":\"{preset}\",\"backend\":\"{backend}\",\"posenet_{h}x{w}_ms\":{posenet_ms:.1},\"posenet_{h}x{w}_min_ms\":{posenet_min:.1},\"full_estimate_ms\":{full_ms:.1},\"full_estimate_min_ms\":{full_min:.1},\"vote_mean_{n}_us\":{:.2},\"vote_mean_{n}_min_us\":{:.2}{segnet_json}}}",
        vote_ms, vote_min
    );
}

/// The reference ResNet-18's 3×3 stride-1 layers on a 120×160 crop, batch 2 (image and mask):
/// `(channels, outputs, side [h, w], dilation, how many)`.
const RESNET_LAYERS: [(usize, usize, [usize; 2], usize, usize); 8] = [
    (64, 64, [30, 40], 1, 4),
    (128, 128, [15, 20], 1, 3),
    (128, 256, [15, 20], 1, 1),
    (256, 256, [15, 20], 1, 1),
    (256, 256, [15, 20], 2, 2),
    (256, 512, [15, 20], 1, 1),
    (512, 512, [15, 20], 1, 1),
    (512, 512, [15, 20], 4, 2),
];

/// `--winograd-layers`: each layer in square F4 tiles against `winograd::choose`'s, alternating
/// run by run so that a shared machine's drift hits both alike.
fn winograd_layers(runs: usize) {
    let mut s = 1u64;
    let mut values = |n: usize| -> Vec<f32> {
        (0..n)
            .map(|_| {
                s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                ((s >> 40) as f32 / (1u64 << 24) as f32).max(0.0)
            })
            .collect()
    };
    let (mut total_f4, mut total_chosen) = (0.0, 0.0);
    for (c, k, [h, w], d, count) in RESNET_LAYERS {
        let x = values(2 * c * h * w);
        let weight: Vec<f32> = values(k * c * 9).into_iter().map(|v| (v - 0.5) * 0.05).collect();
        let geometry = winograd::Conv3x3 { padding: [d; 4], dilation: [d, d] };
        let Some(chosen) = winograd::choose(c, k, [d, d], [h, w], winograd::Tile::F5) else { continue };
        let plans = [[winograd::Tile::F4; 2], chosen].map(|tiles| winograd::Filters::new(&weight, k, c, tiles).expect("filters"));
        let mut times = [Vec::new(), Vec::new()];
        for run in 0..runs.max(1) + 2 {
            for (i, filters) in plans.iter().enumerate() {
                let t = Instant::now();
                let y = winograd::conv3x3(&x, [2, c, h, w], filters, None, geometry).expect("conv");
                std::hint::black_box(y);
                if run >= 2 {
                    times[i].push(t.elapsed().as_secs_f64() * 1000.0);
                }
            }
        }
        let [f4, picked] = times.map(median_min);
        total_f4 += f4.0 * count as f64;
        total_chosen += picked.0 * count as f64;
        println!(
            "{{\"layer\":\"{c}->{k} {h}x{w} d{d}\",\"count\":{count},\"tiles\":\"{chosen:?}\",\"f4_ms\":{:.2},\"f4_min_ms\":{:.2},\"chosen_ms\":{:.2},\"chosen_min_ms\":{:.2}}}",
            f4.0, f4.1, picked.0, picked.1
        );
    }
    println!("{{\"resnet_3x3_per_pass_f4_ms\":{total_f4:.1},\"resnet_3x3_per_pass_chosen_ms\":{total_chosen:.1}}}");
}

fn main() {
    #[cfg(feature = "native")]
    maskedfusion::alloc::keep_freed_memory();
    let args: Vec<String> = std::env::args().collect();
    let runs = args.iter().position(|a| a == "--runs").and_then(|i| args.get(i + 1)).and_then(|s| s.parse().ok()).unwrap_or(10);
    if args.iter().any(|a| a == "--winograd-layers") {
        winograd_layers(runs);
        return;
    }
    let value = |flag: &str| args.iter().position(|a| a == flag).and_then(|i| args.get(i + 1));
    if args.iter().any(|a| a == "--matmul") {
        matmul_bench(1024, runs);
        return;
    }
    if let Some(dir) = value("--frame") {
        let model = value("--model").expect("--frame needs --model BUNDLE");
        frame_bench(std::path::Path::new(dir), std::path::Path::new(model), runs);
        return;
    }
    let only: Vec<&str> =
        args.iter().map(String::as_str).filter(|a| ["ndarray", "flex", "flex-burn-conv"].contains(a)).collect();
    let presets = args.iter().any(|a| a == "--lite-only");
    let size = |flag: &str, default: [usize; 2]| {
        let Some(v) = args.iter().position(|a| a == flag).and_then(|i| args.get(i + 1)) else { return default };
        let parsed: Vec<usize> = v.split('x').filter_map(|s| s.parse().ok()).collect();
        match parsed[..] {
            [h, w] => [h, w],
            _ => panic!("{flag} takes HxW, got `{v}`"),
        }
    };
    let (crop, seg) = (size("--crop", [120, 160]), size("--seg", [480, 640]));
    let seg = (!args.iter().any(|a| a == "--no-segnet")).then_some(seg);
    #[allow(deprecated)]
    let backends = [
        ("flex", Device::flex(), winograd::Mode::Auto),
        // burn-flex's own 3×3 convolutions instead of `nn::winograd` (the comparison).
        ("flex-burn-conv", Device::flex(), winograd::Mode::Off),
        ("ndarray", Device::ndarray(), winograd::Mode::Auto),
    ];
    for (name, device, mode) in backends {
        if !only.is_empty() && !only.contains(&name) {
            continue;
        }
        winograd::set_mode(mode);
        if !presets {
            bench("reference", &NetConfig::reference(), name, &device, runs, crop, seg);
        }
        bench("lite", &NetConfig::lite(), name, &device, runs, crop, seg);
    }
}

/// `--frame`: see the module docs.
fn frame_bench(dir: &std::path::Path, model: &std::path::Path, runs: usize) {
    use maskedfusion::cli::{load_frame, load_labels};
    use maskedfusion::pipeline::{EstimateOptions, Estimator, ObjectMask, ProvidedMasks};
    use maskedfusion::preprocess::Mask;
    // As `maskedfusion estimate --rgb --depth --intrinsics --masks` reads them.
    let frame = load_frame(&dir.join("rgb.png"), &dir.join("depth.png"), &dir.join("camera.json"), None).unwrap();
    let (w, h) = (frame.width() as usize, frame.height() as usize);
    let labels = load_labels(&dir.join("label.png"), w, h).unwrap();
    let bytes = std::fs::read(model).unwrap_or_else(|e| panic!("{}: {e}", model.display()));
    let bundle = maskedfusion::bundle::Bundle::from_bytes(&bytes).unwrap();
    let estimator = Estimator::from_bundle(&bundle, Device::flex()).unwrap();
    let masks = || {
        let masks = estimator
            .classes()
            .iter()
            .enumerate()
            .filter(|(_, c)| [5, 8, 9].contains(&c.obj_id))
            .map(|(class, c)| ObjectMask { class, mask: Mask::from_labels(w, h, &labels, c.obj_id as u8).unwrap() })
            .collect();
        ProvidedMasks(masks)
    };
    let options = EstimateOptions { refine_iterations: 2, ..Default::default() };
    let mut fields: [Vec<f64>; 5] = Default::default();
    let (wall, _) = time(runs, || {
        let r = estimator.estimate_poses_blocking(&frame, &masks(), &options).unwrap();
        let sum = |f: fn(&maskedfusion::pipeline::ObjectTimings) -> f64| r.objects.iter().map(|o| f(&o.timings)).sum::<f64>();
        for (v, x) in fields.iter_mut().zip([r.total_ms, sum(|t| t.preprocess_ms), sum(|t| t.posenet_ms), sum(|t| t.refine_ms), r.objects.len() as f64]) {
            v.push(x);
        }
    });
    // The 2 warm-ups are in `fields` too: drop them.
    let [total, preprocess, posenet, refine, objects] = fields.map(|v| median_min(v[2..].to_vec()).0);
    let threads = std::env::var("RAYON_NUM_THREADS").unwrap_or_else(|_| "default".into());
    println!(
        "{{\"frame\":{:?},\"backend\":\"flex\",\"threads\":{threads:?},\"wall\":{wall:.1},\"total\":{total:.1},\"preprocess\":{preprocess:.1},\"posenet\":{posenet:.1},\"refine\":{refine:.1},\"objects\":{objects}}}",
        dir.display().to_string()
    );
}

/// `--matmul`: see the module docs.
fn matmul_bench(n: usize, runs: usize) {
    let device = Device::flex();
    let a: Vec<f32> = (0..n * n).map(|i| ((i * 7919) % 255) as f32 / 255.0 - 0.5).collect();
    let b: Vec<f32> = (0..n * n).map(|i| ((i * 104_729) % 255) as f32 / 255.0 - 0.5).collect();
    let (median, min) = time(runs, || {
        let x = Tensor::<2>::from_data(TensorData::new(a.clone(), [n, n]), &device);
        let y = Tensor::<2>::from_data(TensorData::new(b.clone(), [n, n]), &device);
        let _ = x.matmul(y).into_data();
    });
    let gmac = (n * n * n) as f64 / 1e9;
    let threads = std::env::var("RAYON_NUM_THREADS").unwrap_or_else(|_| "default".into());
    println!(
        "{{\"case\":\"matmul_{n}\",\"backend\":\"flex\",\"threads\":{threads:?},\"median_ms\":{median:.1},\"min_ms\":{min:.1},\"gmac_per_s\":{:.1}}}",
        gmac / (median / 1000.0)
    );
}
