/**
 * Where the SDK's wasm file is by default. Kept apart from `wasm.ts` so that the page can name the
 * file for a worker without loading the wasm glue itself.
 */

/**
 * `maskedfusion_bg.wasm` next to this module. Written as a literal `new URL(…, import.meta.url)` so
 * that bundlers (Vite, webpack 5, Parcel) emit the file and rewrite the URL.
 */
export function defaultWasmUrl(): string {
  return new URL('./wasm/maskedfusion_bg.wasm', import.meta.url).href;
}

/** The threaded build's module, `wasm-threads/maskedfusion_bg.wasm` next to this module. */
export function defaultThreadedWasmUrl(): string {
  return new URL('./wasm-threads/maskedfusion_bg.wasm', import.meta.url).href;
}

/** `url` (or the default of the single-threaded or threaded build) as an absolute URL, for fetches from a worker. */
export function resolveWasmUrl(url: string | URL | undefined, threaded = false): string {
  if (url === undefined) return threaded ? defaultThreadedWasmUrl() : defaultWasmUrl();
  return new URL(url, typeof location === 'object' ? location.href : undefined).href;
}
