// The embedded default model (models/default.mfb) through the public JS API.
//
// With a default model in this build: `MaskedFusion.create({ model: 'default' })` on the CPU (and on
// WebGPU, SwiftShader, for the first), and the top-level `estimatePoses`, on every sample that samples/index.json
// marks `verified` (the samples the model card says the model is right on), with the sample's
// label masks: every annotated object is found and its pose passes ADD(-S) < 0.1·diameter against
// the sample's scene_gt.json. ADD is computed here, in Node, from the bundle's display meshes
// (read by the demo page's own bundle reader), so the check is independent of the Rust metrics.
//
// Without one: 'default' rejects with NO_DEFAULT_MODEL in the page, in a worker and at the top
// level, and input errors still come first.
import assert from 'node:assert/strict';
import { existsSync, readFileSync } from 'node:fs';
import { join } from 'node:path';
import { after, before, test } from 'node:test';
import { readBundle } from '../../www/js/bundle.js';
import { assertError } from './checks.mjs';
import { openHarness, ROOT } from './harness.mjs';
import { decodePng } from './png.mjs';

const DEFAULT_MODEL = join(ROOT, 'models/default.mfb');
const HAS_DEFAULT = existsSync(DEFAULT_MODEL);
const SAMPLES = JSON.parse(readFileSync(join(ROOT, 'samples/index.json'), 'utf8')).filter((s) => s.verified);

let h;
before(async () => (h = await openHarness()));
after(() => h?.close());

/** A sample folder as estimatePoses inputs (base64, decoded in the page) plus its ground truth. */
function loadSample(dir) {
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

/** In the page: estimates of the frame with `create` options (null = top-level estimatePoses). */
async function estimate(frame, create, extra = {}) {
  return h.run(async ({ frame, create, extra }) => {
    const bytes = (s) => Uint8Array.from(atob(s), (c) => c.charCodeAt(0));
    const rgb = { data: bytes(frame.rgb), width: frame.width, height: frame.height, channels: frame.channels };
    const depth = { data: new Uint16Array(bytes(frame.depth).buffer), width: frame.width, height: frame.height, scale: frame.scale };
    const masks = { labels: bytes(frame.label), width: frame.width, height: frame.height };
    const intrinsics = { K: frame.K };
    const options = { masks, refineIterations: 2, ...extra };
    const t0 = performance.now();
    if (create === null) {
      const r = await MF.estimatePoses(rgb, depth, intrinsics, options);
      return { objects: r.objects, backend: 'top-level', ms: performance.now() - t0 };
    }
    const est = await MF.MaskedFusion.create({ model: 'default', ...create });
    const r = await est.estimatePoses(rgb, depth, intrinsics, options);
    const out = { objects: r.objects, backend: est.backend, classes: est.classes().length, ms: performance.now() - t0 };
    await est.dispose();
    return out;
  }, { frame, create, extra });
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

function checkAgainstGroundTruth(t, name, objects, sample, bundle) {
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

if (HAS_DEFAULT) {
  const bundle = readBundle(new Uint8Array(readFileSync(DEFAULT_MODEL)));

  test('the build embeds models/default.mfb', async () => {
    const n = await h.run(async () => {
      const est = await MF.MaskedFusion.create({ model: 'default', backend: 'cpu' }); // loads the wasm
      const bytes = (await import('/pkg/wasm/maskedfusion.js')).defaultModel().length;
      await est.dispose();
      return bytes;
    });
    assert.equal(n, readFileSync(DEFAULT_MODEL).length);
  });

  test('samples/index.json marks the samples the default model is checked on', () => {
    assert.ok(SAMPLES.length >= 1, 'no sample is marked verified');
  });

  for (const [i, s] of SAMPLES.entries()) {
    // WebGPU is SwiftShader here (tens of seconds per frame): on the first verified sample only.
    const creates = i === 0 ? [{ backend: 'cpu' }, { backend: 'webgpu' }, null] : [{ backend: 'cpu' }, null];
    for (const create of creates) {
      const name = `${s.dir} (${create ? create.backend : 'top-level estimatePoses'})`;
      test(`default model on ${name}: every object passes ADD(-S) < 0.1 d against the ground truth`, async (t) => {
        const sample = loadSample(s.dir);
        const r = await estimate(sample.frame, create);
        t.diagnostic(`${name}: ${r.objects.length} objects in ${r.ms.toFixed(0)} ms (incl. model load)`);
        if (create) {
          assert.equal(r.backend, create.backend);
          assert.equal(r.classes, bundle.classes.length);
        }
        checkAgainstGroundTruth(t, name, r.objects, sample, bundle);
      });
    }
  }

  test(`default model with icpIterations 30 on ${SAMPLES[0].dir}: ICP runs, moves poses, and every object still passes`, async (t) => {
    const sample = loadSample(SAMPLES[0].dir);
    const plain = await estimate(sample.frame, { backend: 'cpu' });
    const icp = await estimate(sample.frame, { backend: 'cpu' }, { icpIterations: 30 });
    assert.ok(icp.objects.every((o) => o.timings.icpMs > 0), 'icpMs');
    assert.ok(plain.objects.every((o) => o.timings.icpMs === 0), 'icpMs without ICP');
    const moved = icp.objects.filter((o) => {
      const p = plain.objects.find((q) => q.classId === o.classId);
      return o.translation.some((v, k) => Math.abs(v - p.translation[k]) > 1e-5);
    });
    assert.ok(moved.length >= 1, 'ICP moved no pose');
    checkAgainstGroundTruth(t, `${SAMPLES[0].dir} (cpu, ICP)`, icp.objects, sample, bundle);
  });
} else {
  test("no default model in this build: 'default' rejects with NO_DEFAULT_MODEL everywhere; input errors come first", async () => {
    const r = await h.run(async () => {
      const c = await T.canonical([1]);
      return {
        create: await T.errorOf(MF.MaskedFusion.create({ model: 'default', backend: 'cpu' })),
        worker: await T.errorOf(MF.MaskedFusion.createInWorker({ model: 'default', backend: 'cpu' })),
        topLevel: await T.errorOf(MF.estimatePoses(c.rgb, c.depth, c.intrinsics, { masks: c.masks })),
        topLevelBadInput: await T.errorOf(MF.estimatePoses(c.rgb, c.depth, { fx: 0, fy: 1, cx: 0, cy: 0 })),
        defaultModelBytes: (await import('/pkg/wasm/maskedfusion.js')).defaultModel().length,
      };
    });
    assertError(r.create, 'NO_DEFAULT_MODEL', 'create');
    assertError(r.worker, 'NO_DEFAULT_MODEL', 'createInWorker');
    assertError(r.topLevel, 'NO_DEFAULT_MODEL', 'estimatePoses');
    assertError(r.topLevelBadInput, 'INVALID_INTRINSICS', 'estimatePoses checks its inputs before loading a model');
    assert.equal(r.defaultModelBytes, 0);
  });
}
