// No surprise network (issue #8): a fresh page that has loaded nothing but an empty document
// imports the SDK, creates an estimator from a model URL and estimates; Playwright's
// `page.on('request')` (and the context's, which also sees workers) records every request. Only
// the given model URL — exactly that URL, once — and the package's own files may appear: its JS
// modules and its wasm (once per thread), all from the page's origin, nothing cached around the
// server's log. In-thread on the CPU, on WebGPU ('auto'), and in a worker.
import assert from 'node:assert/strict';
import { existsSync } from 'node:fs';
import { join } from 'node:path';
import { after, before, test } from 'node:test';
import { MODEL_PATH, openHarness, ROOT } from './harness.mjs';

let h;
before(async () => (h = await openHarness()));
after(() => h?.close());

/** The SDK, a model URL, one estimate, in a page that had loaded only `blank.html` and the frame. */
async function recordRun({ backend, worker, estimate = true }) {
  const page = await h.page.context().newPage();
  const pageRequests = [];
  const contextRequests = [];
  const onContext = (r) => contextRequests.push(r.url());
  page.on('request', (r) => pageRequests.push(r.url()));
  h.page.context().on('request', onContext);
  try {
    await page.goto(`${h.server.origin}/test/blank.html`);
    // The frame comes in before the window opens: the test's fixtures are not the SDK's requests.
    await page.evaluate(async () => {
      const bytes = async (url) => new Uint8Array(await (await fetch(url)).arrayBuffer());
      const [rgb, depth, labels] = await Promise.all(['/fixtures/rgb.bin', '/fixtures/depth.bin', '/fixtures/label.bin'].map(bytes));
      window.frame = { rgb, depth: new Uint16Array(depth.buffer), mask: labels.map((v) => (v === 1 ? 1 : 0)) };
    });
    const marks = { page: pageRequests.length, context: contextRequests.length, server: h.server.log.length };
    // A query string makes the model URL unique: the SDK must fetch exactly what it is given.
    const modelUrl = `${h.server.origin}${MODEL_PATH}?run=${backend}-${worker}`;
    const result = await page.evaluate(
      async ({ modelUrl, backend, worker, estimate }) => {
        const MF = await import('/pkg/index.js');
        const est = await MF.MaskedFusion.create({ model: modelUrl, backend, worker });
        const [w, h] = [640, 480];
        const res = !estimate ? { objects: [] } : await est.estimatePoses(
          { data: frame.rgb, width: w, height: h, channels: 3 },
          { data: frame.depth, width: w, height: h, scale: 0.001 },
          { fx: 572.4114, fy: 573.57043, cx: 325.2611, cy: 242.04899 },
          { masks: [{ classId: 1, data: frame.mask, width: w, height: h }], refineIterations: 0 },
        );
        const out = { backend: est.backend, inWorker: est.inWorker, objects: res.objects.length };
        await est.dispose();
        return out;
      },
      { modelUrl, backend, worker, estimate },
    );
    // Let late requests (none expected) arrive before reading the logs.
    await page.waitForTimeout(500);
    return {
      modelUrl,
      result,
      before: pageRequests.slice(0, marks.page),
      page: pageRequests.slice(marks.page),
      context: contextRequests.slice(marks.context),
      server: h.server.log.slice(marks.server).map((r) => r.path),
    };
  } finally {
    h.page.context().off('request', onContext);
    await page.close();
  }
}

function checkRequests(t, r, { wasmFetches }) {
  const origin = h.server.origin;
  t.diagnostic(`requested: ${[...new Set(r.context)].map((u) => u.replace(origin, '')).sort().join(' ')}`);
  assert.deepEqual(r.before.map((u) => u.replace(origin, '')), ['/test/blank.html', '/fixtures/rgb.bin', '/fixtures/depth.bin', '/fixtures/label.bin'], 'before the window: the page and the frame only');
  // Every request the page (or its worker) made: the model URL, or a file of the package.
  for (const url of r.context) {
    if (url === r.modelUrl) continue;
    assert.ok(url.startsWith(`${origin}/pkg/`), `a request outside the package and the model: ${url}`);
    const path = new URL(url).pathname;
    assert.equal(new URL(url).search, '', `${url}: the package's files are requested without a query`);
    assert.ok(existsSync(join(ROOT, path)), `${path} is not a file of the package`);
  }
  assert.equal(r.context.filter((u) => u === r.modelUrl).length, 1, 'the model URL, exactly as given, once');
  assert.equal(r.context.filter((u) => u.includes(MODEL_PATH) && u !== r.modelUrl).length, 0, 'no other form of the model URL');
  assert.equal(r.context.filter((u) => u === `${origin}/pkg/wasm/maskedfusion_bg.wasm`).length, wasmFetches, 'the wasm module, once per thread');
  assert.ok(r.context.includes(`${origin}/pkg/index.js`), 'the SDK entry module');
  // The page-level events see the page's own requests; the server saw nothing else.
  for (const url of r.page) assert.ok(r.context.includes(url), `${url}: seen by the page, not the context`);
  assert.deepEqual([...r.server].sort(), r.context.map((u) => new URL(u).pathname).sort(), 'the server and the browser saw the same requests');
}

test('cpu in the page: only the model URL and the package’s files', async (t) => {
  const r = await recordRun({ backend: 'cpu', worker: false });
  assert.deepEqual(r.result, { backend: 'cpu', inWorker: false, objects: 1 });
  checkRequests(t, r, { wasmFetches: 1 });
  assert.deepEqual(r.page, r.context, 'in-thread: the page saw every request');
});

// Creation only: the first WebGPU estimate compiles shaders for a minute on SwiftShader, and the
// estimate path fetches nothing whatever the backend (the cpu runs check it).
test("'auto' (WebGPU here) in the page: creating the estimator fetches only the model URL and the package’s files", async (t) => {
  const r = await recordRun({ backend: 'auto', worker: false, estimate: false });
  assert.deepEqual(r.result, { backend: 'webgpu', inWorker: false, objects: 0 });
  checkRequests(t, r, { wasmFetches: 1 });
  assert.deepEqual(r.page, r.context, 'in-thread: the page saw every request');
});

test('cpu in a worker: only the model URL and the package’s files (the worker’s included)', async (t) => {
  const r = await recordRun({ backend: 'cpu', worker: true });
  assert.deepEqual(r.result, { backend: 'cpu', inWorker: true, objects: 1 });
  checkRequests(t, r, { wasmFetches: 1 });
  assert.ok(r.context.includes(`${h.server.origin}/pkg/worker.js`), 'the worker module');
});
