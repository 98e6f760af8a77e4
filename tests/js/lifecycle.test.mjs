// Queueing of overlapping calls, and dispose().
import assert from 'node:assert/strict';
import { after, before, test } from 'node:test';
import { assertError, assertSamePoses } from './checks.mjs';
import { openHarness } from './harness.mjs';

let h;
before(async () => (h = await openHarness()));
after(() => h?.close());

test('calls made before the previous one resolved are queued: all resolve, none sees BUSY', async () => {
  const r = await h.run(async () => {
    const est = await MF.MaskedFusion.create({ model: T.MODEL_URL, backend: 'cpu' });
    const a = await T.canonical([1, 5]);
    const b = await T.canonical([8]);
    const opts = (c) => ({ masks: c.masks, refineIterations: 0 });
    const sequentialA = T.poses(await est.estimatePoses(a.rgb, a.depth, a.intrinsics, opts(a)));
    const sequentialB = T.poses(await est.estimatePoses(b.rgb, b.depth, b.intrinsics, opts(b)));
    const settled = await Promise.allSettled([
      est.estimatePoses(a.rgb, a.depth, a.intrinsics, opts(a)),
      est.estimatePoses(b.rgb, b.depth, b.intrinsics, opts(b)),
      est.estimatePoses(a.rgb, a.depth, a.intrinsics, opts(a)),
    ]);
    await est.dispose();
    return { sequentialA, sequentialB, settled: settled.map((s) => (s.status === 'fulfilled' ? T.poses(s.value) : { code: s.reason.code, message: s.reason.message })) };
  });
  r.settled.forEach((s) => assert.ok(Array.isArray(s), `a concurrent call rejected: ${JSON.stringify(s)}`));
  assertSamePoses(r.settled[0], r.sequentialA, 0, 'first');
  assertSamePoses(r.settled[1], r.sequentialB, 0, 'second');
  assertSamePoses(r.settled[2], r.sequentialA, 0, 'third');
});

test('dispose() twice is fine; afterwards every call rejects with DISPOSED', async () => {
  const r = await h.run(async () => {
    const est = await MF.MaskedFusion.create({ model: T.MODEL_URL, backend: 'cpu' });
    const c = await T.canonical([1]);
    const before = est.disposed;
    const first = est.dispose();
    const second = est.dispose();
    await Promise.all([first, second]);
    await est.dispose();
    return {
      before,
      after: est.disposed,
      samePromise: first === second,
      estimate: await T.errorOf(est.estimatePoses(c.rgb, c.depth, c.intrinsics, { masks: c.masks })),
      badInputAfterDispose: await T.errorOf(est.estimatePoses(null, null, null)),
      projection: await T.errorOf(est.cameraProjection({ fx: 1, fy: 1, cx: 0, cy: 0 }, 10, 10)),
      classesStillReadable: est.classes().length,
    };
  });
  assert.equal(r.before, false);
  assert.equal(r.after, true);
  assert.equal(r.samePromise, true);
  assertError(r.estimate, 'DISPOSED', 'estimatePoses');
  assertError(r.badInputAfterDispose, 'DISPOSED', 'estimatePoses with bad input');
  assertError(r.projection, 'DISPOSED', 'cameraProjection');
  assert.equal(r.classesStillReadable, 8);
});

test('dispose() during an estimate: the running call resolves, queued ones reject with DISPOSED', async () => {
  const r = await h.run(async () => {
    const est = await MF.MaskedFusion.create({ model: T.MODEL_URL, backend: 'cpu' });
    const c = await T.canonical([1]);
    const call = () => est.estimatePoses(c.rgb, c.depth, c.intrinsics, { masks: c.masks, refineIterations: 0 });
    const running = call();
    const queued = call();
    const disposed = est.dispose();
    const [a, b] = await Promise.allSettled([running, queued]);
    await disposed;
    return { running: a.status === 'fulfilled' ? a.value.objects.length : a.reason.code, queued: b.status === 'rejected' ? b.reason.code : 'resolved' };
  });
  assert.deepEqual(r, { running: 1, queued: 'DISPOSED' });
});
