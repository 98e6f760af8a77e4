/**
 * Caller-supplied segmentation → the wasm API's layout: `n` concatenated `width × height` byte
 * masks (1 = inside) and their object ids.
 */

import { fail } from './errors.js';
import { isDimension } from './image.js';
import type { LabelImageInput, MasksInput, ObjectMaskInput } from './types.js';

/** Masks in the wasm layout; `fromLabels` marks masks that came from a label image. */
export interface MaskSet {
  data: Uint8Array;
  classIds: number[];
  fromLabels: boolean;
}

function checkSize(what: string, w: unknown, h: unknown, length: number, width: number, height: number): void {
  if (!isDimension(w) || !isDimension(h)) {
    fail('SIZE_MISMATCH', `${what} width and height must be positive integers (got ${String(w)}×${String(h)})`);
  }
  if (w !== width || h !== height) fail('SIZE_MISMATCH', `${what} is ${w}×${h} but the colour image is ${width}×${height}`);
  if (length !== width * height) fail('SIZE_MISMATCH', `${what} has ${length} values; ${width}×${height} needs ${width * height}`);
}

function isClassId(v: unknown): v is number {
  return typeof v === 'number' && Number.isSafeInteger(v) && v >= 0 && v <= 0xffff_ffff;
}

function fromObjectMasks(list: ObjectMaskInput[], width: number, height: number): MaskSet {
  const n = width * height;
  const data = new Uint8Array(list.length * n);
  const classIds: number[] = [];
  list.forEach((m, i) => {
    if (typeof m !== 'object' || m === null) fail('INVALID_MASK', `masks[${i}] must be {classId, data, width, height}`);
    if (!isClassId(m.classId)) fail('INVALID_MASK', `masks[${i}].classId must be a non-negative integer (got ${String(m.classId)})`);
    if (!(m.data instanceof Uint8Array || m.data instanceof Uint8ClampedArray)) {
      fail('INVALID_MASK', `masks[${i}].data must be a Uint8Array or Uint8ClampedArray`);
    }
    checkSize(`masks[${i}]`, m.width, m.height, m.data.length, width, height);
    const src = m.data;
    const offset = i * n;
    for (let p = 0; p < n; p++) data[offset + p] = src[p] !== 0 ? 1 : 0;
    classIds.push(m.classId);
  });
  return { data, classIds, fromLabels: false };
}

function fromLabelImage(input: LabelImageInput, width: number, height: number): MaskSet {
  const labels = input.labels;
  if (!(labels instanceof Uint8Array || labels instanceof Uint8ClampedArray || labels instanceof Uint16Array)) {
    fail('INVALID_MASK', 'masks.labels must be a Uint8Array, Uint8ClampedArray or Uint16Array');
  }
  checkSize('the label image', input.width, input.height, labels.length, width, height);
  const present = new Set<number>();
  for (let p = 0; p < labels.length; p++) present.add(labels[p] as number);
  present.delete(0);
  const classIds = [...present].sort((a, b) => a - b);
  const slot = new Map(classIds.map((id, i) => [id, i]));
  const n = width * height;
  const data = new Uint8Array(classIds.length * n);
  for (let p = 0; p < n; p++) {
    const s = slot.get(labels[p] as number);
    if (s !== undefined) data[s * n + p] = 1;
  }
  return { data, classIds, fromLabels: true };
}

/** Reads `options.masks` for an image of `width × height` pixels. */
export function readMasks(input: MasksInput, width: number, height: number): MaskSet {
  if (Array.isArray(input)) return fromObjectMasks(input, width, height);
  if (typeof input === 'object' && input !== null && 'labels' in input) return fromLabelImage(input, width, height);
  fail('INVALID_MASK', 'masks must be [{classId, data, width, height}, ...] or a label image {labels, width, height}');
}

/**
 * Keeps the masks the model can use: a label image's values without a class are dropped, while an
 * explicit mask for an unknown class is an error.
 */
export function bindMasks(set: MaskSet, known: ReadonlySet<number>, width: number, height: number): MaskSet {
  const unknown = set.classIds.filter((id) => !known.has(id));
  if (unknown.length === 0) return set;
  if (!set.fromLabels) {
    fail('INVALID_MASK', `the model has no class with id ${unknown[0]} (it knows ${[...known].join(', ')})`);
  }
  const n = width * height;
  const keep = set.classIds.flatMap((id, i) => (known.has(id) ? [i] : []));
  const data = new Uint8Array(keep.length * n);
  keep.forEach((from, to) => data.set(set.data.subarray(from * n, (from + 1) * n), to * n));
  return { data, classIds: keep.map((i) => set.classIds[i] as number), fromLabels: true };
}
