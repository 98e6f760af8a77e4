// Worker mode: the same API, results and errors, with the frame buffers transferred.
import assert from 'node:assert/strict';
import { after, before, test } from 'node:test';
import { assertError, assertSamePoses, checkPose } from './checks.mjs';
import { openHarness } from './harness.mjs';

let h;
before(async () => {
  h = await openHarness();
  await h.run(async () => {
    // Records what the SDK hands to postMessage, to check that buffers move instead of copying.
    window.posted = [];
    const post = Worker.prototype.postMessage;
    Worker.prototype.postMessage = function (message, transfer) {
      const list = Array.isArray(transfer) ? transfer : (transfer?.transfer ?? []);
      const result = post.call(this, message, transfer);
      posted.push({ kind: message?.kind, transferred: list.length, detachedAfter: list.every((b) => b.byteLength === 0) });
      return result;
    };
    const events = [];
    window.workerEvents = events;
    window.inWorker = await MF.MaskedFusion.create({ model: T.MODEL_URL, backend: 'cpu', worker: true, onProgress: (p) => events.push(p.phase) });
    window.inThread = await MF.MaskedFusion.create({ model: T.MODEL_URL, backend: 'cpu' });
  });
});
after(() => h?.close());

test('worker mode gives the same result as in-thread (8 objects)', async () => {
  const r = await h.run(async () => {
    const c = await T.canonical();
    const options = { masks: c.masks };
    const a = await inWorker.estimatePoses(c.rgb, c.depth, c.intrinsics, options);
    const b = await inThread.estimatePoses(c.rgb, c.depth, c.intrinsics, options);
    return { worker: a.objects, thread: b.objects, inWorker: inWorker.inWorker, backend: inWorker.backend, classes: inWorker.classes().length, phases: [...new Set(workerEvents)] };
  });
  assert.equal(r.inWorker, true);
  assert.equal(r.backend, 'cpu');
  assert.equal(r.classes, 8);
  assert.deepEqual([...r.phases].sort(), ['compile', 'download', 'init'], 'progress phases come through from the worker');
  assert.equal(r.worker.length, 8);
  r.worker.forEach(checkPose);
  assertSamePoses(r.worker, r.thread, 0, 'worker vs in-thread');
});

test('worker mode transfers the frame buffers and leaves the caller’s intact', async () => {
  const r = await h.run(async () => {
    const c = await T.canonical([1]);
    posted.length = 0;
    await inWorker.estimatePoses(c.rgb, c.depth, c.intrinsics, { masks: c.masks, refineIterations: 0 });
    return { posted: posted.filter((p) => p.kind === 'estimate'), callerIntact: [c.rgb.data.byteLength, c.depth.data.byteLength, c.masks[0].data.byteLength] };
  });
  assert.equal(r.posted.length, 1);
  // rgb, depth, masks, mask classes: all moved, none copied by postMessage.
  assert.deepEqual(r.posted[0], { kind: 'estimate', transferred: 4, detachedAfter: true });
  assert.deepEqual(r.callerIntact, [640 * 480 * 3, 640 * 480 * 2, 640 * 480]);
});

test('worker mode: DOM images are read on the main thread; errors keep their codes', async () => {
  const r = await h.run(async () => {
    const c = await T.canonical([1]);
    const img = new Image();
    img.src = '/samples/lmo-000003/rgb.png';
    await img.decode();
    const opts = { masks: c.masks, refineIterations: 0 };
    const fromImage = T.poses(await inWorker.estimatePoses(await createImageBitmap(img), c.depth, c.intrinsics, opts));
    const fromBytes = T.poses(await inWorker.estimatePoses(c.rgb, c.depth, c.intrinsics, opts));
    return {
      fromImage,
      fromBytes,
      badDepth: await T.errorOf(inWorker.estimatePoses(c.rgb, { ...c.depth, scale: -1 }, c.intrinsics, opts)),
      badWeights: await T.errorOf(MF.MaskedFusion.createInWorker({ model: new Uint8Array(1000), backend: 'cpu' })),
      badProjection: await T.errorOf(inWorker.cameraProjection({ fx: 500, fy: 500, cx: 320, cy: 240 }, 640, 480, 5, 1)),
      projection: [...(await inWorker.cameraProjection({ fx: 500, fy: 500, cx: 320, cy: 240 }, 640, 480, 0.1, 10))],
      projectionHere: [...(await inThread.cameraProjection({ fx: 500, fy: 500, cx: 320, cy: 240 }, 640, 480, 0.1, 10))],
    };
  });
  assertSamePoses(r.fromImage, r.fromBytes, 0, 'ImageBitmap in worker mode');
  assertError(r.badDepth, 'INVALID_DEPTH', 'bad depth');
  assertError(r.badWeights, 'INVALID_WEIGHTS', 'bad weights (rejected inside the worker)');
  assertError(r.badProjection, 'INVALID_ARGUMENT', 'projection with near > far (rejected inside the worker)');
  assert.deepEqual(r.projection, r.projectionHere);
});

test('worker mode: overlapping calls queue; dispose twice, then DISPOSED', async () => {
  const r = await h.run(async () => {
    const c = await T.canonical([1]);
    const opts = { masks: c.masks, refineIterations: 0 };
    const all = await Promise.allSettled([1, 2, 3].map(() => inWorker.estimatePoses(c.rgb, c.depth, c.intrinsics, opts)));
    await Promise.all([inWorker.dispose(), inWorker.dispose()]);
    return {
      all: all.map((s) => (s.status === 'fulfilled' ? s.value.objects.length : s.reason.code)),
      after: await T.errorOf(inWorker.estimatePoses(c.rgb, c.depth, c.intrinsics, opts)),
      disposed: inWorker.disposed,
    };
  });
  assert.deepEqual(r.all, [1, 1, 1]);
  assert.equal(r.disposed, true);
  assertError(r.after, 'DISPOSED');
});

test('worker mode on WebGPU: the worker gets its own adapter', async () => {
  const r = await h.run(async () => {
    const est = await MF.MaskedFusion.createInWorker({ model: T.MODEL_URL, backend: 'webgpu' });
    const out = [est.backend, est.inWorker];
    await est.dispose();
    return out;
  });
  assert.deepEqual(r, ['webgpu', true]);
});
