// The tests' own PNG encoder (Node's zlib), with a chosen filter per row, to make test images and
// to check the page's decoder; `decodePngNode` is the SDK tests' decoder (`tests/js/png.mjs`).
import { deflateSync } from 'node:zlib';

export { decodePngBytes as decodePngNode } from '../js/png.mjs';

const CRC_TABLE = Array.from({ length: 256 }, (_, n) => {
  let c = n;
  for (let k = 0; k < 8; k++) c = c & 1 ? 0xedb88320 ^ (c >>> 1) : c >>> 1;
  return c >>> 0;
});

function crc32(buf) {
  let c = 0xffffffff;
  for (const b of buf) c = CRC_TABLE[(c ^ b) & 0xff] ^ (c >>> 8);
  return (c ^ 0xffffffff) >>> 0;
}

function chunk(type, body) {
  const out = Buffer.alloc(12 + body.length);
  out.writeUInt32BE(body.length, 0);
  out.write(type, 4, 'latin1');
  Buffer.from(body).copy(out, 8);
  out.writeUInt32BE(crc32(out.subarray(4, 8 + body.length)), 8 + body.length);
  return out;
}

const CHANNELS = { 0: 1, 2: 3, 3: 1, 4: 2, 6: 4 };

function paeth(a, b, c) {
  const p = a + b - c;
  const pa = Math.abs(p - a);
  const pb = Math.abs(p - b);
  const pc = Math.abs(p - c);
  return pa <= pb && pa <= pc ? a : pb <= pc ? b : c;
}

/**
 * A PNG of `samples` (width × height × channels values, row-major; 16-bit values for bitDepth 16,
 * indices for palettes). `filter(y)` picks row y's filter type (default: y mod 5, all five).
 */
export function encodePng({ width, height, bitDepth = 8, colorType = 0, samples, palette, filter = (y) => y % 5 }) {
  const channels = CHANNELS[colorType];
  const bitsPerPixel = bitDepth * channels;
  const stride = Math.ceil((width * bitsPerPixel) / 8);
  const bpp = Math.max(1, bitsPerPixel >> 3);
  const raw = Buffer.alloc(height * stride);
  for (let y = 0; y < height; y++) {
    for (let x = 0; x < width * channels; x++) {
      const v = samples[y * width * channels + x];
      if (bitDepth === 16) raw.writeUInt16BE(v, y * stride + 2 * x);
      else if (bitDepth === 8) raw[y * stride + x] = v;
      else {
        const perByte = 8 / bitDepth;
        raw[y * stride + Math.floor(x / perByte)] |= v << (8 - bitDepth * (1 + (x % perByte)));
      }
    }
  }
  const filtered = Buffer.alloc(height * (stride + 1));
  for (let y = 0; y < height; y++) {
    const type = filter(y);
    filtered[y * (stride + 1)] = type;
    for (let x = 0; x < stride; x++) {
      const cur = raw[y * stride + x];
      const a = x >= bpp ? raw[y * stride + x - bpp] : 0;
      const b = y > 0 ? raw[(y - 1) * stride + x] : 0;
      const c = x >= bpp && y > 0 ? raw[(y - 1) * stride + x - bpp] : 0;
      const pred = [0, a, b, (a + b) >> 1, paeth(a, b, c)][type];
      filtered[y * (stride + 1) + 1 + x] = (cur - pred) & 0xff;
    }
  }
  const ihdr = Buffer.alloc(13);
  ihdr.writeUInt32BE(width, 0);
  ihdr.writeUInt32BE(height, 4);
  ihdr[8] = bitDepth;
  ihdr[9] = colorType;
  const parts = [Buffer.from([0x89, 0x50, 0x4e, 0x47, 0x0d, 0x0a, 0x1a, 0x0a]), chunk('IHDR', ihdr)];
  if (palette) parts.push(chunk('PLTE', Buffer.from(palette)));
  const z = deflateSync(filtered);
  // Two IDAT chunks: decoders must concatenate them.
  const cut = Math.floor(z.length / 2);
  parts.push(chunk('IDAT', z.subarray(0, cut)), chunk('IDAT', z.subarray(cut)), chunk('IEND', Buffer.alloc(0)));
  return Buffer.concat(parts);
}
