/**
 * Helpers for drawing results with WebGL / three.js.
 *
 * The pose of each object comes as `glModelMatrix`: the model-view matrix in the GL camera frame
 * (y up, −z forward), column-major. With a three.js camera at the origin looking down −z (the
 * default), put each object's mesh (in metres, in the model's own frame) under the scene directly:
 *
 * ```ts
 * camera.projectionMatrix.fromArray(await cameraProjection(intrinsics, width, height, 0.01, 10));
 * camera.projectionMatrixInverse.copy(camera.projectionMatrix).invert();
 * mesh.matrixAutoUpdate = false;
 * mesh.matrix.fromArray(toThreeMatrix(object));
 * ```
 */

import { readIntrinsics } from './intrinsics.js';
import { glProjection } from './engine.js';
import { toMaskedFusionError } from './errors.js';
import type { IntrinsicsInput, ObjectPose } from './types.js';

/**
 * The object's model-view matrix for three.js's `Matrix4.fromArray` (column-major, GL camera
 * frame): a copy of {@link ObjectPose.glModelMatrix}, `diag(1, −1, −1, 1) · modelMatrix`.
 */
export function toThreeMatrix(pose: Pick<ObjectPose, 'glModelMatrix'>): number[] {
  return [...pose.glModelMatrix];
}

/**
 * The column-major GL projection matrix for drawing over a `width × height` image taken with
 * `intrinsics`, with clip planes `near` and `far` (metres); the wasm `projectionFromIntrinsics`.
 * Loads the wasm module on this thread if no estimator did (worker-mode pages can use
 * {@link MaskedFusion.cameraProjection} instead). Rejects with `INVALID_INTRINSICS` or
 * `INVALID_ARGUMENT`.
 */
export async function cameraProjection(intrinsics: IntrinsicsInput, width: number, height: number, near = 0.01, far = 100): Promise<Float32Array> {
  try {
    const k = readIntrinsics(intrinsics);
    const { loadWasm } = await import('./wasm.js');
    return glProjection(await loadWasm(undefined, () => {}), k, width, height, near, far);
  } catch (e) {
    throw toMaskedFusionError(e);
  }
}
