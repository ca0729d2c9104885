// viewer.js — the 3D view of a result: the skinned GLB (its one animation posed by an
// AnimationMixer at the time the page sets), the same geometry in bind pose as the
// reference mesh, the observed points of a frame, orbit controls and a render loop.

import * as THREE from 'three';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';

const INLIER = new THREE.Color(0x5b7fb8);  // grey-blue
const OUTLIER = new THREE.Color(0xe0301e); // red

export class Viewer {
  /**
   * `hooks.tick(dtSeconds)` runs before each render, `hooks.rendered()` after it.
   */
  constructor(container, hooks = {}) {
    this.hooks = hooks;
    this.container = container;
    this.renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
    this.renderer.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));
    container.append(this.renderer.domElement);

    this.scene = new THREE.Scene();
    this.scene.background = new THREE.Color(0xf3f4f6);
    this.camera = new THREE.PerspectiveCamera(40, 1, 0.01, 100);
    this.scene.add(this.camera);
    this.scene.add(new THREE.HemisphereLight(0xffffff, 0x808080, 1.6));
    // White and grey lights only: the parts keep the hues of their vertex colours.
    const sun = new THREE.DirectionalLight(0xffffff, 1.8); // follows the camera
    sun.position.set(0.5, 1, 0.2);
    this.camera.add(sun, sun.target);
    sun.target.position.set(0, 0, -1);

    this.controls = new OrbitControls(this.camera, this.renderer.domElement);
    this.controls.enableDamping = true;

    this.points = new THREE.Points(
      new THREE.BufferGeometry(),
      new THREE.PointsMaterial({ vertexColors: true, size: 0.01 }),
    );
    this.points.frustumCulled = false;
    this.points.visible = false;
    this.scene.add(this.points);

    this.mesh = null;
    new ResizeObserver(() => this.resize()).observe(container);
    this.resize();
    this.last = performance.now();
    this.renderer.setAnimationLoop((now) => this.render(now));
  }

  /** Parses the skinned GLB; `labels[v]` is each vertex's part (for solo views). */
  async load(buffer, labels) {
    const gltf = await new GLTFLoader().parseAsync(buffer, '');
    this.scene.add(gltf.scene);
    gltf.scene.updateMatrixWorld(true);
    gltf.scene.traverse((o) => { if (o.isMesh && !this.mesh) this.mesh = o; });
    if (!this.mesh) throw new Error('the skinned GLB holds no mesh');
    const mesh = this.mesh;
    mesh.frustumCulled = false; // the parts move away from the bind-pose bounds
    this.geometry = mesh.geometry;
    this.fullIndex = this.geometry.index;
    this.labels = labels;
    this.soloGeometry = new Map();

    // The reference mesh: the same geometry, not skinned, in a plain see-through material.
    this.reference = new THREE.Mesh(this.geometry, new THREE.MeshStandardMaterial({
      color: 0x9aa3ad, roughness: 0.9, transparent: true, opacity: 0.35,
      depthWrite: false, side: THREE.DoubleSide,
    }));
    this.reference.frustumCulled = false;
    this.reference.visible = false;
    mesh.parent.add(this.reference);
    this.reference.position.copy(mesh.position);
    this.reference.quaternion.copy(mesh.quaternion);
    this.reference.scale.copy(mesh.scale);

    const clip = gltf.animations[0];
    if (clip) {
      this.mixer = new THREE.AnimationMixer(gltf.scene);
      this.action = this.mixer.clipAction(clip);
      this.action.play();
      this.keyTimes = Array.from(clip.tracks[0].times);
    }
    this.frame();
  }

  /** Poses the skinned mesh at animation time `t` (a key time shows that frame exactly). */
  setTime(t) {
    if (!this.action) return;
    // A zero-delta update evaluates the clip at action.time as it is, with no looping.
    this.action.time = t;
    this.mixer.update(0);
  }

  /** Points for `positions` (x, y, z, …) coloured by outlier probability. */
  makePoints(positions, outlierProbability) {
    const n = positions.length / 3;
    const colors = new Float32Array(n * 3);
    const c = new THREE.Color();
    for (let i = 0; i < n; i++) {
      const p = outlierProbability[i];
      c.lerpColors(INLIER, OUTLIER, Number.isFinite(p) ? Math.min(1, Math.max(0, p)) : 0);
      colors.set([c.r, c.g, c.b], 3 * i);
    }
    const g = new THREE.BufferGeometry();
    g.setAttribute('position', new THREE.BufferAttribute(positions, 3));
    g.setAttribute('color', new THREE.BufferAttribute(colors, 3));
    return g;
  }

  /** Draws a geometry from makePoints (kept by the caller's cache), or none. */
  showPoints(geometry) {
    this.points.visible = !!geometry;
    if (geometry) this.points.geometry = geometry;
  }

  setWireframe(on) {
    this.mesh.material.wireframe = on;
    this.reference.material.wireframe = on;
  }

  /**
   * Shows only the triangles of part `k` (two or more vertices labelled k), or all
   * (`null`): a geometry per part sharing the attributes, so wireframes follow too.
   */
  setSolo(k) {
    if (!this.fullIndex) return;
    if (k != null && !this.soloGeometry.has(k)) {
      const all = this.fullIndex.array;
      const kept = [];
      for (let i = 0; i + 2 < all.length; i += 3) {
        const hits = (this.labels[all[i]] === k) + (this.labels[all[i + 1]] === k) + (this.labels[all[i + 2]] === k);
        if (hits >= 2) kept.push(all[i], all[i + 1], all[i + 2]);
      }
      const g = new THREE.BufferGeometry();
      for (const [name, attribute] of Object.entries(this.geometry.attributes)) g.setAttribute(name, attribute);
      g.setIndex(new THREE.BufferAttribute(new Uint32Array(kept), 1));
      this.soloGeometry.set(k, g);
    }
    const g = k == null ? this.geometry : this.soloGeometry.get(k);
    this.mesh.geometry = g;
    this.reference.geometry = g;
  }

  /** Points the camera at the reference mesh. */
  frame() {
    this.geometry.computeBoundingBox();
    const box = this.geometry.boundingBox.clone().applyMatrix4(this.mesh.matrixWorld);
    const center = box.getCenter(new THREE.Vector3());
    const radius = Math.max(box.getSize(new THREE.Vector3()).length() / 2, 1e-6);
    const dir = new THREE.Vector3(0.8, 0.5, 1.6).normalize();
    // The bounding sphere fills a 40° view at 2.9 radii; the moving parts need room beyond it.
    this.camera.position.copy(center).addScaledVector(dir, radius * 4);
    this.camera.near = radius / 100;
    this.camera.far = radius * 100;
    this.camera.updateProjectionMatrix();
    this.controls.target.copy(center);
    this.points.material.size = radius * 0.012;
  }

  resize() {
    const w = Math.max(1, this.container.clientWidth);
    const h = Math.max(1, this.container.clientHeight);
    this.renderer.setSize(w, h, false);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
  }

  render(now) {
    const dt = Math.min(0.1, Math.max(0, (now - this.last) / 1000)); // no leap after a hidden tab
    this.last = now;
    this.hooks.tick?.(dt);
    this.controls.update();
    this.renderer.render(this.scene, this.camera);
    this.hooks.rendered?.();
  }
}
