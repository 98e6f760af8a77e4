// estimatePoses on the sample frame (samples/lmo-000003, 8 LM-O objects) on the CPU and on WebGPU.
import assert from 'node:assert/strict';
import { after, before, test } from 'node:test';
import { assertSamePoses, checkPose, maskPixels, MODEL_IDS } from './checks.mjs';
import { openHarness } from './harness.mjs';

let h;
before(async () => {
  h = await openHarness();
  await h.run(async () => {
    window.cpu = await MF.MaskedFusion.create({ model: T.MODEL_URL, backend: 'cpu' });
  });
});
after(() => h?.close());

test('cpu: 8 objects from per-object masks, each pose well-formed', async (t) => {
  const r = await h.run(async () => {
    const c = await T.canonical();
    const t0 = performance.now();
    const result = await cpu.estimatePoses(c.rgb, c.depth, c.intrinsics, { masks: c.masks });
    return { result, wallMs: performance.now() - t0 };
  });
  t.diagnostic(`cpu, 8 objects, 2 refiner iterations: ${r.wallMs.toFixed(0)} ms (wasm totalMs ${r.result.totalMs.toFixed(0)})`);
  assert.deepEqual(r.result.objects.map((o) => o.classId), MODEL_IDS);
  for (const o of r.result.objects) {
    checkPose(o);
    assert.equal(o.maskPixels, maskPixels(o.classId), `object ${o.classId}: maskPixels = its pixels in label.png`);
  }
  assert.ok(r.result.totalMs > 0 && r.result.segmentationMs >= 0);
});

test('a label image gives the same poses as the per-object masks', async () => {
  const r = await h.run(async () => {
    const c = await T.canonical();
    const f = await T.loadFrame();
    const masks = await cpu.estimatePoses(c.rgb, c.depth, c.intrinsics, { masks: c.masks });
    const labels = await cpu.estimatePoses(c.rgb, c.depth, c.intrinsics, { masks: { labels: f.labels, width: T.WIDTH, height: T.HEIGHT } });
    return { masks: masks.objects, labels: labels.objects };
  });
  assert.equal(r.labels.length, 8);
  assertSamePoses(r.labels, r.masks);
});

test("without masks the model's SegNet segments the frame (untrained: any number of objects)", async (t) => {
  const r = await h.run(async () => {
    const c = await T.canonical([]);
    return cpu.estimatePoses(c.rgb, c.depth, c.intrinsics, { refineIterations: 0 });
  });
  t.diagnostic(`SegNet found ${r.objects.length} objects in ${r.segmentationMs.toFixed(0)} ms`);
  assert.ok(r.segmentationMs > 0, 'SegNet ran');
  r.objects.forEach(checkPose);
});

test('webgpu (SwiftShader): 8 objects, well-formed and matching the CPU; overlapping calls are queued', async (t) => {
  const r = await h.run(async () => {
    const c = await T.canonical();
    const gpu = await MF.MaskedFusion.create({ model: T.MODEL_URL, backend: 'webgpu' });
    const options = { masks: c.masks, refineIterations: 0 };
    const t0 = performance.now();
    const onGpu = await gpu.estimatePoses(c.rgb, c.depth, c.intrinsics, options);
    const gpuMs = performance.now() - t0;
    const onCpu = await cpu.estimatePoses(c.rgb, c.depth, c.intrinsics, options);
    // WebGPU read-backs really suspend the wasm: overlapping raw calls collide (BUSY), the SDK's don't.
    const one = await T.canonical([1]);
    const wasm = await import('/pkg/wasm/maskedfusion.js');
    const raw = await wasm.WasmEstimator.create(await T.modelBytes(), 'webgpu');
    const rawCall = () => raw.estimate(one.rgb.data, T.WIDTH, T.HEIGHT, 3, Float32Array.from(one.depth.data, (v) => v * 0.001), one.intrinsics.fx, one.intrinsics.fy, one.intrinsics.cx, one.intrinsics.cy, '{"refineIterations":0}', one.masks[0].data, new Uint32Array([1]));
    const rawOverlap = (await Promise.allSettled([rawCall(), rawCall()])).map((s) => (s.status === 'fulfilled' ? 'ok' : s.reason.code));
    raw.free();
    const sdkOverlap = (await Promise.allSettled([1, 2].map(() => gpu.estimatePoses(one.rgb, one.depth, one.intrinsics, { masks: one.masks, refineIterations: 0 })))).map((s) => (s.status === 'fulfilled' ? 'ok' : s.reason.code));
    await gpu.dispose();
    return { backend: gpu.backend, gpu: onGpu.objects, cpu: onCpu.objects, gpuMs, rawOverlap, sdkOverlap };
  });
  t.diagnostic(`webgpu (SwiftShader), 8 objects, first call incl. shader compilation: ${r.gpuMs.toFixed(0)} ms`);
  assert.equal(r.backend, 'webgpu');
  assert.equal(r.gpu.length, 8);
  r.gpu.forEach(checkPose);
  // Same masks, same sampled points; the networks agree to ~1e-7. The pose is that of the most
  // confident of 500 points, and an untrained network's confidences are near-equal, so a float
  // difference can elect another point: the maximum confidence must agree, most poses too.
  assert.deepEqual(r.gpu.map((o) => [o.classId, o.box, o.maskPixels]), r.cpu.map((o) => [o.classId, o.box, o.maskPixels]));
  r.gpu.forEach((o, i) => assert.ok(Math.abs(o.confidence - r.cpu[i].confidence) < 1e-4, `object ${o.classId}: confidence ${o.confidence} vs ${r.cpu[i].confidence}`));
  const close = (a, b) => a.every((v, j) => Math.abs(v - b[j]) < 1e-4);
  const agree = r.gpu.filter((o, i) => close(o.translation, r.cpu[i].translation) && close(o.quaternion, r.cpu[i].quaternion)).length;
  t.diagnostic(`webgpu and cpu poses agree to 1e-4 for ${agree} of 8 objects`);
  assert.ok(agree >= 5, `only ${agree} of 8 poses agree between webgpu and cpu`);
  assert.deepEqual(r.rawOverlap, ['ok', 'BUSY'], 'the wasm API itself refuses overlapping calls');
  assert.deepEqual(r.sdkOverlap, ['ok', 'ok'], 'the SDK queues them');
});

test('options: classes, minPixels, seed, refineIterations; an empty mask list poses nothing', async () => {
  const r = await h.run(async () => {
    const c = await T.canonical([1, 5, 8]);
    const run = (o) => cpu.estimatePoses(c.rgb, c.depth, c.intrinsics, { masks: c.masks, refineIterations: 0, ...o });
    const ids = (res) => res.objects.map((o) => o.classId);
    const base = await run({});
    return {
      classes: ids(await run({ classes: [5, 8] })),
      classesNull: ids(await run({ classes: null })),
      minPixels: ids(await run({ minPixels: 1_000_000 })),
      sameSeed: T.poses(await run({})),
      base: T.poses(base),
      otherSeed: T.poses(await run({ seed: 12345 })),
      refined: T.poses(await run({ refineIterations: 2 })),
      empty: await cpu.estimatePoses(c.rgb, c.depth, c.intrinsics, { masks: [] }),
      unknownLabelsOnly: await cpu.estimatePoses(c.rgb, c.depth, c.intrinsics, { masks: { labels: new Uint8Array(T.WIDTH * T.HEIGHT).fill(3), width: T.WIDTH, height: T.HEIGHT } }),
    };
  });
  assert.deepEqual(r.classes, [5, 8]);
  assert.deepEqual(r.classesNull, [1, 5, 8]);
  assert.deepEqual(r.minPixels, []);
  assert.deepEqual(r.sameSeed, r.base, 'deterministic for a given seed');
  assert.notDeepEqual(r.otherSeed, r.base, 'another seed samples other points');
  assert.notDeepEqual(r.refined, r.base, 'the refiner changes the poses');
  assert.deepEqual(r.empty, { objects: [], segmentationMs: 0, totalMs: 0 });
  assert.deepEqual(r.unknownLabelsOnly.objects, [], 'label values without a class are ignored');
});

test('projection helpers: the TS conversion equals the wasm intrinsicsFromProjection; cameraProjection = projectionFromIntrinsics; toThreeMatrix', async () => {
  const r = await h.run(async () => {
    const wasm = await import('/pkg/wasm/maskedfusion.js');
    const { fromProjection } = await import('/pkg/intrinsics.js');
    const attempt = (f) => {
      try {
        return f();
      } catch (e) {
        return { code: e.code };
      }
    };
    const cases = [
      [{ fx: T.K[0], fy: T.K[4], cx: T.K[2], cy: T.K[5] }, 640, 480],
      [{ fx: 1000, fy: 900, cx: 100.25, cy: 700 }, 1280, 720],
      [{ fx: 300, fy: 300, cx: 159.5, cy: 119.5 }, 320, 240],
    ];
    const out = [];
    for (const [k, w, hh] of cases) {
      const top = await MF.cameraProjection(k, w, hh, 0.05, 20);
      const viaEstimator = await cpu.cameraProjection({ K: [k.fx, 0, k.cx, 0, k.fy, k.cy, 0, 0, 1] }, w, hh, 0.05, 20);
      const direct = wasm.projectionFromIntrinsics(k.fx, k.fy, k.cx, k.cy, w, hh, 0.05, 20);
      const viewport = { x: 7, y: 3, width: w, height: hh };
      out.push({ k, top: [...top], viaEstimator: [...viaEstimator], direct: [...direct], ts: fromProjection(top, viewport), wasm: wasm.intrinsicsFromProjection(top, 7, 3, w, hh) });
    }
    // An asymmetric XR-style frustum, and matrices both sides must reject.
    const xr = [1.1, 0, 0, 0, 0, 1.9, 0, 0, 0.03, -0.05, -1.0002, -1, 0, 0, -0.02, 0];
    const bad = {
      zeros: new Array(16).fill(0),
      orthographic: [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, -1, 0, 0, 0, 0, 1],
      skewed: [1, 0, 0, 0, 0.2, 1, 0, 0, 0, 0, -1, -1, 0, 0, -0.1, 0],
      zeroFocal: [0, 0, 0, 0, 0, 1, 0, 0, 0, 0, -1, -1, 0, 0, -0.1, 0],
    };
    const rejections = Object.fromEntries(
      Object.entries(bad).map(([name, m]) => [name, [attempt(() => fromProjection(m, { x: 0, y: 0, width: 640, height: 480 })).code, attempt(() => wasm.intrinsicsFromProjection(new Float32Array(m), 0, 0, 640, 480)).code]]),
    );
    const c = await T.canonical([1]);
    const res = await cpu.estimatePoses(c.rgb, c.depth, c.intrinsics, { masks: c.masks, refineIterations: 0 });
    return {
      out,
      xr: [fromProjection(xr, { x: 0, y: 0, width: 1920, height: 1080 }), wasm.intrinsicsFromProjection(new Float32Array(xr), 0, 0, 1920, 1080)],
      rejections,
      three: MF.toThreeMatrix(res.objects[0]),
      gl: res.objects[0].glModelMatrix,
    };
  });
  for (const { k, top, viaEstimator, direct, ts, wasm } of r.out) {
    assert.deepEqual(top, direct);
    assert.deepEqual(viaEstimator, direct);
    assert.deepEqual(ts, wasm, 'TS and Rust agree exactly on the same Float32 matrix');
    for (const name of ['fx', 'fy', 'cx', 'cy']) assert.ok(Math.abs(ts[name] - k[name]) < 1e-3 * Math.max(1, Math.abs(k[name])), `${name} round trip`);
  }
  assert.deepEqual(r.xr[0], r.xr[1]);
  for (const [name, codes] of Object.entries(r.rejections)) assert.deepEqual(codes, ['INVALID_INTRINSICS', 'INVALID_INTRINSICS'], name);
  assert.deepEqual(r.three, r.gl);
});
