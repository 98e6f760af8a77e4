// The page's PNG decoder (www/js/png.js), in Node: every filter type, bit depth and colour type
// against images encoded here, and the bundled sample's depth and label images against Node's zlib.
import assert from 'node:assert/strict';
import { readFileSync } from 'node:fs';
import { join } from 'node:path';
import { test } from 'node:test';
import { decodePng, PngError, readPngHeader, toRgba } from '../../www/js/png.js';
import { parseGtPoses, parseIntrinsics, toGl } from '../../www/js/parse.js';
import { readBundle } from '../../www/js/bundle.js';
import { decodePngNode, encodePng } from './png-node.mjs';

const ROOT = join(import.meta.dirname, '../..');
const SAMPLE = join(ROOT, 'samples/lmo-000003');

function pseudoRandom(n, max, seed = 1) {
  let s = seed;
  return Array.from({ length: n }, () => {
    s = (s * 1103515245 + 12345) >>> 0;
    return (s >>> 8) % (max + 1);
  });
}

test('PNG decoder: all five filters, every bit depth and colour type, multiple IDAT chunks', async () => {
  const cases = [
    { colorType: 0, bitDepth: 16 },
    { colorType: 0, bitDepth: 8 },
    { colorType: 0, bitDepth: 4 },
    { colorType: 0, bitDepth: 2 },
    { colorType: 0, bitDepth: 1 },
    { colorType: 2, bitDepth: 8 },
    { colorType: 2, bitDepth: 16 },
    { colorType: 4, bitDepth: 8 },
    { colorType: 6, bitDepth: 8 },
    { colorType: 6, bitDepth: 16 },
    { colorType: 3, bitDepth: 8 },
    { colorType: 3, bitDepth: 2 },
  ];
  const channels = { 0: 1, 2: 3, 3: 1, 4: 2, 6: 4 };
  for (const [i, c] of cases.entries()) {
    const width = 13;
    const height = 11; // 11 rows: every filter type at least twice
    const max = c.colorType === 3 ? 3 : (1 << c.bitDepth) - 1;
    const samples = pseudoRandom(width * height * channels[c.colorType], max, i + 7);
    const palette = c.colorType === 3 ? [10, 20, 30, 40, 50, 60, 70, 80, 90, 100, 110, 120] : undefined;
    const png = await decodePng(encodePng({ width, height, ...c, samples, palette }));
    assert.equal(png.width, width);
    assert.equal(png.height, height);
    assert.equal(png.bitDepth, c.bitDepth);
    assert.deepEqual([...png.data], samples, `colour type ${c.colorType}, ${c.bitDepth} bits`);
    assert.equal(png.data instanceof Uint16Array, c.bitDepth === 16);
    const rgba = toRgba(png);
    assert.equal(rgba.length, width * height * 4);
    if (c.colorType === 3) assert.deepEqual([...rgba.subarray(0, 3)], palette.slice(3 * samples[0], 3 * samples[0] + 3));
  }
});

test('PNG decoder: the sample depth (16-bit) and label images match an independent zlib decode', async () => {
  for (const name of ['depth.png', 'label.png', 'rgb.png']) {
    const bytes = readFileSync(join(SAMPLE, name));
    const ours = await decodePng(bytes);
    const ref = decodePngNode(bytes);
    assert.equal(ours.width, 640);
    assert.equal(ours.height, 480);
    assert.equal(ours.bitDepth, ref.bitDepth, name);
    assert.deepEqual(ours.data, ref.data, name);
  }
  const depth = await decodePng(readFileSync(join(SAMPLE, 'depth.png')));
  const valid = depth.data.filter((v) => v > 0);
  assert.ok(valid.length > 10_000, 'depth has readings');
  assert.ok(Math.min(...valid) > 800 && Math.max(...valid) < 1400, 'depth is in millimetres (objects at about 1 m)');
  const labels = await decodePng(readFileSync(join(SAMPLE, 'label.png')));
  assert.deepEqual([...new Set(labels.data)].sort((a, b) => a - b), [0, 1, 5, 6, 8, 9, 10, 11, 12]);
});

test('PNG decoder: foreign, truncated and interlaced files are PngErrors with a code', async () => {
  await assert.rejects(decodePng(new TextEncoder().encode('hello, not an image')), (e) => e instanceof PngError && e.code === 'NOT_PNG');
  const good = encodePng({ width: 4, height: 4, samples: new Array(16).fill(9) });
  await assert.rejects(decodePng(good.subarray(0, good.length - 20)), (e) => e instanceof PngError && e.code === 'BAD_PNG');
  const interlaced = Buffer.from(good);
  interlaced[28] = 1;
  assert.equal(readPngHeader(interlaced).interlaced, true);
  await assert.rejects(decodePng(interlaced), (e) => e.code === 'INTERLACED_PNG');
});

test('intrinsics JSON: {fx..}, {cam_K}, {K: 3×3}, BOP scene_camera.json (matching id or first), errors', () => {
  const K = [572.4114, 0, 325.2611, 0, 573.57043, 242.04899, 0, 0, 1];
  const k = { fx: 572.4114, fy: 573.57043, cx: 325.2611, cy: 242.04899 };
  assert.deepEqual(parseIntrinsics(k), k);
  assert.deepEqual(parseIntrinsics(JSON.parse(readFileSync(join(SAMPLE, 'camera.json'), 'utf8'))), { ...k, depthScale: 0.001 });
  assert.deepEqual(parseIntrinsics({ K: [K.slice(0, 3), K.slice(3, 6), K.slice(6)] }), k);
  const scene = { 7: { cam_K: K.map((v, i) => (i === 0 ? 600 : v)), depth_scale: 0.1 }, 3: { cam_K: K, depth_scale: 1 } };
  assert.deepEqual(parseIntrinsics(scene, 3), { ...k, depthScale: 0.001, entry: 3 });
  assert.equal(parseIntrinsics(scene, 99).entry, 3, 'no match: the first entry by id');
  assert.equal(parseIntrinsics(scene, 7).fx, 600);
  assert.equal(parseIntrinsics(scene, 7).depthScale, 0.0001);
  assert.throws(() => parseIntrinsics({ cam_K: [1, 2, 3] }), (e) => e.code === 'INVALID_INTRINSICS');
  assert.throws(() => parseIntrinsics({ hello: 1 }), (e) => e.code === 'INVALID_INTRINSICS');
});

test('ground-truth poses: BOP lists and scene_gt.json, mm → m, GL matrix = diag(1,−1,−1,1)·[R t]', () => {
  const list = JSON.parse(readFileSync(join(SAMPLE, 'scene_gt.json'), 'utf8'));
  const poses = parseGtPoses(list);
  assert.equal(poses.length, 8);
  const p = poses[0];
  assert.equal(p.classId, 1);
  assert.ok(Math.abs(p.translation[2] - 1.11283112737) < 1e-12);
  // Column-major: element (row r, column c) at 4c + r.
  assert.equal(p.modelMatrix[4 * 1 + 0], list[0].cam_R_m2c[1]);
  assert.equal(p.modelMatrix[4 * 3 + 2], p.translation[2]);
  assert.equal(p.glModelMatrix[4 * 3 + 2], -p.translation[2]);
  assert.equal(p.glModelMatrix[4 * 0 + 1], -list[0].cam_R_m2c[3]);
  assert.deepEqual(toGl(toGl(p.modelMatrix)), p.modelMatrix);
  assert.equal(parseGtPoses({ 3: list, 4: [] }, 3).length, 8);
  assert.throws(() => parseGtPoses([{ obj_id: 1 }]), (e) => e.code === 'INVALID_POSES');
});

test('bundle reader: header, classes and the display meshes of the untrained test bundle', async () => {
  const { ensureUntrainedBundle } = await import('./harness.mjs');
  const b = readBundle(new Uint8Array(readFileSync(ensureUntrainedBundle())));
  assert.deepEqual(b.classes.map((c) => c.obj_id), [1, 5, 6, 8, 9, 10, 11, 12]);
  assert.deepEqual([...b.meshes.keys()], [1, 5, 6, 8, 9, 10, 11, 12]);
  for (const [id, m] of b.meshes) {
    assert.ok(m.indices.length > 0 && m.indices.length % 3 === 0, `mesh ${id} has faces`);
    const xs = m.positions.filter((_, i) => i % 3 === 0);
    const extent = Math.max(...xs) - Math.min(...xs);
    assert.ok(extent > 0.02 && extent < 0.4, `mesh ${id} is in metres (x extent ${extent})`);
  }
  assert.throws(() => readBundle(new TextEncoder().encode('definitely not a bundle')), (e) => e.code === 'INVALID_BUNDLE');
});
