// The 3D viewer: one THREE.Points (one draw call) whose shader colours each point by its
// label or its saliency, hides the labels switched off and sizes points in multiples of
// the cloud's spacing. Toggles, colour mode and size are uniforms: changing them uploads
// nothing. It renders on demand (a camera move, a control change), not in a loop. A big
// cloud is shuffled once on load, so that while the camera moves a prefix of it (a uniform
// subsample of INTERACTIVE_POINTS) is drawn, and the whole cloud when it stops.
import * as THREE from "three";
import { OrbitControls } from "./vendor/three/OrbitControls.js";

const VERTEX = /* glsl */ `
  attribute float label;
  attribute float saliency;
  uniform vec3 uShow;        // per label 0/1/2: 1 = shown
  uniform float uSize;       // point diameter in spacings
  uniform float uSpacing;    // the cloud's spacing (scene units)
  uniform float uProjection; // pixels per scene unit at distance 1
  uniform float uMode;       // 0 labels, 1 saliency
  uniform float uSalMax;
  uniform float uShade;      // 1: shade by the normal
  uniform float uHasNormals;
  varying vec3 vColor;

  vec3 ramp(float t) {       // plasma-like, matches the legend in app.css
    t = clamp(t, 0.0, 1.0);
    vec3 c0 = vec3(0.051, 0.031, 0.529), c1 = vec3(0.494, 0.012, 0.659), c2 = vec3(0.8, 0.278, 0.471);
    vec3 c3 = vec3(0.973, 0.584, 0.251), c4 = vec3(0.941, 0.976, 0.129);
    if (t < 0.25) return mix(c0, c1, t * 4.0);
    if (t < 0.5) return mix(c1, c2, (t - 0.25) * 4.0);
    if (t < 0.75) return mix(c2, c3, (t - 0.5) * 4.0);
    return mix(c3, c4, (t - 0.75) * 4.0);
  }

  void main() {
    int l = int(label + 0.5);
    float shown = l == 0 ? uShow.x : (l == 1 ? uShow.y : uShow.z);
    if (shown < 0.5) { gl_Position = vec4(2.0, 2.0, 2.0, 1.0); gl_PointSize = 0.0; return; }
    vec4 mv = modelViewMatrix * vec4(position, 1.0);
    gl_Position = projectionMatrix * mv;
    gl_PointSize = clamp(uSize * uSpacing * uProjection / max(-mv.z, 1e-6), 1.0, 64.0);
    vec3 base = l == 1 ? vec3(0.89, 0.10, 0.11) : (l == 2 ? vec3(0.12, 0.37, 1.0) : vec3(0.62, 0.62, 0.62));
    if (uMode > 0.5) base = ramp(saliency / uSalMax);
    float light = 1.0;
    if (uShade > 0.5 && uHasNormals > 0.5) {
      vec3 n = normalize(normalMatrix * normal);
      light = 0.45 + 0.55 * abs(n.z);   // headlight; abs: normals of a cloud may face either way
    }
    vColor = base * light;
  }`;

const FRAGMENT = /* glsl */ `
  varying vec3 vColor;
  void main() {
    vec2 d = gl_PointCoord - 0.5;
    if (dot(d, d) > 0.25) discard;   // round points
    gl_FragColor = vec4(vColor, 1.0);
  }`;

const INTERACTIVE_POINTS = 400_000;

export class Viewer {
  /** @param {HTMLElement} container the #viewer element; the canvas goes inside it. */
  constructor(container) {
    this.container = container;
    this.renderer = new THREE.WebGLRenderer({ antialias: false, powerPreference: "high-performance" });
    this.renderer.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));
    this.renderer.setClearColor(0x1c1f24, 1);
    this.canvas = this.renderer.domElement;
    this.canvas.setAttribute("aria-label", "Labelled point cloud (drag to orbit, right-drag to pan, wheel to zoom)");
    container.appendChild(this.canvas);
    this.scene = new THREE.Scene();
    this.camera = new THREE.PerspectiveCamera(40, 1, 0.01, 100);
    this.controls = new OrbitControls(this.camera, this.canvas);
    this.controls.screenSpacePanning = true;
    this.controls.addEventListener("change", () => this.render());
    this.moving = false;
    this.controls.addEventListener("start", () => { this.moving = true; });
    this.controls.addEventListener("end", () => { this.moving = false; this.render(); });
    this.uniforms = {
      uShow: { value: new THREE.Vector3(1, 1, 1) },
      uSize: { value: 2 },
      uSpacing: { value: 0.01 },
      uProjection: { value: 1 },
      uMode: { value: 0 },
      uSalMax: { value: 1 },
      uShade: { value: 1 },
      uHasNormals: { value: 0 },
    };
    this.material = new THREE.ShaderMaterial({ vertexShader: VERTEX, fragmentShader: FRAGMENT, uniforms: this.uniforms });
    this.points = null;
    this.cloud = null;
    this.frame = 0;
    new ResizeObserver(() => this.resize()).observe(container);
    this.resize();
  }

  resize() {
    const w = Math.max(1, this.container.clientWidth), h = Math.max(1, this.container.clientHeight);
    this.renderer.setSize(w, h, false);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    // gl_PointSize is in drawing-buffer pixels.
    const px = h * this.renderer.getPixelRatio();
    this.uniforms.uProjection.value = px / (2 * Math.tan(THREE.MathUtils.degToRad(this.camera.fov) / 2));
    this.render();
  }

  /** Show a cloud from readPly; `spacing` (scene units) sizes the points, else estimated. */
  show(cloud, spacing) {
    if (this.points) {
      this.scene.remove(this.points);
      this.points.geometry.dispose();
    }
    const n = cloud.count;
    if (n > INTERACTIVE_POINTS) shuffle(cloud);
    const g = new THREE.BufferGeometry();
    g.setAttribute("position", new THREE.BufferAttribute(cloud.positions, 3));
    g.setAttribute("label", new THREE.BufferAttribute(cloud.labels || new Uint8Array(n), 1));
    g.setAttribute("saliency", new THREE.BufferAttribute(cloud.saliency || new Float32Array(n), 1));
    if (cloud.normals) g.setAttribute("normal", new THREE.BufferAttribute(cloud.normals, 3, true));
    g.boundingSphere = new THREE.Sphere(new THREE.Vector3(), cloud.radius);
    this.points = new THREE.Points(g, this.material);
    this.scene.add(this.points);
    this.cloud = cloud;
    this.uniforms.uHasNormals.value = cloud.normals ? 1 : 0;
    const [a, b, c] = cloud.extent;
    // A surface sample's spacing is about sqrt(area / n); the box's half surface is a rough area.
    const estimate = Math.sqrt(Math.max(a * b + b * c + c * a, 1e-12) / Math.max(n, 1));
    this.uniforms.uSpacing.value = spacing > 0 ? spacing : estimate;
    this.uniforms.uSalMax.value = saliencyScale(cloud.saliency);
    this.resetView();
  }

  resetView() {
    const r = this.cloud ? this.cloud.radius : 1;
    this.camera.near = r / 200;
    this.camera.far = r * 200;
    this.camera.position.set(1.1, 0.9, 1.6).normalize().multiplyScalar(r * 2.5);
    this.camera.up.set(0, 1, 0);
    this.controls.target.set(0, 0, 0);
    this.camera.updateProjectionMatrix();
    this.controls.update();
    this.render();
  }

  setShown(label, shown) { this.uniforms.uShow.value.setComponent(label, shown ? 1 : 0); this.render(); }
  setMode(mode) { this.uniforms.uMode.value = mode === "saliency" ? 1 : 0; this.render(); }
  setSize(size) { this.uniforms.uSize.value = size; this.render(); }
  setShade(on) { this.uniforms.uShade.value = on ? 1 : 0; this.render(); }
  get saliencyMax() { return this.uniforms.uSalMax.value; }

  render() {
    if (this.points) {
      const n = this.cloud.count;
      this.points.geometry.setDrawRange(0, this.moving ? Math.min(n, INTERACTIVE_POINTS) : n);
    }
    this.renderer.render(this.scene, this.camera);
    this.frame += 1;
    this.container.dataset.frames = String(this.frame);
  }
}

/** Permute the cloud's points (Fisher-Yates), every attribute alike. */
function shuffle(cloud) {
  const n = cloud.count;
  const order = new Uint32Array(n);
  for (let i = 0; i < n; i++) order[i] = i;
  for (let i = n - 1; i > 0; i--) {
    const j = Math.floor(Math.random() * (i + 1));
    const t = order[i]; order[i] = order[j]; order[j] = t;
  }
  const permute = (a, k) => {
    if (!a) return a;
    const out = new a.constructor(a.length);
    for (let i = 0; i < n; i++) {
      const src = k * order[i], dst = k * i;
      for (let c = 0; c < k; c++) out[dst + c] = a[src + c];
    }
    return out;
  };
  cloud.positions = permute(cloud.positions, 3);
  cloud.normals = permute(cloud.normals, 3);
  cloud.labels = permute(cloud.labels, 1);
  cloud.saliency = permute(cloud.saliency, 1);
}

/** The ramp's top: the 99th percentile of the saliency (a few outliers would wash it out). */
function saliencyScale(saliency) {
  if (!saliency || saliency.length === 0) return 1;
  const step = Math.max(1, Math.floor(saliency.length / 100000));
  const sample = [];
  for (let i = 0; i < saliency.length; i += step) if (saliency[i] > 0) sample.push(saliency[i]);
  if (sample.length === 0) return 1;
  sample.sort((x, y) => x - y);
  return sample[Math.min(sample.length - 1, Math.floor(0.99 * sample.length))] || 1;
}

/** True when this browser can give a WebGL context. */
export function webglAvailable() {
  try {
    const c = document.createElement("canvas");
    return !!(c.getContext("webgl2") || c.getContext("webgl"));
  } catch (e) {
    return false;
  }
}
