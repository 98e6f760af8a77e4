// Memory over many frames: 1000 estimatePoses calls on the lite model must leave the Rust heap,
// the wasm memory and the JS heap flat (±5 % after warm-up), and dispose() must give back what
// the estimator held. The curve (sampled every SAMPLE_EVERY calls) is printed as test diagnostics
// and written to tests/artifacts/memory-curve.json.
//
// What is measured: `heapBytesInUse` — bytes the Rust code allocated and has not freed (the wasm
// build's counting global allocator, `MaskedFusion.memoryUsage()`), the exact signal of a leak;
// `wasmMemoryBytes` — the linear memory (it only grows); the JS heap (`performance.memory`, precise,
// after a forced GC).
//
// MF_MEMORY_CALLS overrides the number of calls (default 1000).
import assert from 'node:assert/strict';
import { mkdirSync, writeFileSync } from 'node:fs';
import { join } from 'node:path';
import { after, before, test } from 'node:test';
import { openHarness, ROOT } from './harness.mjs';

const CALLS = Number(process.env.MF_MEMORY_CALLS ?? 1000);
const WARM_UP = 50;
const SAMPLE_EVERY = 50;
const TOLERANCE = 0.05;

let h;
const curves = {};
before(async () => (h = await openHarness({ chromiumArgs: ['--js-flags=--expose-gc', '--enable-precise-memory-info'] })));
after(async () => {
  await h?.close();
  mkdirSync(join(ROOT, 'tests/artifacts'), { recursive: true });
  writeFileSync(join(ROOT, 'tests/artifacts/memory-curve.json'), JSON.stringify(curves, null, 1));
});

/**
 * In the page: `calls` estimates of a one-object frame (caller mask, 2 refiner iterations) on a
 * new estimator made by `create`, memory sampled every `every` calls (the first `warmUp` calls are
 * warm-up); returns the samples and the memory before creation and after dispose().
 */
async function loop(run, { create, calls, warmUp, every }) {
  return run(async ({ create, calls, warmUp, every }) => {
    // A macrotask first (pending finalizers and promise reactions run), then full collections.
    const jsHeap = async () => {
      await new Promise((r) => setTimeout(r, 20));
      globalThis.gc({ type: 'major', execution: 'sync' });
      globalThis.gc({ type: 'major', execution: 'sync' });
      return performance.memory.usedJSHeapSize;
    };
    const make = () => MF.MaskedFusion.create({ model: T.MODEL_URL, ...create });
    const c = await T.canonical([1]);
    const call = (est) => est.estimatePoses(c.rgb, c.depth, c.intrinsics, { masks: c.masks, refineIterations: 2 });
    // One full cycle first: the wasm module, thread-locals and (for WebGPU) the device are
    // allocated once per page and stay; they are not the estimator's.
    const first = await make();
    const reference = T.poses(await call(first));
    await first.dispose();
    const page = async () => (create.worker ? null : await MF.MaskedFusion.memoryUsage());
    const beforeCreate = await page();
    const est = await make();
    const afterCreate = await est.memoryUsage();
    const samples = [];
    let wrong = 0;
    const t0 = performance.now();
    for (let i = 1; i <= calls; i++) {
      const r = await call(est);
      if (JSON.stringify(T.poses(r)) !== JSON.stringify(reference)) wrong++;
      if (i === warmUp || (i > warmUp && i % every === 0) || i === calls) {
        samples.push({ call: i, ms: performance.now() - t0, ...(await est.memoryUsage()), jsHeapBytes: await jsHeap() });
      }
    }
    await est.dispose();
    const afterDispose = await page();
    const usageAfterDispose = await T.errorOf(est.memoryUsage());
    // Create/dispose cycles: the model's memory must be reused, not piled up.
    const cycles = [];
    if (!create.worker) {
      for (let i = 0; i < 5; i++) {
        const e = await make();
        await call(e);
        await e.dispose();
        cycles.push(await page());
      }
    }
    return { samples, wrong, beforeCreate, afterCreate, afterDispose, usageAfterDispose, cycles };
  }, { create, calls, warmUp, every });
}

/** Largest relative deviation of `key` from the first (post-warm-up) sample. */
function drift(samples, key) {
  const base = samples[0][key];
  return Math.max(...samples.map((s) => Math.abs(s[key] - base) / base));
}

function report(t, name, r) {
  curves[name] = r;
  const mib = (b) => (b / 2 ** 20).toFixed(2);
  for (const s of r.samples) {
    t.diagnostic(`${name} call ${s.call}: heap in use ${mib(s.heapBytesInUse)} MiB, wasm memory ${mib(s.wasmMemoryBytes)} MiB, JS heap ${mib(s.jsHeapBytes)} MiB, ${(s.ms / s.call).toFixed(1)} ms/call`);
  }
  for (const key of ['heapBytesInUse', 'wasmMemoryBytes', 'jsHeapBytes']) {
    t.diagnostic(`${name} ${key}: max drift ${(100 * drift(r.samples, key)).toFixed(3)} % after ${WARM_UP} warm-up calls`);
  }
}

function assertFlat(r) {
  assert.equal(r.wrong, 0, `${r.wrong} calls gave other poses than the first`);
  for (const key of ['heapBytesInUse', 'wasmMemoryBytes', 'jsHeapBytes']) {
    const d = drift(r.samples, key);
    assert.ok(d <= TOLERANCE, `${key} drifted ${(100 * d).toFixed(2)} % (> ${100 * TOLERANCE} %): ${r.samples.map((s) => s[key]).join(', ')}`);
  }
}

test(`${CALLS} calls on the CPU backend in the page: flat memory; dispose() gives the model's memory back`, async (t) => {
  const r = await loop(h.run, { create: { backend: 'cpu' }, calls: CALLS, warmUp: WARM_UP, every: SAMPLE_EVERY });
  report(t, 'cpu', r);
  assertFlat(r);
  const model = r.afterCreate.heapBytesInUse - r.beforeCreate.heapBytesInUse;
  t.diagnostic(`cpu: the estimator held ${(model / 2 ** 20).toFixed(2)} MiB; after dispose() ${r.afterDispose.heapBytesInUse - r.beforeCreate.heapBytesInUse} bytes remain`);
  assert.ok(model > 1e6, `creating the estimator allocated only ${model} bytes: is the counter wired?`);
  assert.ok(Math.abs(r.afterDispose.heapBytesInUse - r.beforeCreate.heapBytesInUse) <= 64 * 1024,
    `after dispose() the heap holds ${r.afterDispose.heapBytesInUse} bytes, before create ${r.beforeCreate.heapBytesInUse}`);
  assert.equal(r.usageAfterDispose?.code, 'DISPOSED');
  for (const c of r.cycles) {
    assert.ok(Math.abs(c.heapBytesInUse - r.beforeCreate.heapBytesInUse) <= 64 * 1024, `a create/dispose cycle left ${c.heapBytesInUse - r.beforeCreate.heapBytesInUse} bytes`);
    assert.equal(c.wasmMemoryBytes, r.cycles[0].wasmMemoryBytes, 'create/dispose cycles grew the wasm memory');
  }
});

test('calls in a worker: flat memory of the worker instance', async (t) => {
  const calls = Math.max(WARM_UP + 4 * SAMPLE_EVERY, Math.round(CALLS / 4));
  const r = await loop(h.run, { create: { backend: 'cpu', worker: true }, calls, warmUp: WARM_UP, every: SAMPLE_EVERY });
  report(t, 'worker', r);
  assertFlat(r);
  assert.equal(r.usageAfterDispose?.code, 'DISPOSED');
});
