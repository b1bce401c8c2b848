/**
 * The runtime scene of the viewer: a `scene.glb` with the SUSHI_prt extension
 * (docs/extensions/SUSHI_prt/README.md) decoded into typed arrays and three.js textures.
 *
 * loadPrtScene(url) → PrtScene:
 * - nodes: [{name, index, mesh (three.js Mesh from GLTFLoader: geometry, matrixWorld, morph
 *   targets), sets: [root set index], instanceOf (node index or null), lightingRotation
 *   (row-major 3×3 or null), blend: {keys: [[root set index]], track, morphTargets} or null}]
 * - sets: one record per root transfer set (shared by a source and its instances):
 *   {index, json, shOrder, channels, target, groups (vec4 groups per sample), samples, cpca,
 *   textures and arrays the shaders read (see buildSet), lightGroup}
 * - lightGroups: [{name, window, lights, signals: Map(order → Float64Array (3, n²))}]
 * - camera: the extension's `camera` object, or a glTF camera, or null
 *
 * Texel sets: the embedded rows (authoritative) are scattered onto the W × H grid at their
 * `texels.xy` and grown by `texels.dilation` texel rings as sushi_prt.surface.texel.dilate
 * grows them (edge neighbours before diagonals), the gutter export writes into the EXR targets;
 * a target with a BC3 copy is read from its BC3 blocks instead (uploaded as a compressed
 * texture), as a runtime reads it. CPCA texel sets hold their weights (decoded, q / Q) in the
 * layers and the cluster ids in one more layer, dilated together; their BC3 targets are weight
 * targets, read from the blocks in place of those weight layers (prt.frag's fetchGroup).
 */

import * as THREE from 'three';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
import { EXRLoader } from 'three/addons/loaders/EXRLoader.js';
import { halfToFloat } from './prt.js';

export const EXTENSION = 'SUSHI_prt';
export const EXTENSION_VERSION = 1;

const COMPONENT_TYPES = {
  5120: Int8Array,
  5121: Uint8Array,
  5122: Int16Array,
  5123: Uint16Array,
  5125: Uint32Array,
  5126: Float32Array,
};
const COMPONENTS = { SCALAR: 1, VEC2: 2, VEC3: 3, VEC4: 4 };
const DILATION_OFFSETS = [
  [0, -1], [0, 1], [-1, 0], [1, 0], [-1, -1], [-1, 1], [1, -1], [1, 1],
]; // (dy, dx), sushi_prt.surface.texel._DILATION_OFFSETS
const DATA_TEXTURE_WIDTH = 4096; // per-vertex transfer: texels per row

/** Load `url` (a .glb) and decode its SUSHI_prt extension; errors say what is wrong. */
export async function loadPrtScene(url, renderer) {
  const loader = new GLTFLoader();
  let gltf;
  try {
    gltf = await loader.loadAsync(url);
  } catch (err) {
    throw new Error(`cannot load ${url}: ${err && err.message ? err.message : err}`);
  }
  const parser = gltf.parser;
  const json = parser.json;
  const ext = (json.extensions || {})[EXTENSION];
  if (!ext) throw new Error(`${url} has no ${EXTENSION} extension (not a sushi-prt export)`);
  if (ext.version !== EXTENSION_VERSION) {
    throw new Error(
      `${url}: ${EXTENSION} version ${ext.version}, this viewer reads version ${EXTENSION_VERSION}`,
    );
  }
  const read = accessorReader(parser);
  gltf.scene.updateMatrixWorld(true);
  const objectOf = new Map(); // glTF node index -> three.js object
  gltf.scene.traverse((object) => {
    const association = parser.associations.get(object);
    if (association && association.nodes !== undefined && !objectOf.has(association.nodes)) {
      objectOf.set(association.nodes, object);
    }
  });

  const lightGroups = [];
  for (const g of ext.lightGroups || []) {
    const signals = new Map();
    for (const s of g.signals) signals.set(s.shOrder, Float64Array.from(await read(s.signal)));
    lightGroups.push({ name: g.name, window: g.window || 'none', lights: g.lights || [], signals });
  }

  const nodes = [];
  const usedSets = new Map(); // root set index -> mesh (the node drawing it first)
  for (let index = 0; index < json.nodes.length; ++index) {
    const node = json.nodes[index];
    const nodeExt = (node.extensions || {})[EXTENSION];
    if (!nodeExt || node.mesh === undefined) continue;
    const object = objectOf.get(index);
    const mesh = findMesh(object);
    if (!mesh) throw new Error(`node ${node.name}: no triangle mesh in the glTF scene`);
    const isInstance = nodeExt.instanceOf !== undefined;
    const source = isInstance ? json.nodes[nodeExt.instanceOf] : node;
    const sourceExt = (source.extensions || {})[EXTENSION];
    if (!sourceExt || !sourceExt.transferSets) {
      throw new Error(`node ${node.name}: instanceOf ${nodeExt.instanceOf} is not a PRT node`);
    }
    const blend = nodeExt.blend ? await readBlend(nodeExt.blend, read) : null;
    nodes.push({
      name: node.name || `node${index}`,
      index,
      mesh,
      sets: sourceExt.transferSets.slice(),
      instanceOf: isInstance ? nodeExt.instanceOf : null,
      lightingRotation: isInstance ? nodeExt.lightingRotation.slice() : null,
      blend,
    });
    for (const s of sourceExt.transferSets) if (!usedSets.has(s)) usedSets.set(s, mesh);
  }
  if (!nodes.length) throw new Error(`${url}: no node carries ${EXTENSION} transfer sets`);

  const sets = new Array(ext.transferSets.length).fill(null);
  const baseUrl = new URL(url, window.location.href);
  for (const [k, mesh] of usedSets) {
    sets[k] = await buildSet(k, ext.transferSets[k], mesh.geometry, read, parser, renderer, baseUrl);
    const group = ext.transferSets[k].lightGroup;
    sets[k].lightGroup = group === undefined ? null : lightGroups[group];
  }

  let camera = ext.camera || null;
  if (!camera && gltf.cameras && gltf.cameras.length) camera = { three: gltf.cameras[0] };
  return { gltf, json, ext, nodes, sets, lightGroups, camera };
}

function findMesh(object) {
  let found = null;
  if (!object) return null;
  object.traverse((child) => {
    if (!found && child.isMesh) found = child;
  });
  return found;
}

/** An accessor reader: read(index) → a de-strided typed array (normalized signed integers
 * decoded as glTF decodes them, max(q / Q, -1), into a Float32Array). */
function accessorReader(parser) {
  const json = parser.json;
  return async function read(index) {
    const acc = json.accessors[index];
    if (!acc) throw new Error(`accessor ${index} is missing`);
    const Type = COMPONENT_TYPES[acc.componentType];
    const width = COMPONENTS[acc.type];
    if (!Type || !width) throw new Error(`accessor ${index}: unsupported ${acc.type}/${acc.componentType}`);
    const view = json.bufferViews[acc.bufferView];
    const buffer = await parser.getDependency('bufferView', acc.bufferView);
    const item = Type.BYTES_PER_ELEMENT * width;
    const stride = view.byteStride || item;
    const offset = acc.byteOffset || 0;
    if (offset + stride * (acc.count - 1) + item > buffer.byteLength) {
      throw new Error(`accessor ${index} runs past its bufferView (corrupt scene.glb?)`);
    }
    let out;
    if (stride === item && offset % Type.BYTES_PER_ELEMENT === 0) {
      out = new Type(buffer.slice(offset, offset + item * acc.count));
    } else {
      out = new Type(acc.count * width);
      const bytes = new Uint8Array(out.buffer);
      const src = new Uint8Array(buffer);
      for (let k = 0; k < acc.count; ++k) {
        bytes.set(src.subarray(offset + k * stride, offset + k * stride + item), k * item);
      }
    }
    if (acc.normalized) {
      const q = { 5120: 127, 5122: 32767 }[acc.componentType];
      if (!q) throw new Error(`accessor ${index}: unsigned normalized data are not read here`);
      const decoded = new Float32Array(out.length);
      for (let k = 0; k < out.length; ++k) decoded[k] = Math.max(out[k] / q, -1.0);
      out = decoded;
    }
    return out;
  };
}

async function readBlend(blend, read) {
  let track = null;
  if (blend.track) {
    track = {
      times: Array.from(await read(blend.track.times)),
      weights: Array.from(await read(blend.track.weights)),
      loop: !!blend.track.loop,
    };
  }
  return { keys: blend.keys.map((key) => key.slice()), track, morphTargets: !!blend.morphTargets };
}

/** The GPU-side data of root transfer set `k` (json `s`), drawn with `geometry`. */
async function buildSet(k, s, geometry, read, parser, renderer, baseUrl) {
  const order = s.shOrder;
  const channels = s.channels;
  const n2 = order * order;
  const D = channels * n2;
  const set = {
    index: k,
    json: s,
    name: `set ${k} (PRT ${s.prtIndex})`,
    shOrder: order,
    channels,
    D,
    target: s.target,
    cpca: null,
    textures: [],
    attributes: {}, // extra vertex attributes of this set's geometry: name -> BufferAttribute
    defines: {},
    uniforms: {},
    factor: s.subsurface ? s.subsurface.diffuseTransmittance : 1.0,
  };
  if (s.target !== 'vertex' && s.target !== 'texel') throw new Error(`${set.name}: target ${s.target}?`);
  set.defines[s.target === 'vertex' ? 'TARGET_VERTEX' : 'TARGET_TEXEL'] = '';

  // ---- transfer: plain rows or CPCA tables + weights ----------------------------------------
  let rows = null; // plain: (N, D) float32
  let weights = null; // CPCA texel: (N, r)
  let clusterIds = null; // CPCA texel: (N,)
  if (s.cpca) {
    const c = s.cpca;
    const r = c.weightCount;
    if (r % 4) throw new Error(`${set.name}: cpca.weightCount ${r} is not a multiple of 4`);
    const table = async (index) => {
      const data = await read(index);
      return c.tablePrecision === 'float16' ? halfToFloat(data) : Float32Array.from(data);
    };
    set.cpca = {
      clusters: c.clusters,
      r,
      mean: await table(c.mean), // (k, D)
      basis: await table(c.basis), // (k, r, D)
    };
    set.groups = r / 4;
    set.defines.CPCA = '';
    // the (1 + r) x k RGB constants, recomputed when the lighting changes (app.js)
    const constants = new THREE.DataTexture(
      new Float32Array(4 * (1 + r) * c.clusters), 1 + r, c.clusters, THREE.RGBAFormat, THREE.FloatType,
    );
    constants.minFilter = constants.magFilter = THREE.NearestFilter;
    constants.generateMipmaps = false;
    set.cpca.constantsTemplate = constants;
    if (s.target === 'vertex') {
      if (!c.attributes) throw new Error(`${set.name}: a per-vertex CPCA set without attributes`);
      if (set.groups > 8) throw new Error(`${set.name}: ${r} CPCA weights (this viewer reads 32 at most)`);
      c.attributes.weights.forEach((name, j) => {
        const attr = geometry.getAttribute(name.toLowerCase());
        if (!attr) throw new Error(`${set.name}: the primitive lacks attribute ${name}`);
        set.attributes[`prtWeights${j}`] = attr;
      });
      const cluster = geometry.getAttribute(c.attributes.cluster.toLowerCase());
      if (!cluster) throw new Error(`${set.name}: the primitive lacks attribute ${c.attributes.cluster}`);
      set.attributes.prtCluster = cluster;
      set.defines.PRT_WEIGHTS = `vec4[GROUPS](${c.attributes.weights.map((_, j) => `prtWeights${j}`).join(', ')})`;
      set.samples = geometry.getAttribute('position').count;
    } else {
      weights = await read(c.weights);
      clusterIds = await read(c.cluster);
      set.samples = clusterIds.length;
    }
  } else {
    rows = await read(s.transfer);
    if (rows.length % D) throw new Error(`${set.name}: transfer has ${rows.length} values, not N x ${D}`);
    set.groups = Math.ceil(D / 4);
    set.samples = rows.length / D;
  }
  set.defines.GROUPS = set.groups;

  if (s.target === 'vertex' && rows) {
    const vertices = geometry.getAttribute('position').count;
    if (set.samples !== vertices) {
      throw new Error(`${set.name}: ${set.samples} transfer rows for ${vertices} vertices`);
    }
    const G = set.groups;
    const texels = vertices * G;
    const width = Math.min(DATA_TEXTURE_WIDTH, texels);
    const height = Math.ceil(texels / width);
    const max = renderer.capabilities.maxTextureSize;
    if (height > max) throw new Error(`${set.name}: ${vertices} vertices x ${G} texels exceed ${max}²`);
    const data = new Float32Array(width * height * 4);
    for (let p = 0; p < vertices; ++p) data.set(rows.subarray(p * D, p * D + D), p * G * 4);
    const tex = dataTexture(data, width, height);
    set.uniforms.uTransfer = { value: tex };
    set.uniforms.uTransferWidth = { value: width };
    set.textures.push(tex);
  }

  if (s.target === 'texel') {
    const t = s.texels;
    if (!t) throw new Error(`${set.name}: a texel set without texels`);
    const [W, H] = t.resolution;
    const xy = await read(t.xy);
    const count = xy.length / 2;
    if (count !== set.samples) throw new Error(`${set.name}: ${set.samples} rows for ${count} texels`);
    const G = set.groups;
    const layers = set.cpca ? G + 1 : G; // CPCA: weight groups + the cluster-id layer
    const width = set.cpca ? set.cpca.r : D;
    const source = dilatedSource(xy, W, H, t.dilation || 0);
    const data = new Float32Array(layers * W * H * 4);
    for (let texel = 0; texel < W * H; ++texel) {
      const row = source[texel];
      if (row < 0) continue;
      const values = rows ? rows.subarray(row * D, row * D + D) : weights.subarray(row * width, row * width + width);
      for (let f = 0; f < width; ++f) data[((f >> 2) * W * H + texel) * 4 + (f & 3)] = values[f];
      if (clusterIds) data[(G * W * H + texel) * 4] = clusterIds[row];
    }
    const tex = new THREE.DataArrayTexture(data, W, H, layers);
    tex.format = THREE.RGBAFormat;
    tex.type = THREE.FloatType;
    tex.minFilter = tex.magFilter = THREE.NearestFilter;
    tex.generateMipmaps = false;
    tex.needsUpdate = true;
    set.uniforms.uTransfer = { value: tex };
    set.uniforms.uTexelResolution = { value: new THREE.Vector2(W, H) }; // ivec2 in GLSL
    set.textures.push(tex);
    set.texelCount = count;
    set.bc3 = await bc3Targets(set, t.bc3 || [], G, parser, renderer);
  }

  // ---- albedo -------------------------------------------------------------------------------
  const albedo = s.albedo || { applied: 'transfer' };
  if (albedo.applied === 'runtime') {
    if (albedo.kind === 'constant') {
      set.defines.ALBEDO_CONSTANT = '';
      set.uniforms.uAlbedo = { value: new THREE.Vector3(...albedo.rgb) };
    } else if (albedo.kind === 'vertex_color') {
      set.defines.ALBEDO_VERTEX = '';
      set.attributes.prtAlbedo = new THREE.BufferAttribute(Float32Array.from(await read(albedo.vertexColors)), 3);
    } else if (albedo.kind === 'texture') {
      set.defines.ALBEDO_TEXTURE = '';
      const map = await loadAlbedoMap(new URL(albedo.uri, baseUrl).href, set.name);
      set.uniforms.uAlbedoMap = { value: map };
      if (s.target === 'texel') {
        const [W, H] = s.texels.resolution;
        const { width, height } = map.image;
        set.uniforms.uShadeResolution = { value: new THREE.Vector2(Math.max(W, width), Math.max(H, height)) };
      }
      set.textures.push(map);
    } else {
      throw new Error(`${set.name}: albedo kind ${albedo.kind}?`);
    }
  }
  return set;
}

function dataTexture(data, width, height) {
  const tex = new THREE.DataTexture(data, width, height, THREE.RGBAFormat, THREE.FloatType);
  tex.minFilter = tex.magFilter = THREE.NearestFilter;
  tex.generateMipmaps = false;
  tex.needsUpdate = true;
  return tex;
}

/** For each texel of the W × H grid, the row of the texel whose value it takes: the covered
 * texels their own, `rings` rings of gutter a neighbour's (sushi_prt.surface.texel.dilate). */
function dilatedSource(xy, W, H, rings) {
  let source = new Int32Array(W * H).fill(-1);
  for (let row = 0; row < xy.length / 2; ++row) source[xy[2 * row + 1] * W + xy[2 * row]] = row;
  for (let ring = 0; ring < rings; ++ring) {
    const grown = source.slice();
    let changed = false;
    for (let y = 0; y < H; ++y) {
      for (let x = 0; x < W; ++x) {
        if (source[y * W + x] >= 0) continue;
        for (const [dy, dx] of DILATION_OFFSETS) {
          const yy = y + dy;
          const xx = x + dx;
          if (yy < 0 || yy >= H || xx < 0 || xx >= W) continue;
          const value = source[yy * W + xx];
          if (value >= 0) {
            grown[y * W + x] = value;
            changed = true;
            break;
          }
        }
      }
    }
    source = grown;
    if (!changed) break;
  }
  return source;
}

/** The set's BC3 copies as one compressed array texture (layer per target), with per-group
 * layer, scale and bias uniforms; null without BC3 targets. */
async function bc3Targets(set, entries, groups, parser, renderer) {
  if (!entries.length) return null;
  if (!renderer.extensions.has('WEBGL_compressed_texture_s3tc')) {
    // no BC3 on this GPU: the float layers (the embedded rows) stand in
    set.bc3Fallback = true;
    return null;
  }
  const { width, height } = entries[0];
  const layer = new Int32Array(groups).fill(-1);
  const scale = new Float32Array(groups * 4);
  const bias = new Float32Array(groups * 4);
  const blocks = [];
  for (const [k, e] of entries.entries()) {
    if (e.width !== width || e.height !== height) throw new Error(`${set.name}: BC3 targets of different sizes`);
    if (e.target >= groups) throw new Error(`${set.name}: BC3 target ${e.target} beyond ${groups} groups`);
    const bytes = new Uint8Array(await parser.getDependency('bufferView', e.blocks));
    if (bytes.length !== (width / 4) * (height / 4) * 16) {
      throw new Error(`${set.name}: BC3 target ${e.target} has ${bytes.length} bytes for ${width}x${height}`);
    }
    blocks.push(bytes);
    layer[e.target] = k;
    scale.set(e.scale, e.target * 4);
    bias.set(e.bias, e.target * 4);
  }
  const all = new Uint8Array(blocks.reduce((n, b) => n + b.length, 0));
  let offset = 0;
  for (const b of blocks) {
    all.set(b, offset);
    offset += b.length;
  }
  const tex = new THREE.CompressedArrayTexture(
    [{ data: all, width, height }], width, height, blocks.length, THREE.RGBA_S3TC_DXT5_Format,
  );
  tex.minFilter = tex.magFilter = THREE.NearestFilter;
  tex.generateMipmaps = false;
  tex.needsUpdate = true;
  set.defines.BC3_LAYERS = blocks.length;
  set.uniforms.uBc3 = { value: tex };
  set.uniforms.uBc3Layer = { value: layer };
  set.uniforms.uBc3Scale = { value: scale };
  set.uniforms.uBc3Bias = { value: bias };
  set.textures.push(tex);
  return { layers: blocks.length, width, height };
}

/** A linear-RGB EXR albedo map as an RGBA32F texture whose row 0 is the image's top row
 * (v = 0 of TEXCOORD_0). */
async function loadAlbedoMap(url, name) {
  const loader = new EXRLoader();
  loader.setDataType(THREE.FloatType);
  let exr;
  try {
    exr = await loader.loadAsync(url);
  } catch (err) {
    throw new Error(`${name}: cannot load the albedo map ${url}: ${err && err.message ? err.message : err}`);
  }
  const { width, height, data } = exr.image;
  const stride = data.length / (width * height);
  const out = new Float32Array(width * height * 4);
  for (let y = 0; y < height; ++y) {
    // EXRLoader stores the bottom row first (for flipY = false); texel row 0 here is the top
    const src = (height - 1 - y) * width;
    for (let x = 0; x < width; ++x) {
      for (let c = 0; c < 3; ++c) out[(y * width + x) * 4 + c] = data[(src + x) * stride + Math.min(c, stride - 1)];
      out[(y * width + x) * 4 + 3] = 1.0;
    }
  }
  exr.dispose?.();
  return dataTexture(out, width, height);
}
