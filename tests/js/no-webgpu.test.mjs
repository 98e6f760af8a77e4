// A browser without WebGPU (navigator.gpu removed before any script runs).
import assert from 'node:assert/strict';
import { after, before, test } from 'node:test';
import { assertError } from './checks.mjs';
import { openHarness } from './harness.mjs';

let h;
before(async () => (h = await openHarness({ hideWebGpu: true })));
after(() => h?.close());

test("'webgpu' rejects with BACKEND_UNAVAILABLE, never falling back silently", async () => {
  const r = await h.run(async () => ({
    gpu: navigator.gpu ?? null,
    err: await T.errorOf(MF.MaskedFusion.create({ model: T.MODEL_URL, backend: 'webgpu' })),
  }));
  assert.equal(r.gpu, null);
  assertError(r.err, 'BACKEND_UNAVAILABLE');
});

test("'auto' falls back to the CPU and says why in fallbackReason", async () => {
  const r = await h.run(async () => {
    const est = await MF.MaskedFusion.create({ model: T.MODEL_URL, backend: 'auto' });
    const out = [est.backend, est.fallbackReason];
    await est.dispose();
    return out;
  });
  assert.equal(r[0], 'cpu');
  assert.match(r[1], /navigator\.gpu/);
});
