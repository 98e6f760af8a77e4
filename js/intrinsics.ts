/**
 * Intrinsics input → OpenCV `{fx, fy, cx, cy}`. The checks and the projection-matrix conversion
 * follow the Rust `Intrinsics::new`, `Intrinsics::from_k` and `Intrinsics::from_gl_projection`
 * (src/camera.rs), the reference for these conventions; the browser tests compare this file with
 * the wasm `intrinsicsFromProjection`. They run here so that bad input fails before any work.
 */

import { fail } from './errors.js';
import type { IntrinsicsInput, PinholeIntrinsics, Viewport } from './types.js';

function numbers(v: unknown, n: number, what: string): number[] {
  const len = (v as { length?: unknown } | null)?.length;
  if (typeof v !== 'object' || v === null || typeof len !== 'number') {
    fail('INVALID_INTRINSICS', `${what} must be an array of ${n} numbers`);
  }
  if (len !== n) fail('INVALID_INTRINSICS', `${what} must have ${n} entries, got ${len}`);
  const out = Array.from(v as ArrayLike<unknown>, (x) => (typeof x === 'number' ? x : NaN));
  if (out.some((x) => !Number.isFinite(x))) fail('INVALID_INTRINSICS', `${what} has non-finite or non-numeric entries`);
  return out;
}

/**
 * Checks a pinhole camera: finite values, positive focal lengths, both also in float32 (the
 * pipeline back-projects in single precision).
 */
export function checkPinhole(k: PinholeIntrinsics): PinholeIntrinsics {
  for (const name of ['fx', 'fy', 'cx', 'cy'] as const) {
    const v = k[name];
    if (typeof v !== 'number' || !Number.isFinite(Math.fround(v))) fail('INVALID_INTRINSICS', `${name} is not a finite number in single precision (${String(v)})`);
  }
  if (Math.fround(k.fx) <= 0 || Math.fround(k.fy) <= 0) fail('INVALID_INTRINSICS', `focal lengths must be positive (fx = ${k.fx}, fy = ${k.fy})`);
  return { fx: k.fx, fy: k.fy, cx: k.cx, cy: k.cy };
}

/** From a row-major `K = [fx, 0, cx; 0, fy, cy; 0, 0, 1]`; skew is rejected (the reference has none). */
export function fromK(kIn: unknown): PinholeIntrinsics {
  const k = numbers(kIn, 9, 'K');
  const scale = Math.max(Math.abs(k[0] as number), Math.abs(k[4] as number), 1);
  if (Math.abs(k[1] as number) > 1e-9 * scale || k[3] !== 0 || k[6] !== 0 || k[7] !== 0 || k[8] !== 1) {
    fail('INVALID_INTRINSICS', 'K must be [fx, 0, cx, 0, fy, cy, 0, 0, 1] (row-major, no skew)');
  }
  return checkPinhole({ fx: k[0] as number, fy: k[4] as number, cx: k[2] as number, cy: k[5] as number });
}

/**
 * From a column-major GL perspective matrix and the viewport the image fills: GL looks down −z
 * with y up and pixel centres at half-integers, so `fx = P00·w/2`, `fy = P11·h/2`,
 * `cx = (1 − P20)·w/2 − ½`, `cy = (1 + P21)·h/2 − ½` (`Pcr` = column c, row r).
 */
export function fromProjection(projection: unknown, viewport: Viewport): PinholeIntrinsics {
  // Float32 like the wasm API, so that both sides see the same matrix.
  const p = Array.from(new Float32Array(numbers(projection, 16, 'projectionMatrix')));
  const at = (i: number): number => p[i] as number;
  if (typeof viewport !== 'object' || viewport === null) fail('INVALID_INTRINSICS', 'viewport must be {x, y, width, height}');
  const { width: w, height: h } = viewport;
  if (!(typeof w === 'number' && typeof h === 'number' && Number.isFinite(w) && Number.isFinite(h) && w >= 1 && h >= 1)) {
    fail('INVALID_INTRINSICS', `viewport size must be ≥ 1 (got ${String(w)}×${String(h)})`);
  }
  // Perspective: w_clip = −z_eye, i.e. row 3 = (0, 0, −1, 0).
  if (at(3) !== 0 || at(7) !== 0 || Math.abs(at(11) + 1) >= 1e-6 || at(15) !== 0) {
    fail('INVALID_INTRINSICS', 'not a perspective projection (expected last row 0, 0, −1, 0)');
  }
  if (Math.abs(at(4)) > 1e-6 || Math.abs(at(1)) > 1e-6 || Math.abs(at(12)) > 1e-6 || Math.abs(at(13)) > 1e-6) {
    fail('INVALID_INTRINSICS', 'skewed or shifted projection matrices are not supported');
  }
  return checkPinhole({
    fx: (at(0) * w) / 2,
    fy: (at(5) * h) / 2,
    cx: ((1 - at(8)) * w) / 2 - 0.5,
    cy: ((1 + at(9)) * h) / 2 - 0.5,
  });
}

/**
 * Any {@link IntrinsicsInput} as `{fx, fy, cx, cy}`. With `image` given, a projection's viewport
 * must have the image's size (its intrinsics describe the viewport).
 */
export function readIntrinsics(input: IntrinsicsInput, image?: { width: number; height: number }): PinholeIntrinsics {
  if (typeof input !== 'object' || input === null) {
    fail('INVALID_INTRINSICS', 'intrinsics must be {fx, fy, cx, cy}, {K} or {projectionMatrix, viewport}');
  }
  if ('projectionMatrix' in input) {
    const k = fromProjection(input.projectionMatrix, input.viewport);
    const { width, height } = input.viewport;
    if (image && (width !== image.width || height !== image.height)) {
      fail('SIZE_MISMATCH', `the projection's viewport is ${width}×${height} but the image is ${image.width}×${image.height}`);
    }
    return k;
  }
  if ('K' in input) return fromK(input.K);
  if ('fx' in input) return checkPinhole(input);
  fail('INVALID_INTRINSICS', 'intrinsics must be {fx, fy, cx, cy}, {K} or {projectionMatrix, viewport}');
}
