/**
 * The public data types: what goes into {@link MaskedFusion.create} and
 * {@link MaskedFusion.estimatePoses}, and what comes out.
 *
 * Conventions (the same as the Rust library): metres; the OpenCV camera frame (x right, y down,
 * z forward, pixel centres at integer coordinates); `x_cam = R·x_model + t`; quaternions
 * `(w, x, y, z)` with `w ≥ 0`.
 */

/** A compute backend that actually runs. */
export type Backend = 'webgpu' | 'cpu';

/**
 * The backend asked for: `'webgpu'` (rejects with `BACKEND_UNAVAILABLE` where WebGPU cannot
 * start, never falls back), `'cpu'` (WebAssembly), or `'auto'` (WebGPU when an adapter is
 * available, else the CPU; {@link MaskedFusion.fallbackReason} then says why).
 */
export type BackendPreference = 'auto' | Backend;

/** A stage of {@link MaskedFusion.create}. */
export type LoadPhase = 'download' | 'compile' | 'init';

/**
 * Progress of {@link MaskedFusion.create}. `download`: bytes of the model; `compile`: bytes of the
 * wasm module, streamed into the compiler; `init`: 0 of 1 when the networks start loading onto the
 * backend, 1 of 1 when they are ready. `download` and `compile` run concurrently, so their events
 * interleave; `init` comes last.
 */
export interface LoadProgress {
  phase: LoadPhase;
  /** Bytes (or steps) done. */
  loaded: number;
  /** Bytes (or steps) in all; `undefined` when the server did not say (no `Content-Length`). */
  total: number | undefined;
}

/**
 * Where the model bundle comes from: a URL (fetched with progress; relative URLs resolve against
 * the page), its bytes, or `'default'`: the model embedded in the wasm build (rejects with
 * `NO_DEFAULT_MODEL` while no model ships). A file really called `default` needs `'./default'`.
 */
export type ModelSource = string | URL | ArrayBuffer | Uint8Array;

/** Options of {@link MaskedFusion.create}. */
export interface CreateOptions {
  /** The model bundle (see {@link ModelSource}). */
  model: ModelSource;
  /** Default `'auto'`. */
  backend?: BackendPreference;
  /** Called while the model downloads, the wasm compiles and the networks load. */
  onProgress?: (progress: LoadProgress) => void;
  /** Run the networks in a module Web Worker, keeping the page responsive. Default `false`. */
  worker?: boolean;
  /**
   * CPU threads of the WebAssembly backend (its convolutions and matrix products), with
   * `worker: true` only. Default `'auto'`: `navigator.hardwareConcurrency` threads (at most 8)
   * where the page is cross-origin isolated (`crossOriginIsolated`: served with
   * `Cross-Origin-Opener-Policy: same-origin` and `Cross-Origin-Embedder-Policy: require-corp`,
   * which shared memory needs), else 1. Large networks gain most (the reference preset's estimate
   * ran 1.3–1.4× faster on 2 threads than on 1 in headless Chromium on 2 cores; the lite preset's
   * timed the same). An integer from 1 to 64 asks for exactly that many; more
   * than 1 rejects with `INVALID_ARGUMENT` without `worker: true` and with `BACKEND_UNAVAILABLE`
   * on a page that is not isolated. More than 1 loads the threaded build
   * (`wasm-threads/maskedfusion_bg.wasm`, see `wasmThreadsUrl`) in the worker, which becomes one
   * of the threads, and starts a nested worker for each other one. Read the result back from {@link MaskedFusion.threads}. Where the threaded
   * build does not start (not deployed, no room for its shared memory, nested workers refused),
   * `'auto'` runs 1 thread (with a console warning) and a count rejects. Threads are the CPU
   * backend's: the threaded build has no WebGPU, so `backend: 'webgpu'` runs 1 thread (a number
   * above 1 rejects with `INVALID_ARGUMENT`) and `backend: 'auto'` runs 1 where the page has a
   * WebGPU adapter, which it then uses.
   */
  threads?: number | 'auto';
  /**
   * Where `maskedfusion_bg.wasm` is; default: next to the SDK (`./wasm/maskedfusion_bg.wasm`
   * relative to its module, which bundlers such as Vite rewrite to the emitted asset). The first
   * estimator on a thread decides: later ones share its wasm instance.
   */
  wasmUrl?: string | URL;
  /**
   * Where the threaded build's `maskedfusion_bg.wasm` is, for `threads` > 1; default: next to the
   * SDK (`./wasm-threads/maskedfusion_bg.wasm`, rewritten by bundlers like {@link wasmUrl}).
   */
  wasmThreadsUrl?: string | URL;
  /**
   * Keep downloaded models in the browser's Cache API (cache `maskedfusion-models`, keyed by URL)
   * and read them from there next time. Default `false`. Use versioned URLs: a cached model is not
   * revalidated. See {@link clearModelCache}.
   */
  cache?: boolean;
}

/** Interleaved 8-bit pixels, row-major, row 0 at the top. */
export interface RgbPixels {
  /** `width × height × channels` bytes. */
  data: Uint8Array | Uint8ClampedArray;
  width: number;
  height: number;
  /** 3 (RGB) or 4 (RGBA; alpha is ignored). */
  channels: 3 | 4;
}

/**
 * A colour image. DOM images are read through a 2D canvas at their natural size (an
 * `HTMLImageElement` must have finished loading: `await img.decode()` first); the browser's
 * colour management and alpha premultiplication apply, which leaves opaque sRGB images exact.
 */
export type RgbInput =
  | RgbPixels
  | ImageData
  | ImageBitmap
  | HTMLImageElement
  | HTMLCanvasElement
  | OffscreenCanvas;

/** 16-bit depth, e.g. a decoded depth PNG or a depth-sensor frame. 0 = no reading. */
export interface DepthUint16 {
  /** `width × height` values, row-major. */
  data: Uint16Array;
  width: number;
  height: number;
  /** Metres per unit (0.001 for millimetres). */
  scale: number;
}

/** Depth in metres. 0 = no reading; NaN, infinities and negative values are rejected. */
export interface DepthMetres {
  /** `width × height` values, row-major. */
  data: Float32Array;
  width: number;
  height: number;
}

/**
 * The shape of WebXR's `XRCPUDepthInformation`: raw values times `rawValueToMeters`. An
 * `ArrayBuffer` holds 16-bit values (`'luminance-alpha'` / `'unsigned-short'` formats) or 32-bit
 * floats (`'float32'`), told apart by its length. The depth must be registered to the colour
 * image and have its size: WebXR's depth buffer usually needs resampling first.
 */
export interface XRDepthLike {
  data: ArrayBuffer | Uint16Array | Float32Array;
  width: number;
  height: number;
  rawValueToMeters: number;
}

/** A depth image of the colour image's size, aligned with it pixel for pixel. */
export type DepthInput = DepthUint16 | DepthMetres | XRDepthLike;

/** OpenCV pinhole intrinsics in pixels (pixel centres at integers). */
export interface PinholeIntrinsics {
  fx: number;
  fy: number;
  cx: number;
  cy: number;
}

/** The row-major 3×3 camera matrix `[fx, 0, cx, 0, fy, cy, 0, 0, 1]` (no skew). */
export interface MatrixIntrinsics {
  K: ArrayLike<number>;
}

/** A pixel rectangle, as WebXR's `XRViewport`. */
export interface Viewport {
  x: number;
  y: number;
  width: number;
  height: number;
}

/**
 * A WebGL/WebXR perspective projection (column-major, e.g. `XRView.projectionMatrix`) and the
 * viewport the image fills; the viewport must have the colour image's size.
 */
export interface ProjectionIntrinsics {
  projectionMatrix: ArrayLike<number>;
  viewport: Viewport;
}

/** Camera intrinsics in any of the accepted forms. */
export type IntrinsicsInput = PinholeIntrinsics | MatrixIntrinsics | ProjectionIntrinsics;

/** One object's mask, of the colour image's size; nonzero = inside. */
export interface ObjectMaskInput {
  /** The object id (see {@link ObjectClass.objId}). */
  classId: number;
  /** `width × height` bytes, row-major. */
  data: Uint8Array | Uint8ClampedArray;
  width: number;
  height: number;
}

/**
 * A label image: pixel value = object id, 0 = background. Values the model has no class for are
 * ignored (datasets label more objects than a model may know).
 */
export interface LabelImageInput {
  /** `width × height` values, row-major. */
  labels: Uint8Array | Uint8ClampedArray | Uint16Array;
  width: number;
  height: number;
}

/** Caller-supplied segmentation: per-object masks, or one label image. */
export type MasksInput = ObjectMaskInput[] | LabelImageInput;

/** See {@link EstimateOptions.poseVote}. */
export type PoseVote = 'most-confident' | 'mean';

/** Options of {@link MaskedFusion.estimatePoses}. Unknown keys are rejected (`INVALID_ARGUMENT`). */
export interface EstimateOptions {
  /** Refiner iterations, 0..=32 (0 = off). Default 2. */
  refineIterations?: number;
  /** Only these object ids; `null`/absent = every class. */
  classes?: number[] | null;
  /**
   * Masks from your own detector or dataset; absent = the model's SegNet segments the frame
   * (models without one then reject with `INVALID_MASK`). An empty list resolves to no objects.
   */
  masks?: MasksInput;
  /** Masks with fewer pixels are dropped. Integer ≥ 1, default 100. */
  minPixels?: number;
  /** Seed of the point sampling: results are deterministic for a given seed. Default 0. */
  seed?: number;
  /**
   * Depth-ICP iterations after the networks, 0..=100 (0 = off, the paper's pipeline). Fits the
   * object's model points to the observed depth of its mask and keeps the result only if it fits
   * better; it corrects small pose errors, not gross ones. Needs a model with object meshes (the
   * default has them), else `INVALID_ARGUMENT`. Default 0; 30 is a good value.
   */
  icpIterations?: number;
  /**
   * How PoseNet's per-point predictions become one pose. `'most-confident'` (default) is the
   * paper's rule: the pose predicted at the most confident point. `'mean'` (not part of
   * MaskedFusion) averages every point's prediction weighted by its confidence: the translation
   * as a weighted mean, the rotation as the weighted quaternion mean. With the default model it
   * poses more objects right (see the model card). The refiner and ICP start from the result.
   */
  poseVote?: PoseVote;
  /**
   * Pose hypotheses told apart by how well the posed model fits the observed depth, 1..=17
   * (1 = off, default; not part of MaskedFusion): the voted pose and the poses of the most
   * confident points whose rotations differ by at least 10° from those before them. Each is polished by the ICP first (`icpIterations`); the one whose model explains
   * most of the mask's depth, less the model points it puts in front of the frame's depth (its
   * {@link ObjectPose.depthFit}), wins. Use it
   * with ICP: without, it poses fewer objects right (see the model card). Needs object meshes,
   * else `INVALID_ARGUMENT`.
   */
  poseHypotheses?: number;
  /**
   * Not part of MaskedFusion. Turns tried per principal axis, 0 (off, default) or 2..=12: the
   * chosen pose is also tried turned by k/n of a full turn (k = 1..n−1) about each of the
   * object's three principal axes (through its centroid): 2 = the half-turns, 4 = quarter
   * turns as well (9 turns). Each turn gets a short ICP (10 iterations, when `icpIterations` >
   * 0), the best-fitting one the full ICP, and it replaces the pose when its
   * {@link ObjectPose.depthFit} is higher by more than 0.02. It repairs poses that PoseNet put
   * the wrong way round (a watering can's spout on the wrong side) or turned about an axis the
   * shape is nearly symmetric about (a hole puncher about its long side), which the ICP cannot
   * undo. Needs object meshes, else `INVALID_ARGUMENT`.
   */
  poseTurns?: number;
  /**
   * The half-turns alone: the same as `poseTurns: 2` when `poseTurns` is 0 or absent (the
   * option of earlier versions). Default false.
   */
  poseFlips?: boolean;
  /**
   * SegNet also segments the frame mirrored left to right and its scores are averaged over both
   * (test-time augmentation): better masks for twice the segmentation time. Default false;
   * no effect when you supply `masks`.
   */
  segnetFlip?: boolean;
  /**
   * Not part of MaskedFusion. SegNet's labelled pixels off the table (the support plane found
   * in the depth) are grouped into blobs that touch in the image and in depth, and each blob
   * goes to one class: when it holds several classes and is no larger than its main class's
   * object, each of those classes is posed on the whole blob (with the depth ICP) and the one
   * whose model best fits the blob's depth takes the blob's pixels that its model explains (the
   * pieces of one object that a small SegNet split between look-alike classes become one mask
   * again); a blob larger than its main class's object is split by that class's posed model.
   * The classes posed on a blob are compared by their fit plus SegNet's mean probability of
   * them there. Each class then keeps one blob, the one its posed model explains best; its other
   * blobs go to a class that has none, that SegNet gives some probability there and that fits
   * them (an object labelled as a look-alike that is also in the frame), else to none (a
   * duplicate detection). Last, blobs of unlabelled pixels off the table (an object SegNet
   * called background) go to a class that still has none when its posed model fits them well
   * (fit 0.8 or more); a smaller piece that model explains joins it. Needs the model's meshes
   * (`INVALID_ARGUMENT` otherwise; the default model has them); one PoseNet pass and ICP more
   * per candidate. Default false; no effect when you supply `masks`.
   */
  segnetBlobs?: boolean;
  /**
   * Not part of MaskedFusion. Each SegNet mask also gains the pixels that SegNet labelled
   * background but whose depth continues the mask's surface: touching it, off the frame's
   * support plane (the table, found in the depth) and within 0.75 of the object's diameter of
   * the mask's centre, in no other object's mask (pixels of the mask's own class that the
   * clean-up cut off join too). A small SegNet leaves pale or shadowed parts
   * of an object unlabelled; their depth still joins the labelled part, the table's does not.
   * Needs no meshes; about 12 ms per frame on a 2-core machine. Default false; no effect when you supply
   * `masks`.
   */
  segnetGrow?: boolean;
  /**
   * Not part of MaskedFusion. Poses whose {@link ObjectPose.depthFit} is below this, −1..1, are
   * dropped: a filter of false detections and wrong poses (with `minPixels: 500`, −0.2 drops
   * about half of SegNet's false detections and of the wrong poses for a few right ones; see the
   * README's "How far to trust a pose"). Needs the model's meshes, else `INVALID_ARGUMENT`.
   * Default `null` (keep every pose).
   */
  minDepthFit?: number | null;
}

/** One object class of the loaded model. */
export interface ObjectClass {
  /** The dataset's object id (LineMOD / BOP `obj_id`): what `classId` refers to. */
  objId: number;
  /** Human-readable name. */
  name: string;
  /** The class's value in SegNet's label map (0 is background). */
  label: number;
  /** Largest distance between two model points, metres. */
  diameter: number;
  /** Whether the object has a symmetry (ADD-S applies). */
  symmetric: boolean;
}

/** A half-open pixel box: rows `rmin..rmax`, columns `cmin..cmax`. */
export interface PixelBox {
  rmin: number;
  rmax: number;
  cmin: number;
  cmax: number;
}

/** Per-object stage times, milliseconds. */
export interface ObjectTimings {
  /** Mask post-processing, crop box, point sampling, back-projection, tensor upload. */
  preprocessMs: number;
  /** PoseNet forward pass and read-back. */
  posenetMs: number;
  /** The refiner iterations. */
  refineMs: number;
  /** Depth ICP (0 when off). */
  icpMs: number;
}

/** One object's pose in the camera frame. */
export interface ObjectPose {
  /** The object id. */
  classId: number;
  /** Its class name. */
  label: string;
  /** `(w, x, y, z)`, unit length, `w ≥ 0`. */
  quaternion: [number, number, number, number];
  /** `R`, 3×3 row-major: `x_cam = R·x_model + t`. */
  rotation: number[];
  /** `t`, metres, OpenCV camera frame. */
  translation: [number, number, number];
  /** `[R t; 0 1]`, 4×4 column-major, OpenCV camera frame (y down, z forward). */
  modelMatrix: number[];
  /**
   * The model-view matrix for WebGL / three.js, 4×4 column-major, GL camera frame (y up, −z
   * forward): `diag(1, −1, −1, 1) · modelMatrix`. See {@link toThreeMatrix}.
   */
  glModelMatrix: number[];
  /** PoseNet's confidence of the winning point, 0..1. */
  confidence: number;
  /** The crop box around the mask. */
  box: PixelBox;
  /** Mask pixels (before post-processing). */
  maskPixels: number;
  /**
   * How well the posed model explains the frame's depth, −1..1: the share of the mask's depth
   * points within 3 % of the object's diameter of the posed model's surface, less the share of
   * the model's visible points that lie in front of the frame's depth. `null` when the model has
   * no mesh of the class. A check against the depth, not a probability; it ranks right and wrong
   * poses better than `confidence` (see the README's "How far to trust a pose").
   */
  depthFit: number | null;
  timings: ObjectTimings;
}

/** The result of one frame. */
export interface PoseResult {
  /** One entry per posed object, in mask order (label images: ascending object id). */
  objects: ObjectPose[];
  /** Time spent segmenting (≈0 with caller masks), milliseconds. */
  segmentationMs: number;
  /** Time inside the wasm module for the whole frame, milliseconds. */
  totalMs: number;
}

/**
 * Memory of one wasm instance: the page's (shared by all of its in-page estimators) or one
 * worker's. A steady `heapBytesInUse` over many frames means no leak; after `dispose()` it falls
 * back to what it was before the estimator was created.
 */
export interface MemoryUsage {
  /** Size of the wasm linear memory. Wasm memories never shrink: freed bytes are reused. */
  wasmMemoryBytes: number;
  /** Bytes allocated by the Rust code and not yet freed. */
  heapBytesInUse: number;
  /** The largest `heapBytesInUse` so far. */
  heapPeakBytes: number;
}
