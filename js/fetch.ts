/** Downloads with byte progress (model bundles, the wasm module). */

import { MaskedFusionError } from './errors.js';

/** Called with the bytes received so far and the expected total (`undefined` when unknown). */
export type ByteProgress = (loaded: number, total: number | undefined) => void;

/** Fetches `url`, rejecting with `NETWORK` on failure or a non-2xx status. */
export async function fetchOk(url: string, what: string): Promise<Response> {
  let response: Response;
  try {
    response = await fetch(url, { credentials: 'same-origin' });
  } catch (e) {
    throw new MaskedFusionError('NETWORK', `cannot fetch ${what} from ${url}: ${e instanceof Error ? e.message : String(e)}`, { cause: e });
  }
  if (!response.ok) throw new MaskedFusionError('NETWORK', `cannot fetch ${what} from ${url}: HTTP ${response.status} ${response.statusText}`);
  return response;
}

/**
 * The size the body will have. `Content-Length` counts encoded bytes, so it says nothing about a
 * gzip- or brotli-encoded body, whose stream yields the decoded bytes.
 */
function expectedLength(response: Response): number | undefined {
  const encoding = response.headers.get('Content-Encoding');
  if (encoding && encoding !== 'identity') return undefined;
  const length = Number(response.headers.get('Content-Length'));
  return Number.isSafeInteger(length) && length > 0 ? length : undefined;
}

/** The body as a stream that reports progress as it is read. */
export function progressStream(response: Response, onBytes: ByteProgress): ReadableStream<Uint8Array> {
  const total = expectedLength(response);
  const body = response.body;
  if (!body) throw new MaskedFusionError('NETWORK', 'the response has no body');
  let loaded = 0;
  return body.pipeThrough(
    new TransformStream<Uint8Array, Uint8Array>({
      transform(chunk, controller) {
        loaded += chunk.byteLength;
        onBytes(loaded, total !== undefined && loaded <= total ? total : undefined);
        controller.enqueue(chunk);
      },
    }),
  );
}

/** Reads the whole body into one buffer, reporting progress. */
export async function readBody(response: Response, onBytes: ByteProgress): Promise<Uint8Array> {
  const total = expectedLength(response);
  const reader = progressStream(response, onBytes).getReader();
  const chunks: Uint8Array[] = [];
  let size = 0;
  try {
    for (;;) {
      const { done, value } = await reader.read();
      if (done) break;
      chunks.push(value);
      size += value.byteLength;
    }
  } catch (e) {
    throw new MaskedFusionError('NETWORK', `the download broke off after ${size}${total ? ` of ${total}` : ''} bytes: ${e instanceof Error ? e.message : String(e)}`, { cause: e });
  }
  if (chunks.length === 1 && chunks[0]) return chunks[0];
  const out = new Uint8Array(size);
  let offset = 0;
  for (const c of chunks) {
    out.set(c, offset);
    offset += c.byteLength;
  }
  return out;
}
