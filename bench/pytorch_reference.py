"""PyTorch CPU baseline for `cargo bench --bench networks`, on this machine, in the same run.

The reference networks written out with `torch.nn.functional` from the architecture that
`fixtures/reference/README.md` documents, loading the fixtures' own `.pth` checkpoints. Before it
times anything it checks its outputs against the fixtures (PoseNet, refiner, SegNet), so the timed
networks are the reference's. Times the passes of `timings.json`: MaskedFusion PoseNet on a 120×160
crop, the full estimate (PoseNet + 4 refiner iterations + the pose algebra in float64) and SegNet on
480×640; median of N runs after 2 warm-ups, wall clock, batch 1.

    python bench/pytorch_reference.py [--fixtures DIR] [--runs N] [--threads 2] [--skip-segnet]

Needs torch, numpy and safetensors (`pip install torch==2.15.0 numpy safetensors`); not part of
the tests. Prints JSON lines like the Rust bench.
"""

import argparse
import gzip
import io
import json
import os
import time

import numpy as np
import torch
import torch.nn.functional as F
from safetensors.numpy import load_file


def load_pth(path):
    with gzip.open(path, "rb") as f:
        data = f.read()
    return torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)


# --- PSPNet over a dilated ResNet-18 (no BatchNorm, no conv bias) --------------------------------


def basic_block(x, sd, p, stride, dilation):
    res = F.conv2d(x, sd[p + "downsample.0.weight"], stride=stride) if p + "downsample.0.weight" in sd else x
    out = F.relu(F.conv2d(x, sd[p + "conv1.weight"], stride=stride, padding=dilation, dilation=dilation))
    out = F.conv2d(out, sd[p + "conv2.weight"], padding=dilation, dilation=dilation)
    return F.relu(out + res)


def pspnet(x, sd, p="cnn.model.module."):
    f = p + "feats."
    x = F.relu(F.conv2d(x, sd[f + "conv1.weight"], stride=2, padding=3))
    x = F.max_pool2d(x, 3, stride=2, padding=1)
    for layer, stride, dilation in (("layer1", 1, 1), ("layer2", 2, 1), ("layer3", 1, 2), ("layer4", 1, 4)):
        x = basic_block(x, sd, f"{f}{layer}.0.", stride, 1)
        x = basic_block(x, sd, f"{f}{layer}.1.", 1, dilation)
    h, w = x.shape[2:]
    priors = []
    for i, size in enumerate((1, 2, 3, 6)):
        y = F.conv2d(F.adaptive_avg_pool2d(x, size), sd[f"{p}psp.stages.{i}.1.weight"])
        priors.append(F.interpolate(y, size=(h, w), mode="bilinear", align_corners=False))
    x = F.relu(F.conv2d(torch.cat(priors + [x], 1), sd[p + "psp.bottleneck.weight"], sd[p + "psp.bottleneck.bias"]))
    for up in ("up_1", "up_2", "up_3"):
        x = F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=True)
        x = F.conv2d(x, sd[f"{p}{up}.conv.1.weight"], sd[f"{p}{up}.conv.1.bias"], padding=1)
        x = F.prelu(x, sd[f"{p}{up}.conv.2.weight"])
    return F.log_softmax(F.conv2d(x, sd[p + "final.0.weight"], sd[p + "final.0.bias"]), dim=1)


def conv1d(x, sd, name):
    return F.conv1d(x, sd[name + ".weight"], sd[name + ".bias"])


def gather(emb, choose):
    b, d = emb.shape[:2]
    return torch.gather(emb.view(b, d, -1), 2, choose.repeat(1, d, 1))


def point_levels(sd, points, emb):
    """The fusion's pointfeat_1 and pointfeat_2 (geometry and embedding, 1x1 convs + ReLU)."""
    x = F.relu(conv1d(points.transpose(2, 1), sd, "feat.conv1"))
    e = F.relu(conv1d(emb, sd, "feat.e_conv1"))
    pf1 = torch.cat([x, e], 1)
    x = F.relu(conv1d(x, sd, "feat.conv2"))
    e = F.relu(conv1d(e, sd, "feat.e_conv2"))
    return pf1, torch.cat([x, e], 1)


def posenet(sd, img, points, choose, obj, mask=None):
    """MaskedFusion PoseNet (with `mask`) or DenseFusion's: (pred_r, pred_t, pred_c, emb)."""
    emb = gather(pspnet(img, sd), choose)
    n = points.shape[1]
    pf1, pf2 = point_levels(sd, points, emb)
    g = F.relu(conv1d(F.relu(conv1d(pf2, sd, "feat.conv5")), sd, "feat.conv6"))
    feat = torch.cat([pf1, pf2, g.mean(2, keepdim=True).repeat(1, 1, n)], 1)
    if mask is not None:
        feat = F.relu(conv1d(torch.cat([feat, gather(pspnet(mask, sd), choose)], 1), sd, "test"))
    heads = []
    for k in "rtc":
        y = feat
        for i in (1, 2, 3):
            y = F.relu(conv1d(y, sd, f"conv{i}_{k}"))
        y = conv1d(y, sd, f"conv4_{k}")
        heads.append(y.view(1, -1, y.shape[1] // 13, n)[0, obj].transpose(1, 0).unsqueeze(0))
    pred_r, pred_t, pred_c = heads
    return pred_r, pred_t, torch.sigmoid(pred_c), emb


def refiner(sd, points, emb, obj):
    pf1, pf2 = point_levels(sd, points, emb)
    g = F.relu(conv1d(F.relu(conv1d(torch.cat([pf1, pf2], 1), sd, "feat.conv5")), sd, "feat.conv6"))
    g = g.mean(2)
    out = []
    for k in "rt":
        y = F.relu(F.linear(g, sd[f"conv1_{k}.weight"], sd[f"conv1_{k}.bias"]))
        y = F.relu(F.linear(y, sd[f"conv2_{k}.weight"], sd[f"conv2_{k}.bias"]))
        y = F.linear(y, sd[f"conv3_{k}.weight"], sd[f"conv3_{k}.bias"])
        out.append(y.view(1, 13, -1)[0, obj].view(1, -1))
    return out


# --- the estimate loop's pose algebra (w, x, y, z quaternions) ------------------------------------


def quat_matrix(q):
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q)
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def matrix_quat(m):
    t = np.trace(m)
    if t > 0:
        s = 2.0 * np.sqrt(t + 1.0)
        q = np.array([0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s])
    else:
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k])
        q = np.zeros(4)
        q[0] = (m[k, j] - m[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (m[j, i] + m[i, j]) / s
        q[1 + k] = (m[k, i] + m[i, k]) / s
    return q if q[0] >= 0 else -q


def full_estimate(pose_sd, refine_sd, img, points, choose, obj, mask, iterations=4, trace=None):
    """The LineMOD evaluation loop: (which_max, poses after each refiner iteration). A `trace`
    dict also gets the fixture's intermediate values (pose_posenet, new_points, refiner_r,
    refiner_t)."""
    pred_r, pred_t, pred_c, emb = posenet(pose_sd, img, points, choose, obj, mask)
    best = int(torch.argmax(pred_c[0, :, 0]))
    q = pred_r[0, best].double().numpy()
    q = q / np.linalg.norm(q)
    t = (points[0, best] + pred_t[0, best]).double().numpy()
    if trace is not None:
        trace.update(pose_posenet=np.concatenate([q, t]), new_points=[], refiner_r=[], refiner_t=[])
    poses = []
    for _ in range(iterations):
        r = quat_matrix(q)
        # T and R rounded to float32 as the reference does (then in the networks' dtype).
        f32 = lambda a: torch.from_numpy(a).float().to(points.dtype)  # noqa: E731
        new_points = (points - f32(t)) @ f32(r)
        r2, t2 = refiner(refine_sd, new_points, emb, obj)
        q2 = r2[0].double().numpy()
        if trace is not None:
            trace["new_points"].append(new_points[0].double().numpy())
            trace["refiner_r"].append(q2 / np.linalg.norm(q2))
            trace["refiner_t"].append(t2[0].double().numpy())
        m1 = np.eye(4)
        m1[:3, :3], m1[:3, 3] = r, t
        m2 = np.eye(4)
        m2[:3, :3], m2[:3, 3] = quat_matrix(q2 / np.linalg.norm(q2)), t2[0].double().numpy()
        m = m1 @ m2
        q, t = matrix_quat(m[:3, :3]), m[:3, 3].copy()
        poses.append(np.concatenate([q, t]))
    return best, np.array(poses)


# --- SegNet (3×3 conv + BN (eval) + ReLU, max-pool with indices, max-unpool) -----------------------


SEG_STAGES = [["11", "12"], ["21", "22"], ["31", "32", "33"], ["41", "42", "43"], ["51", "52", "53"]]


def seg_conv(x, sd, name, last=False):
    x = F.conv2d(x, sd[f"conv{name}.weight"], sd[f"conv{name}.bias"], padding=1)
    if last:
        return x
    bn = f"bn{name}."
    x = F.batch_norm(x, sd[bn + "running_mean"], sd[bn + "running_var"], sd[bn + "weight"], sd[bn + "bias"], False, 0.0, 1e-5)
    return F.relu(x)


def segnet(sd, x):
    indices = []
    for stage in SEG_STAGES:
        for name in stage:
            x = seg_conv(x, sd, name)
        x, idx = F.max_pool2d(x, 2, 2, return_indices=True)
        indices.append(idx)
    for stage in reversed(SEG_STAGES):
        x = F.max_unpool2d(x, indices.pop(), 2, 2)
        for name in reversed(stage):
            x = seg_conv(x, sd, name + "d", last=name == "11")
    return x


# --- checks and timings ----------------------------------------------------------------------------


def tensors(path):
    return {k: torch.from_numpy(v.copy()) for k, v in load_file(path).items()}


def check(name, got, want, tol):
    err = float((got - want).abs().max())
    if not err <= tol:
        raise SystemExit(f"{name}: max abs error {err:.3g} > {tol} against the fixture; not the reference network")
    return err


def timed(runs, f):
    for _ in range(2):
        f()
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        f()
        times.append((time.perf_counter() - t) * 1000.0)
    return float(np.median(times)), min(times), max(times)


def check_fixtures(fx, pose_sd, refine_sd, seg_sd):
    """Max abs errors against the fixtures in `fx` (PoseNet, refiner, the estimate loop, SegNet);
    exits when one is past the parity tolerance."""
    with torch.inference_mode():
        c = tensors(os.path.join(fx, "maskedfusion_posenet.safetensors"))
        obj = int(c["obj"][0, 0])
        out = posenet(pose_sd, c["img"], c["points"], c["choose"], obj, c["mask"])
        errs = {k: check(k, o, c[k], 1e-4) for k, o in zip(("pred_r", "pred_t", "pred_c", "emb"), out)}
        r = tensors(os.path.join(fx, "refiner.safetensors"))
        rr, rt = refiner(refine_sd, r["new_points"], r["emb"], int(r["obj"][0, 0]))
        errs["refiner"] = max(check("refiner pred_r", rr, r["pred_r"], 1e-4), check("refiner pred_t", rt, r["pred_t"], 1e-4))
        e = tensors(os.path.join(fx, "full_estimate.safetensors"))
        best, poses = full_estimate(pose_sd, refine_sd, e["img"], e["points"], e["choose"], int(e["obj"][0, 0]), e["mask"])
        if best != int(e["which_max"][0]):
            raise SystemExit(f"full estimate: which_max {best} against {int(e['which_max'][0])}")
        errs["poses"] = check("poses_refined", torch.from_numpy(poses).float(), e["poses_refined"], 1e-4)
        s = tensors(os.path.join(fx, "segnet.safetensors"))
        errs["segnet"] = check("segnet logits", segnet(seg_sd, s["input"]), s["logits"], 5e-4)
    return errs


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--fixtures", default=os.environ.get("MF_REFERENCE_FIXTURES", "../shared/fixtures/reference"))
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--skip-segnet", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    fx = args.fixtures
    pose_sd = load_pth(os.path.join(fx, "maskedfusion_posenet.pth.gz"))
    refine_sd = load_pth(os.path.join(fx, "refiner.pth.gz"))
    seg_sd = load_pth(os.path.join(fx, "segnet.pth.gz"))

    with torch.inference_mode():
        errs = check_fixtures(fx, pose_sd, refine_sd, seg_sd)
        print(json.dumps({"check": "fixtures", "max_abs_error": errs}))

        g = torch.Generator().manual_seed(0)
        img = torch.rand(1, 3, 120, 160, generator=g) * 255.0
        mask = (torch.rand(1, 1, 120, 160, generator=g) > 0.5).float().repeat(1, 3, 1, 1) * 255.0
        points = torch.rand(1, 500, 3, generator=g) * 0.1 + 0.5
        choose = torch.randint(0, 120 * 160, (1, 1, 500), generator=g)
        meta = {"backend": "pytorch", "torch": torch.__version__, "threads": torch.get_num_threads(), "runs": args.runs}

        def report(name, stats):
            print(json.dumps({"pass": name, "median_ms": round(stats[0], 2), "min_ms": round(stats[1], 2), "max_ms": round(stats[2], 2), **meta}), flush=True)

        report("maskedfusion_posenet_120x160", timed(args.runs, lambda: posenet(pose_sd, img, points, choose, 0, mask)))
        report("full_estimate_4iter_120x160", timed(args.runs, lambda: full_estimate(pose_sd, refine_sd, img, points, choose, 0, mask)))
        if not args.skip_segnet:
            seg_in = torch.rand(1, 3, 480, 640, generator=g) * 255.0
            report("segnet_480x640", timed(args.runs, lambda: segnet(seg_sd, seg_in)))


if __name__ == "__main__":
    main()
