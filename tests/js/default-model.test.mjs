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
import { readFileSync } from 'node:fs';
import { after, before, test } from 'node:test';
import { readBundle } from '../../www/js/bundle.js';
import { assertError } from './checks.mjs';
import { openHarness } from './harness.mjs';
import { checkAgainstGroundTruth, DEFAULT_MODEL, HAS_DEFAULT, loadSample, SAMPLES } from './samples.mjs';

let h;
before(async () => (h = await openHarness()));
after(() => h?.close());

/** In the page: estimates of the frame with `create` options (null = top-level estimatePoses). */
async function estimate(frame, create, extra = {}) {
  return h.run(async ({ frame, create, extra }) => {
    const bytes = (s) => Uint8Array.from(atob(s), (c) => c.charCodeAt(0));
    const rgb = { data: bytes(frame.rgb), width: frame.width, height: frame.height, channels: frame.channels };
    const depth = { data: new Uint16Array(bytes(frame.depth).buffer), width: frame.width, height: frame.height, scale: frame.scale };
    const masks = { labels: bytes(frame.label), width: frame.width, height: frame.height };
    const intrinsics = { K: frame.K };
    const options = { masks, refineIterations: 2, ...extra };
    // `masks: 'segnet'`: no masks, the model's SegNet segments the frame.
    if (options.masks === 'segnet') delete options.masks;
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
        // The bundle has every object's mesh, so every pose gets a depth fit (its ranking of right
        // and wrong poses is tested natively, pipeline::tests).
        for (const o of r.objects) assert.ok(Number.isFinite(o.depthFit) && Math.abs(o.depthFit) <= 1, `${name} ${o.label}: depthFit ${o.depthFit}`);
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

  test(`default model with poseHypotheses 8, poseTurns 4 and icpIterations 30 on ${SAMPLES[0].dir}: every object still passes`, async (t) => {
    const sample = loadSample(SAMPLES[0].dir);
    const r = await estimate(sample.frame, { backend: 'cpu' }, { icpIterations: 30, poseHypotheses: 8, poseTurns: 4, poseVote: 'mean' });
    assert.ok(r.objects.every((o) => o.timings.icpMs > 0), 'icpMs');
    checkAgainstGroundTruth(t, `${SAMPLES[0].dir} (cpu, ICP, 8 hypotheses, half-turns)`, r.objects, sample, bundle);
  });

  test(`default model with minDepthFit on ${SAMPLES[0].dir} through SegNet: keeps exactly the poses that fit at least that well`, async () => {
    const sample = loadSample(SAMPLES[0].dir);
    const options = { masks: 'segnet', refineIterations: 0, poseVote: 'mean' };
    const all = await estimate(sample.frame, { backend: 'cpu' }, options);
    const fits = all.objects.map((o) => o.depthFit).sort((a, b) => a - b);
    assert.ok(fits.length >= 2 && fits[0] < fits[fits.length - 1], `fits ${fits}`);
    for (const min of [-1, (fits[0] + fits[1]) / 2, fits[fits.length - 1] + 1e-9]) {
      const kept = await estimate(sample.frame, { backend: 'cpu' }, { ...options, minDepthFit: min });
      const want = all.objects.filter((o) => o.depthFit >= min);
      assert.deepEqual(kept.objects.map((o) => o.classId), want.map((o) => o.classId), `minDepthFit ${min}`);
      assert.deepEqual(kept.objects.map((o) => o.translation), want.map((o) => o.translation), `minDepthFit ${min}: same poses`);
    }
  });

  test(`default model's SegNet with segnetFlip on ${SAMPLES[0].dir}: every annotated object is found`, async () => {
    const sample = loadSample(SAMPLES[0].dir);
    const r = await estimate(sample.frame, { backend: 'cpu' }, { masks: 'segnet', segnetFlip: true });
    const found = new Set(r.objects.map((o) => o.classId));
    for (const id of sample.frame.ids) assert.ok(found.has(id), `object ${id} not found`);
  });

  test('default model\'s SegNet with segnetBlobs on every verified sample: no object of the scene is lost, no false detection is added', async () => {
    for (const s of SAMPLES) {
      const sample = loadSample(s.dir);
      const plain = await estimate(sample.frame, { backend: 'cpu' }, { masks: 'segnet', refineIterations: 0, poseVote: 'mean' });
      const blobs = await estimate(sample.frame, { backend: 'cpu' }, { masks: 'segnet', refineIterations: 0, poseVote: 'mean', segnetBlobs: true });
      const inScene = (o) => sample.frame.ids.includes(o.classId);
      for (const p of plain.objects.filter(inScene)) {
        const b = blobs.objects.find((o) => o.classId === p.classId);
        assert.ok(b, `${s.dir}: ${p.label} lost with segnetBlobs`);
        assert.ok(b.maskPixels > 0, `${s.dir} ${p.label}: empty mask`);
      }
      const falsePlain = plain.objects.filter((o) => !inScene(o)).length;
      const falseBlobs = blobs.objects.filter((o) => !inScene(o)).length;
      assert.ok(falseBlobs <= falsePlain, `${s.dir}: ${falsePlain} -> ${falseBlobs} detections of objects not in the scene`);
    }
  });

  test('default model\'s SegNet with segnetGrow on every verified sample: masks only gain pixels, some gain, no object is lost', async () => {
    let gained = 0;
    for (const s of SAMPLES) {
      const sample = loadSample(s.dir);
      const plain = await estimate(sample.frame, { backend: 'cpu' }, { masks: 'segnet', refineIterations: 0, poseVote: 'mean' });
      const grown = await estimate(sample.frame, { backend: 'cpu' }, { masks: 'segnet', refineIterations: 0, poseVote: 'mean', segnetGrow: true });
      for (const p of plain.objects) {
        const g = grown.objects.find((o) => o.classId === p.classId);
        assert.ok(g, `${s.dir}: ${p.label} lost with segnetGrow`);
        assert.ok(g.maskPixels >= p.maskPixels, `${s.dir} ${p.label}: ${p.maskPixels} -> ${g.maskPixels} mask pixels`);
        gained += g.maskPixels - p.maskPixels;
      }
    }
    assert.ok(gained > 0, 'segnetGrow added no pixel on any sample');
  });

  test("default model with poseVote 'mean' on every verified sample: other poses, and every object still passes", async (t) => {
    for (const s of SAMPLES) {
      const sample = loadSample(s.dir);
      const plain = await estimate(sample.frame, { backend: 'cpu' }, { poseVote: 'most-confident' });
      const mean = await estimate(sample.frame, { backend: 'cpu' }, { poseVote: 'mean' });
      assert.equal(mean.objects.length, plain.objects.length);
      for (const o of mean.objects) {
        const p = plain.objects.find((q) => q.classId === o.classId);
        assert.ok(o.translation.some((v, k) => Math.abs(v - p.translation[k]) > 1e-6), `${s.dir} ${o.label}: the vote moved nothing`);
        assert.equal(o.confidence, p.confidence, 'the confidence stays the most confident point\'s');
      }
      checkAgainstGroundTruth(t, `${s.dir} (cpu, poseVote mean)`, mean.objects, sample, bundle);
    }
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
