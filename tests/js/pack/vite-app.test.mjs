// Runs the Vite app that scripts/test-pack.sh built from the packed tarball: the bundled SDK must
// find its wasm and its worker under Vite's hashed asset names.
import assert from 'node:assert/strict';
import { readFileSync } from 'node:fs';
import { join } from 'node:path';
import { test } from 'node:test';
import { chromium } from 'playwright-core';
import { ensureModel, ROOT } from '../harness.mjs';
import { startServer } from '../server.mjs';

test('the Vite build of a fresh app runs: create (page, worker, threaded worker), cameraProjection, estimatePoses', async (t) => {
  const model = readFileSync(ensureModel());
  const server = await startServer({ mounts: { '/': join(ROOT, '.work/vite-app/dist') }, routes: { '/lm.mfb': () => model }, isolated: true });
  const browser = await chromium.launch({ executablePath: '/usr/bin/chromium', headless: true, args: ['--no-sandbox', '--headless=new', '--enable-unsafe-webgpu', '--disable-background-networking', '--disable-component-update', '--disable-sync', '--no-first-run'] });
  try {
    const page = await browser.newPage();
    const errors = [];
    page.on('pageerror', (e) => errors.push(e.message));
    await page.goto(`${server.origin}/index.html`);
    await page.waitForFunction(() => /^(webgpu|cpu) |: /.test(document.getElementById('out')?.textContent ?? ''), null, { timeout: 120_000 });
    const text = await page.textContent('#out');
    t.diagnostic(`app says: ${text}; fetched ${[...new Set(server.log.map((r) => r.path))].join(' ')}`);
    // Last two: the threaded estimator's pool size and the object it posed (its pool workers
    // start from Vite's worker chunk, with the threaded module under its hashed asset name).
    assert.match(text, /^(webgpu|cpu) true 16 0 2 1$/);
    assert.deepEqual(errors, []);
  } finally {
    await browser.close();
    await server.close();
  }
});
