// Reads what the page needs from a model bundle (.mfb): the JSON header (classes, description) and
// the decimated display meshes (sections `mesh/<obj_id>`). The SDK loads the networks; this only
// looks at the header and the mesh sections. Layout (src/bundle.rs):
//   b"MFBUNDLE"  u32 version  u32 header length  header JSON  payload
// Mesh section: u32 vertices, u32 faces, u8 has_colours, f32×3 per vertex (metres),
//   [u8×3 per vertex], u32×3 per face; all little-endian.

const MAGIC = 'MFBUNDLE';
const PREFIX = 16;

export class BundleError extends Error {
  constructor(message) {
    super(message);
    this.name = 'BundleError';
    this.code = 'INVALID_BUNDLE';
  }
}

/** The header length declared by the first 16 bytes (throws for a foreign file). */
function headerLength(bytes) {
  if (bytes.length < PREFIX) throw new BundleError('model file is too short to be a .mfb bundle');
  const magic = String.fromCharCode(...bytes.subarray(0, 8));
  if (magic !== MAGIC) throw new BundleError('not a maskedfusion model bundle (.mfb): wrong magic bytes');
  const view = new DataView(bytes.buffer, bytes.byteOffset, PREFIX);
  return { version: view.getUint32(8, true), length: view.getUint32(12, true) };
}

/** Parses the header from the file's first bytes: `{version, header, payloadStart}`. */
export function readHeader(bytes) {
  const { version, length } = headerLength(bytes);
  if (bytes.length < PREFIX + length) throw new BundleError('model bundle is truncated (header)');
  let header;
  try {
    header = JSON.parse(new TextDecoder().decode(bytes.subarray(PREFIX, PREFIX + length)));
  } catch (e) {
    throw new BundleError(`model bundle header is not valid JSON (${e.message})`);
  }
  if (!Array.isArray(header.sections) || !Array.isArray(header.classes)) throw new BundleError('model bundle header has no sections or classes');
  return { version, header, payloadStart: PREFIX + length };
}

/** Decodes one mesh section into `{positions: Float32Array, colors: Uint8Array | null, indices: Uint32Array}`. */
export function decodeMesh(b) {
  if (b.length < 9) throw new BundleError('mesh section truncated');
  const view = new DataView(b.buffer, b.byteOffset, b.byteLength);
  const nv = view.getUint32(0, true);
  const nf = view.getUint32(4, true);
  const hasColors = b[8] !== 0;
  const need = 9 + nv * (12 + (hasColors ? 3 : 0)) + nf * 12;
  if (b.length !== need) throw new BundleError('mesh section has the wrong size');
  const positions = new Float32Array(nv * 3);
  let o = 9;
  for (let i = 0; i < nv * 3; i++, o += 4) positions[i] = view.getFloat32(o, true);
  let colors = null;
  if (hasColors) {
    colors = b.slice(o, o + nv * 3);
    o += nv * 3;
  }
  const indices = new Uint32Array(nf * 3);
  for (let i = 0; i < nf * 3; i++, o += 4) {
    const k = view.getUint32(o, true);
    if (k >= nv) throw new BundleError('mesh face index out of range');
    indices[i] = k;
  }
  return { positions, colors, indices };
}

function meshSections(header) {
  return header.sections.filter((s) => typeof s.name === 'string' && s.name.startsWith('mesh/'));
}

/** `{classes, description, meshes: Map<objId, mesh>}` of a bundle held in memory. */
export function readBundle(bytes) {
  const { header, payloadStart } = readHeader(bytes);
  const meshes = new Map();
  for (const s of meshSections(header)) {
    const start = payloadStart + s.offset;
    if (start + s.length > bytes.length) throw new BundleError(`model bundle is truncated (section ${s.name})`);
    meshes.set(Number(s.name.slice(5)), decodeMesh(bytes.subarray(start, start + s.length)));
  }
  return { classes: header.classes, description: header.description ?? '', meshes };
}

async function fetchRange(url, start, end) {
  const r = await fetch(url, { headers: { Range: `bytes=${start}-${end - 1}` } });
  if (!r.ok) throw new BundleError(`could not fetch the model (${url}: HTTP ${r.status})`);
  const bytes = new Uint8Array(await r.arrayBuffer());
  // 206: the range; 200: a server without range support sent the whole file.
  return r.status === 206 ? { bytes, offset: start } : { bytes, offset: 0, whole: true };
}

/**
 * The header and meshes of a bundle behind a URL, with HTTP range requests (the networks, most of
 * the file, are downloaded by the SDK; this reads the header and the mesh sections only). Falls
 * back to the whole file where the server ignores ranges.
 */
export async function fetchBundleInfo(url) {
  let first = await fetchRange(url, 0, 64 * 1024);
  if (first.whole) return readBundle(first.bytes);
  const { length } = headerLength(first.bytes);
  if (first.bytes.length < PREFIX + length) first = await fetchRange(url, 0, PREFIX + length);
  if (first.whole) return readBundle(first.bytes);
  const { header, payloadStart } = readHeader(first.bytes);
  const sections = meshSections(header);
  const meshes = new Map();
  if (sections.length > 0) {
    const lo = payloadStart + Math.min(...sections.map((s) => s.offset));
    const hi = payloadStart + Math.max(...sections.map((s) => s.offset + s.length));
    const span = await fetchRange(url, lo, hi);
    if (span.whole) return readBundle(span.bytes);
    for (const s of sections) {
      const at = payloadStart + s.offset - lo;
      meshes.set(Number(s.name.slice(5)), decodeMesh(span.bytes.subarray(at, at + s.length)));
    }
  }
  return { classes: header.classes, description: header.description ?? '', meshes };
}
