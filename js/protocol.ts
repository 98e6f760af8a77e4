/** The messages between {@link WorkerEngine} (page) and `worker.ts`. Each request gets one reply. */

import type { EngineInfo } from './engine.js';
import type { SerializedError } from './errors.js';
import type { FrameRequest } from './inputs.js';
import type { BackendPreference, MemoryUsage, PinholeIntrinsics } from './types.js';

/** Page → worker. */
export type WorkerRequest =
  | { id: number; kind: 'load'; wasmUrl: string; threads: number; panicChannel: string }
  | { id: number; kind: 'create'; model: Uint8Array | 'default'; backend: BackendPreference }
  | { id: number; kind: 'estimate'; request: FrameRequest }
  | { id: number; kind: 'projection'; k: PinholeIntrinsics; width: number; height: number; near: number; far: number }
  | { id: number; kind: 'memory' }
  | { id: number; kind: 'dispose' };

/** Worker → page: a reply, or wasm download progress for request `id`. */
export type WorkerReply =
  | { id: number; kind: 'ok'; value: unknown }
  | { id: number; kind: 'error'; error: SerializedError }
  | { id: number; kind: 'progress'; loaded: number; total: number | undefined };

/** The reply value of each request kind. */
export interface WorkerValues {
  /** The CPU backend's thread count in the worker. */
  load: { threads: number };
  create: EngineInfo;
  estimate: unknown;
  projection: Float32Array;
  memory: MemoryUsage;
  dispose: null;
}
