/**
 * {@link EstimateOptions} → the wasm API's options (serde camelCase JSON of the Rust
 * `EstimateOptions`) plus the masks, with the same range checks as the Rust side.
 */

import { fail } from './errors.js';
import type { EstimateOptions, MasksInput, PoseVote } from './types.js';

/** The options the wasm module reads; absent fields take the Rust defaults. */
export interface WasmOptions {
  refineIterations?: number;
  classes?: number[] | null;
  minPixels?: number;
  seed?: number;
  icpIterations?: number;
  poseVote?: PoseVote;
  poseHypotheses?: number;
  poseTurns?: number;
  poseFlips?: boolean;
  segnetFlip?: boolean;
  segnetBlobs?: boolean;
  segnetGrow?: boolean;
  minDepthFit?: number | null;
}

const KNOWN_KEYS: ReadonlySet<string> = new Set(['refineIterations', 'classes', 'masks', 'minPixels', 'seed', 'icpIterations', 'poseVote', 'poseHypotheses', 'poseTurns', 'poseFlips', 'segnetFlip', 'segnetBlobs', 'segnetGrow', 'minDepthFit']);
const POSE_VOTES: ReadonlySet<string> = new Set<PoseVote>(['most-confident', 'mean']);
const MAX_REFINE_ITERATIONS = 32;
const MAX_ICP_ITERATIONS = 100;
const MAX_POSE_TURNS = 12;
const MAX_POSE_HYPOTHESES = 17;

function isCount(v: unknown): v is number {
  return typeof v === 'number' && Number.isSafeInteger(v) && v >= 0;
}

/** Splits and checks the options. */
export function readOptions(options: EstimateOptions | undefined): { wasm: WasmOptions; masks: MasksInput | undefined } {
  if (options === undefined || options === null) return { wasm: {}, masks: undefined };
  if (typeof options !== 'object' || Array.isArray(options)) fail('INVALID_ARGUMENT', 'options must be an object');
  for (const key of Object.keys(options)) {
    if (!KNOWN_KEYS.has(key)) fail('INVALID_ARGUMENT', `unknown option '${key}' (known: ${[...KNOWN_KEYS].join(', ')})`);
  }
  const wasm: WasmOptions = {};
  const { refineIterations, classes, minPixels, seed, icpIterations, poseVote, poseHypotheses, poseTurns, poseFlips, segnetFlip, segnetBlobs, segnetGrow, minDepthFit } = options;
  if (refineIterations !== undefined) {
    if (!isCount(refineIterations) || refineIterations > MAX_REFINE_ITERATIONS) {
      fail('INVALID_ARGUMENT', `refineIterations must be an integer in 0..=${MAX_REFINE_ITERATIONS} (got ${String(refineIterations)})`);
    }
    wasm.refineIterations = refineIterations;
  }
  if (classes !== undefined && classes !== null) {
    if (!Array.isArray(classes) || !classes.every((c) => isCount(c) && c <= 0xffff_ffff)) {
      fail('INVALID_ARGUMENT', 'classes must be an array of object ids (non-negative integers) or null');
    }
    wasm.classes = [...classes];
  }
  if (minPixels !== undefined) {
    if (!isCount(minPixels) || minPixels < 1) fail('INVALID_ARGUMENT', `minPixels must be an integer ≥ 1 (got ${String(minPixels)})`);
    wasm.minPixels = minPixels;
  }
  if (seed !== undefined) {
    if (!isCount(seed)) fail('INVALID_ARGUMENT', `seed must be a non-negative safe integer (got ${String(seed)})`);
    wasm.seed = seed;
  }
  if (icpIterations !== undefined) {
    if (!isCount(icpIterations) || icpIterations > MAX_ICP_ITERATIONS) {
      fail('INVALID_ARGUMENT', `icpIterations must be an integer in 0..=${MAX_ICP_ITERATIONS} (got ${String(icpIterations)})`);
    }
    wasm.icpIterations = icpIterations;
  }
  if (poseVote !== undefined) {
    if (typeof poseVote !== 'string' || !POSE_VOTES.has(poseVote)) {
      fail('INVALID_ARGUMENT', `poseVote must be one of ${[...POSE_VOTES].map((v) => `'${v}'`).join(', ')} (got ${JSON.stringify(poseVote) ?? String(poseVote)})`);
    }
    wasm.poseVote = poseVote;
  }
  if (poseHypotheses !== undefined) {
    if (!isCount(poseHypotheses) || poseHypotheses < 1 || poseHypotheses > MAX_POSE_HYPOTHESES) {
      fail('INVALID_ARGUMENT', `poseHypotheses must be an integer in 1..=${MAX_POSE_HYPOTHESES} (got ${String(poseHypotheses)})`);
    }
    wasm.poseHypotheses = poseHypotheses;
  }
  if (poseTurns !== undefined) {
    if (!isCount(poseTurns) || poseTurns === 1 || poseTurns > MAX_POSE_TURNS) {
      fail('INVALID_ARGUMENT', `poseTurns must be 0 (off) or an integer in 2..=${MAX_POSE_TURNS} (got ${String(poseTurns)})`);
    }
    wasm.poseTurns = poseTurns;
  }
  if (poseFlips !== undefined) {
    if (typeof poseFlips !== 'boolean') fail('INVALID_ARGUMENT', `poseFlips must be true or false (got ${JSON.stringify(poseFlips) ?? String(poseFlips)})`);
    wasm.poseFlips = poseFlips;
  }
  if (segnetFlip !== undefined) {
    if (typeof segnetFlip !== 'boolean') fail('INVALID_ARGUMENT', `segnetFlip must be true or false (got ${JSON.stringify(segnetFlip) ?? String(segnetFlip)})`);
    wasm.segnetFlip = segnetFlip;
  }
  if (segnetBlobs !== undefined) {
    if (typeof segnetBlobs !== 'boolean') fail('INVALID_ARGUMENT', `segnetBlobs must be true or false (got ${JSON.stringify(segnetBlobs) ?? String(segnetBlobs)})`);
    wasm.segnetBlobs = segnetBlobs;
  }
  if (segnetGrow !== undefined) {
    if (typeof segnetGrow !== 'boolean') fail('INVALID_ARGUMENT', `segnetGrow must be true or false (got ${JSON.stringify(segnetGrow) ?? String(segnetGrow)})`);
    wasm.segnetGrow = segnetGrow;
  }
  if (minDepthFit !== undefined && minDepthFit !== null) {
    if (typeof minDepthFit !== 'number' || !(minDepthFit >= -1 && minDepthFit <= 1)) {
      fail('INVALID_ARGUMENT', `minDepthFit must be a number in -1..=1 or null (got ${JSON.stringify(minDepthFit) ?? String(minDepthFit)})`);
    }
    wasm.minDepthFit = minDepthFit;
  }
  return { wasm, masks: options.masks };
}
