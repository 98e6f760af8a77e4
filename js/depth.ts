/**
 * Depth input → metres as a Float32Array the SDK owns, of the colour image's size. 0 means no
 * reading; NaN, infinite and negative depths are errors (a sensor's "invalid" must be 0).
 */

import { fail } from './errors.js';
import { isDimension } from './image.js';
import type { DepthInput } from './types.js';

function checkScale(scale: unknown, name: string): number {
  if (typeof scale !== 'number' || !Number.isFinite(scale) || scale <= 0) {
    fail('INVALID_DEPTH', `depth.${name} must be a positive finite number of metres per unit (got ${String(scale)})`);
  }
  return scale;
}

/** `raw × scale` into a fresh buffer, checking every value. */
function toMetres(raw: Uint16Array | Float32Array, scale: number, width: number): Float32Array {
  const out = new Float32Array(raw.length);
  for (let i = 0; i < raw.length; i++) {
    // Checked after the store: a finite product can still overflow float32 (65535 × 1e35).
    out[i] = (raw[i] as number) * scale;
    const m = out[i] as number;
    // `!(m >= 0)` also catches NaN.
    if (!(m >= 0) || m === Infinity) {
      fail('INVALID_DEPTH', `depth value ${String(raw[i])} × ${scale} at row ${Math.floor(i / width)}, column ${i % width} is not a distance in metres; use 0 for "no reading"`);
    }
  }
  return out;
}

/** Reads any {@link DepthInput} of `width × height` pixels into metres. */
export function readDepth(input: DepthInput, width: number, height: number): Float32Array {
  if (typeof input !== 'object' || input === null || !('data' in input)) {
    fail('INVALID_DEPTH', 'depth must be {data: Uint16Array, width, height, scale}, {data: Float32Array, width, height} or an XRCPUDepthInformation');
  }
  const { data, width: w, height: h } = input;
  if (!isDimension(w) || !isDimension(h)) {
    fail('SIZE_MISMATCH', `depth width and height must be positive integers (got ${String(w)}×${String(h)})`);
  }
  if (w !== width || h !== height) {
    fail('SIZE_MISMATCH', `depth is ${w}×${h} but the colour image is ${width}×${height}; resample the depth onto the colour image first`);
  }
  const n = w * h;
  let raw: Uint16Array | Float32Array;
  let scale: number;
  if ('rawValueToMeters' in input) {
    scale = checkScale(input.rawValueToMeters, 'rawValueToMeters');
    if (data instanceof ArrayBuffer) {
      // XR depth buffers are 16-bit ('luminance-alpha', 'unsigned-short') or 32-bit float ('float32').
      if (data.byteLength === 2 * n) raw = new Uint16Array(data);
      else if (data.byteLength === 4 * n) raw = new Float32Array(data);
      else fail('SIZE_MISMATCH', `depth.data has ${data.byteLength} bytes; ${w}×${h} needs ${2 * n} (16-bit) or ${4 * n} (float32)`);
    } else if (data instanceof Uint16Array || data instanceof Float32Array) {
      raw = data;
    } else {
      fail('INVALID_DEPTH', 'XR depth data must be an ArrayBuffer, Uint16Array or Float32Array');
    }
  } else if (data instanceof Uint16Array) {
    scale = checkScale((input as { scale?: unknown }).scale, 'scale');
    raw = data;
  } else if (data instanceof Float32Array) {
    if ('scale' in input) {
      fail('INVALID_DEPTH', 'Float32Array depth is in metres and takes no scale (use a Uint16Array with scale, or rawValueToMeters)');
    }
    scale = 1;
    raw = data;
  } else {
    fail('INVALID_DEPTH', 'depth.data must be a Uint16Array (with scale) or a Float32Array (metres)');
  }
  if (raw.length !== n) {
    fail('SIZE_MISMATCH', `depth.data has ${raw.length} values; ${w}×${h} needs ${n}`);
  }
  return toMetres(raw, scale, w);
}
