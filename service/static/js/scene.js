// The 3D view: the body in its frame (metres, +Y up, facing +Z) and one camera frustum per
// view, with orbit controls. Renders on demand (controls, resize), not in a loop.

import * as THREE from "three";
import { OrbitControls } from "three/addons/controls/OrbitControls.js";

// The frusta are drawn this far from the body's centre, along each camera's true direction,
// unless `trueDistance`: the full-image cameras sit tens of metres away (focal 5000/256 of the
// image's longer side), where the body would be a dot. Moved in, a camera's field of view is
// widened by (true distance / drawn distance), so it frames the body as the photo does.
const NEAR_DISTANCE_M = 3.0;
const PHOTO_DEPTH = 0.4; // the photo sits at this fraction of the camera-to-body distance

export class BodyScene {
  constructor(canvas) {
    this.canvas = canvas;
    this.renderer = new THREE.WebGLRenderer({ canvas, antialias: true,
      preserveDrawingBuffer: true });
    this.renderer.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));
    this.renderer.setClearColor(0x1d2330);
    this.scene = new THREE.Scene();
    this.camera = new THREE.PerspectiveCamera(40, 1, 0.01, 1000);
    this.controls = new OrbitControls(this.camera, canvas);
    this.controls.addEventListener("change", () => this.render());
    this.scene.add(new THREE.HemisphereLight(0xffffff, 0x404050, 1.6));
    const key = new THREE.DirectionalLight(0xffffff, 1.8);
    key.position.set(2, 3, 4);
    this.scene.add(key);
    this.grid = new THREE.GridHelper(4, 16, 0x556070, 0x333a48);
    this.scene.add(this.grid);
    this.content = new THREE.Group();
    this.scene.add(this.content);
    this.frusta = [];
    this.renders = 0;
    new ResizeObserver(() => this.resize()).observe(canvas);
    this.resize();
  }

  resize() {
    const w = this.canvas.clientWidth || 1;
    const h = this.canvas.clientHeight || 1;
    this.renderer.setSize(w, h, false);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    this.render();
  }

  render() {
    this.renderer.render(this.scene, this.camera);
    this.renders += 1;
  }

  clear() {
    for (const obj of [...this.content.children]) {
      this.content.remove(obj);
      obj.traverse((o) => {
        if (o.geometry) o.geometry.dispose();
        if (o.material) {
          if (o.material.map) o.material.map.dispose();
          o.material.dispose();
        }
      });
    }
    this.frusta = [];
  }

  /**
   * Show `mesh` ({positions, normals, indices} in the body frame) and a frustum per view.
   * views[i]: the response's view; bitmaps[i]: its photo; colors[i]: a THREE.Color.
   */
  show(mesh, views, bitmaps, colors, trueDistance) {
    this.clear();
    const geometry = new THREE.BufferGeometry();
    geometry.setAttribute("position", new THREE.BufferAttribute(mesh.positions, 3));
    if (mesh.normals) geometry.setAttribute("normal", new THREE.BufferAttribute(mesh.normals, 3));
    else geometry.computeVertexNormals();
    geometry.setIndex(new THREE.BufferAttribute(mesh.indices, 1));
    geometry.computeBoundingSphere();
    const body = new THREE.Mesh(geometry, new THREE.MeshStandardMaterial({
      color: 0xb4b4be, roughness: 0.8, metalness: 0.0, side: THREE.DoubleSide }));
    body.name = "body";
    this.content.add(body);
    const centre = geometry.boundingSphere.center.clone();
    views.forEach((view, i) => {
      const frustum = makeFrustum(view, bitmaps[i], colors[i], centre, trueDistance);
      frustum.name = `view_${i}`;
      this.content.add(frustum);
      this.frusta.push(frustum);
    });
    const box = new THREE.Box3().setFromObject(body);
    this.grid.position.y = box.min.y;
    this.frame(new THREE.Box3().setFromObject(this.content).getBoundingSphere(
      new THREE.Sphere()));
  }

  /** Look at the centre of `sphere` from the front and above, far enough to see all of it. */
  frame(sphere) {
    const target = sphere.center;
    const r = Math.max(sphere.radius, 0.2);
    const vfov = THREE.MathUtils.degToRad(this.camera.fov);
    const hfov = 2 * Math.atan(Math.tan(vfov / 2) * this.camera.aspect);
    const distance = 0.95 * r / Math.sin(Math.min(vfov, hfov) / 2);
    const dir = new THREE.Vector3(0.6, 0.45, 1.0).normalize();
    this.camera.near = Math.max(distance / 1000, 0.005);
    this.camera.far = distance * 10;
    this.camera.position.copy(target).addScaledVector(dir, distance);
    this.camera.updateProjectionMatrix();
    this.controls.target.copy(target);
    this.controls.update();
    this.render();
  }
}

/** A frustum: apex at the camera centre, its photo on the base, in the body frame. */
function makeFrustum(view, bitmap, color, centre, trueDistance) {
  const R = new THREE.Matrix3().set(...view.body_to_camera_rotation.flat());
  const Rt = R.clone().transpose(); // camera -> body
  const t = new THREE.Vector3(...view.full_image_camera.body_to_camera_translation);
  let apex = t.clone().applyMatrix3(Rt).negate(); // C = -R^T t
  const distance = Math.max(apex.distanceTo(centre), 1e-3);
  let widen = 1;
  if (!trueDistance) {
    const dirToCam = apex.clone().sub(centre).normalize();
    apex = centre.clone().addScaledVector(dirToCam, NEAR_DISTANCE_M);
    widen = distance / NEAR_DISTANCE_M;
  }
  const K = view.full_image_camera.intrinsics;
  const [w, h] = view.image_size;
  const depth = PHOTO_DEPTH * apex.distanceTo(centre);
  const ray = (u, v) => new THREE.Vector3(widen * (u - K[0][2]) / K[0][0],
    widen * (v - K[1][2]) / K[1][1], 1).multiplyScalar(depth).applyMatrix3(Rt).add(apex);
  const corners = [ray(0, 0), ray(w, 0), ray(w, h), ray(0, h)];
  const group = new THREE.Group();
  const lines = [];
  for (const c of corners) lines.push(apex, c);
  for (let k = 0; k < 4; k++) lines.push(corners[k], corners[(k + 1) % 4]);
  const lineGeometry = new THREE.BufferGeometry().setFromPoints(lines);
  group.add(new THREE.LineSegments(lineGeometry, new THREE.LineBasicMaterial({ color })));
  if (bitmap) {
    const plane = new THREE.BufferGeometry();
    plane.setAttribute("position", new THREE.Float32BufferAttribute(
      corners.flatMap((c) => [c.x, c.y, c.z]), 3));
    // Texture rows from the top (flipY off): uv (0, 0) is the image's top-left corner.
    plane.setAttribute("uv", new THREE.Float32BufferAttribute([0, 0, 1, 0, 1, 1, 0, 1], 2));
    plane.setIndex([0, 1, 2, 0, 2, 3]);
    const texture = new THREE.Texture(bitmap);
    texture.flipY = false;
    texture.colorSpace = THREE.SRGBColorSpace;
    texture.needsUpdate = true;
    group.add(new THREE.Mesh(plane, new THREE.MeshBasicMaterial({
      map: texture, side: THREE.DoubleSide, transparent: true, opacity: 0.85 })));
  }
  group.userData = { apex, view: view };
  return group;
}
