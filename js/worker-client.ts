/**
 * The page side of worker mode: an {@link Engine} whose wasm module runs in a module Web Worker.
 * Frame buffers are transferred (the SDK's own copies, see `inputs.ts`), never copied again.
 */

import type { Engine, EngineInfo } from './engine.js';
import { MaskedFusionError, deserializeError } from './errors.js';
import type { ByteProgress } from './fetch.js';
import { transferables, type FrameRequest } from './inputs.js';
import type { WorkerReply, WorkerRequest, WorkerValues } from './protocol.js';
import type { BackendPreference, MemoryUsage, PinholeIntrinsics, PoseResult } from './types.js';

type Pending = { resolve: (v: unknown) => void; reject: (e: MaskedFusionError) => void; onProgress?: ByteProgress };

/** A {@link WorkerRequest} before {@link WorkerConnection.call} numbers it (`Omit` distributed over the union). */
type Request = WorkerRequest extends infer R ? (R extends { id: number } ? Omit<R, 'id'> : never) : never;

/** One worker and its request/reply bookkeeping. */
export class WorkerConnection {
  #worker: Worker;
  #pending = new Map<number, Pending>();
  #nextId = 1;
  #dead: MaskedFusionError | undefined;

  private constructor(worker: Worker) {
    this.#worker = worker;
    worker.addEventListener('message', (e: MessageEvent<WorkerReply>) => this.#onReply(e.data));
    worker.addEventListener('error', (e: ErrorEvent) => {
      e.preventDefault();
      this.#die(new MaskedFusionError('WORKER', `the maskedfusion worker failed: ${e.message || 'it could not load (is worker.js served next to the SDK, from the page origin?)'}`));
    });
    worker.addEventListener('messageerror', () => this.#die(new MaskedFusionError('WORKER', 'a message from the maskedfusion worker could not be read')));
  }

  /** The CPU backend's thread count in the worker (its pool's size, or 1). */
  threads = 1;
  /**
   * Where the threaded build's pool workers report a Rust panic (`pool.ts`): the estimator worker
   * then waits on the dead thread forever and cannot answer, so the page must hear it directly.
   */
  #panics: BroadcastChannel | undefined;

  /** Starts the worker and loads the wasm module in it (`threads` > 1: the threaded build, with a pool of that size). */
  static async start(wasmUrl: string, threads: number, onBytes: ByteProgress): Promise<WorkerConnection> {
    let worker: Worker;
    try {
      worker = new Worker(new URL('./worker.js', import.meta.url), { type: 'module', name: 'maskedfusion' });
    } catch (e) {
      throw new MaskedFusionError('WORKER', `cannot start the maskedfusion worker (module workers must come from the page origin): ${e instanceof Error ? e.message : String(e)}`, { cause: e });
    }
    const connection = new WorkerConnection(worker);
    let panicChannel = '';
    if (threads > 1) {
      panicChannel = `maskedfusion-pool-panic-${Date.now().toString(36)}-${Math.random().toString(36).slice(2)}`;
      connection.#panics = new BroadcastChannel(panicChannel);
      connection.#panics.onmessage = (e: MessageEvent<unknown>) => {
        connection.#die(new MaskedFusionError('INTERNAL', `${String(e.data)} — in a pool thread; this estimator's worker is unusable now`));
      };
    }
    try {
      connection.threads = (await connection.call({ kind: 'load', wasmUrl, threads, panicChannel }, [], onBytes)).threads;
    } catch (e) {
      connection.terminate();
      throw e;
    }
    return connection;
  }

  /** Sends one request; resolves to its reply. */
  call<K extends Request['kind']>(msg: Extract<Request, { kind: K }>, transfer: Transferable[] = [], onProgress?: ByteProgress): Promise<WorkerValues[K]> {
    if (this.#dead) return Promise.reject(this.#dead);
    const id = this.#nextId++;
    return new Promise<WorkerValues[K]>((resolve, reject) => {
      const pending: Pending = { resolve: resolve as (v: unknown) => void, reject };
      if (onProgress) pending.onProgress = onProgress;
      this.#pending.set(id, pending);
      try {
        this.#worker.postMessage({ ...msg, id } as WorkerRequest, transfer);
      } catch (e) {
        this.#pending.delete(id);
        reject(new MaskedFusionError('WORKER', `cannot send to the worker: ${e instanceof Error ? e.message : String(e)}`, { cause: e }));
      }
    });
  }

  #onReply(reply: WorkerReply): void {
    const pending = this.#pending.get(reply.id);
    if (!pending) return;
    if (reply.kind === 'progress') {
      pending.onProgress?.(reply.loaded, reply.total);
      return;
    }
    this.#pending.delete(reply.id);
    if (reply.kind === 'ok') pending.resolve(reply.value);
    else pending.reject(deserializeError(reply.error));
  }

  #die(error: MaskedFusionError): void {
    this.#dead ??= error;
    this.#panics?.close();
    this.#panics = undefined;
    for (const p of this.#pending.values()) p.reject(error);
    this.#pending.clear();
    this.#worker.terminate();
  }

  /** Ends the worker; pending calls reject with `DISPOSED`. */
  terminate(): void {
    this.#die(new MaskedFusionError('DISPOSED', 'this estimator was disposed'));
  }
}

/** A model loaded in a worker. */
export class WorkerEngine implements Engine {
  readonly info: EngineInfo;
  #connection: WorkerConnection;

  private constructor(connection: WorkerConnection, info: EngineInfo) {
    this.#connection = connection;
    this.info = info;
  }

  /** Loads the model in the worker; `model` is transferred when `owned`, else copied. */
  static async create(connection: WorkerConnection, model: Uint8Array | 'default', owned: boolean, backend: BackendPreference): Promise<WorkerEngine> {
    const transfer: Transferable[] = [];
    let bytes = model;
    if (bytes !== 'default') {
      if (!owned) bytes = bytes.slice();
      transfer.push(bytes.buffer as ArrayBuffer);
    }
    const info = await connection.call({ kind: 'create', model: bytes, backend }, transfer);
    return new WorkerEngine(connection, info);
  }

  async estimate(req: FrameRequest): Promise<PoseResult> {
    return (await this.#connection.call({ kind: 'estimate', request: req }, transferables(req))) as PoseResult;
  }

  projection(k: PinholeIntrinsics, width: number, height: number, near: number, far: number): Promise<Float32Array> {
    return this.#connection.call({ kind: 'projection', k, width, height, near, far });
  }

  memoryUsage(): Promise<MemoryUsage> {
    return this.#connection.call({ kind: 'memory' });
  }

  async dispose(): Promise<void> {
    try {
      await this.#connection.call({ kind: 'dispose' });
    } catch {
      // A dead worker has nothing left to free.
    } finally {
      this.#connection.terminate();
    }
  }
}
