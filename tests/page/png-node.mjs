// The tests' own PNG codec (Node's zlib): an encoder with a chosen filter per row, to make test
// images and to check the page's decoder, and a decoder for reading the sample's label image.
import { deflateSync, inflateSync } from 'node:zlib';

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

/** Decodes an 8- or 16-bit non-interlaced PNG: `{width, height, bitDepth, channels, data}`. */
export function decodePngNode(buf) {
  const width = buf.readUInt32BE(16);
  const height = buf.readUInt32BE(20);
  const bitDepth = buf[24];
  const channels = CHANNELS[buf[25]];
  if (buf[28] !== 0 || (bitDepth !== 8 && bitDepth !== 16)) throw new Error('only non-interlaced 8/16-bit PNGs');
  const idat = [];
  for (let o = 8; o < buf.length; ) {
    const len = buf.readUInt32BE(o);
    const type = buf.toString('latin1', o + 4, o + 8);
    if (type === 'IDAT') idat.push(buf.subarray(o + 8, o + 8 + len));
    o += 12 + len;
  }
  const data = inflateSync(Buffer.concat(idat));
  const bpp = (bitDepth / 8) * channels;
  const stride = width * bpp;
  const out = Buffer.alloc(height * stride);
  for (let y = 0; y < height; y++) {
    const type = data[y * (stride + 1)];
    for (let x = 0; x < stride; x++) {
      const a = x >= bpp ? out[y * stride + x - bpp] : 0;
      const b = y > 0 ? out[(y - 1) * stride + x] : 0;
      const c = x >= bpp && y > 0 ? out[(y - 1) * stride + x - bpp] : 0;
      const pred = [0, a, b, (a + b) >> 1, paeth(a, b, c)][type];
      out[y * stride + x] = (data[y * (stride + 1) + 1 + x] + pred) & 0xff;
    }
  }
  const n = width * height * channels;
  const samples = bitDepth === 16 ? Uint16Array.from({ length: n }, (_, i) => out.readUInt16BE(2 * i)) : new Uint8Array(out);
  return { width, height, bitDepth, channels, data: samples };
}
