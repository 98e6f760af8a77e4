/**
 * The CPU backend's thread pool (threaded build, `src/web/threads.rs`): the estimator worker is
 * thread 0 of rayon's pool, the others run in nested Web Workers that it starts. Each pool worker is `worker.js` again: it
 * instantiates the same compiled module on the same shared memory and gives itself to one pool
 * thread for good. Ending the estimator worker ends them (nested workers die with their parent).
 */

import { MaskedFusionError, toMaskedFusionError } from './errors.js';
import type { ThreadedGlue } from './wasm.js';

/** Estimator worker → pool worker: the one message a pool worker gets. */
export interface PoolThreadStart {
  kind: 'pool-thread';
  module: WebAssembly.Module;
  memory: WebAssembly.Memory;
  index: number;
  /** The page's `BroadcastChannel` for this pool's panics (`worker-client.ts`). */
  panicChannel: string;
}

/** Pool worker → estimator worker. */
export type PoolThreadReply = { kind: 'pool-ready' } | { kind: 'pool-error'; message: string };

/** The stack of each pool thread: gemm and the transforms keep their buffers on the heap. */
const POOL_STACK_BYTES = 2 << 20;

/** Whether a message is a {@link PoolThreadStart}. */
export function isPoolThreadStart(msg: unknown): msg is PoolThreadStart {
  return typeof msg === 'object' && msg !== null && (msg as { kind?: unknown }).kind === 'pool-thread';
}

/**
 * Starts `threads − 1` pool workers from `workerUrl` (this worker's own script) on `glue`'s module
 * and memory, then builds the pool of `threads`: this worker is thread 0 (it runs the networks and
 * takes part in their parallel loops), each waiting worker gets one of the others. Resolves once
 * every thread runs. Must come before any work on the module.
 */
export async function startPool(glue: ThreadedGlue, module: WebAssembly.Module, threads: number, workerUrl: string, panicChannel: string): Promise<number> {
  const memory = glue.sharedMemory() as WebAssembly.Memory;
  const workers: Worker[] = [];
  const started = Array.from({ length: threads - 1 }, (_, i) => i + 1).map((index) =>
    new Promise<void>((resolve, reject) => {
      let worker: Worker;
      try {
        worker = new Worker(workerUrl, { type: 'module', name: `maskedfusion-pool-${index}` });
      } catch (e) {
        reject(new MaskedFusionError('WORKER', `cannot start pool worker ${index}: ${e instanceof Error ? e.message : String(e)}`, { cause: e }));
        return;
      }
      workers.push(worker);
      worker.addEventListener('message', (e: MessageEvent<PoolThreadReply>) => {
        if (e.data.kind === 'pool-ready') resolve();
        else reject(new MaskedFusionError('WORKER', `pool worker ${index} failed: ${e.data.message}`));
      });
      worker.addEventListener('error', (e: ErrorEvent) => {
        e.preventDefault();
        reject(new MaskedFusionError('WORKER', `pool worker ${index} failed: ${e.message || 'it could not load'}`));
      });
      const start: PoolThreadStart = { kind: 'pool-thread', module, memory, index, panicChannel };
      worker.postMessage(start);
    }),
  );
  try {
    await Promise.all(started);
    glue.buildThreadPool(threads);
  } catch (e) {
    // A pool missing a thread would leave work queued for it forever: end them all.
    for (const w of workers) w.terminate();
    throw toMaskedFusionError(e);
  }
  poolWorkers = workers;
  return glue.poolThreads();
}

/** The pool's workers, kept referenced for the life of this worker. */
let poolWorkers: Worker[] = [];

/**
 * Runs in a pool worker: instantiates the threaded build on the shared memory, reports ready and
 * waits for its pool thread, which it then runs for good.
 */
export async function runPoolThread(start: PoolThreadStart, post: (reply: PoolThreadReply) => void): Promise<void> {
  let glue: ThreadedGlue;
  try {
    glue = await import('./wasm-threads/maskedfusion.js');
    await glue.default({ module_or_path: start.module, memory: start.memory, thread_stack_size: POOL_STACK_BYTES });
  } catch (e) {
    post({ kind: 'pool-error', message: e instanceof Error ? e.message : String(e) });
    return;
  }
  // The Rust panic hook (`src/web/mod.rs`) calls this on the panicking thread before it traps.
  (globalThis as Record<string, unknown>)['__maskedfusionPanic'] = (message: unknown) => {
    const channel = new BroadcastChannel(start.panicChannel);
    channel.postMessage(String(message));
    channel.close();
  };
  post({ kind: 'pool-ready' });
  try {
    glue.runPoolThread();
  } catch (e) {
    // Only a pool built wrongly gets here; the estimator worker already counted this thread.
    console.error(`maskedfusion pool thread ${start.index}: ${e instanceof Error ? e.message : String(e)}`);
  }
}
