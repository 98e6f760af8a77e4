// The page's three.js views: the AR overlay (the posed display meshes drawn by a camera built from
// the intrinsics, over the RGB frame), its object-id pass (read back for checks), and a 3D view
// of the back-projected point cloud with the same models (OrbitControls).
//
// Frames: poses arrive as `glModelMatrix` (column-major, GL camera frame: y up, −z forward), so
// the three.js camera stays at the origin with its default orientation and only its projection
// matrix is set (from the SDK's cameraProjection). Meshes are in metres, in the model frame.

import * as THREE from 'three';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';

/** Distinct colours per class (by position in the model's class list). */
export const PALETTE = ['#ff6b6b', '#ffd166', '#06d6a0', '#4cc9f0', '#b388ff', '#ff9f1c', '#f15bb5', '#9ef01a', '#00bbf9', '#e76f51', '#90be6d', '#f9c74f'];

function srgbToLinear(c) {
  return c <= 0.04045 ? c / 12.92 : ((c + 0.055) / 1.055) ** 2.4;
}

/** A BufferGeometry (with normals, linear vertex colours) and its model-frame box. */
export function buildGeometry(mesh) {
  const g = new THREE.BufferGeometry();
  g.setAttribute('position', new THREE.BufferAttribute(mesh.positions, 3));
  if (mesh.colors) {
    const lin = new Float32Array(mesh.colors.length);
    for (let i = 0; i < lin.length; i++) lin[i] = srgbToLinear(mesh.colors[i] / 255);
    g.setAttribute('color', new THREE.BufferAttribute(lin, 3));
  }
  g.setIndex(new THREE.BufferAttribute(mesh.indices, 1));
  g.computeVertexNormals();
  g.computeBoundingBox();
  g.computeBoundingSphere();
  return { geometry: g, wire: new THREE.WireframeGeometry(g), box: g.boundingBox.clone(), radius: g.boundingSphere.radius, hasColors: !!mesh.colors };
}

/** One posed object: shaded mesh, wireframe, axes and box, under a group carrying the pose. */
function objectGroup(entry, glModelMatrix) {
  const group = new THREE.Group();
  group.matrixAutoUpdate = false;
  group.matrix.fromArray(glModelMatrix);
  const color = new THREE.Color(entry.color);
  const shaded = new THREE.Mesh(
    entry.geo.geometry,
    new THREE.MeshStandardMaterial({
      color: entry.geo.hasColors ? 0xffffff : color,
      vertexColors: entry.geo.hasColors,
      roughness: 0.65,
      metalness: 0.0,
      emissive: color,
      emissiveIntensity: 0.12,
    }),
  );
  shaded.name = 'shaded';
  const wire = new THREE.LineSegments(entry.geo.wire, new THREE.LineBasicMaterial({ color, transparent: true, opacity: 0.75 }));
  wire.name = 'wireframe';
  const axes = new THREE.AxesHelper(Math.max(0.03, entry.geo.radius * 0.9));
  axes.name = 'axes';
  axes.material.depthTest = false;
  axes.renderOrder = 2;
  const box = new THREE.Box3Helper(entry.geo.box, color);
  box.name = 'box';
  group.add(shaded, wire, axes, box);
  return group;
}

function applyToggles(group, toggles) {
  for (const child of group.children) child.visible = toggles[child.name] !== false;
}

function lights(scene) {
  scene.add(new THREE.HemisphereLight(0xffffff, 0x404050, 1.6));
  const key = new THREE.DirectionalLight(0xffffff, 1.6);
  key.position.set(0.3, 0.6, 1); // from behind the camera, slightly above
  scene.add(key);
}

/** The AR overlay: a transparent WebGL canvas stacked over the RGB frame. */
export class OverlayView {
  constructor(canvas) {
    this.renderer = new THREE.WebGLRenderer({ canvas, alpha: true, antialias: true, preserveDrawingBuffer: true });
    this.renderer.setClearColor(0x000000, 0);
    this.scene = new THREE.Scene();
    lights(this.scene);
    this.camera = new THREE.PerspectiveCamera();
    this.idScene = new THREE.Scene();
    this.objects = new THREE.Group();
    this.idObjects = new THREE.Group();
    this.scene.add(this.objects);
    this.idScene.add(this.idObjects);
    this.width = 0;
    this.height = 0;
    this.toggles = {};
  }

  setImage(width, height, projection) {
    this.width = width;
    this.height = height;
    this.renderer.setPixelRatio(1);
    this.renderer.setSize(width, height, false);
    // Never call updateProjectionMatrix(): it would replace the intrinsics' projection.
    this.camera.projectionMatrix.fromArray(projection);
    this.camera.projectionMatrixInverse.copy(this.camera.projectionMatrix).invert();
  }

  /** `entries`: Map classId → {geo, color}; `poses`: [{classId, glModelMatrix}]. */
  setPoses(entries, poses) {
    this.objects.clear();
    this.idObjects.clear();
    for (const p of poses) {
      const entry = entries.get(p.classId);
      if (!entry) continue;
      const g = objectGroup(entry, p.glModelMatrix);
      applyToggles(g, this.toggles);
      this.objects.add(g);
      const id = new THREE.Mesh(
        entry.geo.geometry,
        new THREE.ShaderMaterial({
          uniforms: { id: { value: p.classId / 255 } },
          vertexShader: 'void main() { gl_Position = projectionMatrix * modelViewMatrix * vec4(position, 1.0); }',
          fragmentShader: 'uniform float id; void main() { gl_FragColor = vec4(id, 0.0, 0.0, 1.0); }',
          side: THREE.DoubleSide,
        }),
      );
      id.matrixAutoUpdate = false;
      id.matrix.fromArray(p.glModelMatrix);
      this.idObjects.add(id);
    }
  }

  setToggles(toggles) {
    this.toggles = toggles;
    for (const g of this.objects.children) applyToggles(g, toggles);
  }

  render() {
    if (this.width === 0) return;
    this.renderer.render(this.scene, this.camera);
  }

  /**
   * The object-id image: every posed mesh drawn together with a depth test (so occlusions between
   * them are resolved), `width × height` bytes, row 0 at the top, 0 = no object.
   */
  renderIds() {
    const { width, height } = this;
    const target = new THREE.WebGLRenderTarget(width, height, { depthBuffer: true });
    const clear = this.renderer.getClearColor(new THREE.Color());
    const alpha = this.renderer.getClearAlpha();
    this.renderer.setRenderTarget(target);
    this.renderer.setClearColor(0x000000, 0);
    this.renderer.clear();
    this.renderer.render(this.idScene, this.camera);
    const rgba = new Uint8Array(width * height * 4);
    this.renderer.readRenderTargetPixels(target, 0, 0, width, height, rgba);
    this.renderer.setRenderTarget(null);
    this.renderer.setClearColor(clear, alpha);
    target.dispose();
    const ids = new Uint8Array(width * height);
    for (let y = 0; y < height; y++) {
      const src = (height - 1 - y) * width; // GL rows are bottom-up
      for (let x = 0; x < width; x++) ids[y * width + x] = rgba[4 * (src + x)];
    }
    return ids;
  }
}

/** The 3D view: the frame's point cloud (GL camera frame), the posed models and the camera frustum. */
export class CloudView {
  constructor(canvas) {
    this.canvas = canvas;
    this.renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
    this.renderer.setClearColor(0x0d1117, 1);
    this.scene = new THREE.Scene();
    lights(this.scene);
    this.camera = new THREE.PerspectiveCamera(50, 1, 0.01, 20);
    this.controls = new OrbitControls(this.camera, canvas);
    this.controls.enableDamping = false;
    this.controls.addEventListener('change', () => this.render());
    this.objects = new THREE.Group();
    this.scene.add(this.objects);
    this.cloud = null;
    this.frustum = null;
    this.toggles = {};
    new ResizeObserver(() => this.resize()).observe(canvas);
  }

  resize() {
    const w = this.canvas.clientWidth;
    const h = this.canvas.clientHeight;
    if (w === 0 || h === 0) return;
    this.renderer.setPixelRatio(Math.min(2, globalThis.devicePixelRatio || 1));
    this.renderer.setSize(w, h, false);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    this.render();
  }

  /** Back-projects every `step`-th pixel with depth: `rgba` 8-bit, `depth` raw units × `scale` m. */
  setCloud({ rgba, depth, width, height, scale, intrinsics: k, step = 2 }) {
    if (this.cloud) {
      this.scene.remove(this.cloud);
      this.cloud.geometry.dispose();
    }
    const pos = [];
    const col = [];
    const c = new THREE.Vector3();
    for (let v = 0; v < height; v += step) {
      for (let u = 0; u < width; u += step) {
        const i = v * width + u;
        const z = depth[i] * scale;
        if (!(z > 0)) continue;
        const x = ((u - k.cx) * z) / k.fx;
        const y = ((v - k.cy) * z) / k.fy;
        pos.push(x, -y, -z); // OpenCV → GL camera frame
        col.push(srgbToLinear(rgba[4 * i] / 255), srgbToLinear(rgba[4 * i + 1] / 255), srgbToLinear(rgba[4 * i + 2] / 255));
        c.x += x;
        c.y -= y;
        c.z -= z;
      }
    }
    const n = pos.length / 3;
    const g = new THREE.BufferGeometry();
    g.setAttribute('position', new THREE.Float32BufferAttribute(pos, 3));
    g.setAttribute('color', new THREE.Float32BufferAttribute(col, 3));
    this.cloud = new THREE.Points(g, new THREE.PointsMaterial({ size: 2, sizeAttenuation: false, vertexColors: true }));
    this.scene.add(this.cloud);
    this.setFrustum(k, width, height);
    if (n > 0) c.divideScalar(n);
    else c.set(0, 0, -1);
    // Frame the cloud: its radius around the centroid, seen from above and to the side of the camera.
    let r2 = 0;
    for (let i = 0; i < pos.length; i += 3) r2 = Math.max(r2, (pos[i] - c.x) ** 2 + (pos[i + 1] - c.y) ** 2 + (pos[i + 2] - c.z) ** 2);
    const radius = Math.max(0.05, Math.sqrt(r2));
    const toCamera = c.clone().negate().normalize();
    const dir = toCamera.applyAxisAngle(new THREE.Vector3(0, 1, 0), (30 * Math.PI) / 180).add(new THREE.Vector3(0, 0.45, 0)).normalize();
    const dist = (radius / Math.sin(((this.camera.fov / 2) * Math.PI) / 180)) * 0.9;
    this.controls.target.copy(c);
    this.camera.position.copy(c).addScaledVector(dir, dist);
    this.camera.near = Math.max(0.005, dist / 100);
    this.camera.far = dist * 20 + 2;
    this.camera.updateProjectionMatrix();
    this.controls.update();
    this.render();
    return n;
  }

  setFrustum(k, width, height) {
    if (this.frustum) this.scene.remove(this.frustum);
    const z = 0.12;
    const corners = [[0, 0], [width, 0], [width, height], [0, height]].map(([u, v]) => new THREE.Vector3(((u - k.cx) * z) / k.fx, -((v - k.cy) * z) / k.fy, -z));
    const pts = [];
    for (let i = 0; i < 4; i++) pts.push(new THREE.Vector3(), corners[i], corners[i], corners[(i + 1) % 4]);
    this.frustum = new THREE.LineSegments(new THREE.BufferGeometry().setFromPoints(pts), new THREE.LineBasicMaterial({ color: 0x8b949e }));
    this.scene.add(this.frustum);
  }

  setPoses(entries, poses) {
    this.objects.clear();
    for (const p of poses) {
      const entry = entries.get(p.classId);
      if (!entry) continue;
      const g = objectGroup(entry, p.glModelMatrix);
      applyToggles(g, this.toggles);
      this.objects.add(g);
    }
    this.render();
  }

  setToggles(toggles) {
    this.toggles = toggles;
    for (const g of this.objects.children) applyToggles(g, toggles);
    this.render();
  }

  render() {
    if (this.canvas.clientWidth === 0) return;
    this.renderer.render(this.scene, this.camera);
  }
}
