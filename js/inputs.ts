/**
 * One call's inputs → a {@link FrameRequest}: every check happens here, before any work, and every
 * buffer in the result is the SDK's own (callers may reuse theirs once the call returns; worker
 * mode transfers these without copying again).
 */

import { fail } from './errors.js';
import { readDepth } from './depth.js';
import { readRgb } from './image.js';
import { readIntrinsics } from './intrinsics.js';
import { bindMasks, readMasks, type MaskSet } from './masks.js';
import { readOptions, type WasmOptions } from './options.js';
import type { DepthInput, EstimateOptions, IntrinsicsInput, ObjectClass, PinholeIntrinsics, RgbInput } from './types.js';

/** A validated frame, in the layout of the wasm `WasmEstimator.estimate`. */
export interface FrameRequest {
  rgb: Uint8Array;
  width: number;
  height: number;
  channels: 3 | 4;
  /** Metres, 0 = no reading. */
  depth: Float32Array;
  intrinsics: PinholeIntrinsics;
  options: WasmOptions;
  /** `maskClasses.length` concatenated masks; both empty = let SegNet segment. */
  masks: Uint8Array;
  maskClasses: Uint32Array;
}

/** A validated frame before it meets a model (the masks' classes are not checked yet). */
export interface PreparedFrame {
  rgb: Uint8Array;
  width: number;
  height: number;
  channels: 3 | 4;
  depth: Float32Array;
  intrinsics: PinholeIntrinsics;
  options: WasmOptions;
  /** `undefined` = no masks given (SegNet). */
  masks: MaskSet | undefined;
}

/** What {@link bindFrame} needs to know of the model. */
export interface ModelInfo {
  classes: readonly ObjectClass[];
  hasSegmentation: boolean;
}

/** Checks and converts everything that does not depend on the model. */
export function readFrame(rgb: RgbInput, depth: DepthInput, intrinsics: IntrinsicsInput, options?: EstimateOptions): PreparedFrame {
  const image = readRgb(rgb);
  const metres = readDepth(depth, image.width, image.height);
  const k = readIntrinsics(intrinsics, image);
  const { wasm, masks } = readOptions(options);
  return {
    rgb: image.data,
    width: image.width,
    height: image.height,
    channels: image.channels,
    depth: metres,
    intrinsics: k,
    options: wasm,
    masks: masks === undefined ? undefined : readMasks(masks, image.width, image.height),
  };
}

/**
 * Checks the frame against the model. Returns `null` when there is nothing to pose (an empty mask
 * list, or a label image with no known object).
 */
export function bindFrame(frame: PreparedFrame, model: ModelInfo): FrameRequest | null {
  const known = new Set(model.classes.map((c) => c.objId));
  const only = frame.options.classes;
  if (only) {
    const unknown = only.find((id) => !known.has(id));
    if (unknown !== undefined) fail('INVALID_ARGUMENT', `classes: the model has no class with id ${unknown} (it knows ${[...known].join(', ')})`);
  }
  let masks: Uint8Array = new Uint8Array(0);
  let maskClasses: Uint32Array = new Uint32Array(0);
  if (frame.masks === undefined) {
    if (!model.hasSegmentation) fail('INVALID_MASK', 'this model has no segmentation network: pass options.masks');
  } else {
    const bound = bindMasks(frame.masks, known, frame.width, frame.height);
    if (bound.classIds.length === 0) return null;
    masks = bound.data;
    maskClasses = Uint32Array.from(bound.classIds);
  }
  const { rgb, width, height, channels, depth, intrinsics, options } = frame;
  return { rgb, width, height, channels, depth, intrinsics, options, masks, maskClasses };
}

/** The buffers a worker call can transfer. */
export function transferables(req: FrameRequest): ArrayBuffer[] {
  const buffers = [req.rgb.buffer, req.depth.buffer, req.masks.buffer, req.maskClasses.buffer] as ArrayBuffer[];
  return [...new Set(buffers)].filter((b) => b.byteLength > 0);
}
