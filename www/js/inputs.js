// Reading the page's input files: colour images (PNG, JPEG), 16-bit depth PNGs, label PNGs and
// intrinsics JSON, and sorting dropped files into those slots. Failures are DemoErrors.

import { decodePng, isJpeg, isPng, PngError, readPngHeader, toRgba } from './png.js';
import { DemoError, imageIdFromName, parseIntrinsics } from './parse.js';

const MB_MAGIC = [0x4d, 0x46, 0x42, 0x55, 0x4e, 0x44, 0x4c, 0x45]; // "MFBUNDLE"

async function bytesOf(file) {
  return new Uint8Array(await file.arrayBuffer());
}

function pngError(e, file) {
  if (e instanceof PngError) return new DemoError(e.code === 'NOT_PNG' ? 'FILE_TYPE' : 'BAD_IMAGE', `${file.name}: ${e.message}`);
  return e;
}

/** Pixels through the browser's decoder (JPEG; interlaced PNG), read back exactly. */
async function browserDecode(file) {
  let bitmap;
  try {
    bitmap = await createImageBitmap(file, { colorSpaceConversion: 'none', premultiplyAlpha: 'none' });
  } catch {
    throw new DemoError('BAD_IMAGE', `${file.name}: the browser could not decode this image`);
  }
  const canvas = new OffscreenCanvas(bitmap.width, bitmap.height);
  const ctx = canvas.getContext('2d', { willReadFrequently: true });
  ctx.drawImage(bitmap, 0, 0);
  bitmap.close();
  const img = ctx.getImageData(0, 0, canvas.width, canvas.height);
  return { width: img.width, height: img.height, rgba: img.data };
}

/** A colour image: `{name, width, height, rgba (Uint8ClampedArray, RGBA)}`. */
export async function loadRgb(file) {
  const bytes = await bytesOf(file);
  if (isPng(bytes)) {
    try {
      const header = readPngHeader(bytes);
      if (header.interlaced) return { name: file.name, ...(await browserDecode(file)) };
      const png = await decodePng(bytes);
      return { name: file.name, width: png.width, height: png.height, rgba: toRgba(png) };
    } catch (e) {
      throw pngError(e, file);
    }
  }
  if (isJpeg(bytes)) return { name: file.name, ...(await browserDecode(file)) };
  throw new DemoError('FILE_TYPE', `${file.name} is not a PNG or JPEG image, so it cannot be the RGB image`);
}

/** A depth image: `{name, width, height, data (Uint16Array, raw units)}`; only 16-bit grey PNGs. */
export async function loadDepth(file) {
  const bytes = await bytesOf(file);
  if (!isPng(bytes)) {
    throw new DemoError('FILE_TYPE', `${file.name} is not a PNG; depth must be a 16-bit grayscale PNG (e.g. millimetres)`);
  }
  let header;
  try {
    header = readPngHeader(bytes);
  } catch (e) {
    throw pngError(e, file);
  }
  if (header.bitDepth !== 16 || header.colorType !== 0) {
    throw new DemoError(
      'DEPTH_NOT_16BIT',
      `${file.name} is a ${header.bitDepth}-bit ${header.colorName} PNG; depth must be a 16-bit grayscale PNG (one distance per pixel, e.g. in millimetres) — an 8-bit image cannot hold depth`,
    );
  }
  try {
    const png = await decodePng(bytes);
    return { name: file.name, width: png.width, height: png.height, data: png.data };
  } catch (e) {
    throw pngError(e, file);
  }
}

/** A label image (pixel value = object id): `{name, width, height, data (Uint8Array | Uint16Array)}`. */
export async function loadLabels(file) {
  const bytes = await bytesOf(file);
  if (!isPng(bytes)) throw new DemoError('FILE_TYPE', `${file.name} is not a PNG; masks must be a label PNG (pixel value = object id)`);
  let png;
  try {
    png = await decodePng(bytes);
  } catch (e) {
    throw pngError(e, file);
  }
  if (png.colorType !== 0 && png.colorType !== 3) {
    throw new DemoError('INVALID_MASK', `${file.name} is a ${png.colorName} PNG; a label image must be grayscale or palette-indexed, pixel value = object id`);
  }
  return { name: file.name, width: png.width, height: png.height, data: png.data };
}

/** Intrinsics from a JSON file (see parseIntrinsics), matched to the RGB file's image id. */
export async function loadIntrinsics(file, rgbName) {
  let json;
  try {
    json = JSON.parse(await file.text());
  } catch (e) {
    throw new DemoError('INVALID_INTRINSICS', `${file.name} is not valid JSON (${e.message})`);
  }
  try {
    return { name: file.name, ...parseIntrinsics(json, imageIdFromName(rgbName)) };
  } catch (e) {
    if (e instanceof DemoError) e.message = `${file.name}: ${e.message}`;
    throw e;
  }
}

/**
 * Which slot a dropped file goes to: 'model' (.mfb), 'intrinsics' (.json), 'depth' (16-bit PNG or
 * a name with "depth"), 'masks' (a PNG named like label/mask/seg), 'rgb' (other PNG, JPEG), or
 * null (unknown: the caller reports it).
 */
export async function classify(file) {
  const name = file.name.toLowerCase();
  const head = new Uint8Array(await file.slice(0, 64).arrayBuffer());
  if (name.endsWith('.mfb') || MB_MAGIC.every((b, i) => head[i] === b)) return 'model';
  if (name.endsWith('.json')) return 'intrinsics';
  if (isPng(head)) {
    if (/depth/.test(name)) return 'depth';
    if (/label|mask|seg/.test(name)) return 'masks';
    try {
      const h = readPngHeader(head);
      if (h.bitDepth === 16 && h.colorType === 0) return 'depth';
    } catch {
      // Reported when the file is read as RGB.
    }
    return 'rgb';
  }
  if (isJpeg(head)) return /depth/.test(name) ? 'depth' : 'rgb';
  if (/depth/.test(name)) return 'depth';
  if (/rgb|color|colour/.test(name)) return 'rgb';
  return null;
}

/** Dropped files in slot order: colour first (intrinsics may match its image id), then the rest. */
export const SLOT_ORDER = ['model', 'rgb', 'depth', 'masks', 'intrinsics'];
