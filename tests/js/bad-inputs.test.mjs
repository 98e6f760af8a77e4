// The bad-input suite through the JS API (issue #8), the counterpart of tests/bad_inputs.rs:
// about 250 malformed or hostile inputs, generated in the page from parameter grids — RGB,
// depth and intrinsics in every accepted form, projection matrices and viewports, images that are
// not images, 8-bit depth, options and masks out of range, frame sizes the networks cannot take,
// the raw wasm API below the SDK's checks, and model bundles (foreign, truncated, corrupted,
// hostile headers, wrong tensor shapes). Each case must reject with a MaskedFusionError of the
// exact code (the raw wasm API: a JS Error with that `code`) or, where the documented contract is
// a result, give exactly that result, within a deadline; after each, the same estimator must pose the good frame (the bundled sample's ape)
// exactly as before. All cases run in one page.evaluate; wasm memory growth is bounded.
import assert from 'node:assert/strict';
import { after, before, test } from 'node:test';
import { assertError } from './checks.mjs';
import { openHarness } from './harness.mjs';

/** The whole suite, run in the page (`MF` is the SDK, `T` the test page's helpers). */
async function suite() {
  const wasm = await import('/pkg/wasm/maskedfusion.js');
  const W = T.WIDTH;
  const H = T.HEIGHT;
  const N = W * H;
  const CASE_DEADLINE_MS = 30_000;
  const est = await MF.MaskedFusion.create({ model: T.MODEL_URL, backend: 'cpu' });
  const memory = (await wasm.default()).memory;
  const good = await T.canonical([1]);
  const frame = await T.loadFrame();
  const goodOptions = { masks: good.masks, refineIterations: 0 };
  const goodCall = () => est.estimatePoses(good.rgb, good.depth, good.intrinsics, goodOptions);
  const baseline = JSON.stringify(T.poses(await goodCall()));

  // The raw wasm API, below the SDK's checks: its own validation must hold too.
  const rawEst = await wasm.WasmEstimator.create(await T.modelBytes(), 'cpu');
  const metres = Float32Array.from(good.depth.data, (v) => v * 0.001);
  const k = good.intrinsics;
  const raw = (o = {}) => {
    const a = { rgb: good.rgb.data, width: W, height: H, channels: 3, depth: metres, fx: k.fx, fy: k.fy, cx: k.cx, cy: k.cy, options: '{"refineIterations":0}', masks: good.masks[0].data, classes: new Uint32Array([1]), ...o };
    return rawEst.estimate(a.rgb, a.width, a.height, a.channels, a.depth, a.fx, a.fy, a.cx, a.cy, a.options, a.masks, a.classes);
  };
  const rawBaseline = JSON.stringify(T.poses(await raw()));

  const cases = [];
  const add = (group, name, want, run) => cases.push({ group, name, want, run });
  const code = (c) => ({ code: c });
  const objects = (n) => ({ objects: n });
  const anyObjects = { anyObjects: true };

  /** The good frame with parts replaced. */
  const call = ({ rgb = good.rgb, depth = good.depth, intrinsics = good.intrinsics, options = goodOptions } = {}) => est.estimatePoses(rgb, depth, intrinsics, options);
  const u16 = (w, h, fill = 1000) => ({ data: new Uint16Array(w * h).fill(fill), width: w, height: h, scale: 0.001 });
  const f32 = (values) => ({ data: values, width: W, height: H });
  const mask = (o = {}) => ({ classId: 1, data: good.masks[0].data, width: W, height: H, ...o });
  const fill = (n, v) => new Uint8Array(n).fill(v);
  const str = (v) => (Object.is(v, -0) ? '-0' : typeof v === 'string' ? `'${v}'` : String(v));

  /** A `w × h` frame cut from (or zero-padded around) the top-left of the sample. */
  const resized = (w, h) => {
    const rgb = new Uint8Array(w * h * 3);
    const depth = new Uint16Array(w * h);
    for (let r = 0; r < Math.min(h, H); r++) {
      for (let c = 0; c < Math.min(w, W); c++) {
        rgb.set(frame.rgb.subarray((r * W + c) * 3, (r * W + c) * 3 + 3), (r * w + c) * 3);
        depth[r * w + c] = frame.depth[r * W + c];
      }
    }
    return { rgb: { data: rgb, width: w, height: h, channels: 3 }, depth: { data: depth, width: w, height: h, scale: 0.001 }, intrinsics: good.intrinsics };
  };

  // ---- RGB in every form.
  for (const dim of ['width', 'height']) {
    for (const v of dim === 'width' ? [0, 1.5, '640'] : [NaN]) {
      add('rgb', `${dim} = ${str(v)}`, code('SIZE_MISMATCH'), () => call({ rgb: { ...good.rgb, [dim]: v } }));
    }
  }
  for (const v of [2, 5, '3']) add('rgb', `channels = ${str(v)}`, code('INVALID_IMAGE'), () => call({ rgb: { ...good.rgb, channels: v } }));
  for (const [name, data] of [['Float32Array', new Float32Array(N * 3)], ['an Array', Array.from({ length: 12 }, () => 0)], ['an ArrayBuffer', new ArrayBuffer(N * 3)]]) {
    add('rgb', `data is ${name}`, code('INVALID_IMAGE'), () => call({ rgb: { ...good.rgb, data } }));
  }
  for (const ch of [3, 4]) {
    for (const len of [N * ch - 1, N * ch + 1]) add('rgb', `${len} bytes for 640×480×${ch}`, code('SIZE_MISMATCH'), () => call({ rgb: { data: fill(len, 9), width: W, height: H, channels: ch } }));
  }
  for (const [name, v] of [['null', null], ['undefined', undefined], ['a file name', 'rgb.png'], ['an empty object', {}]]) {
    add('rgb', `rgb is ${name}`, code('INVALID_IMAGE'), () => est.estimatePoses(v, good.depth, good.intrinsics, goodOptions));
  }
  // Images that are not images: what the browser could not decode has no pixels.
  const loadImage = (bytes) =>
    new Promise((ok) => {
      const img = new Image();
      img.onload = img.onerror = () => ok(img);
      img.src = URL.createObjectURL(new Blob([bytes], { type: 'image/png' }));
    });
  const png = new Uint8Array(await (await fetch('/samples/lmo-000003/rgb.png')).arrayBuffer());
  const noise = (seed, n) => {
    let s = seed >>> 0;
    return Uint8Array.from({ length: n }, () => ((s = (Math.imul(s, 1664525) + 1013904223) >>> 0) >>> 24));
  };
  const images = {
    'an <img> that never loaded': new Image(),
    'an <img> of random bytes': await loadImage(noise(1, 4096)),
    'an <img> of a PNG cut inside its header': await loadImage(png.slice(0, 20)),
    'an <img> of JSON': await loadImage(new TextEncoder().encode('{"fx": 500}')),
    'a 0×0 canvas': Object.assign(document.createElement('canvas'), { width: 0, height: 0 }),
    'a 0×0 OffscreenCanvas': new OffscreenCanvas(0, 0),
  };
  const closed = await createImageBitmap(new ImageData(8, 8));
  closed.close();
  images['a closed ImageBitmap'] = closed;
  for (const [name, img] of Object.entries(images)) add('rgb', name, code('INVALID_IMAGE'), () => call({ rgb: img }));
  add('rgb', 'ImageData of another size than the depth', code('SIZE_MISMATCH'), () => call({ rgb: new ImageData(320, 240) }));
  // Chromium shows what a truncated PNG holds (the rest grey): pixels the SDK cannot tell apart.
  const truncated = await loadImage(png.slice(0, png.length >> 1));
  add('rgb', 'an <img> of a PNG cut in half (the browser decodes the part it has)', objects(1), () => call({ rgb: truncated }));

  // ---- Depth in every form.
  for (const [w, h] of [[641, 480], [480, 640], [1, 1]]) {
    add('depth', `${w}×${h} for RGB 640×480`, code('SIZE_MISMATCH'), () => call({ depth: u16(w, h) }));
  }
  for (const dim of ['width', 'height']) {
    for (const v of dim === 'width' ? [0, '480'] : [NaN]) add('depth', `${dim} = ${str(v)}`, code('SIZE_MISMATCH'), () => call({ depth: { ...good.depth, [dim]: v } }));
  }
  for (const [v, at] of [[NaN, 0], [Infinity, N - 1], [-1, N >> 1], [-1e-30, N - 1]]) {
    add('depth', `${v} metres at pixel ${at}`, code('INVALID_DEPTH'), () => {
      const d = Float32Array.from(metres);
      d[at] = v;
      return call({ depth: f32(d) });
    });
  }
  for (const v of [NaN, -1]) {
    add('depth', `XR float32 buffer with ${v}`, code('INVALID_DEPTH'), () => {
      const d = Float32Array.from(good.depth.data);
      d[N >> 1] = v;
      return call({ depth: { data: d.buffer, width: W, height: H, rawValueToMeters: 0.001 } });
    });
  }
  for (const scale of [0, -0.001, NaN, '0.001']) {
    add('depth', `scale = ${str(scale)}`, code('INVALID_DEPTH'), () => call({ depth: { ...good.depth, scale } }));
  }
  for (const scale of [0, NaN, '0.001']) {
    add('depth', `rawValueToMeters = ${str(scale)}`, code('INVALID_DEPTH'), () => call({ depth: { data: good.depth.data.buffer, width: W, height: H, rawValueToMeters: scale } }));
  }
  for (const [scale, v] of [[1e35, 65535], [3.4e38, 2]]) {
    add('depth', `scale ${scale} × ${v} overflows float32`, code('INVALID_DEPTH'), () => call({ depth: { ...u16(W, H, 0), data: new Uint16Array(N).fill(v, N - 1), scale } }));
  }
  const depthTypes = [
    ['8-bit (Uint8Array)', new Uint8Array(N)],
    ['8-bit (Uint8ClampedArray)', new Uint8ClampedArray(N)],
    ['Int16Array', new Int16Array(N)],
  ];
  for (const [name, data] of depthTypes) add('depth', `data is ${name}`, code('INVALID_DEPTH'), () => call({ depth: { data, width: W, height: H, scale: 0.001 } }));
  add('depth', '8-bit ImageData given as depth', code('INVALID_DEPTH'), () => call({ depth: new ImageData(W, H) }));
  add('depth', 'metres with a scale', code('INVALID_DEPTH'), () => call({ depth: { ...f32(metres), scale: 0.001 } }));
  for (const bytes of [2 * N - 1, 3 * N]) {
    add('depth', `XR buffer of ${bytes} bytes`, code('SIZE_MISMATCH'), () => call({ depth: { data: new ArrayBuffer(bytes), width: W, height: H, rawValueToMeters: 0.001 } }));
  }
  for (const [name, v] of [['null', null], ['a file name', 'depth.png'], ['an empty object', {}]]) {
    add('depth', `depth is ${name}`, code('INVALID_DEPTH'), () => est.estimatePoses(good.rgb, v, good.intrinsics, goodOptions));
  }
  add('depth', 'all-zero depth (nothing to pose)', objects(0), () => call({ depth: u16(W, H, 0) }));

  // ---- Intrinsics in every form.
  const bad = {
    fx: [0, -1, NaN, 1e-300, '572'],
    fy: [-0, Infinity],
    cx: [NaN, 1e39],
    cy: [-1e300, null],
  };
  for (const [f, values] of Object.entries(bad)) {
    for (const v of values) add('intrinsics', `${f} = ${str(v)}`, code('INVALID_INTRINSICS'), () => call({ intrinsics: { ...good.intrinsics, [f]: v } }));
  }
  for (const len of [8, 10]) add('intrinsics', `K with ${len} entries`, code('INVALID_INTRINSICS'), () => call({ intrinsics: { K: Array.from({ length: len }, (_, i) => T.K[i % 9]) } }));
  for (const [at, v] of [[1, 3], [8, 2], [0, 0], [2, NaN]]) {
    add('intrinsics', `K[${at}] = ${str(v)}`, code('INVALID_INTRINSICS'), () => {
      const K = [...T.K];
      K[at] = v;
      return call({ intrinsics: { K } });
    });
  }
  for (const [name, K] of [['a string', 'K'], ['{length: 9}', { length: 9 }]]) add('intrinsics', `K is ${name}`, code('INVALID_INTRINSICS'), () => call({ intrinsics: { K } }));
  const projection = await est.cameraProjection(good.intrinsics, W, H, 0.05, 10);
  const viewport = { x: 0, y: 0, width: W, height: H };
  const matrices = [
    ['zeros', new Float32Array(16)],
    ['orthographic', [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, -1, 0, 0, 0, 0, 1]],
    ['15 entries', projection.slice(0, 15)],
    ['17 entries', [...projection, 0]],
  ];
  for (const [at, v] of [[0, -1.7], [8, -Infinity], [11, 1], [15, 1], [4, 0.2]]) {
    const p = [...projection];
    p[at] = v;
    matrices.push([`P[${at}] = ${v}`, p]);
  }
  for (const [name, p] of matrices) add('intrinsics', `projection ${name}`, code('INVALID_INTRINSICS'), () => call({ intrinsics: { projectionMatrix: p, viewport } }));
  for (const [w, h] of [[0, H], [W, NaN]]) {
    add('intrinsics', `viewport ${w}×${h}`, code('INVALID_INTRINSICS'), () => call({ intrinsics: { projectionMatrix: projection, viewport: { ...viewport, width: w, height: h } } }));
  }
  add('intrinsics', 'projection without a viewport', code('INVALID_INTRINSICS'), () => call({ intrinsics: { projectionMatrix: projection } }));
  add('intrinsics', 'projection with a null viewport', code('INVALID_INTRINSICS'), () => call({ intrinsics: { projectionMatrix: projection, viewport: null } }));
  add('intrinsics', 'viewport of another size than the image', code('SIZE_MISMATCH'), () => call({ intrinsics: { projectionMatrix: projection, viewport: { ...viewport, width: 2 * W, height: 2 * H } } }));
  for (const [name, v] of [['null', null], ['a string', 'K'], ['an empty object', {}]]) {
    add('intrinsics', `intrinsics is ${name}`, code('INVALID_INTRINSICS'), () => est.estimatePoses(good.rgb, good.depth, v, goodOptions));
  }

  // ---- Options out of range.
  const withOptions = (o) => call({ options: { ...goodOptions, ...o } });
  for (const v of [-1, 33, NaN, 1.5, '2']) add('options', `refineIterations = ${str(v)}`, code('INVALID_ARGUMENT'), () => withOptions({ refineIterations: v }));
  for (const v of [-1, 101, NaN, 1.5, '30']) add('options', `icpIterations = ${str(v)}`, code('INVALID_ARGUMENT'), () => withOptions({ icpIterations: v }));
  for (const v of ['median', 'Mean', '', 1, null, ['mean']]) add('options', `poseVote = ${str(v)}`, code('INVALID_ARGUMENT'), () => withOptions({ poseVote: v }));
  for (const v of [0, 18, -1, 2.5, '4', NaN]) add('options', `poseHypotheses = ${str(v)}`, code('INVALID_ARGUMENT'), () => withOptions({ poseHypotheses: v }));
  for (const v of [1, 'true', null]) add('options', `poseFlips = ${str(v)}`, code('INVALID_ARGUMENT'), () => withOptions({ poseFlips: v }));
  for (const v of [1, 13, -2, 2.5, '4', true, null]) add('options', `poseTurns = ${str(v)}`, code('INVALID_ARGUMENT'), () => withOptions({ poseTurns: v }));
  for (const v of [1, 'true', null]) add('options', `segnetFlip = ${str(v)}`, code('INVALID_ARGUMENT'), () => withOptions({ segnetFlip: v }));
  for (const v of [1, 'true', null]) add('options', `segnetBlobs = ${str(v)}`, code('INVALID_ARGUMENT'), () => withOptions({ segnetBlobs: v }));
  for (const v of [0, 'false', null, {}]) add('options', `segnetGrow = ${str(v)}`, code('INVALID_ARGUMENT'), () => withOptions({ segnetGrow: v }));
  for (const v of [NaN, 1.5, -1.01, '0', true, {}]) add('options', `minDepthFit = ${str(v)}`, code('INVALID_ARGUMENT'), () => withOptions({ minDepthFit: v }));
  for (const v of [0, NaN, '100']) add('options', `minPixels = ${str(v)}`, code('INVALID_ARGUMENT'), () => withOptions({ minPixels: v }));
  for (const v of [-1, 1.5, 2 ** 53]) add('options', `seed = ${str(v)}`, code('INVALID_ARGUMENT'), () => withOptions({ seed: v }));
  for (const v of [[2], [999], [1, 2], [-1], [2 ** 32], ['1'], 'ape']) {
    add('options', `classes = ${JSON.stringify(v)}`, code('INVALID_ARGUMENT'), () => withOptions({ classes: v }));
  }
  for (const key of ['refineIteration', 'mask', 'backend']) add('options', `unknown option ${key}`, code('INVALID_ARGUMENT'), () => withOptions({ [key]: 1 }));
  for (const [name, v] of [['a number', 7], ['a string', 'fast'], ['an array', []]]) add('options', `options is ${name}`, code('INVALID_ARGUMENT'), () => call({ options: v }));
  add('options', 'minPixels 10^9 (every mask dropped)', objects(0), () => withOptions({ minPixels: 1e9 }));
  add('options', 'classes [] (nothing selected)', objects(0), () => withOptions({ classes: [] }));
  add('options', 'classes null (every class)', objects(1), () => withOptions({ classes: null }));

  // ---- Masks: wrong types, sizes, classes; empty and full-frame masks.
  for (const [name, v] of [['an empty object', {}], ['null', null], ['a Uint8Array', new Uint8Array(N)]]) {
    add('masks', `masks is ${name}`, code('INVALID_MASK'), () => withOptions({ masks: v }));
  }
  for (const [name, v] of [['null', null], ['an array', []]]) add('masks', `a mask is ${name}`, code('INVALID_MASK'), () => withOptions({ masks: [v] }));
  for (const v of [-1, 1.5, '1']) add('masks', `classId = ${str(v)}`, code('INVALID_MASK'), () => withOptions({ masks: [mask({ classId: v })] }));
  for (const v of [0, 2, 255]) add('masks', `classId ${v} the model does not know`, code('INVALID_MASK'), () => withOptions({ masks: [mask({ classId: v })] }));
  for (const [name, data] of [['Uint16Array', new Uint16Array(N)], ['Float32Array', new Float32Array(N)], ['an Array', [1, 0, 1]], ['null', null]]) {
    add('masks', `mask data is ${name}`, code('INVALID_MASK'), () => withOptions({ masks: [mask({ data })] }));
  }
  for (const [w, h] of [[641, 480], [480, 640], [1, 1]]) {
    add('masks', `mask ${w}×${h} for a 640×480 frame`, code('SIZE_MISMATCH'), () => withOptions({ masks: [mask({ data: fill(w * h, 1), width: w, height: h })] }));
  }
  for (const v of [0, NaN]) add('masks', `mask width = ${v}`, code('SIZE_MISMATCH'), () => withOptions({ masks: [mask({ width: v })] }));
  for (const len of [N - 1, N + 1]) add('masks', `mask of ${len} values`, code('SIZE_MISMATCH'), () => withOptions({ masks: [mask({ data: fill(len, 1) })] }));
  for (const [name, labels] of [['Float32Array', new Float32Array(N)], ['an Array', [1, 2]], ['null', null]]) {
    add('masks', `label image of ${name}`, code('INVALID_MASK'), () => withOptions({ masks: { labels, width: W, height: H } }));
  }
  for (const [w, h, len] of [[320, 240, 320 * 240], [W, H, N - 1]]) {
    add('masks', `label image ${w}×${h} of ${len} values`, code('SIZE_MISMATCH'), () => withOptions({ masks: { labels: new Uint8Array(len), width: w, height: h } }));
  }
  add('masks', 'an empty mask (dropped: fewer than minPixels)', objects(0), () => withOptions({ masks: [mask({ data: fill(N, 0) })] }));
  add('masks', 'an empty mask with minPixels 1', objects(0), () => withOptions({ masks: [mask({ data: fill(N, 0) })], minPixels: 1 }));
  add('masks', 'a full-frame mask', objects(1), () => withOptions({ masks: [mask({ data: fill(N, 1) })] }));
  add('masks', 'an all-background label image', objects(0), () => withOptions({ masks: { labels: new Uint8Array(N), width: W, height: H } }));
  add('masks', 'a label image of unknown ids only', objects(0), () => withOptions({ masks: { labels: new Uint16Array(N).fill(300), width: W, height: H } }));
  add('masks', 'no masks', objects(0), () => withOptions({ masks: [] }));
  add('masks', 'two masks of one class', objects(2), () => withOptions({ masks: [mask(), mask()] }));

  // ---- Frame sizes the networks cannot take.
  for (const [w, h] of [[1, 1], [2, 3], [127, 480], [640, 127], [33, 17]]) {
    add('frame size', `${w}×${h} frame through SegNet`, code('SIZE_MISMATCH'), () => {
      const f = resized(w, h);
      return est.estimatePoses(f.rgb, f.depth, f.intrinsics, { refineIterations: 0 });
    });
  }
  for (const [w, h] of [[129, 131], [333, 257]]) {
    add('frame size', `${w}×${h} frame through SegNet`, anyObjects, () => {
      const f = resized(w, h);
      return est.estimatePoses(f.rgb, f.depth, f.intrinsics, { refineIterations: 0 });
    });
  }
  for (const [w, h] of [[7, 5], [1, 480]]) {
    add('frame size', `${w}×${h} frame with a full mask`, objects(0), () => {
      const f = resized(w, h);
      return est.estimatePoses(f.rgb, f.depth, f.intrinsics, { masks: [{ classId: 1, data: fill(w * h, 1), width: w, height: h }], minPixels: 1 });
    });
  }

  // ---- The raw wasm API with what the SDK would have refused.
  const rawOptions = ['{"refineIterations":-1}', '{"refineIterations":33}', '{"refineIterations":1e300}', '{"minPixels":0}', '{"classes":[-1]}', '{"refineIteration":0}', 'not JSON', '[]', 'null'];
  for (const options of rawOptions) add('raw wasm', `options ${options}`, code('INVALID_ARGUMENT'), () => raw({ options }));
  for (const channels of [0, 5]) add('raw wasm', `${channels} channels`, code('INVALID_IMAGE'), () => raw({ channels, rgb: fill(N * channels, 0) }));
  add('raw wasm', 'width 0', code('SIZE_MISMATCH'), () => raw({ width: 0 }));
  add('raw wasm', 'width 2^31', code('SIZE_MISMATCH'), () => raw({ width: 2 ** 31 }));
  add('raw wasm', 'depth one value short', code('SIZE_MISMATCH'), () => raw({ depth: metres.subarray(1) }));
  for (const v of [NaN, -1]) add('raw wasm', `depth ${v}`, code('INVALID_DEPTH'), () => raw({ depth: Float32Array.from(metres).fill(v, 100, 101) }));
  for (const [f, v] of [['fx', NaN], ['fx', 1e-300], ['cy', 1e300]]) add('raw wasm', `${f} = ${v}`, code('INVALID_INTRINSICS'), () => raw({ [f]: v }));
  add('raw wasm', 'masks without their classes', code('INVALID_MASK'), () => raw({ classes: new Uint32Array(0) }));
  add('raw wasm', 'classes without their masks', code('SIZE_MISMATCH'), () => raw({ masks: new Uint8Array(0) }));
  add('raw wasm', 'a mask one byte short', code('SIZE_MISMATCH'), () => raw({ masks: good.masks[0].data.subarray(1) }));
  add('raw wasm', 'a class id the model does not know', code('INVALID_MASK'), () => raw({ classes: new Uint32Array([2]) }));
  // 13 982 × 640 × 480 wraps a 32-bit product to 303 104: the length check must not wrap with it.
  add('raw wasm', '13 982 classes whose mask size wraps 2^32', code('SIZE_MISMATCH'), () => raw({ classes: new Uint32Array(13_982).fill(1), masks: new Uint8Array((13_982 * N) % 2 ** 32) }));
  add('raw wasm', 'a 1×1 frame through SegNet', code('SIZE_MISMATCH'), () => raw({ rgb: fill(3, 0), depth: new Float32Array(1), width: 1, height: 1, masks: new Uint8Array(0), classes: new Uint32Array(0) }));
  add('raw wasm', 'an empty mask', objects(0), () => raw({ masks: fill(N, 0) }));
  add('raw wasm', 'create on backend "gpu"', code('INVALID_ARGUMENT'), async () => wasm.WasmEstimator.create(await T.modelBytes(), 'gpu'));
  add('raw wasm', 'create from no bytes', code('INVALID_WEIGHTS'), () => wasm.WasmEstimator.create(new Uint8Array(0), 'cpu'));
  add('raw wasm', 'estimate after dispose', code('DISPOSED'), async () => {
    const e = await wasm.WasmEstimator.create(await T.modelBytes(), 'cpu');
    e.dispose();
    try {
      return await e.estimate(good.rgb.data, W, H, 3, metres, k.fx, k.fy, k.cx, k.cy, '', good.masks[0].data, new Uint32Array([1]));
    } finally {
      e.free();
    }
  });
  add('raw wasm', 'intrinsicsFromProjection of zeros', code('INVALID_INTRINSICS'), async () => wasm.intrinsicsFromProjection(new Float32Array(16), 0, 0, W, H));
  add('raw wasm', 'intrinsicsFromProjection with a NaN viewport', code('INVALID_INTRINSICS'), async () => wasm.intrinsicsFromProjection(projection, 0, 0, NaN, H));
  add('raw wasm', 'projectionFromIntrinsics with far < near', code('INVALID_ARGUMENT'), async () => wasm.projectionFromIntrinsics(k.fx, k.fy, k.cx, k.cy, W, H, 10, 1));

  // ---- Other entry points.
  for (const [name, args] of [['near 0', [W, H, 0, 10]], ['width 0', [0, H]], ['far Infinity', [W, H, 0.1, Infinity]]]) {
    add('other', `cameraProjection with ${name}`, code('INVALID_ARGUMENT'), () => est.cameraProjection(good.intrinsics, ...args));
  }
  add('other', 'cameraProjection with fx 0', code('INVALID_INTRINSICS'), () => est.cameraProjection({ ...good.intrinsics, fx: 0 }, W, H));
  for (const [name, options] of [['no options', undefined], ['no model', { backend: 'cpu' }], ['model 42', { model: 42, backend: 'cpu' }], ['model null', { model: null, backend: 'cpu' }], ["backend 'gpu'", { model: T.MODEL_URL, backend: 'gpu' }]]) {
    add('other', `create with ${name}`, code('INVALID_ARGUMENT'), () => MF.MaskedFusion.create(options));
  }

  // ---- Model bundles: foreign, truncated, corrupted, hostile headers, wrong tensor shapes.
  const model = await T.modelBytes();
  const headerLength = new DataView(model.buffer).getUint32(12, true);
  const header = JSON.parse(new TextDecoder().decode(model.subarray(16, 16 + headerLength)));
  const payload = model.subarray(16 + headerLength);
  const join = (headerBytes, body) => {
    const out = new Uint8Array(16 + headerBytes.length + body.length);
    out.set(model.subarray(0, 12));
    new DataView(out.buffer).setUint32(12, headerBytes.length, true);
    out.set(headerBytes, 16);
    out.set(body, 16 + headerBytes.length);
    return out;
  };
  const editHeader = (edit) => {
    const h = structuredClone(header);
    edit(h);
    return join(new TextEncoder().encode(JSON.stringify(h)), payload);
  };
  const sectionOf = (h, name) => h.sections.find((s) => s.name === name);
  const sectionBytes = (name) => {
    const s = sectionOf(header, name);
    return payload.subarray(s.offset, s.offset + s.length);
  };
  const hex = async (bytes) => [...new Uint8Array(await crypto.subtle.digest('SHA-256', bytes))].map((b) => b.toString(16).padStart(2, '0')).join('');
  /** The model with one section's content replaced (checksums recomputed) or dropped (`null`). */
  const replaceSection = async (name, data) => {
    const h = structuredClone(header);
    const parts = [];
    let offset = 0;
    const sections = [];
    for (const s of header.sections) {
      let bytes = payload.subarray(s.offset, s.offset + s.length);
      if (s.name === name) {
        if (data === null) continue;
        bytes = data;
      }
      sections.push({ ...s, offset, length: bytes.length, sha256: await hex(bytes) });
      parts.push(bytes);
      offset += bytes.length;
    }
    h.sections = sections;
    const body = new Uint8Array(offset);
    let at = 0;
    for (const p of parts) {
      body.set(p, at);
      at += p.length;
    }
    return join(new TextEncoder().encode(JSON.stringify(h)), body);
  };
  /** Creates an estimator from `bytes`; one that loads must then pose the good frame. */
  const load = async (bytes) => {
    const e = await MF.MaskedFusion.create({ model: bytes, backend: 'cpu' });
    try {
      return await e.estimatePoses(good.rgb, good.depth, good.intrinsics, goodOptions);
    } finally {
      await e.dispose();
    }
  };
  const weights = code('INVALID_WEIGHTS');
  const foreign = {
    '15 bytes of the magic': new TextEncoder().encode('MFBUNDLE\x01\x00\x00\x00\x00\x00\x00'),
    JSON: new TextEncoder().encode('{"format": 1, "sections": []}'),
    '4096 random bytes': noise(99, 4096),
    'a PNG': png,
  };
  for (const [name, bytes] of Object.entries(foreign)) add('bundle', `foreign: ${name}`, weights, () => load(bytes));
  for (const at of [0, 7]) {
    add('bundle', `magic byte ${at} flipped`, weights, () => {
      const b = model.slice();
      b[at] ^= 0x20;
      return load(b);
    });
  }
  for (const version of [2, 2 ** 32 - 1]) {
    add('bundle', `format version ${version}`, weights, () => {
      const b = model.slice();
      new DataView(b.buffer).setUint32(8, version, true);
      return load(b);
    });
  }
  for (const [name, len] of [['0', 0], ['2^32 − 1', 2 ** 32 - 1], ['16 MiB + 1', 16 * 2 ** 20 + 1], ['one more', headerLength + 1]]) {
    add('bundle', `header length ${name}`, weights, () => {
      const b = model.slice();
      new DataView(b.buffer).setUint32(12, len, true);
      return load(b);
    });
  }
  for (let i = 1; i < 4; i++) add('bundle', `truncated at ${i}/4`, weights, () => load(model.slice(0, Math.floor((model.length * i) / 5))));
  add('bundle', 'truncated by one byte', weights, () => load(model.slice(0, -1)));
  for (let i = 0; i < 3; i++) {
    add('bundle', `payload byte flipped at ${i}/3`, weights, () => {
      const b = model.slice();
      b[16 + headerLength + Math.floor((payload.length * i) / 3)] ^= 1;
      return load(b);
    });
  }
  const sectionEdits = [
    ['length 2^64', (s) => (s.length = 2 ** 64)],
    ['length past the end', (s) => (s.length = payload.length + 1)],
    ['length negative', (s) => (s.length = -1)],
    ['checksum zeros', (s) => (s.sha256 = '0'.repeat(64))],
  ];
  for (const [i, [name, edit]] of sectionEdits.entries()) {
    for (const section of [['posenet', 'refiner'], ['segnet', 'mesh/1']][i % 2]) add('bundle', `section ${section}: ${name}`, weights, () => load(editHeader((h) => edit(sectionOf(h, section)))));
  }
  const headerEdits = [
    ['format 2 inside', (h) => (h.format = 2)],
    ['no classes', (h) => (h.classes = [])],
    ['one class fewer', (h) => h.classes.pop()],
    ['10^7 points', (h) => (h.num_points = 1e7)],
    ['2^40 points', (h) => (h.num_points = 2 ** 40)],
    ['PoseNet knows one object more', (h) => (h.config.posenet.num_objects += 1)],
    ['PoseNet head width doubled', (h) => (h.config.posenet.head[0] *= 2)],
    ['a zero width', (h) => (h.config.posenet.geometry[0] = 0)],
    ['CNN widths 2^20', (h) => (h.config.posenet.cnn.layers = [2 ** 20, 2 ** 20, 2 ** 20, 2 ** 20])],
    ['pyramid size 100 000', (h) => (h.config.posenet.cnn.pyramid_sizes = [1, 2, 3, 100_000])],
    ['PoseNet input size 8192', (h) => (h.config.posenet.input_size = [8192, 8192])],
    ['PoseNet config 2^40 points', (h) => (h.config.posenet.num_points = 2 ** 40)],
  ];
  for (const [name, edit] of headerEdits) add('bundle', `header: ${name}`, weights, () => load(editHeader(edit)));
  add('bundle', 'header: not JSON', weights, () => load(join(new TextEncoder().encode('{"format": 1, "config": '), payload)));
  add('bundle', 'header: 100 000 nested objects', weights, () => load(join(new TextEncoder().encode('{"a":'.repeat(100_000) + '1' + '}'.repeat(100_000)), payload)));
  const swaps = [
    ['posenet', "the refiner's weights", () => sectionBytes('refiner')],
    ['refiner', "PoseNet's weights", () => sectionBytes('posenet')],
    ['segnet', "the refiner's weights", () => sectionBytes('refiner')],
    ['posenet', 'its first half', () => sectionBytes('posenet').slice(0, sectionBytes('posenet').length >> 1)],
    ['posenet', 'a record declaring 4 GiB of metadata', () => {
      const s = sectionBytes('posenet').slice();
      new DataView(s.buffer).setUint32(6, 2 ** 32 - 1, true);
      return s;
    }],
    ['posenet', 'no section', () => null],
  ];
  for (const [section, name, data] of swaps) add('bundle', `${section} holds ${name}`, weights, async () => load(await replaceSection(section, data())));

  // ---- The run: each case, then the good frame on the same estimator.
  const errorOf = (e) => ({ code: e?.code, name: e?.name, isMaskedFusionError: e instanceof MF.MaskedFusionError, message: String(e?.message ?? e) });
  const outcome = (r) => {
    const list = r?.objects;
    const finite = Array.isArray(list) && list.every((o) => [...o.quaternion, ...o.translation, o.confidence].every(Number.isFinite));
    return { objects: Array.isArray(list) ? list.length : null, finite };
  };
  /** `{value}`, `{error}` or `{timeout}`. */
  const settle = async (run) => {
    let timer;
    const deadline = new Promise((ok) => (timer = setTimeout(() => ok({ timeout: true }), CASE_DEADLINE_MS)));
    try {
      return await Promise.race([Promise.resolve().then(run).then((value) => ({ value }), (e) => ({ error: errorOf(e) })), deadline]);
    } finally {
      clearTimeout(timer);
    }
  };
  const memoryAtStart = memory.buffer.byteLength;
  const results = [];
  const t0 = performance.now();
  for (const c of cases) {
    const before = memory.buffer.byteLength;
    const start = performance.now();
    const settled = await settle(c.run);
    const got = 'value' in settled ? { ok: outcome(settled.value) } : settled;
    const ms = performance.now() - start;
    const grew = memory.buffer.byteLength - before;
    const after = await settle(goodCall);
    const goodAfter = 'value' in after ? JSON.stringify(T.poses(after.value)) === baseline : after;
    let rawAfter = true;
    if (c.group === 'raw wasm') rawAfter = await raw().then((r) => JSON.stringify(T.poses(r)) === rawBaseline, (e) => errorOf(e));
    results.push({ group: c.group, name: c.name, want: c.want, got, ms, grew, goodAfter, rawAfter });
  }
  rawEst.free();
  await est.dispose();
  return { results, totalMs: performance.now() - t0, memoryAtStart, memoryAtEnd: memory.buffer.byteLength };
}

let h;
let run;
before(async () => {
  h = await openHarness();
  run = await h.run(suite);
});
after(() => h?.close());

/** Why one case failed, or null. */
function verdict(r) {
  const { want, got } = r;
  if (got.timeout) return 'did not settle within its deadline';
  if (want.code) {
    if (!got.error) return `expected ${want.code}, resolved with ${got.ok.objects} objects`;
    const e = got.error;
    if (e.code !== want.code) return `expected ${want.code}, got ${e.code}: ${e.message}`;
    if (r.group !== 'raw wasm' && !(e.isMaskedFusionError && e.name === 'MaskedFusionError')) return `rejected with ${e.name}, not a MaskedFusionError`;
  } else {
    if (got.error) return `expected a result, got ${got.error.code}: ${got.error.message}`;
    if (!got.ok.finite) return 'a pose is not finite';
    if (want.objects !== undefined && got.ok.objects !== want.objects) return `expected ${want.objects} objects, got ${got.ok.objects}`;
  }
  if (r.goodAfter !== true) return `the estimator no longer poses the good frame as before: ${JSON.stringify(r.goodAfter)}`;
  if (r.rawAfter !== true) return `the raw wasm estimator no longer poses the good frame as before: ${JSON.stringify(r.rawAfter)}`;
  if (r.grew > 256 * 2 ** 20) return `wasm memory grew by ${r.grew >> 20} MiB`;
  return null;
}

const GROUPS = ['rgb', 'depth', 'intrinsics', 'options', 'masks', 'frame size', 'raw wasm', 'other', 'bundle'];

for (const group of GROUPS) {
  test(`${group}: every case ends in its exact code (or documented result), and the estimator still works`, (t) => {
    const mine = run.results.filter((r) => r.group === group);
    assert.ok(mine.length > 0, `no ${group} cases`);
    const slowest = mine.reduce((a, b) => (b.ms > a.ms ? b : a));
    t.diagnostic(`${mine.length} cases; slowest ${slowest.ms.toFixed(0)} ms (${slowest.name})`);
    const failures = mine.map((r) => [r.name, verdict(r)]).filter(([, v]) => v !== null);
    assert.deepEqual(failures, [], `${failures.length} of ${mine.length} ${group} cases failed`);
  });
}

test('at least 200 cases, each named once; bounded wasm memory; no Rust panic', (t) => {
  const names = run.results.map((r) => `${r.group}: ${r.name}`);
  assert.equal(new Set(names).size, names.length, 'case names are unique');
  assert.ok(GROUPS.every((g) => run.results.some((r) => r.group === g)) && run.results.every((r) => GROUPS.includes(r.group)));
  const errors = run.results.filter((r) => r.want.code).length;
  t.diagnostic(`${run.results.length} cases (${errors} typed errors, ${run.results.length - errors} documented results) in ${(run.totalMs / 1000).toFixed(1)} s; wasm memory ${run.memoryAtStart >> 20} → ${run.memoryAtEnd >> 20} MiB`);
  assert.ok(run.results.length >= 200, `only ${run.results.length} cases`);
  assert.ok(run.memoryAtEnd - run.memoryAtStart < 512 * 2 ** 20, `wasm memory grew from ${run.memoryAtStart >> 20} to ${run.memoryAtEnd >> 20} MiB`);
  const panics = h.console.filter((l) => /panic|unreachable/i.test(l));
  assert.deepEqual(panics, [], 'no Rust panic reached the console');
});

// Runs last: it leaves this page's wasm module marked as broken.
test('a Rust panic rejects the calls in flight and every later one with INTERNAL instead of hanging (simulated at the panic hook’s listener)', async () => {
  const r = await h.run(async () => {
    const est = await MF.MaskedFusion.create({ model: T.MODEL_URL, backend: 'cpu' });
    const c = await T.canonical([1]);
    const call = () => T.errorOf(est.estimatePoses(c.rgb, c.depth, c.intrinsics, { masks: c.masks, refineIterations: 0 }));
    const inFlight = call();
    // What src/web/mod.rs's panic hook calls before the module traps (checked by hand with a real panic).
    globalThis.__maskedfusionPanic('maskedfusion: internal error (panic): simulated');
    return { inFlight: await inFlight, later: await call() };
  });
  assertError(r.inFlight, 'INTERNAL', 'the call in flight');
  assertError(r.later, 'INTERNAL', 'a later call');
  assert.match(r.later.message, /simulated/);
});
