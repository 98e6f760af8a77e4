#!/usr/bin/env bash
# Packaging test: `npm pack` the built pkg/, install the tarball into a fresh Vite app (in the
# git-ignored .work/vite-app; only the npm registry is contacted, for Vite itself, and npm's cache
# usually answers), `vite build` it, and check that both wasm builds and the worker are emitted. The app is
# also type-checked against the package's .d.ts.
set -euo pipefail
cd "$(dirname "$0")/.."
root=$PWD
work="$root/.work"
app="$work/vite-app"
vite_version=$(node -p "require('./node_modules/vite/package.json').version")

node scripts/check-pkg.mjs
rm -rf "$work/pack" "$app"
mkdir -p "$work/pack" "$app/src"
tarball=$(npm pack --silent --pack-destination "$work/pack" | tail -n 1)
echo "test-pack: packed $tarball ($(du -h "$work/pack/$tarball" | cut -f1))"

cat > "$app/package.json" <<JSON
{
  "name": "maskedfusion-vite-smoke",
  "private": true,
  "type": "module",
  "dependencies": { "maskedfusion": "file:../pack/$tarball" },
  "devDependencies": { "vite": "$vite_version" }
}
JSON
cat > "$app/index.html" <<'HTML'
<!doctype html>
<html lang="en">
<head><meta charset="utf-8"><title>maskedfusion in Vite</title></head>
<body><pre id="out"></pre><script type="module" src="/src/main.ts"></script></body>
</html>
HTML
cat > "$app/src/main.ts" <<'TS'
import { MaskedFusion, MaskedFusionError, cameraProjection, toThreeMatrix, type LoadProgress, type PoseResult } from 'maskedfusion';

const out = document.getElementById('out')!;
const log = (p: LoadProgress) => (out.textContent = `${p.phase} ${p.loaded}/${p.total ?? '?'}`);

async function main(): Promise<void> {
  const est = await MaskedFusion.create({ model: '/lm.mfb', backend: 'auto', onProgress: log });
  const inWorker = await MaskedFusion.createInWorker({ model: '/lm.mfb', backend: 'cpu' });
  // The threaded build: the test serves the app cross-origin isolated.
  const threaded = await MaskedFusion.createInWorker({ model: '/lm.mfb', backend: 'cpu', threads: 2 });
  const projection: Float32Array = await cameraProjection({ K: [572, 0, 325, 0, 573, 242, 0, 0, 1] }, 640, 480, 0.01, 10);
  const result: PoseResult = await est.estimatePoses(
    { data: new Uint8Array(640 * 480 * 3), width: 640, height: 480, channels: 3 },
    { data: new Uint16Array(640 * 480), width: 640, height: 480, scale: 0.001 },
    { fx: 572, fy: 573, cx: 325, cy: 242 },
    { masks: { labels: new Uint8Array(640 * 480), width: 640, height: 480 } },
  );
  const rgb = new Uint8Array(640 * 480 * 3).fill(128);
  const depth = new Uint16Array(640 * 480).fill(800);
  const labels = new Uint8Array(640 * 480);
  for (let y = 200; y < 280; y++) labels.fill(1, y * 640 + 280, y * 640 + 360);
  const posed: PoseResult = await threaded.estimatePoses(
    { data: rgb, width: 640, height: 480, channels: 3 },
    { data: depth, width: 640, height: 480, scale: 0.001 },
    { fx: 572, fy: 573, cx: 325, cy: 242 },
    { masks: { labels, width: 640, height: 480 } },
  );
  out.textContent = `${est.backend} ${inWorker.inWorker} ${projection.length} ${result.objects.map(toThreeMatrix).length} ${threaded.threads} ${posed.objects.length}`;
}

main().catch((e: unknown) => {
  out.textContent = e instanceof MaskedFusionError ? `${e.code}: ${e.message}` : String(e);
});
TS
cat > "$app/tsconfig.json" <<'JSON'
{
  "compilerOptions": {
    "target": "ES2022", "module": "ESNext", "moduleResolution": "bundler", "lib": ["ES2022", "DOM"],
    "strict": true, "noEmit": true, "types": []
  },
  "include": ["src"]
}
JSON

cd "$app"
npm install --no-audit --no-fund --prefer-offline --loglevel=error
"$root/node_modules/.bin/tsc" -p tsconfig.json
npx vite build --logLevel warn

# Two wasm assets: the single-threaded build and the threaded one, each referred to by a script.
shopt -s nullglob
emitted=(dist/assets/*.wasm)
if [ "${#emitted[@]}" -ne 2 ]; then
  echo "test-pack: FAIL: vite build emitted ${#emitted[@]} .wasm assets, expected 2 (single-threaded and threaded)" >&2
  exit 1
fi
for build in wasm wasm-threads; do
  size=$(stat -c %s "$root/pkg/$build/maskedfusion_bg.wasm")
  match=""
  for f in "${emitted[@]}"; do
    if [ "$(stat -c %s "$f")" = "$size" ]; then match="$f"; fi
  done
  if [ -z "$match" ]; then
    echo "test-pack: FAIL: no emitted .wasm is the package's pkg/$build module ($size bytes)" >&2
    exit 1
  fi
  if ! grep -rqF "$(basename "$match")" dist/assets/*.js; then
    echo "test-pack: FAIL: no emitted script refers to $(basename "$match") (pkg/$build)" >&2
    exit 1
  fi
done
worker=(dist/assets/worker*.js)
if [ "${#worker[@]}" -eq 0 ]; then
  echo "test-pack: FAIL: vite build emitted no worker chunk" >&2
  exit 1
fi
echo "test-pack: vite $vite_version emitted ${emitted[*]#dist/} and ${worker[*]#dist/}"

# The built app must also run: the SDK finds its wasm and worker under Vite's asset names.
cd "$root"
node --test tests/js/pack/vite-app.test.mjs
