// MaskedFusion.create: backends, progress, model sources and their failures.
import assert from 'node:assert/strict';
import { statSync } from 'node:fs';
import { join } from 'node:path';
import { after, before, test } from 'node:test';
import { assertError, MODEL_IDS } from './checks.mjs';
import { openHarness, ROOT } from './harness.mjs';

let h;
before(async () => (h = await openHarness()));
after(() => h?.close());

test('cpu: create from a URL reports backend, classes and download/compile/init progress', async () => {
  const r = await h.run(async () => {
    const events = [];
    const est = await MF.MaskedFusion.create({ model: T.MODEL_URL, backend: 'cpu', onProgress: (p) => events.push({ ...p }) });
    const out = { backend: est.backend, fallbackReason: est.fallbackReason, inWorker: est.inWorker, classes: est.classes(), hasSegmentation: est.hasSegmentation, events };
    await est.dispose();
    return out;
  });
  assert.equal(r.backend, 'cpu');
  assert.equal(r.fallbackReason, undefined);
  assert.equal(r.inWorker, false);
  assert.deepEqual(r.classes.map((c) => c.objId), MODEL_IDS);
  for (const c of r.classes) {
    assert.equal(typeof c.name, 'string');
    assert.ok(c.diameter > 0.05 && c.diameter < 0.5, `diameter of ${c.name} in metres`);
    assert.equal(typeof c.symmetric, 'boolean');
  }
  const modelSize = statSync(join(ROOT, '.work/models/lite.mfb')).size;
  const wasmSize = statSync(join(ROOT, 'pkg/wasm/maskedfusion_bg.wasm')).size;
  const byPhase = (phase) => r.events.filter((e) => e.phase === phase);
  assert.deepEqual([...new Set(r.events.map((e) => e.phase))].sort(), ['compile', 'download', 'init']);
  for (const [phase, size] of [['download', modelSize], ['compile', wasmSize]]) {
    const ev = byPhase(phase);
    assert.ok(ev.length >= 2, `${phase}: streamed in several events (got ${ev.length})`);
    ev.forEach((e, i) => i > 0 && assert.ok(e.loaded >= ev[i - 1].loaded, `${phase}: loaded never decreases`));
    assert.deepEqual(ev.at(-1), { phase, loaded: size, total: size }, `${phase}: ends at the full size`);
  }
  assert.deepEqual(r.events.slice(-2), [{ phase: 'init', loaded: 0, total: 1 }, { phase: 'init', loaded: 1, total: 1 }]);
});

test('create from an ArrayBuffer and from a Uint8Array', async () => {
  const r = await h.run(async () => {
    const bytes = await T.modelBytes();
    const a = await MF.MaskedFusion.create({ model: bytes.buffer, backend: 'cpu' });
    const b = await MF.MaskedFusion.create({ model: bytes, backend: 'cpu' });
    const out = [a.classes().length, b.classes().length, bytes.byteLength > 0];
    await Promise.all([a.dispose(), b.dispose()]);
    return out;
  });
  assert.deepEqual(r, [8, 8, true]);
});

test("'auto' and 'webgpu' run on WebGPU (SwiftShader here)", async () => {
  const r = await h.run(async () => {
    const adapter = await navigator.gpu?.requestAdapter();
    const auto = await MF.MaskedFusion.create({ model: T.MODEL_URL, backend: 'auto' });
    const gpu = await MF.MaskedFusion.create({ model: T.MODEL_URL, backend: 'webgpu' });
    const out = { adapter: adapter?.info?.architecture ?? null, auto: [auto.backend, auto.fallbackReason ?? null], webgpu: [gpu.backend, gpu.fallbackReason ?? null] };
    await Promise.all([auto.dispose(), gpu.dispose()]);
    return out;
  });
  assert.ok(r.adapter !== null, 'this Chromium exposes a WebGPU adapter');
  assert.deepEqual(r.auto, ['webgpu', null]);
  assert.deepEqual(r.webgpu, ['webgpu', null]);
});

test('foreign, truncated and empty model bytes reject with INVALID_WEIGHTS', async () => {
  const r = await h.run(async () => {
    const bytes = await T.modelBytes();
    const png = new Uint8Array(await (await fetch('/samples/lmo-000003/rgb.png')).arrayBuffer());
    const flipped = bytes.slice();
    flipped[flipped.length - 100] ^= 0xff; // payload corruption: the checksum must catch it
    const cases = {
      png,
      truncatedHalf: bytes.slice(0, bytes.length >> 1),
      truncatedHeader: bytes.slice(0, 40),
      corrupted: flipped,
      empty: new Uint8Array(0),
      zeros: new Uint8Array(4096),
    };
    const out = {};
    for (const [name, model] of Object.entries(cases)) out[name] = await T.errorOf(MF.MaskedFusion.create({ model, backend: 'cpu' }));
    return out;
  });
  for (const [name, err] of Object.entries(r)) assertError(err, 'INVALID_WEIGHTS', name);
});

test('a backend name other than auto/webgpu/cpu rejects with INVALID_ARGUMENT', async () => {
  const r = await h.run(async () => ({
    gpu: await T.errorOf(MF.MaskedFusion.create({ model: T.MODEL_URL, backend: 'gpu' })),
    WebGPU: await T.errorOf(MF.MaskedFusion.create({ model: T.MODEL_URL, backend: 'WebGPU' })),
    noModel: await T.errorOf(MF.MaskedFusion.create({ backend: 'cpu' })),
    badModel: await T.errorOf(MF.MaskedFusion.create({ model: 42, backend: 'cpu' })),
  }));
  for (const [name, err] of Object.entries(r)) assertError(err, 'INVALID_ARGUMENT', name);
});

// model: 'default' (with and without a default model in the build): default-model.test.mjs.

test('a model URL that does not exist rejects with NETWORK', async () => {
  const r = await h.run(() => T.errorOf(MF.MaskedFusion.create({ model: '/models/missing.mfb', backend: 'cpu' })));
  assertError(r, 'NETWORK');
  assert.match(r.message, /404/);
});
