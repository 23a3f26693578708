// The 3D view of the current fit: three.js, the fit's GLB, orbit controls, vertex picking.
//
// Live fits come as geometry-only GLBs whose UVs project the drawing (the page supplies the
// drawing as texture); a GLB with its own texture (the Kumadori preview, a FaceFit in the
// notebook viewer) keeps it.
import * as THREE from "three";
import { GLTFLoader } from "three/examples/jsm/loaders/GLTFLoader.js";
import { OrbitControls } from "three/examples/jsm/controls/OrbitControls.js";

export class FaceViewer {
  constructor(container, { onPick = null } = {}) {
    this.container = container;
    this.onPick = onPick;
    this.picking = false;
    this.renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
    this.renderer.setPixelRatio(1);
    this.renderer.outputColorSpace = THREE.SRGBColorSpace;
    this.renderer.setClearColor(0xf3efe6, 1);
    this.canvas = this.renderer.domElement;
    this.canvas.className = "kj-3d-canvas";
    container.appendChild(this.canvas);
    this.scene = new THREE.Scene();
    this.camera = new THREE.PerspectiveCamera(30, 1, 0.01, 100);
    this.camera.position.set(0, 0, 1);
    this.scene.add(new THREE.HemisphereLight(0xffffff, 0x8a8070, 1.6));
    const sun = new THREE.DirectionalLight(0xffffff, 1.4);
    sun.position.set(0.4, 0.6, 1.0);
    this.camera.add(sun);
    this.scene.add(this.camera);
    this.controls = new OrbitControls(this.camera, this.canvas);
    this.controls.enableDamping = false;
    this.controls.addEventListener("change", () => this.render());
    this.loader = new GLTFLoader();
    this.mesh = null;
    this.drawing = null;
    this.framed = false;
    this.version = 0;
    this._down = null;
    this.canvas.addEventListener("pointerdown", (e) => (this._down = [e.clientX, e.clientY]));
    this.canvas.addEventListener("pointerup", (e) => this._click(e));
    new ResizeObserver(() => this.resize()).observe(container);
    this.resize();
  }

  resize() {
    const w = Math.max(1, this.container.clientWidth);
    const h = Math.max(1, this.container.clientHeight);
    this.renderer.setSize(w, h, false);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    this.render();
  }

  render() {
    this.renderer.render(this.scene, this.camera);
  }

  setDrawing(url) {
    return new Promise((resolve, reject) => {
      new THREE.TextureLoader().load(
        url,
        (tex) => {
          tex.flipY = false; // glTF UVs: v down from the image's top row
          tex.colorSpace = THREE.SRGBColorSpace;
          this.drawing = tex;
          resolve(tex);
        },
        undefined,
        reject,
      );
    });
  }

  // Show a GLB (ArrayBuffer). `useDrawing`: texture it with the drawing set by setDrawing.
  async show(buffer, { useDrawing = true } = {}) {
    const gltf = await this.loader.parseAsync(buffer, "");
    let found = null;
    gltf.scene.traverse((o) => {
      if (o.isMesh && !found) found = o;
    });
    if (!found) throw new Error("the GLB holds no mesh");
    const material = new THREE.MeshStandardMaterial({
      color: 0xffffff,
      roughness: 0.9,
      metalness: 0.0,
      side: THREE.FrontSide,
    });
    const own = found.material && found.material.map;
    if (useDrawing && this.drawing) material.map = this.drawing;
    else if (own) material.map = own;
    else material.color.set(0xd9d2c5);
    if (this.mesh) {
      this.scene.remove(this.mesh);
      this.mesh.geometry.dispose();
      this.mesh.material.dispose();
    }
    this.mesh = new THREE.Mesh(found.geometry, material);
    this.scene.add(this.mesh);
    if (!this.framed) {
      this._frame();
      this.framed = true;
    }
    this.version += 1;
    this.render();
  }

  _frame() {
    this.mesh.geometry.computeBoundingSphere();
    const s = this.mesh.geometry.boundingSphere;
    const d = (s.radius / Math.sin(THREE.MathUtils.degToRad(this.camera.fov / 2))) * 0.85;
    this.controls.target.copy(s.center);
    this.camera.position.set(s.center.x, s.center.y, s.center.z + d);
    this.camera.near = d / 50;
    this.camera.far = d * 10;
    this.camera.updateProjectionMatrix();
    this.controls.update();
  }

  // Orbit to a yaw (degrees, + shows the subject's left), keeping the distance.
  orbitTo(yawDeg) {
    const t = this.controls.target;
    const d = this.camera.position.distanceTo(t);
    const a = THREE.MathUtils.degToRad(yawDeg);
    this.camera.position.set(t.x + d * Math.sin(a), t.y, t.z + d * Math.cos(a));
    this.controls.update();
    this.render();
  }

  _click(e) {
    const down = this._down;
    this._down = null;
    if (!this.picking || !this.mesh || !down) return;
    if (Math.hypot(e.clientX - down[0], e.clientY - down[1]) > 4) return; // an orbit drag
    const r = this.canvas.getBoundingClientRect();
    const ndc = new THREE.Vector2(
      ((e.clientX - r.left) / r.width) * 2 - 1,
      -((e.clientY - r.top) / r.height) * 2 + 1,
    );
    const ray = new THREE.Raycaster();
    ray.setFromCamera(ndc, this.camera);
    const hit = ray.intersectObject(this.mesh, false)[0];
    if (!hit || !hit.face) return;
    const pos = this.mesh.geometry.attributes.position;
    let best = -1;
    let bestD = Infinity;
    for (const i of [hit.face.a, hit.face.b, hit.face.c]) {
      const d = new THREE.Vector3().fromBufferAttribute(pos, i).distanceTo(hit.point);
      if (d < bestD) {
        bestD = d;
        best = i;
      }
    }
    const p = new THREE.Vector3().fromBufferAttribute(pos, best);
    if (this.onPick) this.onPick(best, [p.x, p.y, p.z]);
  }
}
