/**
 * What runs the networks: the wasm module on this thread ({@link LocalEngine}) or in a worker
 * (`worker-client.ts`). Both take validated {@link FrameRequest}s and one call at a time.
 */

import { MaskedFusionError, toMaskedFusionError } from './errors.js';
import type { FrameRequest } from './inputs.js';
import { unlessPanicked } from './panic.js';
import type { Glue } from './wasm.js';
import type { Backend, BackendPreference, MemoryUsage, ObjectClass, PinholeIntrinsics, PoseResult } from './types.js';
import type { WasmEstimator } from './wasm/maskedfusion.js';

/** What an engine reports once its model is loaded. */
export interface EngineInfo {
  backend: Backend;
  fallbackReason: string | undefined;
  classes: ObjectClass[];
  hasSegmentation: boolean;
}

/** A loaded model, one call at a time. */
export interface Engine {
  readonly info: EngineInfo;
  estimate(req: FrameRequest): Promise<PoseResult>;
  projection(k: PinholeIntrinsics, width: number, height: number, near: number, far: number): Promise<Float32Array>;
  /** Memory of the wasm instance that runs this engine. */
  memoryUsage(): Promise<MemoryUsage>;
  /** Frees the model (and ends the worker). */
  dispose(): Promise<void>;
}

/** The wasm `memoryUsage()` of this thread's instance. */
export function readMemoryUsage(wasm: Glue): MemoryUsage {
  const raw = wasm.memoryUsage() as Record<string, unknown>;
  return {
    wasmMemoryBytes: Number(raw['wasmMemoryBytes']),
    heapBytesInUse: Number(raw['heapBytesInUse']),
    heapPeakBytes: Number(raw['heapPeakBytes']),
  };
}

/** The column-major GL projection of `k` (the wasm `projectionFromIntrinsics`). */
export function glProjection(wasm: Glue, k: PinholeIntrinsics, width: number, height: number, near: number, far: number): Float32Array {
  try {
    return wasm.projectionFromIntrinsics(k.fx, k.fy, k.cx, k.cy, width, height, near, far);
  } catch (e) {
    throw toMaskedFusionError(e);
  }
}

/** One class as the wasm `classes()` gives it (camelCase, `JsClass` in `src/web/mod.rs`). */
function toObjectClass(raw: Record<string, unknown>): ObjectClass {
  return {
    objId: Number(raw['objId']),
    name: String(raw['name']),
    label: Number(raw['label']),
    diameter: Number(raw['diameter']),
    symmetric: raw['symmetric'] === true,
  };
}

/** A model loaded by the wasm module of this thread. */
export class LocalEngine implements Engine {
  readonly info: EngineInfo;
  #wasm: Glue;
  #estimator: WasmEstimator | undefined;

  private constructor(wasm: Glue, estimator: WasmEstimator, info: EngineInfo) {
    this.#wasm = wasm;
    this.#estimator = estimator;
    this.info = info;
  }

  /** Loads `model` (bundle bytes, or the build's embedded `'default'`) on `backend`. */
  static async create(wasm: Glue, model: Uint8Array | 'default', backend: BackendPreference): Promise<LocalEngine> {
    const bytes = model === 'default' ? wasm.defaultModel() : model;
    if (model === 'default' && bytes.byteLength === 0) {
      throw new MaskedFusionError('NO_DEFAULT_MODEL', "this build ships no default model: pass model as a URL or bytes (e.g. a bundle from 'maskedfusion init-bundle' or training)");
    }
    let estimator: WasmEstimator;
    try {
      estimator = await unlessPanicked(() => wasm.WasmEstimator.create(bytes, backend));
    } catch (e) {
      throw toMaskedFusionError(e);
    }
    try {
      const info: EngineInfo = {
        backend: estimator.backend as Backend,
        fallbackReason: estimator.fallbackReason ?? undefined,
        classes: (estimator.classes() as Record<string, unknown>[]).map(toObjectClass),
        hasSegmentation: estimator.hasSegmentation(),
      };
      return new LocalEngine(wasm, estimator, info);
    } catch (e) {
      estimator.free();
      throw toMaskedFusionError(e);
    }
  }

  async estimate(req: FrameRequest): Promise<PoseResult> {
    const est = this.#estimator;
    if (!est) throw new MaskedFusionError('DISPOSED', 'this estimator was disposed');
    const k = req.intrinsics;
    try {
      return (await unlessPanicked(() => est.estimate(
        req.rgb, req.width, req.height, req.channels, req.depth,
        k.fx, k.fy, k.cx, k.cy,
        JSON.stringify(req.options), req.masks, req.maskClasses,
      ))) as PoseResult;
    } catch (e) {
      throw toMaskedFusionError(e);
    }
  }

  async projection(k: PinholeIntrinsics, width: number, height: number, near: number, far: number): Promise<Float32Array> {
    return glProjection(this.#wasm, k, width, height, near, far);
  }

  async memoryUsage(): Promise<MemoryUsage> {
    return readMemoryUsage(this.#wasm);
  }

  async dispose(): Promise<void> {
    const est = this.#estimator;
    this.#estimator = undefined;
    if (est) {
      est.dispose();
      est.free();
    }
  }
}
