// The JS API against the native pipeline: the same bundle and frame (the sample with its label
// masks, 2 refiner iterations, seed 0) through `maskedfusion estimate` natively and through
// `estimatePoses` in headless Chromium (wasm CPU backend) give the same objects, boxes and mask
// sizes, and the same poses to 1e-4 — except where float summation order makes the argmax over
// near-tied confidences pick another point (allowed for at most one object, reported).
import assert from 'node:assert/strict';
import { execFileSync } from 'node:child_process';
import { homedir } from 'node:os';
import { join } from 'node:path';
import { after, before, test } from 'node:test';
import { ensureModel, openHarness, ROOT } from './harness.mjs';

let h;
before(async () => {
  h = await openHarness();
});
after(() => h?.close());

function nativeEstimate() {
  const model = ensureModel();
  const targetDir = process.env.CARGO_TARGET_DIR ?? join(homedir(), '.cache/maskedfusion/target');
  const s = join(ROOT, 'samples/lmo-000003');
  const out = execFileSync(join(targetDir, 'release/maskedfusion'), [
    'estimate', '--rgb', join(s, 'rgb.png'), '--depth', join(s, 'depth.png'), '--intrinsics', join(s, 'camera.json'),
    '--masks', join(s, 'label.png'), '--model', model, '--refine', '2',
  ]);
  return JSON.parse(out.toString());
}

const near = (a, b, tol) => a.every((v, i) => Math.abs(v - b[i]) <= tol);

test('wasm CPU poses equal the native pipeline on the same frame and model', async (t) => {
  const native = nativeEstimate().objects;
  const web = await h.run(async () => {
    const est = await MF.MaskedFusion.create({ model: T.MODEL_URL, backend: 'cpu' });
    const c = await T.canonical();
    const r = await est.estimatePoses(c.rgb, c.depth, c.intrinsics, { masks: c.masks, refineIterations: 2, seed: 0 });
    await est.dispose();
    return r.objects;
  });
  assert.deepEqual(web.map((o) => o.classId), native.map((o) => o.objId));
  let differing = 0;
  for (const [i, o] of web.entries()) {
    const n = native[i];
    assert.deepEqual(o.box, n.bbox, `object ${o.classId}: box`);
    assert.equal(o.maskPixels, n.maskPixels, `object ${o.classId}: mask pixels`);
    const t3 = n.pose.translation;
    const same = near(o.quaternion, n.quaternion, 1e-4) && near(o.translation, t3, 1e-4) && Math.abs(o.confidence - n.confidence) <= 1e-4;
    if (!same) {
      differing += 1;
      t.diagnostic(`object ${o.classId}: wasm q ${o.quaternion.map((v) => v.toFixed(5))} vs native ${n.quaternion.map((v) => v.toFixed(5))}`);
    }
  }
  t.diagnostic(`${web.length - differing} of ${web.length} poses equal to 1e-4`);
  assert.ok(differing <= 1, `${differing} poses differ from the native pipeline`);
});
