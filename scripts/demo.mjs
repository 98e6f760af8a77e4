#!/usr/bin/env node
// `npm start`: builds the SDK into pkg/ when it is missing or older than its sources (npm run
// build), then serves the demo page on http://127.0.0.1:PORT/ (localhost only):
//   /                www/ (the page)
//   /pkg/            the SDK build
//   /samples/        the bundled sample frames
//   /models/         models/ (shipped weights, if any)
//   /vendor/three/   three.js from node_modules (build/ and examples/jsm/ only)
// Options: --port N (default $PORT or 8080; the next free port is used if taken), --no-build,
// --build-only (build if stale, then exit). GET/HEAD only, single byte ranges (the page reads a
// bundle's mesh sections with Range requests), no directory listings.
import { spawnSync } from 'node:child_process';
import { createReadStream, existsSync, readdirSync, statSync } from 'node:fs';
import { createServer } from 'node:http';
import { extname, join, normalize, resolve, sep } from 'node:path';
import { pathToFileURL } from 'node:url';

export const ROOT = resolve(import.meta.dirname, '..');

const TYPES = {
  '.html': 'text/html; charset=utf-8',
  '.css': 'text/css; charset=utf-8',
  '.js': 'text/javascript; charset=utf-8',
  '.mjs': 'text/javascript; charset=utf-8',
  '.json': 'application/json; charset=utf-8',
  '.map': 'application/json; charset=utf-8',
  '.wasm': 'application/wasm',
  '.png': 'image/png',
  '.jpg': 'image/jpeg',
  '.jpeg': 'image/jpeg',
  '.svg': 'image/svg+xml',
  '.txt': 'text/plain; charset=utf-8',
  '.md': 'text/plain; charset=utf-8',
};

/**
 * Sent with every response: they make the page cross-origin isolated, so that the SDK's CPU
 * backend can run on several threads (shared memory). Everything the page loads is same-origin.
 */
export const ISOLATION_HEADERS = { 'Cross-Origin-Opener-Policy': 'same-origin', 'Cross-Origin-Embedder-Policy': 'require-corp' };

/** The default mounts, URL prefix → folder. */
export function defaultMounts() {
  return {
    '/pkg/': join(ROOT, 'pkg'),
    '/samples/': join(ROOT, 'samples'),
    '/models/': join(ROOT, 'models'),
    '/vendor/three/build/': join(ROOT, 'node_modules/three/build'),
    '/vendor/three/examples/jsm/': join(ROOT, 'node_modules/three/examples/jsm'),
    '/': join(ROOT, 'www'),
  };
}

function newest(path, filter) {
  let t = 0;
  if (!existsSync(path)) return t;
  const st = statSync(path);
  if (st.isFile()) return filter(path) ? st.mtimeMs : 0;
  for (const e of readdirSync(path, { withFileTypes: true })) {
    if (e.name === 'target' || e.name.startsWith('.')) continue;
    t = Math.max(t, newest(join(path, e.name), filter));
  }
  return t;
}

/** Why pkg/ must be (re)built, or null when it is up to date. */
export function staleReason() {
  const wasm = join(ROOT, 'pkg/wasm/maskedfusion_bg.wasm');
  const index = join(ROOT, 'pkg/index.js');
  if (!existsSync(wasm) || !existsSync(index)) return 'pkg/ is missing';
  const built = Math.min(statSync(wasm).mtimeMs, statSync(index).mtimeMs);
  const rust = Math.max(
    newest(join(ROOT, 'src'), (p) => p.endsWith('.rs')),
    ...['Cargo.toml', 'Cargo.lock', 'build.rs'].map((f) => newest(join(ROOT, f), () => true)),
  );
  const ts = newest(join(ROOT, 'js'), (p) => p.endsWith('.ts') || p.endsWith('.json'));
  if (rust > built) return 'the Rust sources are newer than pkg/';
  if (ts > built) return 'the TypeScript sources are newer than pkg/';
  return null;
}

/** Runs `npm run build` when pkg/ is missing or stale; throws when the build fails. */
export function ensureBuilt({ log = console.log } = {}) {
  const why = staleReason();
  if (!why) return false;
  log(`demo: ${why}: npm run build`);
  const r = spawnSync('npm', ['run', 'build'], { cwd: ROOT, stdio: 'inherit' });
  if (r.status !== 0) throw new Error(`npm run build failed (exit ${r.status})`);
  return true;
}

function parseRange(header, size) {
  const m = /^bytes=(\d*)-(\d*)$/.exec(header ?? '');
  if (!m || (m[1] === '' && m[2] === '')) return null;
  let start;
  let end;
  if (m[1] === '') {
    start = Math.max(0, size - Number(m[2]));
    end = size - 1;
  } else {
    start = Number(m[1]);
    end = m[2] === '' ? size - 1 : Math.min(Number(m[2]), size - 1);
  }
  return start <= end && start < size ? { start, end } : 'unsatisfiable';
}

/**
 * Serves `mounts` (longest prefix first) on `host:port` (port 0: any free one; a taken port
 * moves on to the next unless `strictPort`). Resolves to `{origin, port, close(), log}`.
 */
export async function startDemoServer({ port = 8080, host = '127.0.0.1', mounts = defaultMounts(), strictPort = false, quiet = true } = {}) {
  const prefixes = Object.keys(mounts).sort((a, b) => b.length - a.length);
  const log = [];
  const server = createServer((req, res) => {
    const url = new URL(req.url ?? '/', 'http://localhost');
    log.push({ method: req.method, path: url.pathname, range: req.headers.range });
    const send = (status, body, type = 'text/plain; charset=utf-8', extra = {}) => {
      res.writeHead(status, { 'Content-Type': type, 'Content-Length': Buffer.byteLength(body), 'Cache-Control': 'no-cache', ...ISOLATION_HEADERS, ...extra });
      res.end(req.method === 'HEAD' ? undefined : body);
    };
    if (req.method !== 'GET' && req.method !== 'HEAD') return send(405, 'GET or HEAD only', undefined, { Allow: 'GET, HEAD' });
    let pathname;
    try {
      pathname = decodeURIComponent(url.pathname);
    } catch {
      return send(400, 'bad URL');
    }
    if (pathname === '/') pathname = '/index.html';
    const prefix = prefixes.find((p) => pathname.startsWith(p));
    if (!prefix) return send(404, 'not found');
    const root = resolve(mounts[prefix]);
    const file = normalize(join(root, pathname.slice(prefix.length)));
    if (file !== root && !file.startsWith(root + sep)) return send(403, 'outside the served folders');
    let st;
    try {
      st = statSync(file);
    } catch {
      return send(404, prefix === '/pkg/' ? 'not found (build the SDK: npm run build)' : 'not found');
    }
    if (!st.isFile()) return send(404, 'not found');
    const type = TYPES[extname(file).toLowerCase()] ?? 'application/octet-stream';
    const headers = { 'Content-Type': type, 'Accept-Ranges': 'bytes', 'Cache-Control': 'no-cache', 'Last-Modified': st.mtime.toUTCString(), ...ISOLATION_HEADERS };
    const range = req.headers.range ? parseRange(req.headers.range, st.size) : null;
    if (range === 'unsatisfiable') return send(416, 'range not satisfiable', undefined, { 'Content-Range': `bytes */${st.size}` });
    if (range) {
      res.writeHead(206, { ...headers, 'Content-Length': range.end - range.start + 1, 'Content-Range': `bytes ${range.start}-${range.end}/${st.size}` });
      if (req.method === 'HEAD') return res.end();
      return createReadStream(file, { start: range.start, end: range.end }).pipe(res);
    }
    res.writeHead(200, { ...headers, 'Content-Length': st.size });
    if (req.method === 'HEAD') return res.end();
    createReadStream(file).pipe(res);
  });
  let p = port;
  for (;;) {
    try {
      await new Promise((ok, fail) => {
        server.once('error', fail);
        server.listen(p, host, () => {
          server.off('error', fail);
          ok();
        });
      });
      break;
    } catch (e) {
      if (e.code !== 'EADDRINUSE' || strictPort || p === 0 || p > port + 20) throw e;
      if (!quiet) console.log(`demo: port ${p} is taken, trying ${p + 1}`);
      p++;
    }
  }
  const actual = server.address().port;
  return {
    origin: `http://${host === '127.0.0.1' ? '127.0.0.1' : host}:${actual}`,
    port: actual,
    log,
    close: () =>
      new Promise((ok) => {
        server.closeAllConnections?.();
        server.close(() => ok());
      }),
  };
}

async function cli(argv) {
  const arg = (name) => argv.includes(name);
  const portAt = argv.indexOf('--port');
  const port = portAt >= 0 ? Number(argv[portAt + 1]) : Number(process.env.PORT ?? 8080);
  if (!arg('--no-build')) ensureBuilt();
  if (arg('--build-only')) return;
  if (!existsSync(join(ROOT, 'node_modules/three/build/three.module.js'))) {
    console.error('demo: three.js is missing: run npm ci (or npm install)');
    process.exit(1);
  }
  const server = await startDemoServer({ port, quiet: false });
  console.log(`demo: serving the MaskedFusion demo on ${server.origin}/`);
  console.log(`demo: the page runs the embedded default model (models/default.mfb); open ${server.origin}/?model=URL-of-a.mfb or drop a .mfb bundle on the page for another`);
  for (const sig of ['SIGINT', 'SIGTERM']) process.on(sig, () => server.close().then(() => process.exit(0)));
}

if (import.meta.url === pathToFileURL(process.argv[1] ?? '').href) {
  cli(process.argv.slice(2)).catch((e) => {
    console.error(`demo: ${e.message}`);
    process.exit(1);
  });
}
