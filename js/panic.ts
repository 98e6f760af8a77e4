/**
 * Rust panics, made visible to the calls they break. A panic traps the wasm module; inside an
 * async wasm call the trap happens in a microtask, and that call's promise would never settle.
 * The panic hook of `src/web/mod.rs` calls `globalThis.__maskedfusionPanic` before trapping: the
 * calls in flight then reject with `INTERNAL`, and so does every later one (the module's state is
 * undefined after a trap; reload the page, or use `worker: true` to confine it to a worker).
 */

import { MaskedFusionError } from './errors.js';

/** The global function the Rust panic hook calls (see `PANIC_LISTENER` in `src/web/mod.rs`). */
const LISTENER = '__maskedfusionPanic';

let panicked: MaskedFusionError | undefined;
const inFlight = new Set<(e: MaskedFusionError) => void>();

function listen(): void {
  const scope = globalThis as Record<string, unknown>;
  if (typeof scope[LISTENER] === 'function') return;
  scope[LISTENER] = (message: unknown) => {
    panicked ??= new MaskedFusionError('INTERNAL', `${String(message)} — the maskedfusion wasm module of this thread is unusable now`);
    for (const reject of inFlight) reject(panicked);
    inFlight.clear();
  };
}

/** `call()`'s promise, rejecting with `INTERNAL` if the wasm module panics before it settles. */
export function unlessPanicked<T>(call: () => Promise<T>): Promise<T> {
  listen();
  if (panicked) return Promise.reject(panicked);
  return new Promise<T>((resolve, reject) => {
    inFlight.add(reject);
    const settle = <V>(f: (v: V) => void) => (v: V) => {
      inFlight.delete(reject);
      f(v);
    };
    let pending: Promise<T>;
    try {
      pending = call();
    } catch (e) {
      settle(reject)(e);
      return;
    }
    pending.then(settle(resolve), settle(reject));
  });
}
