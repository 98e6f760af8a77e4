/**
 * The wasm module, once per thread: fetched with byte progress and compiled while it streams in.
 * All estimators of a thread (the page, or one worker) share the instance.
 */

import init, * as glue from './wasm/maskedfusion.js';
import { MaskedFusionError } from './errors.js';
import { fetchOk, progressStream, type ByteProgress } from './fetch.js';
import { defaultWasmUrl } from './wasm-url.js';

/** The wasm-bindgen exports. */
export type Glue = typeof glue;

let loading: Promise<Glue> | undefined;
/** The instance, once {@link loadWasm} finished. */
let loaded: Glue | undefined;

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
 * finished progress event). A failed load is retried by the next call.
 */
export function loadWasm(url: string | undefined, onBytes: ByteProgress): Promise<Glue> {
  if (loading) {
    return loading.then((g) => {
      onBytes(loadedBytes, loadedBytes);
      return g;
    });
  }
  const started = (async () => {
    const module = await compile(url ?? defaultWasmUrl(), onBytes);
    onBytes(loadedBytes, loadedBytes);
    try {
      await init({ module_or_path: module });
    } catch (e) {
      throw new MaskedFusionError('INTERNAL', `cannot instantiate the wasm module: ${e instanceof Error ? e.message : String(e)}`, { cause: e });
    }
    loaded = glue;
    return glue;
  })();
  loading = started;
  started.catch(() => {
    if (loading === started) loading = undefined;
  });
  return started;
}
