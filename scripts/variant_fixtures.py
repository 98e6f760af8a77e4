"""Writes a shape variant of the reference fixture set, to check that the parity tests read every
shape from the files (the fixture README: a held-back set has other crop sizes, another SegNet
input size and a wrap-padded `choose`).

    python scripts/variant_fixtures.py OUT [--fixtures DIR] [--crop 160x200] [--segnet 64x96]
                                          [--valid 380] [--obj 3] [--seed 7]

OUT gets a link to every file of the public set (checkpoints, `mask_ops`, `backproject`,
`metrics`, …); the five network cases are rewritten with the same tensor names and dtypes but new
inputs of the given shapes: a crop whose mask holds fewer valid pixels than the 500 points, so
`choose` repeats them cyclically (as the reference dataset pads), another object, another seed.
Their outputs come from `bench/pytorch_reference.py`'s networks, which are first checked against
the public fixtures, run here in float64 on the same checkpoints (more exact than either float32
implementation; the README's f32-vs-f64 gaps are the expected test errors).

Not a test itself, and not run by CI: it needs torch (see the bench script).
"""

import argparse
import os
import sys

import numpy as np
import torch
from safetensors.numpy import save_file

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "bench"))
import pytorch_reference as ref  # noqa: E402

MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)
POINTS = 500


def size(text):
    h, w = (int(v) for v in text.lower().split("x"))
    return h, w


def normalise(rgb):
    """The reference's quirk: 0..255 values, ImageNet mean and std, no division by 255."""
    return ((rgb.astype(np.float32) - MEAN[:, None, None]) / STD[:, None, None]).astype(np.float32)


def double(sd):
    return {k: (v.double() if v.is_floating_point() else v) for k, v in sd.items()}


def t64(a):
    return torch.from_numpy(np.ascontiguousarray(a)).double()


def crop_sample(rng, h, w, valid):
    """A masked crop with exactly `valid` valid pixels, its cloud and a wrap-padded `choose`."""
    rr, cc = np.mgrid[0:h, 0:w]
    # An ellipse around a random centre, then the `valid` pixels nearest its centre.
    cy, cx = rng.uniform(0.35, 0.65) * h, rng.uniform(0.35, 0.65) * w
    dist = ((rr - cy) / (0.3 * h)) ** 2 + ((cc - cx) / (0.3 * w)) ** 2
    order = np.argsort(dist.ravel(), kind="stable")
    mask = np.zeros(h * w, dtype=bool)
    mask[order[:valid]] = True
    mask = mask.reshape(h, w)
    rgb = rng.integers(0, 256, size=(3, h, w)).astype(np.uint8) * mask[None]
    img = normalise(rgb)[None]
    mask_in = np.repeat((mask * 255.0).astype(np.float32)[None, None], 3, axis=1)
    listed = np.flatnonzero(mask.ravel())
    assert len(listed) < POINTS, "the variant must wrap-pad choose"
    choose = np.pad(listed, (0, POINTS - len(listed)), mode="wrap").astype(np.int64)
    # A cloud in the camera frame (m), one point per chosen pixel, so repeated pixels repeat points.
    fx = fy = 572.4
    z = rng.uniform(0.7, 0.9, size=h * w).astype(np.float32)
    u = (cc.ravel() + rng.integers(0, 400)).astype(np.float32)
    v = (rr.ravel() + rng.integers(0, 250)).astype(np.float32)
    cloud = np.stack([(u - 325.3) * z / fx, (v - 242.0) * z / fy, z], axis=1).astype(np.float32)
    points = cloud[choose][None]
    return img, mask_in, points, choose[None, None]


def random_rotation(rng):
    q = rng.normal(size=4)
    return ref.quat_matrix(q / np.linalg.norm(q))


def posenet64(sd, img, points, choose, obj, mask=None):
    out = ref.posenet(sd, t64(img), t64(points), torch.from_numpy(choose), obj, None if mask is None else t64(mask))
    return [o.numpy() for o in out]


def confidence_margin(pred_c):
    distinct = np.unique(pred_c.ravel())
    return float(distinct[-1] - distinct[-2])


POOL_MARGIN = 1e-5


def pool_margin(sd, x):
    """The smallest gap between the largest and second-largest input of a 2×2 max-pool window
    whose maximum is nonzero (all-zero windows pick the first position in every implementation),
    over the five pools of SegNet's encoder."""
    margin = float("inf")
    for stage in ref.SEG_STAGES:
        for name in stage:
            x = ref.seg_conv(x, sd, name)
        b, c, h, w = x.shape
        windows = x.reshape(b, c, h // 2, 2, w // 2, 2).permute(0, 1, 2, 4, 3, 5).reshape(-1, 4)
        top = torch.topk(windows, 2, dim=1).values
        live = top[:, 0] > 0
        if live.any():
            margin = min(margin, float((top[live, 0] - top[live, 1]).min()))
        x = torch.nn.functional.max_pool2d(x, 2, 2)
    return margin


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--fixtures", default=os.environ.get("MF_REFERENCE_FIXTURES", "../shared/fixtures/reference"))
    ap.add_argument("--crop", type=size, default=(160, 200))
    ap.add_argument("--segnet", type=size, default=(64, 96))
    ap.add_argument("--valid", type=int, default=380)
    ap.add_argument("--obj", type=int, default=3)
    ap.add_argument("--seed", type=int, default=7)
    args = ap.parse_args()
    (h, w), (sh, sw) = args.crop, args.segnet
    if h % 40 or w % 40 or sh % 32 or sw % 32:
        raise SystemExit("crop sides must be multiples of 40 and SegNet sides multiples of 32")
    fx = os.path.abspath(args.fixtures)
    os.makedirs(args.out, exist_ok=True)
    cases = ("maskedfusion_posenet", "densefusion_posenet", "refiner", "full_estimate", "segnet")
    for name in sorted(os.listdir(fx)):
        if name.endswith(".safetensors") and name[: -len(".safetensors")] in cases:
            continue
        link = os.path.join(args.out, name)
        if not os.path.lexists(link):
            os.symlink(os.path.join(fx, name), link)

    torch.set_num_threads(2)
    loaded = [ref.load_pth(os.path.join(fx, f"{n}.pth.gz")) for n in ("maskedfusion_posenet", "densefusion_posenet", "refiner", "segnet")]
    # The networks must reproduce the public set first (float32, the parity tolerances).
    errs = ref.check_fixtures(fx, loaded[0], loaded[2], loaded[3])
    print("public set reproduced, max abs errors:", {k: f"{v:.2g}" for k, v in errs.items()})
    pose_sd, df_sd, refine_sd, seg_sd = (double(sd) for sd in loaded)
    rng = np.random.default_rng(args.seed)
    meta = {"seed": str(args.seed), "crop": f"{h}x{w}", "note": "shape variant, scripts/variant_fixtures.py (float64 outputs)"}
    obj = np.array([[args.obj]], dtype=np.int64)

    with torch.inference_mode():
        # PoseNet inputs; drawn again until the top confidence stands clear of the f32 noise.
        for _ in range(20):
            img, mask, points, choose = crop_sample(rng, h, w, args.valid)
            pred_r, pred_t, pred_c, emb = posenet64(pose_sd, img, points, choose, args.obj, mask)
            if confidence_margin(pred_c) > 1e-4:
                break
        else:
            raise SystemExit("no sample with a clear confidence maximum")
        f32 = lambda a: np.ascontiguousarray(a, dtype=np.float32)  # noqa: E731
        inputs = {"img": img, "points": points, "choose": choose, "obj": obj}
        save_file({**inputs, "mask": mask, "pred_r": f32(pred_r), "pred_t": f32(pred_t), "pred_c": f32(pred_c), "emb": f32(emb)},
                  os.path.join(args.out, "maskedfusion_posenet.safetensors"), {**meta, "obj_id": "variant"})
        d = posenet64(df_sd, img, points, choose, args.obj)
        save_file({**inputs, "pred_r": f32(d[0]), "pred_t": f32(d[1]), "pred_c": f32(d[2]), "emb": f32(d[3])},
                  os.path.join(args.out, "densefusion_posenet.safetensors"), meta)

        # Refiner: the cloud moved into an object-like frame by a random pose.
        r, t = random_rotation(rng), points[0].mean(0).astype(np.float64)
        new_points = f32((points[0] - t) @ r)[None]
        rr, rt = ref.refiner(refine_sd, t64(new_points), t64(f32(emb)), args.obj)
        save_file({"new_points": new_points, "emb": f32(emb), "obj": obj, "pred_r": f32(rr.numpy()), "pred_t": f32(rt.numpy())},
                  os.path.join(args.out, "refiner.safetensors"), meta)

        # The estimate loop (the baseline's, on the float64 networks), with its intermediate values.
        trace = {}
        best, poses = ref.full_estimate(pose_sd, refine_sd, t64(img), t64(points), torch.from_numpy(choose), args.obj, t64(mask), trace=trace)
        q, tt = poses[-1][:4], poses[-1][4:]
        model_points = f32(rng.uniform(-0.05, 0.05, size=(1, POINTS, 3)))
        gt_r = random_rotation(rng)
        target = f32(model_points[0] @ gt_r.T + points[0].mean(0))[None]
        est = model_points[0].astype(np.float64) @ ref.quat_matrix(q).T + tt
        add = np.linalg.norm(est - target[0], axis=1).mean()
        save_file({**inputs, "mask": mask, "which_max": np.array([best], dtype=np.int64), "pose_posenet": f32(trace["pose_posenet"]),
                   "poses_refined": f32(poses), "new_points": f32(trace["new_points"]), "refiner_r": f32(trace["refiner_r"]),
                   "refiner_t": f32(trace["refiner_t"]),
                   "final_q": f32(poses[-1][:4]), "final_t": f32(poses[-1][4:]), "model_points": model_points, "target": target,
                   "add_final": np.array([add], dtype=np.float32)},
                  os.path.join(args.out, "full_estimate.safetensors"), {**meta, "conf_margin": str(confidence_margin(pred_c))})

        # SegNet at another input size. The decoder puts its values where the encoder's max-pools
        # found their maxima, so a window whose two largest (nonzero) inputs lie within float32
        # noise of each other sends a value to another pixel in any f32 implementation; the
        # image is drawn again until every pooling decision stands clear of that noise.
        for _ in range(200):
            rgb = rng.integers(0, 256, size=(3, sh, sw)).astype(np.uint8)
            seg_in = normalise(rgb)[None]
            seg_margin = pool_margin(seg_sd, t64(seg_in))
            if seg_margin > POOL_MARGIN:
                break
        else:
            raise SystemExit(f"no SegNet input of {sh}x{sw} whose max-pools all have a margin above {POOL_MARGIN}")
        logits = ref.segnet(seg_sd, t64(seg_in)).numpy()
        top2 = np.sort(logits, axis=1)[:, -2:]
        margin = top2[:, 1] - top2[:, 0]
        save_file({"rgb": rgb, "input": seg_in, "logits": f32(logits), "labels": logits.argmax(1).astype(np.int64), "label_margin": f32(margin)},
                  os.path.join(args.out, "segnet.safetensors"), {**meta, "min_top1_top2_margin": str(float(margin.min()))})
    print(f"wrote {args.out}: crop {h}x{w}, {args.valid} valid pixels wrap-padded to {POINTS}, SegNet {sh}x{sw}, "
          f"which_max {best}, confidence margin {confidence_margin(pred_c):.3g}, SegNet pool margin {seg_margin:.3g}")


if __name__ == "__main__":
    main()
