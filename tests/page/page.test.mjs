// The demo page (www/, served by scripts/demo.mjs) in headless Chromium: model loading, the
// sample, the AR overlay's alignment (object-id render vs the sample's label image), drag and
// drop, error banners, the backend switch. Screenshots go to tests/artifacts/page/ (git-ignored).
//
// MF_PAGE_MODEL: the model of the estimated-pose IoU check (a /test-models/… URL = .work/…, or a
// .mfb file); default the untrained bundle, for which that check is skipped with its reason.
import assert from 'node:assert/strict';
import { existsSync, readFileSync } from 'node:fs';
import { join } from 'node:path';
import { after, before, describe, test } from 'node:test';
import { toGl } from '../../www/js/parse.js';
import { banner, dropFiles, estimateModel, EXPECTED_OBJECTS, idle, modelSettled, renderedIds, SAMPLE, screenshot, silhouetteIoU, startSuite, UNTRAINED_URL } from './harness.mjs';
import { decodePngNode, encodePng } from './png-node.mjs';

const IDS = [1, 5, 6, 8, 9, 10, 11, 12];
const MIN_IOU = 0.7;
const labels = decodePngNode(readFileSync(join(SAMPLE, 'label.png'))).data;
/** Timings collected along the way, printed at the end. */
const timings = {};

let suite;
before(async () => {
  suite = await startSuite();
});
after(async () => {
  await suite?.close();
  console.log(`# page timings: ${JSON.stringify(timings)}`);
});

async function listedObjects(page) {
  return page.$$eval('#objects .object-item .object-label', (els) => els.map((e) => e.firstChild.textContent));
}

const SAMPLE_LIST = JSON.parse(readFileSync(join(SAMPLE, '../index.json'), 'utf8'));
const SAMPLE_DIRS = SAMPLE_LIST.map((s) => s.dir);
/** Whether this build ships models/default.mfb (then the page loads it when no ?model is given). */
const HAS_DEFAULT = existsSync(join(SAMPLE, '../../models/default.mfb'));
/** The samples the default model is checked on (samples/index.json `verified`). */
const VERIFIED = SAMPLE_LIST.filter((s) => s.verified).map((s) => s.dir);

/** Picks a bundled sample (the list comes from samples/index.json) and loads it. */
async function loadSample(page, dir = 'lmo-000003') {
  await page.waitForFunction((n) => document.querySelectorAll('#sample-select option').length === n, SAMPLE_DIRS.length);
  assert.deepEqual(await page.$$eval('#sample-select option', (os) => os.map((o) => o.value)), SAMPLE_DIRS);
  await page.selectOption('#sample-select', dir);
  await page.click('#sample-btn');
  await page.waitForFunction(() => window.mfDemo.state.rgb && window.mfDemo.state.busy.size === 0, null, { timeout: 600_000, polling: 100 });
  await idle(page);
}

function ioUs(ids) {
  return silhouetteIoU(ids, labels, IDS);
}

function reportIoU(name, iou) {
  console.log(`# ${name} IoU per object: ${Object.entries(iou).map(([k, v]) => `${k}:${v.toFixed(3)}`).join(' ')}`);
}

describe('demo page', () => {
  test(HAS_DEFAULT ? 'no ?model: the embedded default model loads, with its display meshes' : 'no ?model: a clear message that no default model ships (NO_DEFAULT_MODEL); dropping a .mfb bundle loads it', async () => {
    const { page, close } = await suite.open('?backend=cpu');
    try {
      const snap = await modelSettled(page);
      if (HAS_DEFAULT) {
        assert.equal(snap.modelStatus, 'ready', JSON.stringify(snap.error));
        assert.match(await page.textContent('#model-name'), /default model.*8 classes/s);
        assert.equal(await page.isVisible('#model-notice'), false, 'the default model carries display meshes');
        assert.equal((await banner(page)).visible, false);
        await screenshot(page, '01-default-model');
        return;
      }
      assert.equal(snap.modelStatus, 'missing');
      const notice = await page.textContent('#model-notice');
      assert.match(notice, /NO_DEFAULT_MODEL/);
      assert.match(notice, /\.mfb/);
      assert.ok(await page.isVisible('#model-notice'));
      assert.match(await page.textContent('#stage-empty'), /No model loaded/);
      assert.equal((await banner(page)).visible, false, 'a missing default model is a notice, not an error');
      await screenshot(page, '01-no-default-model');
      // Without a model, Estimate says so in the banner.
      await loadSample(page);
      await page.click('#estimate-btn');
      const b = await banner(page);
      assert.equal(b.visible, true);
      assert.equal(b.code, 'NO_MODEL');
      // Drop the bundle: it loads and the sample is estimated.
      await page.click('#error-close');
      await dropFiles(page, '#dropzone', [{ name: 'lite-random.mfb', url: UNTRAINED_URL }]);
      await page.waitForFunction(() => window.mfDemo.state.modelStatus === 'ready', null, { timeout: 300_000 });
      await page.waitForFunction(() => document.querySelectorAll('#objects .object-item').length === 8, null, { timeout: 600_000 });
      assert.deepEqual(await listedObjects(page), EXPECTED_OBJECTS);
    } finally {
      await close();
    }
  });

  test('?model=<untrained bundle>&threads=2 → Try a sample → the 8 objects are listed with confidence, translation and timings', async () => {
    const logStart = suite.server.log.length;
    const { page, openMs, log, close } = await suite.open(`?model=${UNTRAINED_URL}&backend=cpu&threads=2`);
    try {
      const snap = await modelSettled(page);
      // The SDK downloads the bundle once; the page reads only its header and meshes (byte ranges).
      const fetches = suite.server.log.slice(logStart).filter((r) => r.path === UNTRAINED_URL);
      assert.equal(fetches.filter((r) => !r.range).length, 1, JSON.stringify(fetches));
      assert.ok(fetches.filter((r) => r.range).length >= 2, JSON.stringify(fetches));
      assert.equal(snap.modelStatus, 'ready', JSON.stringify(snap.error));
      assert.equal(snap.backend, 'cpu');
      assert.equal(snap.inWorker, true, 'the networks run in a Web Worker');
      // The demo server makes the page cross-origin isolated, so the CPU backend can run threads.
      assert.equal(await page.evaluate(() => crossOriginIsolated), true);
      assert.match(await page.textContent('#backend-note'), /CPU \(WebAssembly, 2 threads\) · in a Web Worker/);
      assert.ok(snap.progressEvents > 2, 'the SDK reported progress');
      assert.deepEqual(snap.progressPhases.sort(), ['compile', 'download', 'init']);
      assert.equal(await page.$eval('#progress-fill', (e) => e.style.width), '100%');
      assert.deepEqual(snap.meshes, IDS, 'the display meshes came out of the bundle');
      await page.fill('#icp', '10'); // depth ICP on: the bundle's meshes are its model points
      await page.fill('#hypotheses', '3'); // and pose hypotheses, scored against the same meshes
      await page.check('#segnet-flip');
      assert.equal(await page.isChecked('#segnet-blobs'), true, 'depth blobs are on in the demo');
      assert.equal(await page.isChecked('#segnet-grow'), true, 'depth growth is on in the demo');
      assert.equal(await page.isChecked('#hide-doubtful'), true, 'the depth-fit filter is on in the demo');
      await loadSample(page);
      await page.waitForFunction(() => document.querySelectorAll('#objects .object-item').length === 8, null, { timeout: 600_000 });
      assert.deepEqual(await listedObjects(page), EXPECTED_OBJECTS);
      const text = await page.textContent('#objects');
      assert.match(text, /conf 0\.\d{3}/);
      assert.match(text, /t = \(-?\d+\.\d, -?\d+\.\d, -?\d+\.\d\) cm/);
      assert.match(text, /pre \d+(\.\d)? · pose \d+(\.\d)? · refine \d+(\.\d)? · ICP \d+(\.\d)? ms/);
      const after = await page.evaluate(() => window.mfDemo.snapshot());
      assert.equal(after.poseSource, 'estimate');
      assert.equal(after.error, null);
      // The SDK's glModelMatrix is the GL form of modelMatrix, as the ground-truth path builds it.
      const objects = await page.evaluate(() => window.mfDemo.state.poses.map((p) => ({ m: p.modelMatrix, gl: p.glModelMatrix })));
      for (const o of objects) toGl(o.m).forEach((v, i) => assert.ok(Math.abs(v - o.gl[i]) < 1e-6));
      Object.assign(timings, { pageOpenMs: openMs, pageScriptMs: Math.round(after.timings.pageMs), modelLoadCpuMs: Math.round(after.timings.modelMs), estimateCpuMs: Math.round(after.timings.estimateMs), estimateCpuWasmMs: Math.round(after.timings.wasmMs) });
      await screenshot(page, '02-sample-estimated-untrained');
      assert.deepEqual(log.filter((l) => l.startsWith('pageerror') || l.startsWith('error')), [], 'no page errors');
    } finally {
      await close();
    }
  });

  test('backend switch: the estimator is recreated on WebGPU and on the CPU; a browser without WebGPU shows the fallback reason', async () => {
    const { page, close } = await suite.open(`?model=${UNTRAINED_URL}`);
    try {
      let snap = await modelSettled(page);
      assert.equal(snap.modelStatus, 'ready');
      const first = snap.backend;
      const other = first === 'webgpu' ? 'cpu' : 'webgpu';
      timings[`modelLoad_auto_${first}Ms`] = Math.round(snap.timings.modelMs);
      if (first === 'cpu') {
        assert.ok(snap.fallbackReason, 'auto on the CPU says why');
        assert.match(await page.textContent('#backend-note'), /fell back/);
      }
      assert.equal(await page.getAttribute(`#backend-${first}`, 'aria-pressed'), 'true');
      const t0 = Date.now();
      await page.click(`#backend-${other}`);
      await page.waitForFunction((b) => window.mfDemo.state.est?.backend === b && !window.mfDemo.state.busy.has('model'), other, { timeout: 300_000 });
      timings[`modelLoad_${other}Ms`] = Date.now() - t0;
      assert.equal(await page.getAttribute(`#backend-${other}`, 'aria-pressed'), 'true');
      await page.click(`#backend-${first}`);
      await page.waitForFunction((b) => window.mfDemo.state.est?.backend === b && !window.mfDemo.state.busy.has('model'), first, { timeout: 300_000 });
      snap = await page.evaluate(() => window.mfDemo.snapshot());
      assert.equal(snap.error, null);
      assert.equal(snap.backend, first);
      await screenshot(page, '03-backend-switched', { clip: { x: 0, y: 0, width: 1440, height: 80 } });
    } finally {
      await close();
    }
    // No WebGPU adapter: auto falls back and says why; asking for WebGPU shows BACKEND_UNAVAILABLE and keeps the CPU estimator.
    const noGpu = await suite.open(`?model=${UNTRAINED_URL}`, { webgpu: false });
    try {
      const snap = await modelSettled(noGpu.page);
      assert.equal(snap.backend, 'cpu');
      assert.ok(snap.fallbackReason, 'auto on the CPU says why');
      const note = await noGpu.page.textContent('#backend-note');
      assert.match(note, /fell back to the CPU/);
      assert.ok(note.includes(snap.fallbackReason));
      if (await noGpu.page.isEnabled('#backend-webgpu')) {
        await noGpu.page.click('#backend-webgpu');
        await noGpu.page.waitForFunction(() => !document.getElementById('error-banner').hidden, null, { timeout: 120_000 });
        const b = await banner(noGpu.page);
        assert.equal(b.code, 'BACKEND_UNAVAILABLE', b.text);
        await noGpu.page.waitForFunction(() => !window.mfDemo.state.busy.has('model'), null, { timeout: 60_000 });
        assert.equal(await noGpu.page.evaluate(() => window.mfDemo.state.est?.backend), 'cpu', 'the CPU estimator stays');
      }
      await screenshot(noGpu.page, '03b-no-webgpu-fallback', { clip: { x: 0, y: 0, width: 1440, height: 160 } });
    } finally {
      await noGpu.close();
    }
  });

  test('estimate on WebGPU (opt-in: MF_PAGE_WEBGPU=1; SwiftShader here takes minutes per frame)', async (t) => {
    if (process.env.MF_PAGE_WEBGPU !== '1') {
      const reason = 'WebGPU estimates run on SwiftShader in this headless Chromium (about 100 s per frame on 2 cores); set MF_PAGE_WEBGPU=1 to run it';
      console.log(`# skipped: ${reason}`);
      t.skip(reason);
      return;
    }
    const { page, close } = await suite.open(`?model=${UNTRAINED_URL}&backend=webgpu`);
    try {
      const snap = await modelSettled(page);
      assert.equal(snap.backend, 'webgpu');
      timings.modelLoadWebgpuMs = Math.round(snap.timings.modelMs);
      await loadSample(page);
      await page.waitForFunction(() => document.querySelectorAll('#objects .object-item').length === 8, null, { timeout: 600_000 });
      const s = await page.evaluate(() => window.mfDemo.snapshot());
      assert.equal(s.timings.estimateBackend, 'webgpu');
      timings.estimateWebgpuMs = Math.round(s.timings.estimateMs);
    } finally {
      await close();
    }
  });

  test(`overlay at the ground-truth poses (?poses=gt) matches the label image: IoU ≥ ${MIN_IOU} per object`, async () => {
    const { page, close } = await suite.open(`?model=${UNTRAINED_URL}&backend=cpu&poses=gt`);
    try {
      await modelSettled(page);
      await loadSample(page);
      const snap = await page.evaluate(() => window.mfDemo.snapshot());
      assert.equal(snap.poseSource, 'ground truth');
      assert.deepEqual(snap.objects.map((o) => o.label), EXPECTED_OBJECTS);
      const { width, height, ids } = await renderedIds(page);
      assert.equal(width * height, labels.length);
      const iou = ioUs(ids);
      reportIoU('ground-truth overlay', iou);
      for (const id of IDS) assert.ok(iou[id] >= MIN_IOU, `object ${id}: IoU ${iou[id].toFixed(3)} < ${MIN_IOU}`);
      // A wrong convention (OpenCV matrix used as the GL one) must fail the same check.
      const flipped = await page.evaluate(() => {
        const s = window.mfDemo.state;
        const saved = s.poses;
        window.mfDemo.placePoses(saved.map((p) => ({ obj_id: p.classId, cam_R_m2c: p.rotation.map((v, i) => (i >= 3 ? -v : v)), cam_t_m2c: p.translation.map((v, i) => (i >= 1 ? -v : v) * 1000) })));
        const r = window.mfDemo.renderIds();
        s.poses = saved;
        window.mfDemo.placePoses(saved.map((p) => ({ obj_id: p.classId, cam_R_m2c: p.rotation, cam_t_m2c: p.translation.map((v) => v * 1000) })));
        return r;
      });
      const bad = ioUs(Uint8Array.from(Buffer.from(flipped.ids, 'base64')));
      assert.ok(IDS.every((id) => bad[id] < 0.2), `a y/z-flipped pose must not align (${JSON.stringify(bad)})`);
      await screenshot(page, '04-gt-overlay-shaded');
      await page.check('[data-toggle="wireframe"]');
      await page.uncheck('[data-toggle="shaded"]');
      await page.check('[data-toggle="box"]');
      await screenshot(page, '05-gt-overlay-wireframe-box');
      await page.check('[data-toggle="masks"]');
      await page.uncheck('[data-toggle="axes"]');
      assert.equal(await page.isVisible('#mask-canvas'), true);
      await screenshot(page, '06-gt-overlay-masks');
      await page.$eval('.cloud-card', (e) => e.scrollIntoView());
      await (await page.$('.cloud-card')).screenshot({ path: join(import.meta.dirname, '../artifacts/page/07-gt-3d-view.png') });
      await page.setViewportSize({ width: 420, height: 900 });
      await page.evaluate(() => window.scrollTo(0, 0));
      await screenshot(page, '08-narrow-viewport', { fullPage: true });
    } finally {
      await close();
    }
  });

  test(`overlay at the estimated poses matches the label image: IoU ≥ ${MIN_IOU} per object (the default model on its verified samples, or MF_PAGE_MODEL)`, async (t) => {
    if (HAS_DEFAULT && !process.env.MF_PAGE_MODEL) {
      assert.ok(VERIFIED.length > 0, 'samples/index.json marks no sample verified');
      const failures = [];
      for (const dir of VERIFIED) {
        const { page, close } = await suite.open('?backend=cpu');
        try {
          const snap = await modelSettled(page);
          assert.equal(snap.modelStatus, 'ready', JSON.stringify(snap.error));
          await loadSample(page, dir);
          await page.waitForFunction(() => window.mfDemo.state.poseSource === 'estimate', null, { timeout: 600_000 });
          const sampleLabels = decodePngNode(readFileSync(join(SAMPLE, '..', dir, 'label.png'))).data;
          const gt = JSON.parse(readFileSync(join(SAMPLE, '..', dir, 'scene_gt.json'), 'utf8'));
          const ids = [...new Set(gt.map((g) => g.obj_id))].filter((id) => sampleLabels.includes(id));
          // The sample's annotated objects are the ones listed.
          assert.deepEqual((await listedObjects(page)).sort(), ids.map((id) => EXPECTED_OBJECTS[IDS.indexOf(id)]).sort(), `${dir}: listed objects`);
          const iou = silhouetteIoU((await renderedIds(page)).ids, sampleLabels, ids);
          reportIoU(`estimated overlay (default model, ${dir})`, iou);
          await screenshot(page, `09-estimated-overlay-${dir}`);
          for (const id of ids) if (!(iou[id] >= MIN_IOU)) failures.push(`${dir}: object ${id}: IoU ${iou[id].toFixed(3)} < ${MIN_IOU}`);
        } finally {
          await close();
        }
      }
      assert.deepEqual(failures, []);
      return;
    }
    const model = estimateModel();
    if (model.untrained) {
      const reason = `the model (${model.url}, "${model.description}") is untrained, so its poses are random; set MF_PAGE_MODEL to a trained .mfb bundle to run this check`;
      console.log(`# skipped: ${reason}`);
      t.skip(reason);
      return;
    }
    const { page, close } = await suite.open(`?model=${encodeURIComponent(model.url)}&backend=cpu`);
    try {
      const snap = await modelSettled(page);
      assert.equal(snap.modelStatus, 'ready', JSON.stringify(snap.error));
      await loadSample(page);
      await page.waitForFunction(() => window.mfDemo.state.poseSource === 'estimate', null, { timeout: 600_000 });
      const iou = ioUs((await renderedIds(page)).ids);
      reportIoU(`estimated overlay (${model.url})`, iou);
      await screenshot(page, '09-estimated-overlay');
      for (const id of IDS) assert.ok(iou[id] >= MIN_IOU, `object ${id}: IoU ${iou[id].toFixed(3)} < ${MIN_IOU}`);
    } finally {
      await close();
    }
  });

  test('drag and drop: an RGB + depth pair through a synthetic DataTransfer, then intrinsics and masks on their slots', async () => {
    const { page, close } = await suite.open(`?model=${UNTRAINED_URL}&backend=cpu`);
    try {
      await modelSettled(page);
      await dropFiles(page, '#dropzone', [
        { name: 'depth.png', url: '/samples/lmo-000003/depth.png', type: 'image/png' },
        { name: 'rgb.png', url: '/samples/lmo-000003/rgb.png', type: 'image/png' },
      ]);
      await page.waitForFunction(() => window.mfDemo.state.rgb && window.mfDemo.state.depth, null, { timeout: 60_000 });
      await idle(page);
      assert.match(await page.textContent('#rgb-value'), /rgb\.png · 640×480/);
      assert.match(await page.textContent('#depth-value'), /depth\.png · 640×480 · 16-bit/);
      assert.equal((await banner(page)).visible, false);
      assert.equal(await page.isHidden('#stage-empty'), true, 'the frame is shown');
      // The RGB frame really is on the canvas: a pixel matches the file.
      const rgb = decodePngNode(readFileSync(join(SAMPLE, 'rgb.png'))).data;
      const px = await page.evaluate(() => [...document.getElementById('rgb-canvas').getContext('2d').getImageData(100, 200, 1, 1).data]);
      const i = 3 * (200 * 640 + 100);
      assert.deepEqual(px.slice(0, 3), [rgb[i], rgb[i + 1], rgb[i + 2]]);
      // Nothing is estimated without intrinsics; dropping the JSON on its slot (and the masks) completes the frame.
      assert.equal(await page.evaluate(() => window.mfDemo.state.poses.length), 0);
      await dropFiles(page, '.slot[data-slot="intrinsics"]', [{ name: 'camera.json', url: '/samples/lmo-000003/camera.json', type: 'application/json' }]);
      await dropFiles(page, '.slot[data-slot="masks"]', [{ name: 'label.png', url: '/samples/lmo-000003/label.png', type: 'image/png' }]);
      await page.waitForFunction(() => document.querySelectorAll('#objects .object-item').length === 8, null, { timeout: 600_000 });
      assert.equal(await page.inputValue('#fx'), '572.4114');
      assert.deepEqual(await listedObjects(page), EXPECTED_OBJECTS);
      await screenshot(page, '10-dropped-frame');
    } finally {
      await close();
    }
  });

  test('a JPEG colour image is read through the browser decoder', async () => {
    const { page, close } = await suite.open(`?model=${UNTRAINED_URL}&backend=cpu`);
    try {
      await modelSettled(page);
      await page.evaluate(async () => {
        const bitmap = await createImageBitmap(await (await fetch('/samples/lmo-000003/rgb.png')).blob());
        const canvas = new OffscreenCanvas(bitmap.width, bitmap.height);
        canvas.getContext('2d').drawImage(bitmap, 0, 0);
        const jpeg = await canvas.convertToBlob({ type: 'image/jpeg', quality: 0.92 });
        const dt = new DataTransfer();
        dt.items.add(new File([jpeg], 'frame.jpg', { type: 'image/jpeg' }));
        for (const type of ['dragenter', 'dragover', 'drop']) document.getElementById('dropzone').dispatchEvent(new DragEvent(type, { dataTransfer: dt, bubbles: true, cancelable: true }));
      });
      await page.waitForFunction(() => window.mfDemo.state.rgb?.name === 'frame.jpg', null, { timeout: 60_000 });
      assert.match(await page.textContent('#rgb-value'), /frame\.jpg · 640×480/);
      assert.equal((await banner(page)).visible, false);
    } finally {
      await close();
    }
  });

  test('the drop zone is also a multi-file picker: files are sorted into their slots', async () => {
    const { page, close } = await suite.open(`?model=${UNTRAINED_URL}&backend=cpu&poses=gt`);
    try {
      await modelSettled(page);
      const files = ['rgb.png', 'depth.png', 'label.png', 'camera.json'].map((name) => ({ name, mimeType: name.endsWith('.json') ? 'application/json' : 'image/png', buffer: readFileSync(join(SAMPLE, name)) }));
      const chooser = page.waitForEvent('filechooser');
      await page.click('#dropzone');
      await (await chooser).setFiles(files);
      await page.waitForFunction(() => window.mfDemo.state.rgb && window.mfDemo.state.depth && window.mfDemo.state.labels, null, { timeout: 60_000 });
      await idle(page);
      assert.equal(await page.inputValue('#cx'), '325.2611');
      assert.match(await page.textContent('#masks-value'), /ids 1, 5, 6, 8, 9, 10, 11, 12/);
      assert.equal(await page.isHidden('#cloud-empty'), true);
      assert.equal((await banner(page)).visible, false);
    } finally {
      await close();
    }
  });

  describe('bad files show an error banner', () => {
    const png8 = readFileSync(join(SAMPLE, 'label.png'));
    const smallDepth = encodePng({ width: 320, height: 240, bitDepth: 16, colorType: 0, samples: new Array(320 * 240).fill(1000) });
    const b64 = (b) => Buffer.from(b).toString('base64');

    async function expectBanner(page, code, pattern, shot) {
      await page.waitForFunction(() => !document.getElementById('error-banner').hidden, null, { timeout: 60_000 });
      const b = await banner(page);
      assert.equal(b.code, code, b.text);
      assert.match(b.text, pattern);
      assert.ok(await page.isVisible('#error-banner'));
      await screenshot(page, shot);
    }

    test('a text file as the RGB image → FILE_TYPE', async () => {
      const { page, close } = await suite.open(`?model=${UNTRAINED_URL}&backend=cpu`);
      try {
        await page.setInputFiles('#rgb-file', { name: 'notes.txt', mimeType: 'text/plain', buffer: Buffer.from('this is not an image\n') });
        await expectBanner(page, 'FILE_TYPE', /notes\.txt is not a PNG or JPEG image/, '11-error-text-as-rgb');
        assert.match(await page.textContent('#rgb-value'), /rejected/);
        // A text file dropped on the page (no slot) cannot be sorted either.
        await page.click('#error-close');
        await dropFiles(page, '#dropzone', [{ name: 'readme.txt', base64: b64('hello'), type: 'text/plain' }]);
        await expectBanner(page, 'FILE_TYPE', /readme\.txt/, '11b-error-text-dropped');
      } finally {
        await close();
      }
    });

    test('an 8-bit PNG as the depth image → DEPTH_NOT_16BIT', async () => {
      const { page, close } = await suite.open(`?model=${UNTRAINED_URL}&backend=cpu`);
      try {
        await page.setInputFiles('#depth-file', { name: 'depth8.png', mimeType: 'image/png', buffer: png8 });
        await expectBanner(page, 'DEPTH_NOT_16BIT', /8-bit grayscale PNG; depth must be a 16-bit/, '12-error-8bit-depth');
        // The same file dropped with "depth" in its name goes to the depth slot and fails the same way.
        await page.click('#error-close');
        await dropFiles(page, '#dropzone', [{ name: 'my-depth.png', base64: b64(png8), type: 'image/png' }]);
        await expectBanner(page, 'DEPTH_NOT_16BIT', /my-depth\.png/, '12b-error-8bit-depth-dropped');
      } finally {
        await close();
      }
    });

    test('RGB and depth of different sizes → SIZE_MISMATCH', async () => {
      const { page, close } = await suite.open(`?model=${UNTRAINED_URL}&backend=cpu`);
      try {
        await modelSettled(page);
        await dropFiles(page, '#dropzone', [
          { name: 'rgb.png', url: '/samples/lmo-000003/rgb.png', type: 'image/png' },
          { name: 'depth.png', base64: b64(smallDepth), type: 'image/png' },
          { name: 'camera.json', url: '/samples/lmo-000003/camera.json', type: 'application/json' },
        ]);
        await expectBanner(page, 'SIZE_MISMATCH', /640×480 but the depth image is 320×240/, '13-error-size-mismatch');
        await page.click('#estimate-btn');
        await expectBanner(page, 'SIZE_MISMATCH', /320×240/, '13b-error-size-mismatch-estimate');
        assert.equal(await page.evaluate(() => window.mfDemo.state.poses.length), 0);
      } finally {
        await close();
      }
    });

    test('missing intrinsics → MISSING_INTRINSICS; bad typed intrinsics → the SDK’s INVALID_INTRINSICS', async () => {
      const { page, close } = await suite.open(`?model=${UNTRAINED_URL}&backend=cpu`);
      try {
        await modelSettled(page);
        await dropFiles(page, '#dropzone', [
          { name: 'rgb.png', url: '/samples/lmo-000003/rgb.png', type: 'image/png' },
          { name: 'depth.png', url: '/samples/lmo-000003/depth.png', type: 'image/png' },
        ]);
        await page.waitForFunction(() => window.mfDemo.state.rgb && window.mfDemo.state.depth, null, { timeout: 60_000 });
        await idle(page);
        assert.equal((await banner(page)).visible, false);
        await page.click('#estimate-btn');
        await expectBanner(page, 'MISSING_INTRINSICS', /intrinsics are missing/, '14-error-missing-intrinsics');
        // fx = -1 passes the page's form check; the SDK rejects it (a MaskedFusionError code).
        for (const [id, v] of [['fx', '-1'], ['fy', '573'], ['cx', '320'], ['cy', '240']]) await page.fill(`#${id}`, v);
        await page.click('#error-close');
        await page.click('#estimate-btn');
        await expectBanner(page, 'INVALID_INTRINSICS', /fx/, '15-error-sdk-invalid-intrinsics');
      } finally {
        await close();
      }
    });

    test('a file that is not a model bundle → INVALID_WEIGHTS', async () => {
      const { page, close } = await suite.open(`?model=${UNTRAINED_URL}&backend=cpu`);
      try {
        await modelSettled(page);
        await page.setInputFiles('#model-file', { name: 'broken.mfb', mimeType: 'application/octet-stream', buffer: Buffer.from('MFBUNDLE but not really') });
        await expectBanner(page, 'INVALID_WEIGHTS', /broken\.mfb/, '16-error-bad-bundle');
        assert.equal(await page.evaluate(() => window.mfDemo.state.est?.backend), 'cpu', 'the loaded model stays');
      } finally {
        await close();
      }
    });
  });
});
