/**
 * Model bytes from a {@link ModelSource}: downloads with progress, and the opt-in Cache API copy.
 * The SDK fetches nothing but the URL it is given (and its own wasm file).
 */

import { MaskedFusionError, fail } from './errors.js';
import { fetchOk, readBody, type ByteProgress } from './fetch.js';
import type { ModelSource } from './types.js';

/** The Cache API cache that `cache: true` uses. */
export const MODEL_CACHE = 'maskedfusion-models';

/** Model bytes, and whether the SDK owns them (so they may be transferred to a worker). */
export interface ModelBytes {
  bytes: Uint8Array;
  owned: boolean;
}

function cacheStorage(): CacheStorage | undefined {
  // `caches` exists only in secure contexts (https, localhost).
  return typeof caches === 'object' && caches !== null ? caches : undefined;
}

async function fromCache(url: string): Promise<Response | undefined> {
  try {
    return await (await cacheStorage()?.open(MODEL_CACHE))?.match(url);
  } catch {
    return undefined; // A broken or blocked cache must not stop the download.
  }
}

async function toCache(url: string, bytes: Uint8Array): Promise<void> {
  try {
    const headers = { 'Content-Type': 'application/octet-stream', 'Content-Length': String(bytes.byteLength) };
    await (await cacheStorage()?.open(MODEL_CACHE))?.put(url, new Response(bytes.slice(), { headers }));
  } catch {
    // Quota exceeded or storage disabled: the model still loads, it just is not kept.
  }
}

/** Downloads `source`, or reads it from the cache when `cache` is set and it is there. */
async function download(source: string | URL, cache: boolean, onBytes: ByteProgress): Promise<Uint8Array> {
  const url = new URL(source, typeof location === 'object' ? location.href : undefined).href;
  const cached = cache ? await fromCache(url) : undefined;
  if (cached) return readBody(cached, onBytes);
  const bytes = await readBody(await fetchOk(url, 'the model'), onBytes);
  if (cache) await toCache(url, bytes);
  return bytes;
}

/**
 * The model's bytes, or `'default'` for the model embedded in the wasm build (resolved where the
 * wasm runs). Empty bytes reject with `INVALID_WEIGHTS`.
 */
export async function loadModel(source: ModelSource, cache: boolean, onBytes: ByteProgress): Promise<ModelBytes | 'default'> {
  if (source === 'default') return 'default';
  let model: ModelBytes;
  if (typeof source === 'string' || source instanceof URL) {
    model = { bytes: await download(source, cache, onBytes), owned: true };
  } else if (source instanceof ArrayBuffer) {
    model = { bytes: new Uint8Array(source), owned: false };
  } else if (source instanceof Uint8Array) {
    model = { bytes: source, owned: false };
  } else {
    fail('INVALID_ARGUMENT', "model must be a URL, an ArrayBuffer, a Uint8Array or 'default'");
  }
  if (model.bytes.byteLength === 0) throw new MaskedFusionError('INVALID_WEIGHTS', 'the model is empty (0 bytes)');
  onBytes(model.bytes.byteLength, model.bytes.byteLength);
  return model;
}

/** Deletes every model that `cache: true` kept. Resolves to whether there was anything to delete. */
export async function clearModelCache(): Promise<boolean> {
  return (await cacheStorage()?.delete(MODEL_CACHE)) ?? false;
}
