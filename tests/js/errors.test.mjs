// Bad input rejects with a MaskedFusionError and the right code, checked in TS before any work.
import assert from 'node:assert/strict';
import { after, before, test } from 'node:test';
import { assertError } from './checks.mjs';
import { openHarness } from './harness.mjs';

let h;
before(async () => {
  h = await openHarness();
  await h.run(async () => {
    window.est = await MF.MaskedFusion.create({ model: T.MODEL_URL, backend: 'cpu' });
  });
});
after(() => h?.close());

/** name → [expected code, (canonical inputs) => [rgb, depth, intrinsics, options]] */
const CASES = String.raw`({
  rgbShort:        ['SIZE_MISMATCH', (c) => [{ ...c.rgb, data: c.rgb.data.subarray(1) }, c.depth, c.intrinsics, c.options]],
  rgbZeroWidth:    ['SIZE_MISMATCH', (c) => [{ ...c.rgb, width: 0 }, c.depth, c.intrinsics, c.options]],
  rgbFractional:   ['SIZE_MISMATCH', (c) => [{ ...c.rgb, width: 640.5 }, c.depth, c.intrinsics, c.options]],
  rgbTwoChannels:  ['INVALID_IMAGE', (c) => [{ ...c.rgb, channels: 2 }, c.depth, c.intrinsics, c.options]],
  rgbNoChannels:   ['INVALID_IMAGE', (c) => [{ ...c.rgb, channels: undefined }, c.depth, c.intrinsics, c.options]],
  rgbFloat:        ['INVALID_IMAGE', (c) => [{ ...c.rgb, data: new Float32Array(640 * 480 * 3) }, c.depth, c.intrinsics, c.options]],
  rgbString:       ['INVALID_IMAGE', (c) => ['rgb.png', c.depth, c.intrinsics, c.options]],
  rgbNull:         ['INVALID_IMAGE', (c) => [null, c.depth, c.intrinsics, c.options]],
  rgbUnloadedImg:  ['INVALID_IMAGE', (c) => [new Image(), c.depth, c.intrinsics, c.options]],
  depthOtherSize:  ['SIZE_MISMATCH', (c) => [c.rgb, { data: new Uint16Array(320 * 240), width: 320, height: 240, scale: 0.001 }, c.intrinsics, c.options]],
  depthShort:      ['SIZE_MISMATCH', (c) => [c.rgb, { ...c.depth, data: c.depth.data.subarray(5) }, c.intrinsics, c.options]],
  depthNaN:        ['INVALID_DEPTH', (c) => [c.rgb, { data: new Float32Array(640 * 480).fill(1).fill(NaN, 1000, 1001), width: 640, height: 480 }, c.intrinsics, c.options]],
  depthNegative:   ['INVALID_DEPTH', (c) => [c.rgb, { data: new Float32Array(640 * 480).fill(1).fill(-0.5, 7, 8), width: 640, height: 480 }, c.intrinsics, c.options]],
  depthInfinite:   ['INVALID_DEPTH', (c) => [c.rgb, { data: new Float32Array(640 * 480).fill(Infinity), width: 640, height: 480 }, c.intrinsics, c.options]],
  depthScaleZero:  ['INVALID_DEPTH', (c) => [c.rgb, { ...c.depth, scale: 0 }, c.intrinsics, c.options]],
  depthScaleNaN:   ['INVALID_DEPTH', (c) => [c.rgb, { ...c.depth, scale: NaN }, c.intrinsics, c.options]],
  depthNoScale:    ['INVALID_DEPTH', (c) => [c.rgb, { ...c.depth, scale: undefined }, c.intrinsics, c.options]],
  depthFloatScale: ['INVALID_DEPTH', (c) => [c.rgb, { data: new Float32Array(640 * 480), width: 640, height: 480, scale: 0.001 }, c.intrinsics, c.options]],
  depthInt32:      ['INVALID_DEPTH', (c) => [c.rgb, { data: new Int32Array(640 * 480), width: 640, height: 480, scale: 0.001 }, c.intrinsics, c.options]],
  depthXrOddBytes: ['SIZE_MISMATCH', (c) => [c.rgb, { data: new ArrayBuffer(640 * 480 * 3), width: 640, height: 480, rawValueToMeters: 0.001 }, c.intrinsics, c.options]],
  depthXrBadScale: ['INVALID_DEPTH', (c) => [c.rgb, { data: c.depth.data.buffer, width: 640, height: 480, rawValueToMeters: -1 }, c.intrinsics, c.options]],
  fxZero:          ['INVALID_INTRINSICS', (c) => [c.rgb, c.depth, { ...c.intrinsics, fx: 0 }, c.options]],
  fyNegative:      ['INVALID_INTRINSICS', (c) => [c.rgb, c.depth, { ...c.intrinsics, fy: -500 }, c.options]],
  cxNaN:           ['INVALID_INTRINSICS', (c) => [c.rgb, c.depth, { ...c.intrinsics, cx: NaN }, c.options]],
  cyMissing:       ['INVALID_INTRINSICS', (c) => [c.rgb, c.depth, { fx: 500, fy: 500, cx: 320 }, c.options]],
  intrinsicsNone:  ['INVALID_INTRINSICS', (c) => [c.rgb, c.depth, {}, c.options]],
  kEightEntries:   ['INVALID_INTRINSICS', (c) => [c.rgb, c.depth, { K: T.K.slice(0, 8) }, c.options]],
  kSkew:           ['INVALID_INTRINSICS', (c) => [c.rgb, c.depth, { K: [572, 3, 325, 0, 573, 242, 0, 0, 1] }, c.options]],
  kLastRow:        ['INVALID_INTRINSICS', (c) => [c.rgb, c.depth, { K: [572, 0, 325, 0, 573, 242, 0, 0, 2] }, c.options]],
  kNaN:            ['INVALID_INTRINSICS', (c) => [c.rgb, c.depth, { K: [NaN, 0, 325, 0, 573, 242, 0, 0, 1] }, c.options]],
  kZeroFocal:      ['INVALID_INTRINSICS', (c) => [c.rgb, c.depth, { K: [0, 0, 325, 0, 573, 242, 0, 0, 1] }, c.options]],
  kString:         ['INVALID_INTRINSICS', (c) => [c.rgb, c.depth, { K: 'identity' }, c.options]],
  projZeros:       ['INVALID_INTRINSICS', (c) => [c.rgb, c.depth, { projectionMatrix: new Float32Array(16), viewport: { x: 0, y: 0, width: 640, height: 480 } }, c.options]],
  projOrtho:       ['INVALID_INTRINSICS', (c) => [c.rgb, c.depth, { projectionMatrix: [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, -1, 0, 0, 0, 0, 1], viewport: { x: 0, y: 0, width: 640, height: 480 } }, c.options]],
  projFlipped:     ['INVALID_INTRINSICS', (c) => [c.rgb, c.depth, { projectionMatrix: [-1.8, 0, 0, 0, 0, 2.4, 0, 0, 0, 0, -1, -1, 0, 0, -0.2, 0], viewport: { x: 0, y: 0, width: 640, height: 480 } }, c.options]],
  projNaN:         ['INVALID_INTRINSICS', (c) => [c.rgb, c.depth, { projectionMatrix: new Float32Array(16).fill(NaN), viewport: { x: 0, y: 0, width: 640, height: 480 } }, c.options]],
  proj15:          ['INVALID_INTRINSICS', (c) => [c.rgb, c.depth, { projectionMatrix: new Float32Array(15), viewport: { x: 0, y: 0, width: 640, height: 480 } }, c.options]],
  projNoViewport:  ['INVALID_INTRINSICS', (c) => [c.rgb, c.depth, { projectionMatrix: [1.8, 0, 0, 0, 0, 2.4, 0, 0, 0, 0, -1, -1, 0, 0, -0.2, 0] }, c.options]],
  projViewport0:   ['INVALID_INTRINSICS', (c) => [c.rgb, c.depth, { projectionMatrix: [1.8, 0, 0, 0, 0, 2.4, 0, 0, 0, 0, -1, -1, 0, 0, -0.2, 0], viewport: { x: 0, y: 0, width: 0, height: 480 } }, c.options]],
  projOtherSize:   ['SIZE_MISMATCH', (c) => [c.rgb, c.depth, { projectionMatrix: [1.8, 0, 0, 0, 0, 2.4, 0, 0, 0, 0, -1, -1, 0, 0, -0.2, 0], viewport: { x: 0, y: 0, width: 1280, height: 960 } }, c.options]],
  optUnknownKey:   ['INVALID_ARGUMENT', (c) => [c.rgb, c.depth, c.intrinsics, { ...c.options, refineIteration: 1 }]],
  optRefine33:     ['INVALID_ARGUMENT', (c) => [c.rgb, c.depth, c.intrinsics, { ...c.options, refineIterations: 33 }]],
  optRefineFrac:   ['INVALID_ARGUMENT', (c) => [c.rgb, c.depth, c.intrinsics, { ...c.options, refineIterations: 1.5 }]],
  optIcp101:       ['INVALID_ARGUMENT', (c) => [c.rgb, c.depth, c.intrinsics, { ...c.options, icpIterations: 101 }]],
  optPoseVoteBad:  ['INVALID_ARGUMENT', (c) => [c.rgb, c.depth, c.intrinsics, { ...c.options, poseVote: 'median' }]],
  optHypotheses0:  ['INVALID_ARGUMENT', (c) => [c.rgb, c.depth, c.intrinsics, { ...c.options, poseHypotheses: 0 }]],
  optFlipString:   ['INVALID_ARGUMENT', (c) => [c.rgb, c.depth, c.intrinsics, { ...c.options, segnetFlip: 'yes' }]],
  optBlobsNumber:  ['INVALID_ARGUMENT', (c) => [c.rgb, c.depth, c.intrinsics, { ...c.options, segnetBlobs: 1 }]],
  optGrowString:   ['INVALID_ARGUMENT', (c) => [c.rgb, c.depth, c.intrinsics, { ...c.options, segnetGrow: 'on' }]],
  optMinFitRange:  ['INVALID_ARGUMENT', (c) => [c.rgb, c.depth, c.intrinsics, { ...c.options, minDepthFit: 2 }]],
  optMinPixels0:   ['INVALID_ARGUMENT', (c) => [c.rgb, c.depth, c.intrinsics, { ...c.options, minPixels: 0 }]],
  optSeedNegative: ['INVALID_ARGUMENT', (c) => [c.rgb, c.depth, c.intrinsics, { ...c.options, seed: -1 }]],
  optClassesBad:   ['INVALID_ARGUMENT', (c) => [c.rgb, c.depth, c.intrinsics, { ...c.options, classes: 'ape' }]],
  optClassUnknown: ['INVALID_ARGUMENT', (c) => [c.rgb, c.depth, c.intrinsics, { ...c.options, classes: [2] }]],
  optNotObject:    ['INVALID_ARGUMENT', (c) => [c.rgb, c.depth, c.intrinsics, 7]],
  maskUnknownId:   ['INVALID_MASK', (c) => [c.rgb, c.depth, c.intrinsics, { masks: [{ ...c.options.masks[0], classId: 2 }] }]],
  maskOtherSize:   ['SIZE_MISMATCH', (c) => [c.rgb, c.depth, c.intrinsics, { masks: [{ classId: 1, data: new Uint8Array(100), width: 10, height: 10 }] }]],
  maskShort:       ['SIZE_MISMATCH', (c) => [c.rgb, c.depth, c.intrinsics, { masks: [{ ...c.options.masks[0], data: new Uint8Array(640 * 479) }] }]],
  maskNotBytes:    ['INVALID_MASK', (c) => [c.rgb, c.depth, c.intrinsics, { masks: [{ ...c.options.masks[0], data: [1, 0, 1] }] }]],
  maskNotList:     ['INVALID_MASK', (c) => [c.rgb, c.depth, c.intrinsics, { masks: { classId: 1 } }]],
  labelsOtherSize: ['SIZE_MISMATCH', (c) => [c.rgb, c.depth, c.intrinsics, { masks: { labels: new Uint8Array(64), width: 8, height: 8 } }]],
  labelsFloat:     ['INVALID_MASK', (c) => [c.rgb, c.depth, c.intrinsics, { masks: { labels: new Float32Array(640 * 480), width: 640, height: 480 } }]],
})`;

test('bad rgb, depth, intrinsics, K, projection matrices, options and masks reject with their codes, before any work', async () => {
  const r = await h.run(async (cases) => {
    const table = (0, eval)(cases);
    const base = await T.canonical([1]);
    const c = { ...base, options: { masks: base.masks, refineIterations: 0 } };
    // A long estimate is queued first: bad calls must reject at once, not wait behind it.
    const full = await T.canonical();
    const order = [];
    const busy = est.estimatePoses(full.rgb, full.depth, full.intrinsics, { masks: full.masks }).then(() => order.push('(the running estimate)'));
    const out = {};
    const calls = Object.entries(table).map(([name, [, build]]) =>
      T.errorOf(() => est.estimatePoses(...build(c))).then((err) => {
        out[name] = err;
        order.push(name);
      }),
    );
    await Promise.all([busy, ...calls]);
    return { out, order, expected: Object.fromEntries(Object.entries(table).map(([k, [code]]) => [k, code])) };
  }, CASES);
  for (const [name, err] of Object.entries(r.out)) assertError(err, r.expected[name], name);
  assert.equal(r.order.at(-1), '(the running estimate)', 'every bad call rejected before the estimate queued ahead of it finished');
});

test('wasm rejections arrive as MaskedFusionError with the Rust code', async () => {
  const r = await h.run(async () => {
    const k = { fx: 500, fy: 500, cx: 320, cy: 240 };
    return {
      farBeforeNear: await T.errorOf(est.cameraProjection(k, 640, 480, 10, 1)),
      zeroWidth: await T.errorOf(MF.cameraProjection(k, 0, 480)),
      badWeights: await T.errorOf(MF.MaskedFusion.create({ model: new Uint8Array(64), backend: 'cpu' })),
    };
  });
  assertError(r.farBeforeNear, 'INVALID_ARGUMENT', 'near > far');
  assertError(r.zeroWidth, 'INVALID_ARGUMENT', 'zero width');
  assertError(r.badWeights, 'INVALID_WEIGHTS', 'weights');
  assert.match(r.badWeights.message, /magic/);
});

test('after bad calls the estimator still works', async () => {
  const n = await h.run(async () => {
    const c = await T.canonical([1]);
    return (await est.estimatePoses(c.rgb, c.depth, c.intrinsics, { masks: c.masks, refineIterations: 0 })).objects.length;
  });
  assert.equal(n, 1);
});
