/**
 * The module Web Worker of `worker: true`: one {@link LocalEngine} per worker, driven by
 * {@link WorkerRequest}s. Results go back as plain objects; errors as `{code, message}`.
 */

import { LocalEngine, glProjection, readMemoryUsage } from './engine.js';
import { MaskedFusionError, serializeError } from './errors.js';
import { isPoolThreadStart, runPoolThread, startPool, type PoolThreadReply } from './pool.js';
import type { WorkerReply, WorkerRequest } from './protocol.js';
import { loadWasm, loadedWasmModule, type Glue, type ThreadedGlue } from './wasm.js';

/** The part of `DedicatedWorkerGlobalScope` used here (the DOM lib does not declare it). */
interface WorkerScope {
  postMessage(message: WorkerReply | PoolThreadReply, transfer?: Transferable[]): void;
  addEventListener(type: 'message', listener: (event: MessageEvent<WorkerRequest>) => void): void;
  location: { href: string };
}

const scope = globalThis as unknown as WorkerScope;
let wasm: Glue | undefined;
let engine: LocalEngine | undefined;

function needWasm(): Glue {
  if (!wasm) throw new MaskedFusionError('INTERNAL', 'the worker got a request before its wasm module loaded');
  return wasm;
}

function needEngine(): LocalEngine {
  if (!engine) throw new MaskedFusionError('DISPOSED', 'this estimator was disposed');
  return engine;
}

async function handle(msg: WorkerRequest): Promise<{ value: unknown; transfer?: Transferable[] }> {
  switch (msg.kind) {
    case 'load': {
      const threaded = msg.threads > 1;
      const loaded = await loadWasm(msg.wasmUrl, (loaded, total) => scope.postMessage({ id: msg.id, kind: 'progress', loaded, total }), threaded);
      const module = loadedWasmModule();
      if (threaded && module) await startPool(loaded as unknown as ThreadedGlue, module, msg.threads, scope.location.href, msg.panicChannel);
      wasm = loaded;
      return { value: { threads: loaded.poolThreads() } };
    }
    case 'create':
      engine = await LocalEngine.create(needWasm(), msg.model, msg.backend);
      return { value: engine.info };
    case 'estimate':
      return { value: await needEngine().estimate(msg.request) };
    case 'projection': {
      const p = glProjection(needWasm(), msg.k, msg.width, msg.height, msg.near, msg.far);
      return { value: p, transfer: [p.buffer] };
    }
    case 'memory':
      return { value: readMemoryUsage(needWasm()) };
    case 'dispose':
      await engine?.dispose();
      engine = undefined;
      return { value: null };
  }
}

scope.addEventListener('message', (event) => {
  const msg: unknown = event.data;
  // A pool worker of the threaded build (`pool.ts`): it never takes requests.
  if (isPoolThreadStart(msg)) {
    void runPoolThread(msg, (reply) => scope.postMessage(reply));
    return;
  }
  handleRequest(msg as WorkerRequest);
});

function handleRequest(msg: WorkerRequest): void {
  handle(msg).then(
    ({ value, transfer }) => scope.postMessage({ id: msg.id, kind: 'ok', value }, transfer ?? []),
    (e: unknown) => scope.postMessage({ id: msg.id, kind: 'error', error: serializeError(e) }),
  );
}
