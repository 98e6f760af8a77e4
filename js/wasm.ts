/**
 * The wasm module, once per thread: fetched with byte progress and compiled while it streams in.
 * All estimators of a thread (the page, or one worker) share the instance.
 */

import * as glue from './wasm/maskedfusion.js';
import type * as threadedGlue from './wasm-threads/maskedfusion.js';
import { MaskedFusionError } from './errors.js';
import { fetchOk, progressStream, type ByteProgress } from './fetch.js';
import { defaultThreadedWasmUrl, defaultWasmUrl } from './wasm-url.js';

/** The wasm-bindgen exports. */
export type Glue = typeof glue;
/** The threaded build's exports (`src/web/threads.rs`): {@link Glue} and the thread pool's. */
export type ThreadedGlue = typeof threadedGlue;

let loading: Promise<Glue> | undefined;
/** Whether this thread's load is of the threaded build. */
let loadingThreaded = false;
/** The instance, once {@link loadWasm} finished. */
let loaded: Glue | undefined;
/** The compiled module of {@link loaded}, which the threaded build's pool workers instantiate again. */
let loadedModule: WebAssembly.Module | undefined;

/** The compiled module of this thread's instance, once loaded. */
export function loadedWasmModule(): WebAssembly.Module | undefined {
  return loadedModule;
}

/** This thread's wasm module if it is loaded (never starts a load). */
export function loadedWasm(): Glue | undefined {
  return loaded;
}
/** The size of the loaded module, for the progress of later loads. */
let loadedBytes = 0;

async function compile(url: string, onBytes: ByteProgress): Promise<WebAssembly.Module> {
  const response = await fetchOk(url, 'the wasm module');
  // Re-wrapped so that streaming compilation works whatever MIME type the server sends.
  const counting: ByteProgress = (loaded, total) => {
    loadedBytes = loaded;
    onBytes(loaded, total);
  };
  const counted = new Response(progressStream(response, counting), { headers: { 'Content-Type': 'application/wasm' } });
  try {
    return await WebAssembly.compileStreaming(counted);
  } catch (e) {
    if (e instanceof MaskedFusionError) throw e;
    throw new MaskedFusionError('INTERNAL', `${url} is not a valid maskedfusion wasm module: ${e instanceof Error ? e.message : String(e)}`, { cause: e });
  }
}

/**
 * Loads the wasm module on this thread (once; later calls get the same instance and report one
 * finished progress event). A failed load is retried by the next call. `threaded` loads the
 * threaded build (shared memory; only a worker of a cross-origin isolated page runs it), whose
 * glue is the same API plus the pool's exports; a thread holds one build or the other.
 */
export function loadWasm(url: string | undefined, onBytes: ByteProgress, threaded = false): Promise<Glue> {
  if (loading) {
    if (threaded !== loadingThreaded) {
      return Promise.reject(new MaskedFusionError('INTERNAL', `this thread already loaded the ${loadingThreaded ? 'threaded' : 'single-threaded'} wasm build`));
    }
    return loading.then((g) => {
      onBytes(loadedBytes, loadedBytes);
      return g;
    });
  }
  const started = (async () => {
    const module = await compile(url ?? (threaded ? defaultThreadedWasmUrl() : defaultWasmUrl()), onBytes);
    onBytes(loadedBytes, loadedBytes);
    // The two builds' glue modules have the same API; their classes are distinct declarations.
    const g = threaded ? ((await import('./wasm-threads/maskedfusion.js')) as unknown as Glue) : glue;
    try {
      await g.default({ module_or_path: module });
    } catch (e) {
      throw new MaskedFusionError('INTERNAL', `cannot instantiate the wasm module: ${e instanceof Error ? e.message : String(e)}`, { cause: e });
    }
    loaded = g;
    loadedModule = module;
    return g;
  })();
  loading = started;
  loadingThreaded = threaded;
  started.catch(() => {
    if (loading === started) loading = undefined;
  });
  return started;
}
