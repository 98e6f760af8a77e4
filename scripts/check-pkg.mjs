// Fails when pkg/ lacks a file the npm package needs (run before `npm pack` / publish).
import { existsSync, statSync } from 'node:fs';

const required = ['pkg/index.js', 'pkg/index.d.ts', 'pkg/worker.js', 'pkg/wasm/maskedfusion.js', 'pkg/wasm/maskedfusion_bg.wasm'];
const missing = required.filter((f) => !existsSync(f) || statSync(f).size === 0);
if (missing.length > 0) {
  console.error(`pkg/ is incomplete (missing ${missing.join(', ')}): run npm run build`);
  process.exit(1);
}
const wasmBytes = statSync('pkg/wasm/maskedfusion_bg.wasm').size;
// The networks and burn make the module tens of MB; a tiny one is a wrong artifact (another
// build configuration wrote the shared target directory), not a small build.
if (wasmBytes < 2 ** 20) {
  console.error(`pkg/wasm/maskedfusion_bg.wasm has only ${wasmBytes} bytes: rebuild with npm run build`);
  process.exit(1);
}
console.log(`pkg/ is complete (wasm ${(wasmBytes / 2 ** 20).toFixed(1)} MiB)`);
