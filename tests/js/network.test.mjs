// What the SDK fetches: the model URL it is given and its own files, nothing else; the opt-in
// Cache API copy of the model.
import assert from 'node:assert/strict';
import { existsSync } from 'node:fs';
import { join } from 'node:path';
import { after, before, test } from 'node:test';
import { MODEL_PATH, openHarness, ROOT } from './harness.mjs';

let h;
before(async () => {
  h = await openHarness();
  await h.run(() => T.loadFrame()); // the test's own fixtures, fetched before the log is read
});
after(() => h?.close());

test('request log: only the model URL and the package’s own files (page and worker)', async (t) => {
  const serverMark = h.server.log.length;
  const browserMark = h.requests.length;
  await h.run(async () => {
    const c = await T.canonical([1]);
    const opts = { masks: c.masks, refineIterations: 0 };
    for (const worker of [false, true]) {
      const est = await MF.MaskedFusion.create({ model: T.MODEL_URL, backend: 'cpu', worker });
      await est.estimatePoses(c.rgb, c.depth, c.intrinsics, opts);
      await est.dispose();
    }
  });
  const paths = h.server.log.slice(serverMark).map((r) => r.path);
  const urls = h.requests.slice(browserMark);
  t.diagnostic(`fetched: ${[...new Set(paths)].sort().join(' ')}`);
  const foreign = paths.filter((p) => p !== MODEL_PATH && !p.startsWith('/pkg/'));
  assert.deepEqual(foreign, [], 'requests other than the model and pkg/');
  for (const p of paths.filter((p) => p.startsWith('/pkg/'))) assert.ok(existsSync(join(ROOT, p)), `${p} is a file of the package`);
  assert.equal(paths.filter((p) => p === MODEL_PATH).length, 2, 'the model, once per create');
  assert.equal(paths.filter((p) => p === '/pkg/wasm/maskedfusion_bg.wasm').length, 2, 'the wasm, once per thread (page, worker)');
  assert.ok(paths.includes('/pkg/worker.js'));
  const offOrigin = urls.filter((u) => !u.startsWith(h.server.origin) && !u.startsWith('data:'));
  assert.deepEqual(offOrigin, [], 'requests to other origins');
  assert.equal(urls.length, paths.length, 'the browser and the server saw the same requests');
});

test('cache: true keeps the model in the Cache API; clearModelCache() forgets it', async () => {
  const serverMark = h.server.log.length;
  const r = await h.run(async () => {
    const plain = await MF.MaskedFusion.create({ model: T.MODEL_URL, backend: 'cpu' });
    await plain.dispose();
    const storedWithoutOptIn = await caches.has(MF.MODEL_CACHE);
    const downloads = [];
    for (let i = 0; i < 2; i++) {
      const events = [];
      const est = await MF.MaskedFusion.create({ model: T.MODEL_URL, backend: 'cpu', cache: true, onProgress: (p) => p.phase === 'download' && events.push(p) });
      downloads.push(events.at(-1));
      await est.dispose();
    }
    const cleared = await MF.clearModelCache();
    const again = await MF.MaskedFusion.create({ model: T.MODEL_URL, backend: 'cpu', cache: true });
    await again.dispose();
    await MF.clearModelCache();
    return { storedWithoutOptIn, downloads, cleared };
  });
  const modelFetches = h.server.log.slice(serverMark).filter((x) => x.path === MODEL_PATH).length;
  assert.equal(r.storedWithoutOptIn, false, 'nothing is cached without cache: true');
  assert.equal(modelFetches, 3, 'plain create, first cached create, create after clearModelCache (the second came from the cache)');
  assert.deepEqual(r.downloads[1], r.downloads[0], 'a cached model still reports its download progress');
  assert.equal(r.cleared, true);
});
