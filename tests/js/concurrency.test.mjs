// Concurrency (issue #8): several estimators on different backends in one page, and calls issued
// before the previous one resolved. The SDK's contract (js/estimator.ts): an estimator runs its
// calls one at a time, in call order, so an overlapping call never sees BUSY and gives exactly
// what the same call gives made after the previous one resolved; estimators are independent
// (their own queues; in-thread ones share the thread's wasm instance, worker ones have their own).
import assert from 'node:assert/strict';
import { after, before, test } from 'node:test';
import { assertError, assertSamePoses } from './checks.mjs';
import { openHarness } from './harness.mjs';

let h;
before(async () => {
  h = await openHarness();
  await h.run(async () => {
    window.estimators = {
      cpu: await MF.MaskedFusion.create({ model: T.MODEL_URL, backend: 'cpu' }),
      webgpu: await MF.MaskedFusion.create({ model: T.MODEL_URL, backend: 'auto' }),
      worker: await MF.MaskedFusion.create({ model: T.MODEL_URL, backend: 'cpu', worker: true }),
    };
    // Small calls: WebGPU here is SwiftShader, a software renderer (seconds per call).
    const a = await T.canonical([1]);
    const b = await T.canonical([8]);
    /** Two frames (other objects, other options) and a call each. */
    window.frames = { a: [a, { masks: a.masks, refineIterations: 0 }], b: [b, { masks: b.masks, refineIterations: 0, seed: 7 }] };
    window.estimate = (name, frame) => {
      const [c, options] = frames[frame];
      return estimators[name].estimatePoses(c.rgb, c.depth, c.intrinsics, options);
    };
  });
});
after(() => h?.close());

test('three estimators (cpu, webgpu, cpu in a worker) in one page: every overlapping call equals its sequential result, in call order, none BUSY', async (t) => {
  const r = await h.run(async () => {
    const names = Object.keys(estimators);
    const sequential = {};
    const sequentialMs = {};
    for (const name of names) {
      // One WebGPU frame only: each call takes seconds on SwiftShader (the first a minute: shaders).
      for (const frame of name === 'webgpu' ? ['a'] : Object.keys(frames)) {
        const t = performance.now();
        sequential[`${name}/${frame}`] = T.poses(await estimate(name, frame));
        sequentialMs[`${name}/${frame}`] = Math.round(performance.now() - t);
      }
    }
    // Every call issued at once, interleaved across estimators, frames repeated; bad calls in the
    // middle must reject at once without disturbing the queued good ones.
    const plan = ['cpu/a', 'webgpu/a', 'worker/b', 'cpu/b', 'worker/a', 'cpu/bad', 'webgpu/bad', 'worker/bad', 'cpu/a', 'worker/b', 'cpu/b', 'worker/a'];
    const finished = [];
    const t0 = performance.now();
    const settled = await Promise.allSettled(
      plan.map((step, i) => {
        const [name, frame] = step.split('/');
        const [c] = frames.a;
        const call = frame === 'bad' ? estimators[name].estimatePoses(c.rgb, c.depth, { ...c.intrinsics, fx: 0 }) : estimate(name, frame);
        return call.then(
          (res) => {
            finished.push(i);
            return T.poses(res);
          },
          (e) => {
            finished.push(i);
            throw e;
          },
        );
      }),
    );
    window.sequential = sequential;
    return {
      backends: Object.fromEntries(names.map((n) => [n, [estimators[n].backend, estimators[n].inWorker]])),
      sequential,
      plan,
      sequentialMs,
      finished,
      ms: performance.now() - t0,
      settled: settled.map((s) => (s.status === 'fulfilled' ? { poses: s.value } : { error: { code: s.reason?.code, name: s.reason?.name, message: s.reason?.message, isMaskedFusionError: s.reason instanceof MF.MaskedFusionError, isError: s.reason instanceof Error } })),
    };
  });
  t.diagnostic(`sequential calls (ms): ${JSON.stringify(r.sequentialMs)}; ${r.plan.length} overlapping calls on ${Object.keys(r.backends).length} estimators settled in ${r.ms.toFixed(0)} ms`);
  assert.deepEqual(r.backends, { cpu: ['cpu', false], webgpu: ['webgpu', false], worker: ['cpu', true] });
  r.plan.forEach((step, i) => {
    const [name, frame] = step.split('/');
    const s = r.settled[i];
    if (frame === 'bad') {
      assertError(s.error, 'INVALID_INTRINSICS', step);
      return;
    }
    assert.ok(s.poses, `${step} (call ${i}) rejected: ${JSON.stringify(s.error)}`);
    assertSamePoses(s.poses, r.sequential[step], 0, `${step} (call ${i}) vs the same call made alone`);
  });
  // Bad input rejects before any queued work; each estimator's good calls finish in call order.
  const bad = r.plan.flatMap((step, i) => (step.endsWith('/bad') ? [i] : []));
  assert.deepEqual(r.finished.slice(0, bad.length).sort((x, y) => x - y), bad, 'the bad calls settled first');
  for (const name of Object.keys(r.backends)) {
    const mine = r.finished.filter((i) => r.plan[i].startsWith(`${name}/`) && !r.plan[i].endsWith('/bad'));
    assert.deepEqual(mine, [...mine].sort((x, y) => x - y), `${name}: calls finish in call order`);
  }
});

test('a burst of 8 overlapping calls on the cpu and worker estimators: all resolve, same as sequential', async () => {
  const r = await h.run(async () => {
    const plan = ['cpu/a', 'cpu/b', 'worker/a', 'cpu/a', 'worker/b', 'cpu/b', 'worker/a', 'cpu/a'];
    const burst = await Promise.all(plan.map((step) => estimate(...step.split('/')).then(T.poses)));
    return { plan, burst, sequential };
  });
  r.burst.forEach((p, i) => assertSamePoses(p, r.sequential[r.plan[i]], 0, `${r.plan[i]} (call ${i})`));
});

test('disposing one estimator with calls queued leaves the others and their queued calls intact', async () => {
  const r = await h.run(async () => {
    const spare = await MF.MaskedFusion.create({ model: T.MODEL_URL, backend: 'cpu' });
    const [c, options] = frames.a;
    const onSpare = [0, 1, 2].map(() => spare.estimatePoses(c.rgb, c.depth, c.intrinsics, options));
    const others = ['cpu/a', 'worker/a', 'cpu/a'];
    const onOthers = others.map((step) => estimate(...step.split('/')));
    const disposed = spare.dispose();
    const spareSettled = await Promise.allSettled(onSpare);
    await disposed;
    const results = await Promise.all(onOthers);
    return { others, sequential, spare: spareSettled.map((s) => (s.status === 'fulfilled' ? 'resolved' : s.reason.code)), results: results.map(T.poses) };
  });
  assert.deepEqual(r.spare, ['resolved', 'DISPOSED', 'DISPOSED'], 'the running call finishes, the queued ones reject');
  r.results.forEach((p, i) => assertSamePoses(p, r.sequential[r.others[i]], 0, `${r.others[i]} (call ${i})`));
});

test('below the SDK: overlapping raw wasm calls on one WebGPU estimator get BUSY; two raw estimators do not block each other', async () => {
  const r = await h.run(async () => {
    const wasm = await import('/pkg/wasm/maskedfusion.js');
    const bytes = await T.modelBytes();
    const gpu = await wasm.WasmEstimator.create(bytes, 'webgpu');
    const cpu = await wasm.WasmEstimator.create(bytes.slice(), 'cpu');
    const one = await T.canonical([1]);
    const metres = Float32Array.from(one.depth.data, (v) => v * 0.001);
    const k = one.intrinsics;
    const call = (e) => e.estimate(one.rgb.data, T.WIDTH, T.HEIGHT, 3, metres, k.fx, k.fy, k.cx, k.cy, '{"refineIterations":0}', one.masks[0].data, new Uint32Array([1])).then(() => 'ok', (err) => err.code);
    // The second call on the WebGPU estimator overlaps the first (suspended on a GPU read-back);
    // the CPU estimator's call runs meanwhile.
    const calls = await Promise.all([call(gpu), call(gpu), call(cpu)]);
    gpu.free();
    cpu.free();
    return calls;
  });
  assert.deepEqual(r, ['ok', 'BUSY', 'ok'], 'the raw API refuses an overlapping call on one estimator (the SDK queues instead), not on another');
});

test('after the overlapping calls, every estimator still gives its sequential result; dispose releases them', async () => {
  const r = await h.run(async () => {
    const out = { sequential };
    for (const name of Object.keys(estimators)) {
      out[name] = T.poses(await estimate(name, 'a'));
      await estimators[name].dispose();
      out[`${name}Disposed`] = estimators[name].disposed;
    }
    return out;
  });
  for (const name of ['cpu', 'webgpu', 'worker']) {
    assertSamePoses(r[name], r.sequential[`${name}/a`], 0, name);
    assert.equal(r[`${name}Disposed`], true);
  }
});
