// The tests' static server: localhost only, GET/HEAD only, a fixed set of folders (no path outside
// them), no caching, and every request logged so that tests can check what the SDK fetched.
import { createReadStream, statSync } from 'node:fs';
import { createServer } from 'node:http';
import { extname, join, normalize, resolve, sep } from 'node:path';
import { ISOLATION_HEADERS } from '../../scripts/demo.mjs';

const TYPES = {
  '.html': 'text/html; charset=utf-8',
  '.js': 'text/javascript; charset=utf-8',
  '.mjs': 'text/javascript; charset=utf-8',
  '.json': 'application/json',
  '.wasm': 'application/wasm',
  '.png': 'image/png',
  '.map': 'application/json',
};


/**
 * Serves `mounts` ({ '/prefix/': '/abs/folder' }) and `routes` ({ '/path': () => Buffer }) on
 * 127.0.0.1. Shuts itself down after `idleMs` without requests (a forgotten server never lingers).
 * `isolated` adds the demo server's COOP/COEP headers (`ISOLATION_HEADERS`) to every response.
 */
export async function startServer({ mounts, routes = {}, idleMs = 15 * 60_000, isolated = false }) {
  const extra = isolated ? ISOLATION_HEADERS : {};
  const log = [];
  let idle;
  const server = createServer((req, res) => {
    clearTimeout(idle);
    idle = setTimeout(() => server.close(), idleMs).unref();
    const url = new URL(req.url ?? '/', 'http://127.0.0.1');
    log.push({ method: req.method, path: url.pathname });
    const send = (status, body, type = 'text/plain; charset=utf-8') => {
      res.writeHead(status, { 'Content-Type': type, 'Content-Length': Buffer.byteLength(body), 'Cache-Control': 'no-store', ...extra });
      res.end(req.method === 'HEAD' ? undefined : body);
    };
    if (req.method !== 'GET' && req.method !== 'HEAD') return send(405, 'GET or HEAD only');
    const route = routes[url.pathname];
    if (route) return send(200, route(), TYPES[extname(url.pathname)] ?? 'application/octet-stream');
    const prefix = Object.keys(mounts).find((p) => url.pathname.startsWith(p));
    if (!prefix) return send(404, 'not found');
    const root = resolve(mounts[prefix]);
    const file = normalize(join(root, decodeURIComponent(url.pathname.slice(prefix.length))));
    if (file !== root && !file.startsWith(root + sep)) return send(403, 'outside the served folders');
    let size;
    try {
      const st = statSync(file);
      if (!st.isFile()) return send(404, 'not found');
      size = st.size;
    } catch {
      return send(404, 'not found');
    }
    res.writeHead(200, { 'Content-Type': TYPES[extname(file)] ?? 'application/octet-stream', 'Content-Length': size, 'Cache-Control': 'no-store', ...extra });
    if (req.method === 'HEAD') return res.end();
    createReadStream(file).pipe(res);
  });
  await new Promise((ok, fail) => {
    server.once('error', fail);
    server.listen(0, '127.0.0.1', ok);
  });
  idle = setTimeout(() => server.close(), idleMs).unref();
  const { port } = server.address();
  return {
    origin: `http://127.0.0.1:${port}`,
    /** Every request so far: [{ method, path }]. */
    log,
    close: () =>
      new Promise((ok) => {
        clearTimeout(idle);
        server.closeAllConnections?.();
        server.close(() => ok());
      }),
  };
}
