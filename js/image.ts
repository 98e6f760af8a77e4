/**
 * Colour input → interleaved bytes that the SDK owns. DOM images are read through a 2D canvas on
 * the calling thread (main thread or worker), so worker mode never sends DOM objects.
 */

import { fail } from './errors.js';
import type { RgbInput, RgbPixels } from './types.js';

/** Pixels the SDK owns (a fresh buffer: safe to transfer). */
export interface OwnedRgb {
  data: Uint8Array;
  width: number;
  height: number;
  channels: 3 | 4;
}

/** `true` for a positive safe integer. */
export function isDimension(v: unknown): v is number {
  return typeof v === 'number' && Number.isSafeInteger(v) && v > 0;
}

function isInstance<T>(ctor: string, v: unknown): v is T {
  const c = (globalThis as Record<string, unknown>)[ctor];
  return typeof c === 'function' && v instanceof (c as new (...args: never[]) => unknown);
}

function copyBytes(src: Uint8Array | Uint8ClampedArray): Uint8Array {
  const out = new Uint8Array(src.length);
  out.set(src);
  return out;
}

function fromPixels(p: RgbPixels): OwnedRgb {
  const { data, width, height, channels } = p;
  if (!(data instanceof Uint8Array || data instanceof Uint8ClampedArray)) {
    fail('INVALID_IMAGE', 'rgb.data must be a Uint8Array or Uint8ClampedArray');
  }
  if (!isDimension(width) || !isDimension(height)) {
    fail('SIZE_MISMATCH', `rgb width and height must be positive integers (got ${String(width)}×${String(height)})`);
  }
  if (channels !== 3 && channels !== 4) {
    fail('INVALID_IMAGE', `rgb.channels must be 3 or 4 (got ${String(channels)})`);
  }
  if (data.length !== width * height * channels) {
    fail('SIZE_MISMATCH', `rgb.data has ${data.length} bytes; ${width}×${height}×${channels} needs ${width * height * channels}`);
  }
  return { data: copyBytes(data), width, height, channels };
}

type Drawable = ImageBitmap | HTMLImageElement | HTMLCanvasElement | OffscreenCanvas;

/** Draws `source` at 1:1 on a scratch canvas and reads back its RGBA bytes. */
function drawAndRead(source: Drawable, width: number, height: number, what: string): OwnedRgb {
  if (!isDimension(width) || !isDimension(height)) {
    fail('INVALID_IMAGE', `${what} has no pixels (${String(width)}×${String(height)}): not loaded, closed or empty`);
  }
  let ctx: OffscreenCanvasRenderingContext2D | CanvasRenderingContext2D | null = null;
  if (typeof OffscreenCanvas === 'function') {
    ctx = new OffscreenCanvas(width, height).getContext('2d', { willReadFrequently: true });
  } else if (typeof document !== 'undefined') {
    const canvas = document.createElement('canvas');
    canvas.width = width;
    canvas.height = height;
    ctx = canvas.getContext('2d', { willReadFrequently: true });
  }
  if (!ctx) fail('INVALID_IMAGE', `cannot read ${what}: no 2D canvas in this context`);
  try {
    ctx.drawImage(source, 0, 0);
    const pixels = ctx.getImageData(0, 0, width, height).data;
    return { data: new Uint8Array(pixels.buffer, pixels.byteOffset, pixels.byteLength), width, height, channels: 4 };
  } catch (e) {
    // A cross-origin image taints the canvas: getImageData throws a SecurityError.
    fail('INVALID_IMAGE', `cannot read the pixels of ${what}: ${e instanceof Error ? e.message : String(e)}`);
  }
}

/**
 * Reads any {@link RgbInput} into bytes the SDK owns (copying caller buffers, so callers may
 * reuse theirs as soon as the call returns).
 */
export function readRgb(input: RgbInput): OwnedRgb {
  if (typeof input !== 'object' || input === null) {
    fail('INVALID_IMAGE', 'rgb must be ImageData, ImageBitmap, an image, a canvas or {data, width, height, channels}');
  }
  if (isInstance<ImageData>('ImageData', input)) {
    return fromPixels({ data: input.data, width: input.width, height: input.height, channels: 4 });
  }
  if (isInstance<HTMLImageElement>('HTMLImageElement', input)) {
    if (!input.complete || input.naturalWidth === 0) {
      fail('INVALID_IMAGE', 'the image element has not finished loading (await img.decode() first) or failed to load');
    }
    return drawAndRead(input, input.naturalWidth, input.naturalHeight, 'the image element');
  }
  if (isInstance<ImageBitmap>('ImageBitmap', input)) {
    return drawAndRead(input, input.width, input.height, 'the ImageBitmap');
  }
  if (isInstance<HTMLCanvasElement>('HTMLCanvasElement', input) || isInstance<OffscreenCanvas>('OffscreenCanvas', input)) {
    return drawAndRead(input, input.width, input.height, 'the canvas');
  }
  if ('data' in input) {
    return fromPixels(input);
  }
  fail('INVALID_IMAGE', 'rgb must be ImageData, ImageBitmap, an image, a canvas or {data, width, height, channels}');
}
