// In-page helpers of the browser tests: the SDK as `window.MF`, helpers as `window.T`.
import * as MF from '/pkg/index.js';

export const WIDTH = 640;
export const HEIGHT = 480;
/** cam_K of samples/lmo-000003/camera.json. */
export const K = [572.4114, 0.0, 325.2611, 0.0, 573.57043, 242.04899, 0.0, 0.0, 1.0];
export const MODEL_URL = '/models/lite.mfb';
export const MODEL_IDS = [1, 5, 6, 8, 9, 10, 11, 12];

async function bytes(url) {
  const r = await fetch(url);
  if (!r.ok) throw new Error(`${url}: HTTP ${r.status}`);
  return new Uint8Array(await r.arrayBuffer());
}

let frame;
/** The sample frame: rgb (RGB bytes), depth (uint16 mm), labels (object ids). */
async function loadFrame() {
  frame ??= (async () => {
    const [rgb, depth, labels] = await Promise.all(['/fixtures/rgb.bin', '/fixtures/depth.bin', '/fixtures/label.bin'].map(bytes));
    return { rgb, depth: new Uint16Array(depth.buffer), labels, width: WIDTH, height: HEIGHT };
  })();
  return frame;
}

let model;
/** The test model's bytes (fetched once; callers get a fresh copy). */
async function modelBytes() {
  model ??= bytes(MODEL_URL);
  return (await model).slice();
}

/** One mask per object id present in the label image. */
function objectMasks(labels, ids) {
  return ids.map((classId) => ({ classId, data: labels.map((v) => (v === classId ? 1 : 0)), width: WIDTH, height: HEIGHT }));
}

/** The canonical inputs (fresh copies): RGB bytes, uint16 depth + scale, fx/fy/cx/cy, per-object masks. */
async function canonical(ids = MODEL_IDS) {
  const f = await loadFrame();
  return {
    rgb: { data: f.rgb.slice(), width: WIDTH, height: HEIGHT, channels: 3 },
    depth: { data: f.depth.slice(), width: WIDTH, height: HEIGHT, scale: 0.001 },
    intrinsics: { fx: K[0], fy: K[4], cx: K[2], cy: K[5] },
    masks: objectMasks(f.labels, ids),
  };
}

/** What a rejection carried. */
async function errorOf(promiseOrFn) {
  try {
    await (typeof promiseOrFn === 'function' ? promiseOrFn() : promiseOrFn);
    return null;
  } catch (e) {
    return { isMaskedFusionError: e instanceof MF.MaskedFusionError, isError: e instanceof Error, name: e?.name, code: e?.code, message: e?.message };
  }
}

/** The pose fields that must agree between equivalent calls. */
function poses(result) {
  return result.objects.map((o) => ({ classId: o.classId, quaternion: o.quaternion, translation: o.translation, confidence: o.confidence, box: o.box, maskPixels: o.maskPixels }));
}

window.MF = MF;
window.T = { WIDTH, HEIGHT, K, MODEL_URL, MODEL_IDS, loadFrame, modelBytes, canonical, objectMasks, errorOf, poses };
