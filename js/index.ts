/**
 * maskedfusion: MaskedFusion 6D object pose estimation from RGB-D frames in the browser, on
 * WebGPU or the CPU (WebAssembly), optionally in a Web Worker.
 *
 * ```ts
 * import { MaskedFusion } from 'maskedfusion';
 * const est = await MaskedFusion.create({ model: '/models/lm.mfb', backend: 'auto', onProgress: console.log });
 * console.log(est.backend, est.fallbackReason);
 * const { objects } = await est.estimatePoses(rgb, depth, { fx, fy, cx, cy }, { masks });
 * for (const o of objects) console.log(o.classId, o.translation, o.quaternion);
 * await est.dispose();
 * ```
 *
 * @packageDocumentation
 */

import { MaskedFusion } from './estimator.js';
import { toMaskedFusionError } from './errors.js';
import { readFrame, type PreparedFrame } from './inputs.js';
import type { DepthInput, EstimateOptions, IntrinsicsInput, PoseResult, RgbInput } from './types.js';

export { MaskedFusion } from './estimator.js';
export { MaskedFusionError, type MaskedFusionErrorCode } from './errors.js';
export { clearModelCache, MODEL_CACHE } from './model.js';
export { cameraProjection, toThreeMatrix } from './three.js';
export type {
  Backend,
  BackendPreference,
  CreateOptions,
  DepthInput,
  DepthMetres,
  DepthUint16,
  EstimateOptions,
  IntrinsicsInput,
  LabelImageInput,
  LoadPhase,
  LoadProgress,
  MasksInput,
  MatrixIntrinsics,
  MemoryUsage,
  ModelSource,
  ObjectClass,
  ObjectMaskInput,
  ObjectPose,
  ObjectTimings,
  PinholeIntrinsics,
  PixelBox,
  PoseResult,
  PoseVote,
  ProjectionIntrinsics,
  RgbInput,
  RgbPixels,
  Viewport,
  XRDepthLike,
} from './types.js';

let shared: Promise<MaskedFusion> | undefined;

/**
 * The estimator behind the top-level {@link estimatePoses}: `model: 'default'`, `backend: 'auto'`,
 * created on first use (a failed or disposed one is created again on the next call).
 */
export function defaultEstimator(): Promise<MaskedFusion> {
  const current = shared;
  if (current) {
    return current.then((est) => (est.disposed && shared === current ? ((shared = undefined), defaultEstimator()) : est));
  }
  const created = MaskedFusion.create({ model: 'default' });
  shared = created;
  created.catch(() => {
    if (shared === created) shared = undefined;
  });
  return created;
}

/**
 * {@link MaskedFusion.estimatePoses} on the {@link defaultEstimator} (rejects with
 * `NO_DEFAULT_MODEL` while this build ships no model). Inputs are checked before the model loads.
 */
export async function estimatePoses(rgb: RgbInput, depth: DepthInput, intrinsics: IntrinsicsInput, options?: EstimateOptions): Promise<PoseResult> {
  let frame: PreparedFrame;
  try {
    frame = readFrame(rgb, depth, intrinsics, options);
  } catch (e) {
    throw toMaskedFusionError(e);
  }
  return (await defaultEstimator())._estimatePrepared(frame);
}
