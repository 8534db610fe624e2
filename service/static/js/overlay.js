// Each view's photo with the body drawn over it through that view's returned camera.
// X_cam = R X_body + t (OpenCV axes: x right, y down, z forward); u = K X_cam / z.
// The camera is the network's own (crop_camera: its exact K in full-image pixels), the one
// `uhmr reconstruct` draws its overlays with.

// H36M-17 bones (model/inference/cli.py's H36M_BONES).
export const H36M_BONES = [[0, 1], [1, 2], [2, 3], [0, 4], [4, 5], [5, 6], [0, 7], [7, 8],
  [8, 9], [9, 10], [8, 11], [11, 12], [12, 13], [8, 14], [14, 15], [15, 16]];
// BlazePose-33 connections (MediaPipe's POSE_CONNECTIONS, face left out).
export const BLAZEPOSE_BONES = [[11, 12], [11, 13], [13, 15], [12, 14], [14, 16], [11, 23],
  [12, 24], [23, 24], [23, 25], [25, 27], [24, 26], [26, 28], [27, 29], [29, 31], [27, 31],
  [28, 30], [30, 32], [28, 32], [15, 17], [15, 19], [15, 21], [16, 18], [16, 20], [16, 22]];

/** The view's overlay camera: { R (3x3 rows), t (3), K (3x3 rows) }. */
export function viewCamera(view) {
  const crop = view.crop_camera;
  if (crop && crop.intrinsics_full_image) {
    return { R: view.body_to_camera_rotation, t: crop.body_to_camera_translation,
      K: crop.intrinsics_full_image };
  }
  const full = view.full_image_camera;
  return { R: view.body_to_camera_rotation, t: full.body_to_camera_translation,
    K: full.intrinsics };
}

/** Project body-frame positions (Float32Array M*3): { uv: Float32Array M*2, cam: M*3 }. */
export function project(positions, cam) {
  const { R, t, K } = cam;
  const m = positions.length / 3;
  const uv = new Float32Array(m * 2);
  const xc = new Float32Array(m * 3);
  for (let i = 0; i < m; i++) {
    const x = positions[3 * i], y = positions[3 * i + 1], z = positions[3 * i + 2];
    const cx = R[0][0] * x + R[0][1] * y + R[0][2] * z + t[0];
    const cy = R[1][0] * x + R[1][1] * y + R[1][2] * z + t[1];
    const cz = R[2][0] * x + R[2][1] * y + R[2][2] * z + t[2];
    xc[3 * i] = cx; xc[3 * i + 1] = cy; xc[3 * i + 2] = cz;
    const zs = Math.max(cz, 1e-6);
    uv[2 * i] = K[0][0] * cx / zs + K[0][1] * cy / zs + K[0][2];
    uv[2 * i + 1] = K[1][1] * cy / zs + K[1][2];
  }
  return { uv, cam: xc };
}

/** Draw the mesh (shaded, camera-facing triangles far to near) onto a 2D context. */
function drawMesh(ctx, mesh, proj, color) {
  const { indices } = mesh;
  const { uv, cam } = proj;
  const faces = [];
  for (let f = 0; f < indices.length; f += 3) {
    const a = indices[f], b = indices[f + 1], c = indices[f + 2];
    if (cam[3 * a + 2] <= 0 || cam[3 * b + 2] <= 0 || cam[3 * c + 2] <= 0) continue;
    // Face normal in the camera frame; it faces the camera when n . X < 0.
    const ux = cam[3 * b] - cam[3 * a], uy = cam[3 * b + 1] - cam[3 * a + 1];
    const uz = cam[3 * b + 2] - cam[3 * a + 2];
    const vx = cam[3 * c] - cam[3 * a], vy = cam[3 * c + 1] - cam[3 * a + 1];
    const vz = cam[3 * c + 2] - cam[3 * a + 2];
    const nx = uy * vz - uz * vy, ny = uz * vx - ux * vz, nz = ux * vy - uy * vx;
    const dot = nx * cam[3 * a] + ny * cam[3 * a + 1] + nz * cam[3 * a + 2];
    if (dot >= 0) continue;
    const nl = Math.hypot(nx, ny, nz) || 1;
    const xl = Math.hypot(cam[3 * a], cam[3 * a + 1], cam[3 * a + 2]) || 1;
    const depth = cam[3 * a + 2] + cam[3 * b + 2] + cam[3 * c + 2];
    faces.push([depth, a, b, c, -dot / (nl * xl)]);
  }
  faces.sort((p, q) => q[0] - p[0]);
  for (const [, a, b, c, lit] of faces) {
    const k = 0.35 + 0.65 * lit;
    ctx.fillStyle = `rgba(${Math.round(color[0] * k)},${Math.round(color[1] * k)},` +
      `${Math.round(color[2] * k)},0.72)`;
    ctx.beginPath();
    ctx.moveTo(uv[2 * a], uv[2 * a + 1]);
    ctx.lineTo(uv[2 * b], uv[2 * b + 1]);
    ctx.lineTo(uv[2 * c], uv[2 * c + 1]);
    ctx.closePath();
    ctx.fill();
  }
  return faces.length;
}

function drawSkeleton(ctx, points, bones, color, radius, lineWidth) {
  ctx.strokeStyle = color;
  ctx.fillStyle = color;
  ctx.lineWidth = lineWidth;
  for (const [a, b] of bones) {
    if (!points[a] || !points[b]) continue;
    ctx.beginPath();
    ctx.moveTo(points[a][0], points[a][1]);
    ctx.lineTo(points[b][0], points[b][1]);
    ctx.stroke();
  }
  for (const p of points) {
    ctx.beginPath();
    ctx.arc(p[0], p[1], radius, 0, 2 * Math.PI);
    ctx.fill();
  }
}

/**
 * Draw one view: the photo, the body through the view's camera, the box, the network's 17
 * joints and, when the response has them, the detected keypoints. Returns what was drawn.
 */
export function drawOverlay(canvas, bitmap, view, mesh, options) {
  const [w, h] = view.image_size;
  canvas.width = w;
  canvas.height = h;
  const ctx = canvas.getContext("2d");
  ctx.drawImage(bitmap, 0, 0, w, h);
  const scale = Math.max(w, h) / 400; // line widths that read the same at any image size
  const drawn = { faces: 0, joints: 0, keypoints: 0 };
  if (options.mesh && mesh) {
    drawn.faces = drawMesh(ctx, mesh, project(mesh.positions, viewCamera(view)), options.rgb);
  }
  const [x1, y1, x2, y2] = view.box;
  ctx.strokeStyle = options.css;
  ctx.lineWidth = 2 * scale;
  ctx.setLineDash([6 * scale, 4 * scale]);
  ctx.strokeRect(x1, y1, x2 - x1, y2 - y1);
  ctx.setLineDash([]);
  if (options.joints && view.keypoints_2d) {
    drawSkeleton(ctx, view.keypoints_2d, H36M_BONES, "rgba(40,230,90,0.95)", 2.5 * scale,
      1.6 * scale);
    drawn.joints = view.keypoints_2d.length;
  }
  const detected = view.detected_keypoints;
  if (options.keypoints && detected && detected.points) {
    const pts = detected.points.map((p, i) =>
      (detected.visibility && detected.visibility[i] < 0.3 ? null : p));
    const shown = pts.filter(Boolean);
    ctx.strokeStyle = "rgba(255,150,20,0.9)";
    ctx.lineWidth = 1.2 * scale;
    for (const [a, b] of BLAZEPOSE_BONES) {
      if (!pts[a] || !pts[b]) continue;
      ctx.beginPath();
      ctx.moveTo(pts[a][0], pts[a][1]);
      ctx.lineTo(pts[b][0], pts[b][1]);
      ctx.stroke();
    }
    ctx.fillStyle = "rgba(255,150,20,0.95)";
    for (const p of shown) {
      ctx.beginPath();
      ctx.arc(p[0], p[1], 2.2 * scale, 0, 2 * Math.PI);
      ctx.fill();
    }
    drawn.keypoints = shown.length;
  }
  return drawn;
}
