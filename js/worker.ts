/**
 * The module Web Worker of `worker: true`: one {@link LocalEngine} per worker, driven by
 * {@link WorkerRequest}s. Results go back as plain objects; errors as `{code, message}`.
 */

import { LocalEngine, glProjection, readMemoryUsage } from './engine.js';
import { MaskedFusionError, serializeError } from './errors.js';
import type { WorkerReply, WorkerRequest } from './protocol.js';
import { loadWasm, type Glue } from './wasm.js';

/** The part of `DedicatedWorkerGlobalScope` used here (the DOM lib does not declare it). */
interface WorkerScope {
  postMessage(message: WorkerReply, transfer?: Transferable[]): void;
  addEventListener(type: 'message', listener: (event: MessageEvent<WorkerRequest>) => void): void;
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
    case 'load':
      wasm = await loadWasm(msg.wasmUrl, (loaded, total) => scope.postMessage({ id: msg.id, kind: 'progress', loaded, total }));
      return { value: null };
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
  const msg = event.data;
  handle(msg).then(
    ({ value, transfer }) => scope.postMessage({ id: msg.id, kind: 'ok', value }, transfer ?? []),
    (e: unknown) => scope.postMessage({ id: msg.id, kind: 'error', error: serializeError(e) }),
  );
});
