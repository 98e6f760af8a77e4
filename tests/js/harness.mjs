// Shared set-up of the browser tests: the test model, the static server, headless Chromium
// (playwright-core, Debian's /usr/bin/chromium, SwiftShader WebGPU) and the test page.
import { execFileSync } from 'node:child_process';
import { existsSync, mkdirSync } from 'node:fs';
import { homedir } from 'node:os';
import { join, resolve } from 'node:path';
import { chromium } from 'playwright-core';
import { decodePng } from './png.mjs';
import { startServer } from './server.mjs';

export const ROOT = resolve(import.meta.dirname, '../..');
const WORK = join(ROOT, '.work');
const SAMPLE = join(ROOT, 'samples/lmo-000003');
export const MODEL_PATH = '/models/lite.mfb';

const CHROMIUM_ARGS = [
  '--no-sandbox',
  '--headless=new',
  '--enable-unsafe-webgpu',
  '--disable-background-networking',
  '--disable-component-update',
  '--disable-sync',
  '--no-first-run',
  '--disable-dev-shm-usage',
];

/**
 * The untrained lite test model (8 LineMOD objects), written by the native CLI into the
 * git-ignored `.work/models/`; `scripts/test-js.sh` regenerates it each run.
 */
export function ensureModel() {
  const out = join(WORK, 'models/lite.mfb');
  if (existsSync(out)) return out;
  const targetDir = process.env.CARGO_TARGET_DIR ?? join(homedir(), '.cache/maskedfusion/target');
  const cli = join(targetDir, 'release/maskedfusion');
  if (!existsSync(cli)) throw new Error(`${cli} is missing: build it with cargo build --release`);
  mkdirSync(join(WORK, 'models'), { recursive: true });
  const objects = process.env.MF_OBJECTS ?? resolve(ROOT, '../shared/objects/lm');
  execFileSync(cli, ['init-bundle', '--objects', objects, '--out', out], { stdio: 'ignore' });
  return out;
}

let fixtures;
/** The sample frame, decoded here (browsers cannot decode 16-bit PNGs losslessly). */
function fixtureRoutes() {
  if (!fixtures) {
    const rgb = decodePng(join(SAMPLE, 'rgb.png'));
    const depth = decodePng(join(SAMPLE, 'depth.png'));
    const label = decodePng(join(SAMPLE, 'label.png'));
    const depthBytes = Buffer.alloc(depth.data.length * 2);
    depth.data.forEach((v, i) => depthBytes.writeUInt16LE(v, 2 * i));
    fixtures = {
      '/fixtures/rgb.bin': Buffer.from(rgb.data),
      '/fixtures/depth.bin': depthBytes,
      '/fixtures/label.bin': Buffer.from(label.data),
    };
  }
  return Object.fromEntries(Object.entries(fixtures).map(([k, v]) => [k, () => v]));
}

/**
 * Starts the server and Chromium and opens the test page. `hideWebGpu` removes `navigator.gpu`
 * before any script runs (a browser without WebGPU); `chromiumArgs` are added to the defaults;
 * `isolated` serves everything with COOP/COEP, making the page cross-origin isolated.
 */
export async function openHarness({ hideWebGpu = false, chromiumArgs = [], isolated = false } = {}) {
  ensureModel();
  const server = await startServer({
    mounts: {
      '/pkg/': join(ROOT, 'pkg'),
      '/test/': join(ROOT, 'tests/js/page'),
      '/models/': join(WORK, 'models'),
      '/samples/': join(ROOT, 'samples'),
    },
    routes: fixtureRoutes(),
    isolated,
  });
  const browser = await chromium.launch({ executablePath: '/usr/bin/chromium', args: [...CHROMIUM_ARGS, ...chromiumArgs], headless: true });
  const context = await browser.newContext();
  /** Every URL the browser asked for (page and workers), as Playwright saw it. */
  const requests = [];
  context.on('request', (r) => requests.push(r.url()));
  const console_ = [];
  const page = await context.newPage();
  page.on('console', (m) => console_.push(`${m.type()}: ${m.text()}`));
  page.on('pageerror', (e) => console_.push(`pageerror: ${e.message}`));
  if (hideWebGpu) {
    await page.addInitScript(() => Object.defineProperty(Navigator.prototype, 'gpu', { get: () => undefined, configurable: true }));
  }
  await page.goto(`${server.origin}/test/index.html`);
  await page.waitForFunction(() => window.T !== undefined, null, { timeout: 60_000 });
  return {
    page,
    server,
    requests,
    console: console_,
    /** Runs `fn(arg)` in the page (where `window.MF` is the SDK and `window.T` the helpers). */
    run: (fn, arg) => page.evaluate(fn, arg),
    async close() {
      await browser.close();
      await server.close();
    },
  };
}

/** `|a − b| ≤ tol` element-wise. */
export function near(a, b, tol) {
  return a.length === b.length && a.every((v, i) => Math.abs(v - b[i]) <= tol);
}
