// The verified samples (samples/index.json) as browser-test inputs, and the ground-truth check of
// the default model's poses on them: ADD(-S) computed here, in Node, from the bundle's display
// meshes (read by the demo page's own bundle reader), independent of the Rust metrics.
import assert from 'node:assert/strict';
import { existsSync, readFileSync } from 'node:fs';
import { join } from 'node:path';
import { ROOT } from './harness.mjs';
import { decodePng } from './png.mjs';

export const DEFAULT_MODEL = join(ROOT, 'models/default.mfb');
export const HAS_DEFAULT = existsSync(DEFAULT_MODEL);
export const SAMPLES = JSON.parse(readFileSync(join(ROOT, 'samples/index.json'), 'utf8')).filter((s) => s.verified);

/** A sample folder as estimatePoses inputs (base64, decoded in the page) plus its ground truth. */
export function loadSample(dir) {
  const d = join(ROOT, 'samples', dir);
  const rgb = decodePng(join(d, 'rgb.png'));
  const depth = decodePng(join(d, 'depth.png'));
  const label = decodePng(join(d, 'label.png'));
  const camera = JSON.parse(readFileSync(join(d, 'camera.json'), 'utf8'));
  const gt = JSON.parse(readFileSync(join(d, 'scene_gt.json'), 'utf8'));
  const b64 = (typed) => Buffer.from(typed.buffer, typed.byteOffset, typed.byteLength).toString('base64');
  return {
    frame: {
      width: rgb.width,
      height: rgb.height,
      channels: rgb.channels,
      rgb: b64(rgb.data),
      depth: b64(Uint16Array.from(depth.data)),
      scale: (camera.depth_scale ?? 1) / 1000,
      label: b64(label.data),
      K: camera.cam_K,
      ids: [...new Set(gt.map((g) => g.obj_id))].filter((id) => label.data.includes(id)),
    },
    gt,
  };
}

/** Mean distance of model points under two poses (ADD), or to the closest point (ADD-S). */
function addError(points, a, b, symmetric) {
  const apply = (R, t, p) => [0, 1, 2].map((r) => R[3 * r] * p[0] + R[3 * r + 1] * p[1] + R[3 * r + 2] * p[2] + t[r]);
  const pa = points.map((p) => apply(a.R, a.t, p));
  const pb = points.map((p) => apply(b.R, b.t, p));
  const d = (x, y) => Math.hypot(x[0] - y[0], x[1] - y[1], x[2] - y[2]);
  let sum = 0;
  for (let i = 0; i < pa.length; i++) {
    sum += symmetric ? Math.min(...pb.map((q) => d(pa[i], q))) : d(pa[i], pb[i]);
  }
  return sum / pa.length;
}

export function checkAgainstGroundTruth(t, name, objects, sample, bundle) {
  const classes = new Map(bundle.classes.map((c) => [c.obj_id, c]));
  assert.deepEqual(objects.map((o) => o.classId).sort(), [...sample.frame.ids].sort(), `${name}: the annotated objects`);
  for (const o of objects) {
    const g = sample.gt.find((x) => x.obj_id === o.classId);
    const c = classes.get(o.classId);
    const mesh = bundle.meshes.get(o.classId);
    const pts = [];
    for (let i = 0; i < mesh.positions.length; i += 3 * Math.max(1, Math.floor(mesh.positions.length / 3 / 500))) {
      pts.push([mesh.positions[i], mesh.positions[i + 1], mesh.positions[i + 2]]);
    }
    const err = addError(pts, { R: o.rotation, t: o.translation }, { R: g.cam_R_m2c, t: g.cam_t_m2c.map((v) => v / 1000) }, c.symmetric);
    t.diagnostic(`${name}: ${c.name} ADD${c.symmetric ? '-S' : ''} ${(1000 * err).toFixed(1)} mm (0.1 d = ${(100 * c.diameter).toFixed(1)} mm)`);
    assert.ok(err < 0.1 * c.diameter, `${name}: ${c.name}: ADD(-S) ${(1000 * err).toFixed(1)} mm ≥ 0.1 d`);
  }
}
