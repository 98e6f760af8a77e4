// Node-side checks of the SDK's results (the weights are untrained, so structure, not accuracy).
import assert from 'node:assert/strict';
import { join } from 'node:path';
import { ROOT } from './harness.mjs';
import { decodePng } from './png.mjs';

export const WIDTH = 640;
export const HEIGHT = 480;
export const MODEL_IDS = [1, 5, 6, 8, 9, 10, 11, 12];
const TOL = 1e-6;

let labelCounts;
/** Pixels per object id in samples/lmo-000003/label.png. */
export function maskPixels(id) {
  if (!labelCounts) {
    labelCounts = new Map();
    for (const v of decodePng(join(ROOT, 'samples/lmo-000003/label.png')).data) labelCounts.set(v, (labelCounts.get(v) ?? 0) + 1);
  }
  return labelCounts.get(id) ?? 0;
}

/** The row-major rotation of a unit quaternion (w, x, y, z). */
function quaternionMatrix([w, x, y, z]) {
  return [
    1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
    2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
    2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
  ];
}

function assertNear(actual, expected, tol, what) {
  assert.equal(actual.length, expected.length, `${what}: length`);
  actual.forEach((v, i) => assert.ok(Math.abs(v - expected[i]) <= tol, `${what}[${i}] = ${v}, expected ${expected[i]} ± ${tol}`));
}

/** Every documented property of one posed object. */
export function checkPose(o) {
  const what = `object ${o.classId}`;
  assert.ok(MODEL_IDS.includes(o.classId), `${what}: classId`);
  assert.equal(typeof o.label, 'string');
  const q = o.quaternion;
  assert.equal(q.length, 4);
  assert.ok(q.every(Number.isFinite), `${what}: quaternion finite`);
  assert.ok(Math.abs(Math.hypot(...q) - 1) < TOL, `${what}: |q| = ${Math.hypot(...q)}`);
  assert.ok(q[0] >= 0, `${what}: w = ${q[0]} < 0`);
  const R = o.rotation;
  assert.equal(R.length, 9);
  assert.ok(R.every(Number.isFinite), `${what}: rotation finite`);
  for (let i = 0; i < 3; i++) {
    for (let j = 0; j < 3; j++) {
      const dot = R[3 * i] * R[3 * j] + R[3 * i + 1] * R[3 * j + 1] + R[3 * i + 2] * R[3 * j + 2];
      assert.ok(Math.abs(dot - (i === j ? 1 : 0)) < TOL, `${what}: R·Rᵀ[${i}][${j}] = ${dot}`);
    }
  }
  const det = R[0] * (R[4] * R[8] - R[5] * R[7]) - R[1] * (R[3] * R[8] - R[5] * R[6]) + R[2] * (R[3] * R[7] - R[4] * R[6]);
  assert.ok(Math.abs(det - 1) < TOL, `${what}: det R = ${det}`);
  assertNear(R, quaternionMatrix(q), TOL, `${what}: rotation vs quaternion`);
  const t = o.translation;
  assert.equal(t.length, 3);
  assert.ok(t.every(Number.isFinite), `${what}: translation finite`);
  const M = o.modelMatrix;
  const expected = [R[0], R[3], R[6], 0, R[1], R[4], R[7], 0, R[2], R[5], R[8], 0, t[0], t[1], t[2], 1];
  assertNear(M, expected, 0, `${what}: modelMatrix = [R t; 0 1] column-major`);
  const flip = [1, -1, -1, 1];
  assertNear(o.glModelMatrix, M.map((v, i) => flip[i % 4] * v), 0, `${what}: glModelMatrix = diag(1,-1,-1,1)·modelMatrix`);
  assert.ok(Number.isFinite(o.confidence) && o.confidence >= 0 && o.confidence <= 1, `${what}: confidence ${o.confidence}`);
  const b = o.box;
  assert.ok([b.rmin, b.rmax, b.cmin, b.cmax].every(Number.isInteger), `${what}: integer box`);
  assert.ok(b.rmin >= 0 && b.rmin < b.rmax && b.rmax <= HEIGHT && b.cmin >= 0 && b.cmin < b.cmax && b.cmax <= WIDTH, `${what}: box ${JSON.stringify(b)}`);
  assert.ok(Number.isInteger(o.maskPixels) && o.maskPixels > 0, `${what}: maskPixels`);
  assert.ok(o.depthFit === null || (Number.isFinite(o.depthFit) && o.depthFit >= -1 && o.depthFit <= 1), `${what}: depthFit ${o.depthFit}`);
  assert.deepEqual(Object.keys(o.timings).sort(), ['icpMs', 'posenetMs', 'preprocessMs', 'refineMs'], `${what}: timings fields`);
  assert.ok(Object.values(o.timings).every((v) => Number.isFinite(v) && v >= 0), `${what}: timings ${JSON.stringify(o.timings)}`);
}

/** Same objects, same poses (to `tol`; 0 = identical). */
export function assertSamePoses(actual, expected, tol = 0, what = 'poses') {
  assert.deepEqual(actual.map((o) => o.classId), expected.map((o) => o.classId), `${what}: class ids`);
  actual.forEach((o, i) => {
    const e = expected[i];
    assertNear(o.quaternion, e.quaternion, tol, `${what}: object ${o.classId} quaternion`);
    assertNear(o.translation, e.translation, tol, `${what}: object ${o.classId} translation`);
    assert.ok(Math.abs(o.confidence - e.confidence) <= Math.max(tol, 0), `${what}: object ${o.classId} confidence`);
    assert.deepEqual(o.box, e.box, `${what}: object ${o.classId} box`);
    assert.equal(o.maskPixels, e.maskPixels, `${what}: object ${o.classId} maskPixels`);
  });
}

/** A rejection as the page's `T.errorOf` reports it, with the expected code. */
export function assertError(err, code, what = 'call') {
  assert.ok(err, `${what}: expected a ${code} rejection, it resolved`);
  assert.equal(err.code, code, `${what}: code ${err.code} (${err.message}), expected ${code}`);
  assert.equal(err.name, 'MaskedFusionError', `${what}: name`);
  assert.ok(err.isMaskedFusionError && err.isError, `${what}: instanceof MaskedFusionError and Error`);
}
