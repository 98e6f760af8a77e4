// Browser benchmark (not a test): per-stage milliseconds of `estimatePoses` on the sample frame
// (640×480) with 3 objects (caller masks: driller, duck, can) and with SegNet, for the lite and
// reference presets, on the wasm CPU backend (in the page: one thread; in a worker of the
// cross-origin isolated test page: the threaded build) and on WebGPU, in headless Chromium.
//   npm run bench:web [-- --runs N] [-- --no-webgpu] [-- --no-reference] [-- --no-segnet] [-- --threads N|auto] [-- --no-threads]
// Writes one JSON line per configuration (medians; the configurations take turns on each frame).
// WebGPU here is SwiftShader (a software adapter): its figures say nothing about a real GPU.
import { execFileSync } from 'node:child_process';
import { existsSync, mkdirSync } from 'node:fs';
import { homedir } from 'node:os';
import { dirname, join } from 'node:path';
import { openHarness, ROOT } from '../tests/js/harness.mjs';

const args = process.argv.slice(2);
const runs = Number(args[args.indexOf('--runs') + 1]) || 3;
const threadsArg = args.includes('--threads') ? args[args.indexOf('--threads') + 1] : 'auto';
const threads = threadsArg === 'auto' ? 'auto' : Number(threadsArg);
const configs = [{ backend: 'cpu', worker: false }];
if (!args.includes('--no-threads')) configs.push({ backend: 'cpu', worker: true, threads });
if (!args.includes('--no-webgpu')) configs.push({ backend: 'webgpu', worker: false });
const presets = args.includes('--no-reference') ? ['lite'] : ['lite', 'reference'];
const cases = [['3 objects, caller masks', [5, 8, 9], true]];
if (!args.includes('--no-segnet')) cases.push(['SegNet', [], false]);

const targetDir = process.env.CARGO_TARGET_DIR ?? join(homedir(), '.cache/maskedfusion/target');
const cli = join(targetDir, 'release/maskedfusion');
const objects = process.env.MF_OBJECTS ?? join(ROOT, '../shared/objects/lm');
for (const preset of presets) {
  const out = join(ROOT, `.work/models/bench-${preset}.mfb`);
  if (!existsSync(out)) {
    // A fresh clone has no .work/models yet.
    mkdirSync(dirname(out), { recursive: true });
    execFileSync(cli, ['init-bundle', '--objects', objects, '--preset', preset, '--out', out], { stdio: 'ignore' });
  }
}

const h = await openHarness({ isolated: true });
try {
  for (const preset of presets) {
    // Every configuration's estimator is loaded first, then they take turns on each frame: this
    // machine's throughput drifts by tens of percent within minutes, so only interleaved runs compare.
    const rows = await h.run(
      async ({ preset, configs, runs, cases }) => {
        const ests = [];
        for (const config of configs) ests.push(await MF.MaskedFusion.create({ model: `/models/bench-${preset}.mfb`, ...config }));
        const out = ests.map((est) => ({ preset, backend: est.backend, worker: est.inWorker, threads: est.threads }));
        for (const [name, ids, masks] of cases) {
          const c = await T.canonical(ids);
          const options = masks ? { masks: c.masks, refineIterations: 2 } : { refineIterations: 2 };
          for (const est of ests) await est.estimatePoses(c.rgb, c.depth, c.intrinsics, options); // warm-up
          const samples = ests.map(() => []);
          for (let i = 0; i < runs; i++) {
            for (const [k, est] of ests.entries()) {
              const t0 = performance.now();
              const res = await est.estimatePoses(c.rgb, c.depth, c.intrinsics, options);
              const sum = (f) => res.objects.reduce((a, o) => a + o.timings[f], 0);
              samples[k].push({ wall: performance.now() - t0, total: res.totalMs, segmentation: res.segmentationMs, preprocess: sum('preprocessMs'), posenet: sum('posenetMs'), refine: sum('refineMs'), objects: res.objects.length });
            }
          }
          for (const [k, s] of samples.entries()) {
            s.sort((a, b) => a.wall - b.wall);
            out[k][name] = s[Math.floor(s.length / 2)];
          }
        }
        for (const est of ests) await est.dispose();
        return out;
      },
      { preset, configs, runs, cases },
    );
    for (const r of rows) console.log(JSON.stringify(r));
  }
} finally {
  await h.close();
}
