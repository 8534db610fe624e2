// Reads the body mesh out of the service's GLB (glTF 2.0 binary): positions, normals, indices.
// Only what `model.export.glb` writes: one mesh, one triangle primitive, tightly packed accessors.

const GLB_MAGIC = 0x46546c67; // "glTF"
const CHUNK_JSON = 0x4e4f534a;
const CHUNK_BIN = 0x004e4942;
const COMPONENTS = { SCALAR: 1, VEC2: 2, VEC3: 3, VEC4: 4 };
const ARRAYS = { 5121: Uint8Array, 5123: Uint16Array, 5125: Uint32Array, 5126: Float32Array };

/** Decode base64 (the response's mesh_glb_base64) into an ArrayBuffer. */
export function base64ToArrayBuffer(text) {
  const raw = atob(text);
  const out = new Uint8Array(raw.length);
  for (let i = 0; i < raw.length; i++) out[i] = raw.charCodeAt(i);
  return out.buffer;
}

function accessorArray(gltf, bin, index) {
  const acc = gltf.accessors[index];
  const view = gltf.bufferViews[acc.bufferView];
  const Type = ARRAYS[acc.componentType];
  if (!Type) throw new Error(`GLB accessor ${index}: component type ${acc.componentType}`);
  const n = acc.count * COMPONENTS[acc.type];
  const offset = bin.byteOffset + (view.byteOffset || 0) + (acc.byteOffset || 0);
  // Copy: the offset need not be aligned to the element size.
  return new Type(bin.buffer.slice(offset, offset + n * Type.BYTES_PER_ELEMENT));
}

/**
 * Parse a GLB into { positions: Float32Array (M*3, body frame, metres, +Y up),
 * normals: Float32Array | null, indices: Uint32Array (F*3), json }.
 */
export function parseGlb(buffer) {
  const data = new DataView(buffer);
  if (data.getUint32(0, true) !== GLB_MAGIC || data.getUint32(4, true) !== 2) {
    throw new Error("the mesh is not a glTF 2.0 binary file");
  }
  let offset = 12;
  let gltf = null;
  let bin = null;
  while (offset + 8 <= buffer.byteLength) {
    const length = data.getUint32(offset, true);
    const type = data.getUint32(offset + 4, true);
    const body = new Uint8Array(buffer, offset + 8, length);
    if (type === CHUNK_JSON) gltf = JSON.parse(new TextDecoder().decode(body));
    else if (type === CHUNK_BIN) bin = body;
    offset += 8 + length;
  }
  if (!gltf || !bin) throw new Error("the GLB has no JSON or binary chunk");
  const prim = gltf.meshes[0].primitives[0];
  const positions = accessorArray(gltf, bin, prim.attributes.POSITION);
  const normals = prim.attributes.NORMAL !== undefined
    ? accessorArray(gltf, bin, prim.attributes.NORMAL) : null;
  const indices = Uint32Array.from(accessorArray(gltf, bin, prim.indices));
  return { positions, normals, indices, json: gltf };
}
