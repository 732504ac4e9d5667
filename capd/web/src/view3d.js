// The 3-D view of a rig or a motion: points (markers, joints), sensors with their axes, links,
// unlabelled points and a floor grid in capd's axes (Z up); orbit, pan and zoom with the mouse.
import * as THREE from 'three';
import { OrbitControls } from 'three/examples/jsm/controls/OrbitControls.js';

const MAX_UNLABELLED = 512;
const MEASURED = new THREE.Color(0x5fd35f);
const FILLED = new THREE.Color(0xf0b030);

export class RigView {
  constructor(canvas) {
    this.canvas = canvas;
    this.renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
    this.renderer.setPixelRatio(1);
    this.scene = new THREE.Scene();
    this.scene.background = new THREE.Color(0x1b1f24);
    this.camera = new THREE.PerspectiveCamera(45, canvas.width / canvas.height, 0.01, 200);
    this.camera.up.set(0, 0, 1);
    this.camera.position.set(2.5, -3.0, 1.8);
    this.controls = new OrbitControls(this.camera, canvas);
    this.controls.target.set(0, 0, 0.8);
    this.controls.update();
    this.controls.addEventListener('change', () => { this.dirty = true; });
    const grid = new THREE.GridHelper(10, 20, 0x556070, 0x30363e);
    grid.rotation.x = Math.PI / 2; // the grid lies in XY, the floor of a Z-up world
    this.scene.add(grid);
    this.scene.add(new THREE.AxesHelper(0.3));
    this.scene.add(new THREE.AmbientLight(0xffffff, 0.8));
    const light = new THREE.DirectionalLight(0xffffff, 1.2);
    light.position.set(2, -3, 5);
    this.scene.add(light);
    this.group = new THREE.Group();
    this.scene.add(this.group);
    const geometry = new THREE.BufferGeometry();
    geometry.setAttribute('position', new THREE.BufferAttribute(new Float32Array(MAX_UNLABELLED * 3), 3));
    geometry.setDrawRange(0, 0);
    this.unlabelled = new THREE.Points(geometry, new THREE.PointsMaterial({ color: 0xbbbbbb, size: 0.03 }));
    this.scene.add(this.unlabelled);
    this.items = [];
    this.links = [];
    this.dirty = true;
  }

  // channels: [{name, kind}] (kind "sensor" draws axes); links: [[a, b], ...] indices into channels.
  setLayout(channels, links) {
    this.group.clear();
    this.items = channels.map((channel) => {
      const solid = new THREE.MeshStandardMaterial({ color: MEASURED });
      const hollow = new THREE.MeshBasicMaterial({ color: FILLED, wireframe: true });
      const mesh = new THREE.Mesh(new THREE.SphereGeometry(channel.kind === 'joint' ? 0.018 : 0.025, 12, 8), solid);
      const object = new THREE.Group();
      object.add(mesh);
      if (channel.kind === 'sensor') object.add(new THREE.AxesHelper(0.12));
      object.visible = false;
      this.group.add(object);
      return { object, mesh, solid, hollow };
    });
    this.links = links.filter(([a, b]) => a < channels.length && b < channels.length);
    const geometry = new THREE.BufferGeometry();
    geometry.setAttribute('position', new THREE.BufferAttribute(new Float32Array(Math.max(1, this.links.length) * 6), 3));
    this.linkLines = new THREE.LineSegments(geometry, new THREE.LineBasicMaterial({ color: 0x7fa7d9 }));
    this.group.add(this.linkLines);
    this.dirty = true;
  }

  // position(i) -> [x, y, z]; rotation(i) -> [x, y, z, w] or null; valid(i), filled(i) -> bool.
  update(count, position, rotation, valid, filled) {
    for (let i = 0; i < Math.min(count, this.items.length); i++) {
      const item = this.items[i];
      item.object.visible = valid(i);
      if (!item.object.visible) continue;
      const p = position(i);
      item.object.position.set(p[0], p[1], p[2]);
      const q = rotation(i);
      if (q) item.object.quaternion.set(q[0], q[1], q[2], q[3]);
      item.mesh.material = filled(i) ? item.hollow : item.solid;
    }
    const array = this.linkLines.geometry.attributes.position.array;
    let n = 0;
    for (const [a, b] of this.links) {
      if (!(valid(a) && valid(b))) { array.fill(0, n, n + 6); n += 6; continue; }
      const pa = position(a); const pb = position(b);
      array[n++] = pa[0]; array[n++] = pa[1]; array[n++] = pa[2];
      array[n++] = pb[0]; array[n++] = pb[1]; array[n++] = pb[2];
    }
    this.linkLines.geometry.attributes.position.needsUpdate = true;
    this.linkLines.geometry.computeBoundingSphere();
    this.dirty = true;
  }

  setUnlabelled(points) { // Float64Array of x y z triples
    const count = Math.min(points.length / 3, MAX_UNLABELLED);
    const array = this.unlabelled.geometry.attributes.position.array;
    for (let i = 0; i < count * 3; i++) array[i] = points[i];
    this.unlabelled.geometry.setDrawRange(0, count);
    this.unlabelled.geometry.attributes.position.needsUpdate = true;
    this.unlabelled.geometry.computeBoundingSphere();
    this.dirty = true;
  }

  // Point the camera at points (x y z triples, NaN-free where valid(i)), from far enough to see them all.
  frameOn(count, position, valid) {
    const box = new THREE.Box3();
    for (let i = 0; i < count; i++) if (valid(i)) box.expandByPoint(new THREE.Vector3(...position(i)));
    if (box.isEmpty()) return;
    const centre = box.getCenter(new THREE.Vector3());
    const radius = Math.max(0.5, box.getSize(new THREE.Vector3()).length() / 2);
    const direction = new THREE.Vector3(0.55, -0.75, 0.35).normalize();
    this.controls.target.copy(centre);
    this.camera.position.copy(centre).addScaledVector(direction, radius * 3.2);
    this.controls.update();
    this.dirty = true;
  }

  render() {
    if (!this.dirty) return false;
    this.renderer.render(this.scene, this.camera);
    this.dirty = false;
    return true;
  }
}
