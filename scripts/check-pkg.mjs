// Fails when pkg/ lacks a file the npm package needs (run before `npm pack` / publish).
import { existsSync, statSync } from 'node:fs';

const required = [
  'pkg/index.js', 'pkg/index.d.ts', 'pkg/worker.js', 'pkg/pool.js',
  'pkg/wasm/maskedfusion.js', 'pkg/wasm/maskedfusion_bg.wasm',
  'pkg/wasm-threads/maskedfusion.js', 'pkg/wasm-threads/maskedfusion_bg.wasm',
];
const missing = required.filter((f) => !existsSync(f) || statSync(f).size === 0);
if (missing.length > 0) {
  console.error(`pkg/ is incomplete (missing ${missing.join(', ')}): run npm run build`);
  process.exit(1);
}
// The networks and burn make each module tens of MB; a tiny one is a wrong artifact (another
// build configuration wrote the shared target directory), not a small build.
const sizes = [];
for (const wasm of ['pkg/wasm/maskedfusion_bg.wasm', 'pkg/wasm-threads/maskedfusion_bg.wasm']) {
  const bytes = statSync(wasm).size;
  if (bytes < 2 ** 20) {
    console.error(`${wasm} has only ${bytes} bytes: rebuild with npm run build`);
    process.exit(1);
  }
  sizes.push((bytes / 2 ** 20).toFixed(1));
}
console.log(`pkg/ is complete (wasm ${sizes[0]} MiB, threaded ${sizes[1]} MiB)`);
