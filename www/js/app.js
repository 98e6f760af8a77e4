// The demo page: loads a model (SDK, in a Web Worker), reads an RGB-D frame from files, runs the
// estimator and draws the posed models over the frame and in a 3D view.
//
// Query parameters: `model=URL` (a .mfb bundle; default: the SDK's 'default' model),
// `backend=auto|webgpu|cpu` (default auto), `threads=auto|N` (the CPU backend's threads, default auto;
// the page is served cross-origin isolated, see scripts/demo.mjs), `poses=gt|URL` (debug: place
// the models at BOP ground-truth poses instead of estimating; `gt` = the bundled sample's
// scene_gt.json).
// `window.mfDemo` exposes the page's state and the object-id render for tests.

import { DemoError, imageIdFromName, parseGtPoses } from './parse.js';
import { classify, loadDepth, loadIntrinsics, loadLabels, loadRgb, SLOT_ORDER } from './inputs.js';
import { fetchBundleInfo, readBundle } from './bundle.js';

// The bundled samples (`/samples/index.json`: [{dir, name, masks}]); `masks: true` loads the
// sample's annotated label image as caller-supplied masks (the pose stage alone), otherwise the
// model's SegNet segments the frame.
const SAMPLES_INDEX = '/samples/index.json';
const SAMPLE_FILES = { rgb: 'rgb.png', depth: 'depth.png', intrinsics: 'camera.json' };
let samples = [{ dir: 'lmo-000003', name: 'LM-O frame 3', masks: true }];
const sampleUrl = () => `/samples/${(samples.find((s) => s.dir === $('sample-select').value) ?? samples[0]).dir}/`;
const NEAR = 0.01;
const FAR = 10;

const $ = (id) => document.getElementById(id);
const params = new URLSearchParams(location.search);

let MF; // the SDK module
let views; // { overlay: OverlayView, cloud: CloudView, buildGeometry, PALETTE }

const state = {
  modelSource: null, // {kind: 'url', url} | {kind: 'bytes', bytes} | {kind: 'default'}, plus name
  modelGen: 0,
  est: null,
  modelStatus: 'none', // none | loading | ready | missing | error
  bundle: null, // {classes, description, meshes}
  entries: new Map(), // classId → {name, color, geo}
  progress: { events: 0, phases: {} },
  rgb: null,
  depth: null,
  labels: null,
  intrinsicsName: null,
  projection: null,
  projectionKey: '',
  poses: [],
  poseSource: null, // 'estimate' | 'ground truth'
  gtUrl: null,
  result: null,
  error: null, // {code, message, source}
  timings: { pageMs: null, modelMs: null, estimateMs: null, estimateBackend: null, wasmMs: null, segmentationMs: null },
  busy: new Set(['init']),
  estimating: false,
  pendingEstimate: false,
  backendPref: 'auto', // what the next estimator asks for: ?backend=, then the switch
  threads: 'auto', // the CPU backend's threads: ?threads=auto|N
  toggles: { shaded: true, wireframe: false, axes: true, box: false, masks: false },
};

// ---------------------------------------------------------------------------------------------
// Busy flag, error banner

function setBusy(what, on) {
  if (on) state.busy.add(what);
  else state.busy.delete(what);
  document.body.dataset.busy = [...state.busy].join(' ');
  $('stage-busy').hidden = !state.busy.has('estimate');
}

function errorInfo(e) {
  if (e && typeof e === 'object') return { code: e.code ?? e.name ?? 'ERROR', message: e.message ?? String(e) };
  return { code: 'ERROR', message: String(e) };
}

function showError(e, source = 'page') {
  const { code, message } = errorInfo(e);
  state.error = { code, message, source };
  $('error-code').textContent = code;
  $('error-text').textContent = message;
  $('error-banner').hidden = false;
  console.warn(`[demo] ${code}: ${message}`);
}

function clearError(...sources) {
  if (state.error && (sources.length === 0 || sources.includes(state.error.source))) {
    state.error = null;
    $('error-banner').hidden = true;
  }
}

// ---------------------------------------------------------------------------------------------
// Model

function fmtMB(n) {
  return (n / 1e6).toFixed(n < 1e7 ? 1 : 0);
}

function onProgress(p) {
  state.progress.events++;
  state.progress.phases[p.phase] = { loaded: p.loaded, total: p.total };
  const ph = state.progress.phases;
  const dl = ph.download;
  const cp = ph.compile;
  const init = ph.init;
  let frac = 0;
  const parts = [];
  if (dl) {
    parts.push(dl.total ? `model ${fmtMB(dl.loaded)} / ${fmtMB(dl.total)} MB` : `model ${fmtMB(dl.loaded)} MB`);
    frac += 0.55 * (dl.total ? dl.loaded / dl.total : 0);
  }
  if (cp) {
    parts.push(cp.total ? `wasm ${fmtMB(cp.loaded)} / ${fmtMB(cp.total)} MB` : `wasm ${fmtMB(cp.loaded)} MB`);
    frac += 0.3 * (cp.total ? cp.loaded / cp.total : 0);
  }
  if (init) {
    frac = init.loaded >= 1 ? 1 : 0.9;
    parts.push(init.loaded >= 1 ? 'ready' : 'loading the networks…');
  }
  $('progress-fill').style.width = `${Math.round(Math.min(1, frac) * 100)}%`;
  $('progress-text').textContent = parts.join(' · ');
}

function modelLabel(source) {
  if (source.kind === 'default') return "SDK default model ('default')";
  return source.name;
}

function setModelNotice(text) {
  $('model-notice').hidden = !text;
  $('model-notice').textContent = text ?? '';
}

function updateBackendUi() {
  const est = state.est;
  const hasGpu = typeof navigator.gpu === 'object' && navigator.gpu !== null;
  for (const b of ['webgpu', 'cpu']) {
    const button = $(`backend-${b}`);
    button.setAttribute('aria-pressed', String(est?.backend === b));
    button.disabled = !est || state.modelStatus === 'loading' || est.backend === b || (b === 'webgpu' && !hasGpu);
    button.title = b === 'webgpu' && !hasGpu ? 'This browser has no WebGPU (navigator.gpu)' : `Recreate the estimator on ${b === 'cpu' ? 'the CPU' : 'WebGPU'}`;
  }
  let note = '';
  if (state.modelStatus === 'loading') note = 'starting…';
  else if (est) note = est.fallbackReason ? `auto fell back to the CPU: ${est.fallbackReason}` : `${est.backend === 'webgpu' ? 'WebGPU' : `CPU (WebAssembly, ${est.threads} thread${est.threads === 1 ? '' : 's'})`} · in a Web Worker`;
  $('backend-note').textContent = note;
  $('backend-note').title = note;
}

function buildEntries(bundle, classes) {
  state.entries = new Map();
  classes.forEach((c, i) => {
    const mesh = bundle?.meshes.get(c.objId);
    state.entries.set(c.objId, { name: c.name, color: views.PALETTE[i % views.PALETTE.length], geo: mesh ? views.buildGeometry(mesh) : null });
  });
}

/**
 * (Re)creates the estimator for `source` on `backend`. A new estimator replaces the old one only
 * once it is ready: a failed switch keeps the old estimator.
 */
async function loadModel(source, backend = state.backendPref) {
  const gen = ++state.modelGen;
  state.backendPref = backend;
  const previous = state.est;
  const previousName = $('model-name').innerHTML;
  const sameModel = previous && state.modelSource === source;
  state.modelSource = source;
  state.modelStatus = 'loading';
  state.progress = { events: 0, phases: {} };
  setBusy('model', true);
  setModelNotice(null);
  $('model-name').textContent = `${modelLabel(source)}`;
  $('progress').hidden = false;
  $('progress-fill').style.width = '0%';
  $('progress-text').textContent = 'starting…';
  updateBackendUi();
  const t0 = performance.now();
  try {
    const model = source.kind === 'url' ? source.url : source.kind === 'bytes' ? source.bytes.slice() : 'default';
    const created = MF.MaskedFusion.create({ model, backend, worker: true, threads: state.threads, onProgress });
    const info =
      sameModel && state.bundle
        ? Promise.resolve(state.bundle)
        : source.kind === 'url'
          ? fetchBundleInfo(source.url).catch(() => null)
          : source.kind === 'bytes'
            ? Promise.resolve().then(() => readBundle(source.bytes))
            : // The SDK runs its embedded copy; the display meshes come from the same file next to
              // the page (range requests: header and meshes only).
              fetchBundleInfo(new URL('models/default.mfb', location.href).href).catch(() => null);
    const [est, bundle] = await Promise.all([created, info]);
    if (gen !== state.modelGen) {
      est.dispose();
      return;
    }
    state.timings.modelMs = performance.now() - t0;
    state.est = est;
    state.bundle = bundle;
    state.modelStatus = 'ready';
    if (previous && previous !== est) previous.dispose();
    if (!sameModel) buildEntries(bundle, est.classes());
    const classes = est.classes();
    const desc = bundle?.description ? ` · ${bundle.description}` : '';
    $('model-name').innerHTML = '';
    $('model-name').append(modelLabel(source));
    const small = document.createElement('small');
    small.textContent = `${classes.length} classes${desc}${est.hasSegmentation ? '' : ' · no SegNet: masks needed'}`;
    $('model-name').append(small);
    if (!bundle || bundle.meshes.size === 0) setModelNotice('This model carries no display meshes: poses are listed but not drawn.');
    $('t-model').textContent = `${fmt(state.timings.modelMs)} ms (${est.backend})`;
    clearError('model');
    state.projectionKey = '';
    drawMasks();
    renderList();
    await refreshScene();
    scheduleEstimate(false);
  } catch (e) {
    if (gen !== state.modelGen) return;
    $('progress').hidden = true;
    if (previous && !previous.disposed) {
      // A failed backend switch: keep what ran before.
      state.est = previous;
      state.modelStatus = 'ready';
      state.backendPref = previous.backend;
      $('model-name').innerHTML = previousName;
      showError(e, 'model');
    } else if (e?.code === 'NO_DEFAULT_MODEL') {
      state.est = null;
      state.modelStatus = 'missing';
      $('model-name').textContent = 'No model loaded';
      setModelNotice('This build ships no trained model yet (NO_DEFAULT_MODEL). Drop a .mfb model bundle on the page, or choose one below, to estimate poses.');
      $('stage-empty').innerHTML = '<p><strong>No model loaded.</strong></p><p>This build ships no trained model yet: drop a <em>.mfb</em> model bundle on the page, then a frame or <em>Try a sample</em>.</p>';
    } else {
      state.est = null;
      state.modelStatus = 'error';
      $('model-name').textContent = `${modelLabel(source)}: failed`;
      showError(e, 'model');
    }
  } finally {
    if (gen === state.modelGen) {
      setBusy('model', false);
      updateBackendUi();
    }
  }
}

async function loadModelFile(file) {
  const bytes = new Uint8Array(await file.arrayBuffer());
  try {
    readBundle(bytes); // a clear message for a foreign file before the SDK sees it
  } catch (e) {
    throw new DemoError('INVALID_WEIGHTS', `${file.name}: ${e.message}`);
  }
  state.bundle = null;
  await loadModel({ kind: 'bytes', bytes, name: file.name }, state.backendPref);
}

// ---------------------------------------------------------------------------------------------
// Frame inputs

function fmt(ms) {
  return ms == null ? '–' : ms >= 100 ? ms.toFixed(0) : ms.toFixed(1);
}

function intrinsicsFromFields() {
  const k = {};
  for (const key of ['fx', 'fy', 'cx', 'cy']) {
    const v = $(key).value.trim();
    if (v === '') return null;
    k[key] = Number(v);
    if (!Number.isFinite(k[key])) return null;
  }
  return k;
}

function depthScale() {
  const s = Number($('depth-scale').value);
  return Number.isFinite(s) && s > 0 ? s : null;
}

function setSlot(slot, text, cls) {
  const el = document.querySelector(`.slot[data-slot="${slot}"]`);
  el.classList.remove('filled', 'bad');
  if (cls) el.classList.add(cls);
  $(`${slot}-value`).textContent = text;
}

function checkSizes() {
  const { rgb, depth, labels } = state;
  if (rgb && depth && (rgb.width !== depth.width || rgb.height !== depth.height)) {
    showError(
      new DemoError('SIZE_MISMATCH', `the RGB image is ${rgb.width}×${rgb.height} but the depth image is ${depth.width}×${depth.height}; they must have the same size, registered pixel for pixel`),
      'size',
    );
    return false;
  }
  if (rgb && labels && (rgb.width !== labels.width || rgb.height !== labels.height)) {
    showError(new DemoError('SIZE_MISMATCH', `the label image is ${labels.width}×${labels.height} but the RGB image is ${rgb.width}×${rgb.height}`), 'size');
    return false;
  }
  clearError('size');
  return true;
}

async function assign(slot, file) {
  try {
    if (slot === 'model') {
      await loadModelFile(file);
      return;
    }
    if (slot === 'rgb') {
      state.rgb = await loadRgb(file);
      setSlot('rgb', `${file.name} · ${state.rgb.width}×${state.rgb.height}`, 'filled');
      drawRgb();
    } else if (slot === 'depth') {
      state.depth = await loadDepth(file);
      const d = state.depth.data;
      let valid = 0;
      for (let i = 0; i < d.length; i++) valid += d[i] > 0 ? 1 : 0;
      setSlot('depth', `${file.name} · ${state.depth.width}×${state.depth.height} · 16-bit · ${((100 * valid) / d.length).toFixed(0)}% valid`, 'filled');
    } else if (slot === 'masks') {
      state.labels = await loadLabels(file);
      const ids = new Set(state.labels.data);
      ids.delete(0);
      setSlot('masks', `${file.name} · ids ${[...ids].sort((a, b) => a - b).join(', ') || 'none'}`, 'filled');
      $('masks-clear').hidden = false;
      drawMasks();
    } else if (slot === 'intrinsics') {
      const k = await loadIntrinsics(file, state.rgb?.name);
      for (const key of ['fx', 'fy', 'cx', 'cy']) $(key).value = String(k[key]);
      if (k.depthScale) $('depth-scale').value = String(k.depthScale);
      state.intrinsicsName = file.name;
      const extra = k.entry !== undefined ? ` · entry ${k.entry}` : '';
      setSlot('intrinsics', `${file.name}${extra}${k.depthScale ? ` · depth scale ${k.depthScale} m` : ''}`, 'filled');
    }
    clearError(slot);
  } catch (e) {
    if (slot !== 'model') {
      state[slot === 'masks' ? 'labels' : slot === 'intrinsics' ? 'intrinsicsName' : slot] = null;
      setSlot(slot, `${file.name}: rejected`, 'bad');
    }
    showError(e, slot);
    return;
  }
  checkSizes();
}

/** Dropped or picked files: sorted into slots, loaded, then (if complete) estimated. */
async function handleFiles(files, forcedSlot) {
  const items = [];
  for (const f of files) {
    const slot = forcedSlot ?? (await classify(f));
    if (slot === null) {
      showError(new DemoError('FILE_TYPE', `${f.name}: not a PNG/JPEG image, a 16-bit depth PNG, an intrinsics JSON or a .mfb model bundle`), 'drop');
      continue;
    }
    items.push({ slot, f });
  }
  items.sort((a, b) => SLOT_ORDER.indexOf(a.slot) - SLOT_ORDER.indexOf(b.slot));
  if (items.some((i) => i.slot !== 'model')) state.sample = false;
  setBusy('files', true);
  try {
    for (const { slot, f } of items) await assign(slot, f);
    if (items.some((i) => i.slot !== 'model')) await frameChanged();
  } finally {
    setBusy('files', false);
  }
}

async function frameChanged() {
  state.poses = [];
  state.result = null;
  state.poseSource = null;
  await loadGtPoses();
  await refreshScene();
  renderList();
  scheduleEstimate(false);
}

async function loadGtPoses() {
  const p = params.get('poses');
  state.gtUrl = null;
  if (!p || !state.rgb) return;
  const url = p === 'gt' ? (state.rgb.name === 'rgb.png' && state.sample ? `${state.sample}scene_gt.json` : null) : p;
  if (!url) return;
  try {
    const r = await fetch(url);
    if (!r.ok) throw new DemoError('INVALID_POSES', `${url}: HTTP ${r.status}`);
    const list = parseGtPoses(await r.json(), imageIdFromName(state.rgb.name));
    state.gtUrl = url;
    showPoses(list, 'ground truth');
  } catch (e) {
    showError(e, 'poses');
  }
}

function clearMasks() {
  state.labels = null;
  $('masks-clear').hidden = true;
  setSlot('masks', "none: the model's SegNet segments the frame");
  drawMasks();
}

async function loadSampleIndex() {
  try {
    const r = await fetch(SAMPLES_INDEX);
    if (r.ok) {
      const list = await r.json();
      if (Array.isArray(list) && list.length) samples = list;
    }
  } catch {
    // Keep the built-in entry.
  }
  const select = $('sample-select');
  select.replaceChildren(...samples.map((s) => Object.assign(document.createElement('option'), { value: s.dir, textContent: s.name })));
}

async function trySample() {
  setBusy('sample', true);
  try {
    const base = sampleUrl();
    const entry = samples.find((s) => `/samples/${s.dir}/` === base);
    const wanted = { ...SAMPLE_FILES, ...(entry?.masks ? { masks: 'label.png' } : {}) };
    const files = await Promise.all(
      Object.entries(wanted).map(async ([slot, name]) => {
        const r = await fetch(base + name);
        if (!r.ok) throw new DemoError('NETWORK', `${base}${name}: HTTP ${r.status}`);
        return { slot, file: new File([await r.blob()], name, { type: r.headers.get('Content-Type') ?? '' }) };
      }),
    );
    if (!entry?.masks && state.labels) clearMasks();
    state.sample = base;
    for (const slot of SLOT_ORDER) {
      const item = files.find((f) => f.slot === slot);
      if (item) await assign(item.slot, item.file);
    }
    await frameChanged();
  } catch (e) {
    showError(e, 'sample');
  } finally {
    setBusy('sample', false);
  }
}

// ---------------------------------------------------------------------------------------------
// Drawing

function drawRgb() {
  const { rgb } = state;
  const canvas = $('rgb-canvas');
  canvas.width = rgb.width;
  canvas.height = rgb.height;
  canvas.getContext('2d').putImageData(new ImageData(new Uint8ClampedArray(rgb.rgba), rgb.width, rgb.height), 0, 0);
  $('stage').style.aspectRatio = `${rgb.width} / ${rgb.height}`;
  $('stage-empty').hidden = true;
  drawMasks();
}

function drawMasks() {
  const canvas = $('mask-canvas');
  const { labels, rgb } = state;
  canvas.hidden = !state.toggles.masks;
  if (!labels || !rgb || labels.width !== rgb.width || labels.height !== rgb.height) {
    canvas.getContext('2d').clearRect(0, 0, canvas.width, canvas.height);
    return;
  }
  canvas.width = labels.width;
  canvas.height = labels.height;
  const img = new ImageData(labels.width, labels.height);
  const colours = new Map();
  const hex = (c) => [1, 3, 5].map((i) => parseInt(c.slice(i, i + 2), 16));
  for (let i = 0; i < labels.data.length; i++) {
    const id = labels.data[i];
    if (id === 0) continue;
    let c = colours.get(id);
    if (!c) {
      const e = state.entries.get(id);
      c = e ? hex(e.color) : [200, 200, 200];
      colours.set(id, c);
    }
    img.data.set([c[0], c[1], c[2], 255], 4 * i);
  }
  canvas.getContext('2d').putImageData(img, 0, 0);
}

/** Projection (when intrinsics or the image size changed), cloud and posed models. */
async function refreshScene() {
  const { rgb, depth, est } = state;
  const k = intrinsicsFromFields();
  if (!rgb) return;
  const key = k ? `${k.fx},${k.fy},${k.cx},${k.cy},${rgb.width},${rgb.height}` : '';
  if (est && k && key !== state.projectionKey) {
    try {
      state.projection = await est.cameraProjection(k, rgb.width, rgb.height, NEAR, FAR);
      state.projectionKey = key;
    } catch (e) {
      state.projection = null;
      state.projectionKey = '';
      showError(e, 'intrinsics');
    }
  }
  if (state.projection && state.projectionKey === key) views.overlay.setImage(rgb.width, rgb.height, state.projection);
  const cloudReady = !!(depth && k && k.fx > 0 && k.fy > 0 && depthScale() && depth.width === rgb.width && depth.height === rgb.height);
  $('cloud-empty').hidden = cloudReady;
  if (cloudReady) {
    views.cloud.setCloud({ rgba: rgb.rgba, depth: depth.data, width: rgb.width, height: rgb.height, scale: depthScale(), intrinsics: k });
  }
  drawPoses();
}

function drawPoses() {
  const drawable = state.projection ? state.poses : [];
  views.overlay.setPoses(state.entries, drawable);
  views.overlay.setToggles(state.toggles);
  views.overlay.render();
  views.cloud.setPoses(state.entries, state.poses);
  views.cloud.setToggles(state.toggles);
}

function showPoses(list, source) {
  state.poses = list;
  state.poseSource = source;
  drawPoses();
  renderList();
}

function renderList() {
  const ul = $('objects');
  ul.innerHTML = '';
  const pill = $('pose-source');
  pill.hidden = !state.poseSource;
  pill.textContent = state.poseSource ?? '';
  for (const p of state.poses) {
    const e = state.entries.get(p.classId);
    const li = document.createElement('li');
    li.className = 'object-item';
    li.dataset.classId = String(p.classId);
    const sw = document.createElement('span');
    sw.className = 'swatch';
    sw.style.background = e?.color ?? '#888';
    const label = document.createElement('span');
    label.className = 'object-label';
    label.textContent = p.label ?? e?.name ?? `object ${p.classId}`;
    const id = document.createElement('small');
    id.textContent = `id ${p.classId}`;
    label.append(id);
    const conf = document.createElement('span');
    conf.className = 'object-conf';
    conf.textContent = p.confidence !== undefined ? `conf ${p.confidence.toFixed(3)}` : 'GT';
    const meta = document.createElement('div');
    meta.className = 'object-meta';
    const t = p.translation.map((v) => (v * 100).toFixed(1)).join(', ');
    meta.innerHTML = `t = (<b>${t}</b>) cm`;
    if (p.timings) {
      const tm = document.createElement('div');
      tm.textContent = `pre ${fmt(p.timings.preprocessMs)} · pose ${fmt(p.timings.posenetMs)} · refine ${fmt(p.timings.refineMs)}${p.timings.icpMs > 0 ? ` · ICP ${fmt(p.timings.icpMs)}` : ''} ms`;
      const px = document.createElement('div');
      px.textContent = `mask ${p.maskPixels} px${p.depthFit != null ? ` · depth fit ${p.depthFit.toFixed(2)}` : ''}`;
      meta.append(tm, px);
    }
    if (!e?.geo) {
      const nm = document.createElement('div');
      nm.textContent = 'no display mesh in this model';
      meta.append(nm);
    }
    li.append(sw, label, conf, meta);
    ul.append(li);
  }
  const r = state.result;
  let summary = 'No estimate yet.';
  if (state.poseSource === 'ground truth') summary = `${state.poses.length} objects placed at the ground-truth poses of ${state.gtUrl} (debug: ?poses=).`;
  else if (r) summary = `${r.objects.length} object${r.objects.length === 1 ? '' : 's'} on ${state.timings.estimateBackend} · ${fmt(state.timings.estimateMs)} ms round trip`;
  $('summary').textContent = summary;
  $('stage-caption').textContent = state.rgb
    ? `${state.rgb.name} · ${state.rgb.width}×${state.rgb.height}${state.depth ? ` · depth ${state.depth.name}` : ''}${state.labels ? ` · masks ${state.labels.name}` : ''}`
    : '';
}

// ---------------------------------------------------------------------------------------------
// Estimation

function missingInputs() {
  if (!state.rgb || !state.depth) return new DemoError('MISSING_INPUT', `load ${!state.rgb && !state.depth ? 'an RGB image and a depth image' : !state.rgb ? 'an RGB image' : 'a depth image'} first`);
  if (!intrinsicsFromFields()) {
    return new DemoError('MISSING_INTRINSICS', 'camera intrinsics are missing: load a JSON file ({fx, fy, cx, cy}, {cam_K: [9]} or a BOP scene_camera.json) or type fx, fy, cx and cy');
  }
  if (!depthScale()) return new DemoError('INVALID_DEPTH', 'the depth scale must be a positive number of metres per depth unit (0.001 for millimetres)');
  if (!state.est) {
    return new DemoError(state.modelStatus === 'loading' ? 'MODEL_LOADING' : 'NO_MODEL', state.modelStatus === 'loading' ? 'the model is still loading' : 'no model is loaded: drop a .mfb model bundle on the page or choose one');
  }
  return null;
}

/** Runs the estimator when the inputs are complete; `explicit` (the button) reports what is missing. */
function scheduleEstimate(explicit) {
  if (!explicit && state.poseSource === 'ground truth') return;
  const missing = missingInputs();
  if (missing) {
    if (explicit) showError(missing, 'estimate');
    return;
  }
  if (!checkSizes()) return;
  if (state.estimating) {
    state.pendingEstimate = true;
    return;
  }
  void runEstimate();
}

async function runEstimate() {
  state.estimating = true;
  setBusy('estimate', true);
  const { rgb, depth, labels, est } = state;
  const k = intrinsicsFromFields();
  const refine = Math.max(0, Math.min(32, Math.round(Number($('refine').value) || 0)));
  // ICP fits the display meshes: a model without them estimates without it.
  const icp = state.bundle?.meshes.size ? Math.max(0, Math.min(100, Math.round(Number($('icp').value) || 0))) : 0;
  const poseVote = $('vote').value === 'most-confident' ? 'most-confident' : 'mean';
  // Hypotheses are scored against the display meshes too.
  const poseHypotheses = state.bundle?.meshes.size ? Math.max(1, Math.min(17, Math.round(Number($('hypotheses').value) || 1))) : 1;
  // And the turns.
  const poseTurns = state.bundle?.meshes.size ? Number($('pose-turns').value) || 0 : 0;
  // So are the depth blobs' candidate classes.
  const segnetBlobs = Boolean(state.bundle?.meshes.size) && $('segnet-blobs').checked;
  const options = { refineIterations: refine, icpIterations: icp, poseVote, poseHypotheses, poseTurns, segnetFlip: $('segnet-flip').checked, segnetBlobs, segnetGrow: $('segnet-grow').checked };
  if (labels) {
    options.masks = { labels: labels.data, width: labels.width, height: labels.height };
  } else if (state.bundle?.meshes.size && $('hide-doubtful').checked) {
    // SegNet's false detections: small masks and poses that do not fit the depth (the fit needs
    // the display meshes too; the thresholds: js/README.md, "How far to trust a pose"). Masks the
    // user brings are shown as they are.
    Object.assign(options, { minPixels: 500, minDepthFit: -0.2 });
  }
  $('stage-busy-text').textContent = `Estimating on ${est.backend === 'webgpu' ? 'WebGPU' : 'the CPU'}…`;
  const t0 = performance.now();
  try {
    const result = await est.estimatePoses(
      { data: rgb.rgba, width: rgb.width, height: rgb.height, channels: 4 },
      { data: depth.data, width: depth.width, height: depth.height, scale: depthScale() },
      k,
      options,
    );
    if (est !== state.est) return; // the model changed meanwhile
    state.timings.estimateMs = performance.now() - t0;
    state.timings.estimateBackend = est.backend;
    state.timings.wasmMs = result.totalMs;
    state.timings.segmentationMs = result.segmentationMs;
    state.result = result;
    $('t-estimate').textContent = `${fmt(state.timings.estimateMs)} ms (${est.backend})`;
    $('t-wasm').textContent = `${fmt(result.totalMs)} ms`;
    $('t-seg').textContent = labels ? `${fmt(result.segmentationMs)} ms (label masks)` : `${fmt(result.segmentationMs)} ms`;
    clearError('estimate');
    await refreshScene();
    showPoses(result.objects, 'estimate');
  } catch (e) {
    showError(e, 'estimate');
  } finally {
    state.estimating = false;
    setBusy('estimate', false);
    if (state.pendingEstimate) {
      state.pendingEstimate = false;
      scheduleEstimate(false);
    }
  }
}

// ---------------------------------------------------------------------------------------------
// Wiring

function wireDrop() {
  const veil = $('drop-veil');
  let depth = 0;
  const hasFiles = (e) => [...(e.dataTransfer?.types ?? [])].includes('Files');
  window.addEventListener('dragenter', (e) => {
    if (!hasFiles(e)) return;
    e.preventDefault();
    depth++;
    veil.hidden = false;
  });
  window.addEventListener('dragover', (e) => {
    if (!hasFiles(e)) return;
    e.preventDefault();
    e.dataTransfer.dropEffect = 'copy';
  });
  window.addEventListener('dragleave', () => {
    depth = Math.max(0, depth - 1);
    if (depth === 0) veil.hidden = true;
  });
  window.addEventListener('drop', (e) => {
    e.preventDefault();
    depth = 0;
    veil.hidden = true;
    document.querySelectorAll('.over').forEach((el) => el.classList.remove('over'));
    const files = [...(e.dataTransfer?.files ?? [])];
    if (files.length === 0) return;
    // A drop on a slot goes to that slot; anywhere else the files are sorted by type.
    const slot = e.target instanceof Element ? e.target.closest('.slot')?.dataset.slot : undefined;
    void handleFiles(files, slot && files.length === 1 ? slot : undefined);
  });
  for (const el of document.querySelectorAll('.slot, .dropzone')) {
    el.addEventListener('dragenter', () => el.classList.add('over'));
    el.addEventListener('dragleave', (e) => {
      if (!el.contains(e.relatedTarget)) el.classList.remove('over');
    });
  }
}

function wireInputs() {
  for (const slot of ['rgb', 'depth', 'masks', 'intrinsics']) {
    $(`${slot}-file`).addEventListener('change', (e) => {
      const files = [...e.target.files];
      e.target.value = '';
      if (files.length) void handleFiles(files, slot);
    });
  }
  $('dropzone').addEventListener('click', () => $('any-files').click());
  $('dropzone').addEventListener('keydown', (e) => {
    if (e.key === 'Enter' || e.key === ' ') {
      e.preventDefault();
      $('any-files').click();
    }
  });
  $('any-files').addEventListener('click', (e) => e.stopPropagation());
  $('any-files').addEventListener('change', (e) => {
    const files = [...e.target.files];
    e.target.value = '';
    if (files.length) void handleFiles(files);
  });
  $('model-file').addEventListener('change', (e) => {
    const [file] = e.target.files;
    e.target.value = '';
    if (file) loadModelFile(file).catch((err) => showError(err, 'model'));
  });
  $('masks-clear').addEventListener('click', () => {
    clearMasks();
    checkSizes();
    scheduleEstimate(false);
  });
  for (const id of ['fx', 'fy', 'cx', 'cy', 'depth-scale']) {
    $(id).addEventListener('change', async () => {
      if (id !== 'depth-scale') setSlot('intrinsics', intrinsicsFromFields() ? 'typed in' : 'incomplete', intrinsicsFromFields() ? 'filled' : undefined);
      await refreshScene();
      scheduleEstimate(false);
    });
  }
  $('sample-btn').addEventListener('click', () => void trySample());
  void loadSampleIndex();
  $('estimate-btn').addEventListener('click', () => {
    if (state.poseSource === 'ground truth') state.poseSource = null;
    scheduleEstimate(true);
  });
  $('error-close').addEventListener('click', () => clearError());
  for (const input of document.querySelectorAll('[data-toggle]')) {
    input.addEventListener('change', () => {
      state.toggles[input.dataset.toggle] = input.checked;
      if (input.dataset.toggle === 'masks') drawMasks();
      views.overlay.setToggles(state.toggles);
      views.overlay.render();
      views.cloud.setToggles(state.toggles);
    });
  }
  for (const b of ['webgpu', 'cpu']) {
    $(`backend-${b}`).addEventListener('click', () => {
      if (state.modelSource && state.est?.backend !== b) void loadModel(state.modelSource, b);
    });
  }
}

function b64(bytes) {
  let s = '';
  for (let i = 0; i < bytes.length; i += 0x8000) s += String.fromCharCode(...bytes.subarray(i, i + 0x8000));
  return btoa(s);
}

/** The test and debugging hook. */
window.mfDemo = {
  state,
  /** A JSON-able summary of what the page shows. */
  snapshot() {
    return {
      modelStatus: state.modelStatus,
      model: state.modelSource ? modelLabel(state.modelSource) : null,
      description: state.bundle?.description ?? null,
      backend: state.est?.backend ?? null,
      inWorker: state.est?.inWorker ?? null,
      fallbackReason: state.est?.fallbackReason ?? null,
      classes: state.est?.classes().map((c) => c.name) ?? [],
      meshes: [...state.entries].filter(([, e]) => e.geo).map(([id]) => id),
      progressEvents: state.progress.events,
      progressPhases: Object.keys(state.progress.phases),
      poseSource: state.poseSource,
      objects: state.poses.map((p) => ({ classId: p.classId, label: p.label ?? state.entries.get(p.classId)?.name, translation: p.translation, confidence: p.confidence })),
      error: state.error,
      busy: [...state.busy],
      timings: { ...state.timings },
      image: state.rgb ? { width: state.rgb.width, height: state.rgb.height } : null,
    };
  },
  /** The object-id render of the posed models (depth-tested), base64 of width × height bytes. */
  renderIds() {
    if (!state.projection || !state.rgb) return null;
    return { width: state.rgb.width, height: state.rgb.height, ids: b64(views.overlay.renderIds()) };
  },
  /** Places the models at BOP poses (list of {obj_id, cam_R_m2c, cam_t_m2c (mm)}). */
  placePoses(bop) {
    showPoses(parseGtPoses(bop), 'ground truth');
  },
};

async function main() {
  window.addEventListener('error', (e) => showError(e.error ?? e.message, 'page'));
  window.addEventListener('unhandledrejection', (e) => showError(e.reason, 'page'));
  wireDrop();
  try {
    const [sdk, view] = await Promise.all([import('maskedfusion'), import('./view.js')]);
    MF = sdk;
    views = { overlay: new view.OverlayView($('overlay-canvas')), cloud: new view.CloudView($('cloud-canvas')), buildGeometry: view.buildGeometry, PALETTE: view.PALETTE };
  } catch (e) {
    showError(new DemoError('LOAD_FAILED', `the page could not load its modules (${e?.message ?? e}); build the SDK with npm run build and serve the page with npm start`), 'page');
    setBusy('init', false);
    return;
  }
  wireInputs();
  state.timings.pageMs = performance.now();
  $('t-page').textContent = `${fmt(state.timings.pageMs)} ms`;
  setBusy('init', false);
  const url = params.get('model');
  const backend = params.get('backend') ?? 'auto';
  state.backendPref = ['auto', 'webgpu', 'cpu'].includes(backend) ? backend : 'auto';
  const threads = params.get('threads');
  state.threads = threads !== null && Number.isInteger(Number(threads)) && Number(threads) >= 1 ? Number(threads) : 'auto';
  const source = url ? { kind: 'url', url: new URL(url, location.href).href, name: decodeURIComponent(url.split('/').pop() || url) } : { kind: 'default' };
  await loadModel(source);
}

void main();
