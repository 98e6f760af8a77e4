// Parsing of the page's JSON inputs: camera intrinsics in the usual forms, and BOP ground-truth
// poses (the `?poses=` debug hook). Errors are DemoErrors with a stable code for the banner.

export class DemoError extends Error {
  constructor(code, message) {
    super(message);
    this.name = 'DemoError';
    this.code = code;
  }
}

const num = (v) => typeof v === 'number' && Number.isFinite(v);

function fromK(K, where) {
  const k = Array.isArray(K) && K.length === 3 && K.every(Array.isArray) ? K.flat() : K;
  if (!Array.isArray(k) || k.length !== 9 || !k.every(num)) {
    throw new DemoError('INVALID_INTRINSICS', `${where} must be 9 numbers (row-major 3×3 camera matrix)`);
  }
  return { fx: k[0], fy: k[4], cx: k[2], cy: k[5] };
}

/** Digits in a file name (`000003.png` → 3), or undefined. */
export function imageIdFromName(name) {
  const m = /(\d+)(?!.*\d)/.exec(name ?? '');
  return m ? Number(m[1]) : undefined;
}

/**
 * Intrinsics from parsed JSON: `{fx, fy, cx, cy}`, `{cam_K: [9]}`, `{K: [9] | [[3],[3],[3]]}`, or a
 * BOP `scene_camera.json` (`{"<image id>": {cam_K, depth_scale}, ...}`: the entry of `imageId`
 * when present, else the first by id). Returns `{fx, fy, cx, cy, depthScale?, entry?}` where
 * `depthScale` is metres per depth unit (BOP's `depth_scale` is millimetres per unit).
 */
export function parseIntrinsics(json, imageId) {
  if (typeof json !== 'object' || json === null || Array.isArray(json)) {
    throw new DemoError('INVALID_INTRINSICS', 'intrinsics JSON must be an object: {fx, fy, cx, cy}, {cam_K: [9]} or a BOP scene_camera.json');
  }
  const withScale = (k, obj) => (num(obj.depth_scale) && obj.depth_scale > 0 ? { ...k, depthScale: obj.depth_scale * 0.001 } : k);
  if (['fx', 'fy', 'cx', 'cy'].every((key) => key in json)) {
    const k = { fx: json.fx, fy: json.fy, cx: json.cx, cy: json.cy };
    if (!Object.values(k).every(num)) throw new DemoError('INVALID_INTRINSICS', 'fx, fy, cx and cy must be numbers');
    return withScale(k, json);
  }
  if ('cam_K' in json) return withScale(fromK(json.cam_K, 'cam_K'), json);
  if ('K' in json) return withScale(fromK(json.K, 'K'), json);
  const ids = Object.keys(json).filter((key) => /^\d+$/.test(key) && json[key] && typeof json[key] === 'object' && 'cam_K' in json[key]);
  if (ids.length > 0) {
    ids.sort((a, b) => Number(a) - Number(b));
    const id = imageId !== undefined && ids.includes(String(imageId)) ? String(imageId) : ids[0];
    return { ...withScale(fromK(json[id].cam_K, `scene_camera.json entry ${id} cam_K`), json[id]), entry: Number(id) };
  }
  throw new DemoError('INVALID_INTRINSICS', 'no intrinsics found in the JSON: expected {fx, fy, cx, cy}, {cam_K: [9]}, {K: [9]} or a BOP scene_camera.json');
}

/**
 * Ground-truth poses from BOP JSON: a list of `{obj_id, cam_R_m2c (row-major), cam_t_m2c (mm)}`,
 * or a `scene_gt.json` keyed by image id (the entry of `imageId`, else the first). Returns
 * `[{classId, rotation (row-major), translation (m), modelMatrix, glModelMatrix}]`.
 */
export function parseGtPoses(json, imageId) {
  let list = json;
  if (!Array.isArray(list)) {
    if (typeof json !== 'object' || json === null) throw new DemoError('INVALID_POSES', 'poses JSON must be a list or a BOP scene_gt.json');
    const ids = Object.keys(json).filter((key) => /^\d+$/.test(key)).sort((a, b) => Number(a) - Number(b));
    if (ids.length === 0) throw new DemoError('INVALID_POSES', 'poses JSON has no image entries');
    list = json[imageId !== undefined && ids.includes(String(imageId)) ? String(imageId) : ids[0]];
  }
  if (!Array.isArray(list)) throw new DemoError('INVALID_POSES', 'poses JSON entry must be a list');
  return list.map((p, i) => {
    const R = p.cam_R_m2c;
    const t = p.cam_t_m2c;
    if (!Array.isArray(R) || R.length !== 9 || !R.every(num) || !Array.isArray(t) || t.length !== 3 || !t.every(num) || !num(p.obj_id)) {
      throw new DemoError('INVALID_POSES', `pose ${i} needs obj_id, cam_R_m2c (9 numbers) and cam_t_m2c (3 numbers, mm)`);
    }
    const translation = t.map((v) => v / 1000);
    const modelMatrix = poseMatrix(R, translation);
    return { classId: p.obj_id, rotation: [...R], translation, modelMatrix, glModelMatrix: toGl(modelMatrix) };
  });
}

/** `[R t; 0 1]`, column-major, from a row-major R and t. */
export function poseMatrix(R, t) {
  return [R[0], R[3], R[6], 0, R[1], R[4], R[7], 0, R[2], R[5], R[8], 0, t[0], t[1], t[2], 1];
}

/** `diag(1, −1, −1, 1) · M` for a column-major M: OpenCV camera frame → GL camera frame. */
export function toGl(m) {
  const g = [...m];
  for (let c = 0; c < 4; c++) {
    g[4 * c + 1] = -m[4 * c + 1];
    g[4 * c + 2] = -m[4 * c + 2];
  }
  return g;
}
