//! Writes the seed corpus of every fuzz target into `OUT/<target>/` (default `fuzz/corpus`):
//! small valid inputs, so that libFuzzer starts from the accepted formats. Arguments: the output
//! folder, the LM object models folder (class table of the bundle seed), the reference fixtures
//! folder (the two refiner checkpoints, zip and legacy pickle, are the `.pth` seeds).
use maskedfusion::bundle::{BundleBuilder, POSENET};
use maskedfusion::nn::NetConfig;
use std::io::Read;
use std::path::{Path, PathBuf};

fn write(dir: &Path, name: &str, bytes: &[u8]) {
    std::fs::create_dir_all(dir).unwrap();
    std::fs::write(dir.join(name), bytes).unwrap();
}

fn png_rgb(w: u32, h: u32) -> Vec<u8> {
    let img = image::RgbImage::from_fn(w, h, |x, y| image::Rgb([(x * 40) as u8, (y * 40) as u8, 128]));
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png).unwrap();
    out.into_inner()
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let out = PathBuf::from(args.get(1).map_or("fuzz/corpus", String::as_str));
    let objects = PathBuf::from(args.get(2).map_or("../shared/objects/lm", String::as_str));
    let fixtures = PathBuf::from(args.get(3).map_or("../shared/fixtures/reference", String::as_str));

    // Images: RGB and RGBA PNG, a JPEG; 16-bit depth PNGs (first byte: the scale pick).
    let rgb = out.join("rgb_image");
    write(&rgb, "rgb.png", &png_rgb(8, 6));
    let rgba = image::RgbaImage::from_fn(5, 3, |x, y| image::Rgba([x as u8 * 50, y as u8 * 80, 7, 200]));
    let mut c = std::io::Cursor::new(Vec::new());
    rgba.write_to(&mut c, image::ImageFormat::Png).unwrap();
    write(&rgb, "rgba.png", c.get_ref());
    let mut c = std::io::Cursor::new(Vec::new());
    image::DynamicImage::ImageRgb8(image::RgbImage::from_fn(16, 8, |x, _| image::Rgb([x as u8 * 16, 50, 90]))).write_to(&mut c, image::ImageFormat::Jpeg).unwrap();
    write(&rgb, "rgb.jpg", c.get_ref());
    let depth = out.join("depth_image");
    let d = image::ImageBuffer::<image::Luma<u16>, _>::from_fn(8, 6, |x, y| image::Luma([if x == 0 { 0 } else { 500 + 37 * (x + 8 * y) as u16 }]));
    let mut c = std::io::Cursor::new(Vec::new());
    d.write_to(&mut c, image::ImageFormat::Png).unwrap();
    for pick in 0..3u8 {
        let mut seed = vec![pick];
        seed.extend_from_slice(c.get_ref());
        write(&depth, &format!("depth-{pick}.png"), &seed);
    }
    write(&depth, "depth-8bit.png", &[0].iter().copied().chain(png_rgb(4, 4)).collect::<Vec<u8>>());

    // Intrinsics: every accepted JSON shape, then K and a GL projection + viewport as floats.
    let intr = out.join("intrinsics");
    for (i, s) in [
        r#"{"fx": 572.4, "fy": 573.6, "cx": 325.3, "cy": 242.0}"#,
        r#"{"K": [572.4, 0, 325.3, 0, 573.6, 242.0, 0, 0, 1]}"#,
        r#"{"cam_K": [572.4, 0, 325.3, 0, 573.6, 242.0, 0, 0, 1], "depth_scale": 0.1}"#,
        r#"{"0": {"cam_K": [572.4, 0, 325.3, 0, 573.6, 242.0, 0, 0, 1], "depth_scale": 1.0}, "1": {"cam_K": [500, 0, 320, 0, 500, 240, 0, 0, 1]}}"#,
    ]
    .iter()
    .enumerate()
    {
        write(&intr, &format!("json-{i}.json"), s.as_bytes());
    }
    let k = [572.4f32, 0.0, 325.3, 0.0, 573.6, 242.0, 0.0, 0.0, 1.0];
    let gl = [1.79f32, 0.0, 0.0, 0.0, 0.0, 2.39, 0.0, 0.0, -0.01, -0.01, -1.0, -1.0, 0.0, 0.0, -0.02, 0.0];
    let floats: Vec<u8> = k.iter().chain(&gl[..11]).chain(&[0.0f32, 0.0, 640.0, 480.0]).flat_map(|v| v.to_le_bytes()).collect();
    write(&intr, "k-and-projection.bin", &floats);

    // A small but complete bundle: the real header (lite config, the LM class table) and one
    // checksummed section (the payload is not a valid record: loading it must fail cleanly).
    let classes = maskedfusion::cli::bop_classes(&objects).expect("object models folder");
    let mut config = NetConfig::lite();
    config.posenet.num_objects = classes.len();
    config.refiner.num_objects = classes.len();
    let n = config.posenet.num_points;
    let payload: Vec<u8> = (0..512u32).map(|i| (i * 31 % 251) as u8).collect();
    let bundle = BundleBuilder::new(config, classes, n, "fuzz seed").section(POSENET, &payload).unwrap().to_bytes().unwrap();
    write(&out.join("bundle"), "small.mfb", &bundle);

    // Checkpoints: the reference refiner in both formats.
    for name in ["refiner.pth.gz", "refiner_legacy_format.pth.gz"] {
        let gz = std::fs::read(fixtures.join(name)).unwrap_or_else(|e| panic!("{}: {e}", fixtures.join(name).display()));
        let mut raw = Vec::new();
        flate2::read::GzDecoder::new(&gz[..]).read_to_end(&mut raw).unwrap();
        write(&out.join("pth"), name.trim_end_matches(".gz"), &raw);
    }

    // Pre-processing: header bytes (width, height, fx, cx, scale, refiner iterations) + body.
    let pre = out.join("preprocess");
    for (i, (w, h)) in [(32u8, 24u8), (8, 8), (95, 3), (64, 48)].iter().enumerate() {
        let mut seed = vec![*w, *h, 120, *w, 0, (i % 3) as u8];
        seed.extend((0..256u32).map(|j| ((j * 97 + i as u32 * 13) % 256) as u8));
        write(&pre, &format!("frame-{i}.bin"), &seed);
    }
    println!("seeds written to {}", out.display());
}
