// Set-up of the demo page's browser tests: the untrained test bundle, the demo server (with the
// git-ignored .work/ mounted at /test-models/), headless Chromium through playwright-core, and
// helpers (label-image IoU, synthetic drops, screenshots under tests/artifacts/page/).
import { execFileSync } from 'node:child_process';
import { existsSync, mkdirSync, readFileSync, statSync } from 'node:fs';
import { homedir } from 'node:os';
import { join, resolve } from 'node:path';
import { chromium } from 'playwright-core';
import { defaultMounts, ROOT, startDemoServer } from '../../scripts/demo.mjs';

export { ROOT };
export const SAMPLE = join(ROOT, 'samples/lmo-000003');
export const ARTIFACTS = join(ROOT, 'tests/artifacts/page');
/** The untrained lite bundle (8 LM-O objects), written by the native CLI. */
export const UNTRAINED_PATH = join(ROOT, '.work/lite-random.mfb');
export const UNTRAINED_URL = '/test-models/lite-random.mfb';
/** The model of the estimated-pose checks: MF_PAGE_MODEL (a URL on the test server, or a file path), default the untrained bundle. */
export const EXPECTED_OBJECTS = ['ape', 'can', 'cat', 'driller', 'duck', 'eggbox', 'glue', 'holepuncher'];

const CHROMIUM_ARGS = ['--no-sandbox', '--headless=new', '--enable-unsafe-webgpu', '--disable-background-networking', '--disable-component-update', '--disable-sync', '--no-first-run'];

/** Writes the untrained bundle when it is missing or older than the CLI that writes it. */
export function ensureUntrainedBundle() {
  const targetDir = process.env.CARGO_TARGET_DIR ?? join(homedir(), '.cache/maskedfusion/target');
  const cli = join(targetDir, 'release/maskedfusion');
  const fresh = existsSync(UNTRAINED_PATH) && (!existsSync(cli) || statSync(UNTRAINED_PATH).mtimeMs >= statSync(cli).mtimeMs);
  if (fresh) return UNTRAINED_PATH;
  if (!existsSync(cli)) throw new Error(`${cli} is missing: build it with cargo build --release (it writes the test bundle)`);
  mkdirSync(join(ROOT, '.work'), { recursive: true });
  const objects = process.env.MF_OBJECTS ?? resolve(ROOT, '../shared/objects/lm');
  execFileSync(cli, ['init-bundle', '--objects', objects, '--out', UNTRAINED_PATH], { stdio: 'ignore' });
  return UNTRAINED_PATH;
}

/**
 * The model for the estimated-pose IoU check: `{url, untrained, description}`. MF_PAGE_MODEL may
 * be a URL path on the test server (/test-models/… = .work/…) or a file, which is then served
 * at /extra-model/<name>.
 */
export function estimateModel() {
  const v = process.env.MF_PAGE_MODEL;
  let url = UNTRAINED_URL;
  let path = UNTRAINED_PATH;
  if (v) {
    if (v.startsWith('/test-models/')) {
      url = v;
      path = join(ROOT, '.work', v.slice('/test-models/'.length));
    } else {
      path = resolve(v);
      url = `/extra-model/${path.split('/').pop()}`;
    }
  }
  const description = bundleDescription(path);
  return { url, path, description, untrained: path === UNTRAINED_PATH || /untrained/i.test(description) };
}

function bundleDescription(path) {
  const b = readFileSync(path);
  if (b.subarray(0, 8).toString('latin1') !== 'MFBUNDLE') throw new Error(`${path} is not a .mfb bundle`);
  const len = b.readUInt32LE(12);
  return JSON.parse(b.subarray(16, 16 + len).toString('utf8')).description ?? '';
}

/** Starts the server and Chromium. */
export async function startSuite() {
  ensureUntrainedBundle();
  const mounts = { ...defaultMounts(), '/test-models/': join(ROOT, '.work') };
  const extra = process.env.MF_PAGE_MODEL && !process.env.MF_PAGE_MODEL.startsWith('/test-models/') ? resolve(process.env.MF_PAGE_MODEL) : null;
  if (extra) mounts['/extra-model/'] = resolve(extra, '..');
  const srv = await startDemoServer({ port: 0, mounts });
  const browser = await chromium.launch({ executablePath: '/usr/bin/chromium', args: CHROMIUM_ARGS, headless: true });
  mkdirSync(ARTIFACTS, { recursive: true });
  let noGpuBrowser;
  return {
    server: srv,
    browser,
    /**
     * Opens the page with `query` (e.g. '?model=…') at a desktop viewport and waits for the app to
     * start. `webgpu: false` uses a second Chromium without --enable-unsafe-webgpu (navigator.gpu
     * exists there but has no adapter, in the page and in workers alike).
     */
    async open(query = '', { viewport = { width: 1440, height: 1000 }, webgpu = true } = {}) {
      if (!webgpu) noGpuBrowser ??= await chromium.launch({ executablePath: '/usr/bin/chromium', args: CHROMIUM_ARGS.filter((a) => a !== '--enable-unsafe-webgpu'), headless: true });
      const context = await (webgpu ? browser : noGpuBrowser).newContext({ viewport, deviceScaleFactor: 1 });
      const page = await context.newPage();
      const log = [];
      page.on('console', (m) => log.push(`${m.type()}: ${m.text()}`));
      page.on('pageerror', (e) => log.push(`pageerror: ${e.message}`));
      const t0 = Date.now();
      await page.goto(`${srv.origin}/${query}`);
      await page.waitForFunction(() => window.mfDemo && !document.body.dataset.busy.includes('init'), null, { timeout: 60_000 });
      const openMs = Date.now() - t0;
      return { page, log, openMs, close: () => context.close() };
    },
    async close() {
      await noGpuBrowser?.close();
      await browser.close();
      await srv.close();
    },
  };
}

/** Waits until the page has no work in flight (model load, files, estimate). */
export async function idle(page, timeout = 600_000) {
  await page.waitForFunction(() => document.body.dataset.busy === '', null, { timeout, polling: 100 });
}

/** Waits for the model to be ready (or to have failed); returns the page's snapshot. */
export async function modelSettled(page, timeout = 300_000) {
  await page.waitForFunction(() => ['ready', 'missing', 'error'].includes(window.mfDemo.state.modelStatus) && !window.mfDemo.state.busy.has('model'), null, { timeout, polling: 100 });
  return page.evaluate(() => window.mfDemo.snapshot());
}

export async function screenshot(page, name, options = {}) {
  const path = join(ARTIFACTS, `${name}.png`);
  await page.screenshot({ path, ...options });
  return path;
}

/** The banner's `{visible, code, text}`. */
export function banner(page) {
  return page.evaluate(() => ({
    visible: !document.getElementById('error-banner').hidden,
    code: document.getElementById('error-code').textContent,
    text: document.getElementById('error-text').textContent,
  }));
}

/**
 * Drops files (`[{name, url | base64, type}]`) on `selector` through a synthetic DataTransfer:
 * File objects made in the page from fetched bytes, then dragenter / dragover / drop.
 */
export async function dropFiles(page, selector, files) {
  await page.evaluate(
    async ({ selector, files }) => {
      const dt = new DataTransfer();
      for (const f of files) {
        const bytes = f.url ? new Uint8Array(await (await fetch(f.url)).arrayBuffer()) : Uint8Array.from(atob(f.base64), (c) => c.charCodeAt(0));
        dt.items.add(new File([bytes], f.name, { type: f.type ?? '' }));
      }
      const target = document.querySelector(selector);
      for (const type of ['dragenter', 'dragover', 'drop']) {
        target.dispatchEvent(new DragEvent(type, { dataTransfer: dt, bubbles: true, cancelable: true }));
      }
    },
    { selector, files },
  );
}

/** Per-object IoU between a rendered id image and a label image (same size, 0 = background). */
export function silhouetteIoU(ids, labels, objIds) {
  const out = {};
  for (const id of objIds) {
    let inter = 0;
    let union = 0;
    for (let i = 0; i < labels.length; i++) {
      const a = ids[i] === id;
      const b = labels[i] === id;
      if (a && b) inter++;
      if (a || b) union++;
    }
    out[id] = union === 0 ? 0 : inter / union;
  }
  return out;
}

/** The page's id render: `{width, height, ids: Uint8Array}`. */
export async function renderedIds(page) {
  const r = await page.evaluate(() => window.mfDemo.renderIds());
  if (!r) throw new Error('the page has no projection yet (no model or no intrinsics)');
  return { width: r.width, height: r.height, ids: Uint8Array.from(Buffer.from(r.ids, 'base64')) };
}
