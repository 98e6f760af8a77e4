// Every accepted input form gives the result of the canonical form (RGB bytes, uint16 depth +
// scale, {fx, fy, cx, cy}, per-object masks).
import assert from 'node:assert/strict';
import { after, before, test } from 'node:test';
import { assertSamePoses } from './checks.mjs';
import { openHarness } from './harness.mjs';

const IDS = [1, 8];
let h;
let canonical;
before(async () => {
  h = await openHarness();
  canonical = await h.run(async (ids) => {
    window.est = await MF.MaskedFusion.create({ model: T.MODEL_URL, backend: 'cpu' });
    window.c = await T.canonical(ids);
    /** estimatePoses with the canonical inputs, except those in `replace`. */
    window.poseWith = async (replace = {}, options = {}) => {
      const a = { ...c, ...replace };
      return T.poses(await est.estimatePoses(a.rgb, a.depth, a.intrinsics, { refineIterations: 0, masks: a.masks, ...options }));
    };
    return poseWith();
  }, IDS);
  assert.deepEqual(canonical.map((o) => o.classId), IDS);
});
after(() => h?.close());

test('colour: RGBA bytes, Uint8ClampedArray, ImageData, ImageBitmap, <img>, <canvas>, OffscreenCanvas', async () => {
  const r = await h.run(async () => {
    const f = await T.loadFrame();
    const n = T.WIDTH * T.HEIGHT;
    const rgba = new Uint8ClampedArray(4 * n);
    for (let i = 0; i < n; i++) rgba.set([f.rgb[3 * i], f.rgb[3 * i + 1], f.rgb[3 * i + 2], 255], 4 * i);
    const imageData = new ImageData(rgba, T.WIDTH, T.HEIGHT);
    const canvas = document.createElement('canvas');
    canvas.width = T.WIDTH;
    canvas.height = T.HEIGHT;
    canvas.getContext('2d').putImageData(imageData, 0, 0);
    const offscreen = new OffscreenCanvas(T.WIDTH, T.HEIGHT);
    offscreen.getContext('2d').putImageData(imageData, 0, 0);
    const img = new Image();
    img.src = '/samples/lmo-000003/rgb.png';
    await img.decode();
    const forms = {
      rgbaBytes: { data: new Uint8Array(rgba.buffer), width: T.WIDTH, height: T.HEIGHT, channels: 4 },
      clampedRgb: { data: new Uint8ClampedArray(f.rgb), width: T.WIDTH, height: T.HEIGHT, channels: 3 },
      imageData,
      imageBitmap: await createImageBitmap(imageData),
      htmlImage: img,
      htmlCanvas: canvas,
      offscreenCanvas: offscreen,
    };
    const out = {};
    for (const [name, rgb] of Object.entries(forms)) out[name] = await poseWith({ rgb });
    return out;
  });
  for (const [name, poses] of Object.entries(r)) assertSamePoses(poses, canonical, 0, name);
});

test('depth: Float32 metres, XR-like ArrayBuffer (16-bit and float32), Uint16Array and Float32Array', async () => {
  const r = await h.run(async () => {
    const f = await T.loadFrame();
    const size = { width: T.WIDTH, height: T.HEIGHT };
    const mmFloat = Float32Array.from(f.depth);
    const forms = {
      metres: { data: Float32Array.from(f.depth, (v) => v * 0.001), ...size },
      xrBuffer16: { data: f.depth.slice().buffer, ...size, rawValueToMeters: 0.001 },
      xrUint16: { data: f.depth.slice(), ...size, rawValueToMeters: 0.001 },
      xrBufferFloat: { data: mmFloat.slice().buffer, ...size, rawValueToMeters: 0.001 },
      xrFloat32: { data: mmFloat, ...size, rawValueToMeters: 0.001 },
    };
    const out = {};
    for (const [name, depth] of Object.entries(forms)) out[name] = await poseWith({ depth });
    return { out, otherScale: await poseWith({ depth: { data: f.depth, ...size, scale: 0.00101 } }) };
  });
  for (const [name, poses] of Object.entries(r.out)) assertSamePoses(poses, canonical, 0, name);
  assert.notDeepEqual(r.otherScale.map((o) => o.translation), canonical.map((o) => o.translation), 'the depth does reach the networks');
});

test('intrinsics: K (array, Float64Array) and a WebXR projection matrix with its viewport', async () => {
  const r = await h.run(async () => {
    const [fx, , cx, , fy, cy] = T.K;
    const [w, hh, near, far] = [T.WIDTH, T.HEIGHT, 0.1, 10];
    // The GL projection of these intrinsics, written out here independently of the SDK.
    const projection = [2 * fx / w, 0, 0, 0, 0, 2 * fy / hh, 0, 0, 1 - (2 * (cx + 0.5)) / w, (2 * (cy + 0.5)) / hh - 1, -(far + near) / (far - near), -1, 0, 0, (-2 * far * near) / (far - near), 0];
    const viewport = { x: 0, y: 0, width: w, height: hh };
    // The Float32 matrix moves fx..cy by ~1e-5 px; the reference conversion (Rust, through the
    // wasm) gives the intrinsics the projection forms must reproduce exactly.
    const wasm = await import('/pkg/wasm/maskedfusion.js');
    const fromRust = wasm.intrinsicsFromProjection(new Float32Array(projection), 0, 0, w, hh);
    return {
      fromRust: await poseWith({ intrinsics: fromRust }),
      K: await poseWith({ intrinsics: { K: T.K } }),
      KFloat64: await poseWith({ intrinsics: { K: Float64Array.from(T.K) } }),
      projectionF32: await poseWith({ intrinsics: { projectionMatrix: new Float32Array(projection), viewport } }),
      projectionArray: await poseWith({ intrinsics: { projectionMatrix: projection, viewport: { ...viewport, x: 32, y: 16 } } }),
    };
  });
  assertSamePoses(r.K, canonical, 0, 'K');
  assertSamePoses(r.KFloat64, canonical, 0, 'K as Float64Array');
  assertSamePoses(r.projectionF32, r.fromRust, 0, 'projection (Float32Array)');
  assertSamePoses(r.projectionArray, r.fromRust, 0, 'projection (array, offset viewport)');
});

test('masks: label images (8- and 16-bit) and 0/255 masks give the per-object result', async () => {
  const r = await h.run(async (ids) => {
    const f = await T.loadFrame();
    const only = f.labels.map((v) => (ids.includes(v) ? v : 0));
    const size = { width: T.WIDTH, height: T.HEIGHT };
    return {
      labels8: await poseWith({ masks: { labels: only, ...size } }),
      labels16: await poseWith({ masks: { labels: Uint16Array.from(only), ...size } }),
      labelsAll: await poseWith({ masks: { labels: f.labels, ...size } }, { classes: null }).then((p) => p.filter((o) => ids.includes(o.classId)).length),
      mask255: await poseWith({ masks: c.masks.map((m) => ({ ...m, data: new Uint8ClampedArray(m.data.map((v) => v * 255)) })) }),
    };
  }, IDS);
  assertSamePoses(r.labels8, canonical, 0, '8-bit label image');
  assertSamePoses(r.labels16, canonical, 0, '16-bit label image');
  assertSamePoses(r.mask255, canonical, 0, '0/255 masks');
  assert.equal(r.labelsAll, IDS.length);
});

test('inputs are copied at call time: overwriting them before the call resolves changes nothing', async () => {
  const r = await h.run(async () => {
    const fresh = await T.canonical(c.masks.map((m) => m.classId));
    const busy = est.estimatePoses(c.rgb, c.depth, c.intrinsics, { refineIterations: 0, masks: c.masks });
    const queued = est.estimatePoses(fresh.rgb, fresh.depth, fresh.intrinsics, { refineIterations: 0, masks: fresh.masks });
    fresh.rgb.data.fill(0);
    fresh.depth.data.fill(0);
    for (const m of fresh.masks) m.data.fill(0);
    const [, late] = await Promise.all([busy, queued]);
    return T.poses(late);
  });
  assertSamePoses(r, canonical, 0, 'overwritten inputs');
});
