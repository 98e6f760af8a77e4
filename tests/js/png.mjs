// The tests' PNG decoder (Node's zlib): non-interlaced greyscale or RGB, 8 or 16 bits. The SDK
// tests read the sample frames with it (browsers decode 16-bit PNGs to 8 bits, so the depth image
// is decoded here, in Node); the page tests check the page's own decoder against it.
import { readFileSync } from 'node:fs';
import { inflateSync } from 'node:zlib';

const SIGNATURE = Buffer.from([137, 80, 78, 71, 13, 10, 26, 10]);
const CHANNELS = { 0: 1, 2: 3 }; // colour type → samples per pixel

function paeth(a, b, c) {
  const p = a + b - c;
  const pa = Math.abs(p - a);
  const pb = Math.abs(p - b);
  const pc = Math.abs(p - c);
  return pa <= pb && pa <= pc ? a : pb <= pc ? b : c;
}

/** Decodes the file at `path` (see [`decodePngBytes`]). */
export function decodePng(path) {
  return decodePngBytes(readFileSync(path), path);
}

/**
 * Decodes PNG bytes (a Buffer) into { width, height, channels, bitDepth, data: Uint8Array |
 * Uint16Array }; `what` names the file in errors.
 */
export function decodePngBytes(file, what = 'PNG') {
  if (!file.subarray(0, 8).equals(SIGNATURE)) throw new Error(`${what}: not a PNG`);
  let header;
  const idat = [];
  for (let at = 8; at < file.length; ) {
    const length = file.readUInt32BE(at);
    const type = file.toString('latin1', at + 4, at + 8);
    const body = file.subarray(at + 8, at + 8 + length);
    if (type === 'IHDR') {
      header = { width: body.readUInt32BE(0), height: body.readUInt32BE(4), bitDepth: body[8], colourType: body[9], interlace: body[12] };
    } else if (type === 'IDAT') {
      idat.push(body);
    }
    at += 12 + length;
  }
  const { width, height, bitDepth, colourType, interlace } = header;
  const channels = CHANNELS[colourType];
  if (!channels || (bitDepth !== 8 && bitDepth !== 16) || interlace !== 0) {
    throw new Error(`${what}: unsupported PNG (colour type ${colourType}, ${bitDepth} bits, interlace ${interlace})`);
  }
  const bpp = (channels * bitDepth) / 8; // bytes per pixel
  const stride = width * bpp;
  const raw = inflateSync(Buffer.concat(idat));
  const bytes = new Uint8Array(height * stride);
  for (let y = 0; y < height; y++) {
    const filter = raw[y * (stride + 1)];
    const src = raw.subarray(y * (stride + 1) + 1, (y + 1) * (stride + 1));
    const row = y * stride;
    for (let x = 0; x < stride; x++) {
      const a = x >= bpp ? bytes[row + x - bpp] : 0;
      const b = y > 0 ? bytes[row - stride + x] : 0;
      const c = x >= bpp && y > 0 ? bytes[row - stride + x - bpp] : 0;
      const predictor = [0, a, b, (a + b) >> 1, paeth(a, b, c)][filter];
      if (predictor === undefined) throw new Error(`${what}: bad filter type ${filter}`);
      bytes[row + x] = (src[x] + predictor) & 0xff;
    }
  }
  if (bitDepth === 8) return { width, height, channels, bitDepth, data: bytes };
  const data = new Uint16Array(width * height * channels);
  for (let i = 0; i < data.length; i++) data[i] = (bytes[2 * i] << 8) | bytes[2 * i + 1]; // PNG is big-endian
  return { width, height, channels, bitDepth, data };
}
