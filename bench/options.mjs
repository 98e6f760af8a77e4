// Browser benchmark (not a test): what the options beyond the paper cost in the browser. The
// default model (embedded in the build) segments and poses each verified sample through its own
// SegNet on the wasm CPU backend, in a worker of the cross-origin isolated test page (the
// threaded build), once per option set; the option sets take turns on each frame.
//   npm run bench:options [-- --runs N] [-- --threads N|auto]
// Writes one JSON line per option set: medians over runs × samples of the wall time and of
// `segmentationMs` and `totalMs`, and the objects found. Needs a build with `models/default.mfb`.
import { openHarness } from '../tests/js/harness.mjs';
import { HAS_DEFAULT, loadSample, SAMPLES } from '../tests/js/samples.mjs';

const args = process.argv.slice(2);
const runs = Number(args[args.indexOf('--runs') + 1]) || 3;
const threadsArg = args.includes('--threads') ? args[args.indexOf('--threads') + 1] : 'auto';
const threads = threadsArg === 'auto' ? 'auto' : Number(threadsArg);
if (!HAS_DEFAULT) {
  console.error('bench:options needs a build with the default model (models/default.mfb)');
  process.exit(1);
}

const base = { refineIterations: 0, poseVote: 'mean' };
const sets = [
  ['paper (SegNet, no options)', { refineIterations: 0 }],
  ['poseVote mean', base],
  ['+ segnetBlobs', { ...base, segnetBlobs: true }],
  ['+ segnetGrow', { ...base, segnetGrow: true }],
  ['+ segnetFlip', { ...base, segnetFlip: true }],
  ['+ icpIterations 30, poseHypotheses 8', { ...base, icpIterations: 30, poseHypotheses: 8 }],
  ['+ icpIterations 30, poseHypotheses 8, poseTurns 2 (half-turns)', { ...base, icpIterations: 30, poseHypotheses: 8, poseTurns: 2 }],
  ['+ icpIterations 30, poseHypotheses 8, poseTurns 4 (quarter turns)', { ...base, icpIterations: 30, poseHypotheses: 8, poseTurns: 4 }],
  ['everything (ICP 30, 8 hypotheses, quarter turns, mirror, blobs, growth)', { ...base, icpIterations: 30, poseHypotheses: 8, poseTurns: 4, segnetFlip: true, segnetBlobs: true, segnetGrow: true }],
];
const frames = SAMPLES.map((s) => loadSample(s.dir).frame);

const h = await openHarness({ isolated: true });
try {
  const rows = await h.run(
    async ({ frames, sets, runs, threads }) => {
      const bytes = (s) => Uint8Array.from(atob(s), (c) => c.charCodeAt(0));
      const inputs = frames.map((f) => ({
        rgb: { data: bytes(f.rgb), width: f.width, height: f.height, channels: f.channels },
        depth: { data: new Uint16Array(bytes(f.depth).buffer), width: f.width, height: f.height, scale: f.scale },
        intrinsics: { K: f.K },
      }));
      const est = await MF.MaskedFusion.create({ model: 'default', backend: 'cpu', worker: true, threads });
      const samples = sets.map(() => []);
      for (const x of inputs) await est.estimatePoses(x.rgb, x.depth, x.intrinsics, sets[0][1]); // warm-up
      for (let i = 0; i < runs; i++) {
        for (const x of inputs) {
          for (const [k, [, options]] of sets.entries()) {
            const t0 = performance.now();
            const r = await est.estimatePoses(x.rgb, x.depth, x.intrinsics, options);
            samples[k].push({ wall: performance.now() - t0, segmentation: r.segmentationMs, total: r.totalMs, objects: r.objects.length });
          }
        }
      }
      const info = { backend: est.backend, worker: est.inWorker, threads: est.threads };
      await est.dispose();
      const median = (v) => v.sort((a, b) => a - b)[Math.floor(v.length / 2)];
      return sets.map(([name], k) => ({
        options: name,
        ...info,
        wallMs: Math.round(median(samples[k].map((s) => s.wall))),
        segmentationMs: Math.round(median(samples[k].map((s) => s.segmentation))),
        totalMs: Math.round(median(samples[k].map((s) => s.total))),
        objects: samples[k].slice(0, frames.length).map((s) => s.objects),
      }));
    },
    { frames, sets, runs, threads },
  );
  for (const r of rows) console.log(JSON.stringify(r));
} finally {
  await h.close();
}
