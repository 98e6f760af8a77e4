// A small PNG decoder for the demo page. Browsers' canvases decode PNGs to 8 bits per channel, which
// loses 16-bit depth; this reads the file itself: chunks → zlib (DecompressionStream('deflate')) →
// per-row unfiltering → samples. Non-interlaced images of every colour type and bit depth; Adam7
// interlaced files are rejected with a clear message (the page falls back to the browser for RGB).
// Runs in browsers and in Node ≥ 18 (both have DecompressionStream).

const SIGNATURE = [0x89, 0x50, 0x4e, 0x47, 0x0d, 0x0a, 0x1a, 0x0a];
const CHANNELS = { 0: 1, 2: 3, 3: 1, 4: 2, 6: 4 };
const COLOR_NAMES = { 0: 'grayscale', 2: 'RGB', 3: 'palette', 4: 'grayscale + alpha', 6: 'RGBA' };

/** A PNG that cannot be read; `code` is a stable string for the page's error banner. */
export class PngError extends Error {
  constructor(code, message) {
    super(message);
    this.name = 'PngError';
    this.code = code;
  }
}

/** Whether `bytes` starts with the PNG signature. */
export function isPng(bytes) {
  return bytes.length >= 8 && SIGNATURE.every((b, i) => bytes[i] === b);
}

/** Whether `bytes` starts like a JPEG (SOI marker followed by another marker). */
export function isJpeg(bytes) {
  return bytes.length >= 3 && bytes[0] === 0xff && bytes[1] === 0xd8 && bytes[2] === 0xff;
}

function u32(bytes, o) {
  return ((bytes[o] << 24) | (bytes[o + 1] << 16) | (bytes[o + 2] << 8) | bytes[o + 3]) >>> 0;
}

/**
 * The IHDR fields without decompressing anything: `{width, height, bitDepth, colorType,
 * colorName, channels, interlaced}`. Throws PngError for a file that is not a PNG.
 */
export function readPngHeader(bytes) {
  if (!isPng(bytes)) throw new PngError('NOT_PNG', 'not a PNG file (wrong signature)');
  if (bytes.length < 33 || String.fromCharCode(...bytes.subarray(12, 16)) !== 'IHDR') {
    throw new PngError('BAD_PNG', 'PNG file is truncated or has no IHDR chunk');
  }
  const width = u32(bytes, 16);
  const height = u32(bytes, 20);
  const bitDepth = bytes[24];
  const colorType = bytes[25];
  const interlaced = bytes[28] === 1;
  const channels = CHANNELS[colorType];
  if (channels === undefined) throw new PngError('BAD_PNG', `PNG colour type ${colorType} is not valid`);
  if (![1, 2, 4, 8, 16].includes(bitDepth)) throw new PngError('BAD_PNG', `PNG bit depth ${bitDepth} is not valid`);
  if (width === 0 || height === 0) throw new PngError('BAD_PNG', 'PNG has zero width or height');
  return { width, height, bitDepth, colorType, colorName: COLOR_NAMES[colorType], channels, interlaced };
}

async function inflate(chunks) {
  const stream = new Blob(chunks).stream().pipeThrough(new DecompressionStream('deflate'));
  try {
    return new Uint8Array(await new Response(stream).arrayBuffer());
  } catch (e) {
    throw new PngError('BAD_PNG', `PNG image data is corrupt (${e?.message ?? e})`);
  }
}

function paeth(a, b, c) {
  const p = a + b - c;
  const pa = Math.abs(p - a);
  const pb = Math.abs(p - b);
  const pc = Math.abs(p - c);
  if (pa <= pb && pa <= pc) return a;
  return pb <= pc ? b : c;
}

/** Undoes the per-row filters in place; returns the raw scanlines without their filter bytes. */
export function unfilter(data, height, stride, bpp) {
  if (data.length < height * (stride + 1)) {
    throw new PngError('BAD_PNG', `PNG image data is truncated (${data.length} bytes, need ${height * (stride + 1)})`);
  }
  const out = new Uint8Array(height * stride);
  for (let y = 0; y < height; y++) {
    const type = data[y * (stride + 1)];
    const src = y * (stride + 1) + 1;
    const row = y * stride;
    const prev = row - stride;
    for (let x = 0; x < stride; x++) {
      const raw = data[src + x];
      const a = x >= bpp ? out[row + x - bpp] : 0;
      const b = y > 0 ? out[prev + x] : 0;
      let v;
      switch (type) {
        case 0: v = raw; break;
        case 1: v = raw + a; break;
        case 2: v = raw + b; break;
        case 3: v = raw + ((a + b) >> 1); break;
        case 4: v = raw + paeth(a, b, x >= bpp && y > 0 ? out[prev + x - bpp] : 0); break;
        default: throw new PngError('BAD_PNG', `PNG row ${y} has an unknown filter type ${type}`);
      }
      out[row + x] = v & 0xff;
    }
  }
  return out;
}

/**
 * Decodes a PNG into `{width, height, bitDepth, colorType, colorName, channels, data, palette}`:
 * `data` holds `width × height × channels` samples, row-major, as a Uint16Array for 16-bit images
 * and a Uint8Array otherwise (sub-byte samples unpacked to one byte each, palette images as
 * indices with `palette` = RGB triplets). Throws PngError.
 */
export async function decodePng(input) {
  const bytes = input instanceof Uint8Array ? input : new Uint8Array(input);
  const header = readPngHeader(bytes);
  if (header.interlaced) throw new PngError('INTERLACED_PNG', 'interlaced (Adam7) PNGs are not supported; save the image without interlacing');
  const { width, height, bitDepth, channels } = header;
  const idat = [];
  let palette;
  let o = 8;
  let sawEnd = false;
  while (o + 8 <= bytes.length) {
    const len = u32(bytes, o);
    const type = String.fromCharCode(bytes[o + 4], bytes[o + 5], bytes[o + 6], bytes[o + 7]);
    if (o + 12 + len > bytes.length) throw new PngError('BAD_PNG', `PNG chunk ${type} is truncated`);
    const body = bytes.subarray(o + 8, o + 8 + len);
    if (type === 'IDAT') idat.push(body);
    else if (type === 'PLTE') palette = body.slice();
    else if (type === 'IEND') {
      sawEnd = true;
      break;
    }
    o += 12 + len;
  }
  if (idat.length === 0) throw new PngError('BAD_PNG', 'PNG has no image data (IDAT)');
  if (!sawEnd) throw new PngError('BAD_PNG', 'PNG file is truncated (no IEND chunk)');
  const bitsPerPixel = bitDepth * channels;
  const stride = Math.ceil((width * bitsPerPixel) / 8);
  const bpp = Math.max(1, bitsPerPixel >> 3);
  const rows = unfilter(await inflate(idat), height, stride, bpp);
  const n = width * height * channels;
  let data;
  if (bitDepth === 16) {
    data = new Uint16Array(n);
    for (let i = 0; i < n; i++) data[i] = (rows[2 * i] << 8) | rows[2 * i + 1];
  } else if (bitDepth === 8) {
    data = rows;
  } else {
    data = new Uint8Array(n);
    const perByte = 8 / bitDepth;
    const mask = (1 << bitDepth) - 1;
    const samplesPerRow = width * channels;
    for (let y = 0; y < height; y++) {
      for (let x = 0; x < samplesPerRow; x++) {
        const byte = rows[y * stride + Math.floor(x / perByte)];
        const shift = 8 - bitDepth * (1 + (x % perByte));
        data[y * samplesPerRow + x] = (byte >> shift) & mask;
      }
    }
  }
  return { ...header, data, palette };
}

/**
 * 8-bit RGBA pixels of a decoded PNG (for drawing and for the SDK's colour input): 16-bit samples
 * keep their high byte, grey levels of sub-byte images are scaled to 0..255, palettes are applied.
 */
export function toRgba(png) {
  const { width, height, bitDepth, colorType, channels, data, palette } = png;
  const n = width * height;
  const out = new Uint8ClampedArray(n * 4);
  const s = bitDepth === 16 ? (v) => v >> 8 : bitDepth < 8 ? (v) => Math.round((v * 255) / ((1 << bitDepth) - 1)) : (v) => v;
  for (let i = 0; i < n; i++) {
    let r, g, b, a = 255;
    if (colorType === 3) {
      const k = data[i];
      if (!palette || 3 * k + 2 >= palette.length) throw new PngError('BAD_PNG', 'PNG palette index out of range');
      r = palette[3 * k];
      g = palette[3 * k + 1];
      b = palette[3 * k + 2];
    } else if (channels <= 2) {
      r = g = b = s(data[i * channels]);
      if (channels === 2) a = s(data[i * 2 + 1]);
    } else {
      r = s(data[i * channels]);
      g = s(data[i * channels + 1]);
      b = s(data[i * channels + 2]);
      if (channels === 4) a = s(data[i * 4 + 3]);
    }
    out[4 * i] = r;
    out[4 * i + 1] = g;
    out[4 * i + 2] = b;
    out[4 * i + 3] = a;
  }
  return out;
}
