/**
 * sushi-prt viewer: the runtime scene (scene.glb + SUSHI_prt) relit every frame by L·T.
 *
 * Pipeline per frame:
 * 1. CPU (only when the lighting state changes): each light group's SH signal per order —
 *    the sun re-projected at the chosen elevation, scaled, rotated about +Y by M(R) — then
 *    per drawn set its lighting (an instance's L M(Q)) packed as the (D × 3) lighting matrix
 *    `uLightSH`, or for a CPCA set the cluster constants L·m_k, L·b_kj (`uClusterConstants`).
 * 2. GPU: a depth pre-pass of every node, then every (node, transfer set) drawn with additive
 *    blending into a float render target: linear exit radiance, alpha = sets drawn (coverage).
 * 3. Display: exposure, clip to [0, 1], sRGB encode (the Python preview's tone mapping).
 *
 * The page contract (window.sushi) is documented in /tmp/parts/viewer_page.md and on
 * SushiViewer's public methods below.
 */

import * as THREE from 'three';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';
import * as prt from './prt.js';
import { loadPrtScene } from './scene.js';

/** Material settings that add a pass's output into the render target (radiance sums). */
const ADDITIVE = {
  blending: THREE.CustomBlending,
  blendEquation: THREE.AddEquation,
  blendSrc: THREE.OneFactor,
  blendDst: THREE.OneFactor,
  blendEquationAlpha: THREE.AddEquation,
  blendSrcAlpha: THREE.OneFactor,
  blendDstAlpha: THREE.OneFactor,
};

const SHADER_FILES = ['prt.vert', 'prt.frag', 'depth.frag', 'tonemap.vert', 'tonemap.frag', 'accumulate.frag', 'texel_pass.vert', 'vertex_pass.frag'];
const DEFAULT_CAMERA = { origin: [0, 2, 8], target: [0, 1, 0], up: [0, 1, 0], fov: 40, resolution: [640, 400] };
const FRAME_HISTORY = 30; // frames in the median of stats().frameMs
const UNIFORM_RESERVE = 32; // vec4 uniforms kept for three.js's own (matrices, morph weights)

async function loadShaders() {
  const base = new URL('./shaders/', import.meta.url);
  const texts = await Promise.all(
    SHADER_FILES.map(async (name) => {
      const response = await fetch(new URL(name, base));
      if (!response.ok) throw new Error(`cannot load shader ${name}: HTTP ${response.status}`);
      return response.text();
    }),
  );
  return Object.fromEntries(SHADER_FILES.map((name, k) => [name, texts[k]]));
}

/** Largest SH order whose plain (C = 3) lighting matrix fits the uniform budget. */
function shOrderLimit(maxVectors, channels = 3) {
  let n = 1;
  while (3 * Math.ceil((channels * (n + 1) ** 2) / 4) + UNIFORM_RESERVE <= maxVectors) ++n;
  return n;
}

export class SushiViewer {
  constructor(container, overlay, panel) {
    this.container = container;
    this.overlay = overlay;
    this.panel = panel;
    this.state = {
      rotateDeg: 0,
      rotateGroups: null, // the light groups rotateDeg turns (null: every group)
      sunElevationDeg: null,
      groups: {},
      blend: {},
      time: 0,
      exposure: 1,
      camera: 'scene',
      width: null,
      height: null,
    };
    this.playing = false;
    this.lightingDirty = true;
    this.frameTimes = [];
    this.cpuLightingMs = 0;
    this.drawn = []; // {node, set, mesh, material}
    this.instanceMatrices = new Map(); // `${node}:${order}` -> M(Q)
  }

  // ---- set-up -------------------------------------------------------------------------------

  async init(sceneUrl) {
    const canvas = document.createElement('canvas');
    const gl = canvas.getContext('webgl2', { antialias: false, preserveDrawingBuffer: true, alpha: false });
    if (!gl) throw new Error('WebGL2 is not available in this browser (the viewer needs WebGL2)');
    if (!gl.getExtension('EXT_color_buffer_float')) {
      throw new Error('this browser lacks EXT_color_buffer_float (float render targets), needed for linear radiance');
    }
    this.renderer = new THREE.WebGLRenderer({ canvas, context: gl, antialias: false });
    this.renderer.outputColorSpace = THREE.LinearSRGBColorSpace;
    this.renderer.toneMapping = THREE.NoToneMapping;
    this.renderer.autoClear = false;
    this.renderer.setPixelRatio(1);
    this.container.appendChild(canvas);
    this.floatBlend = this.renderer.extensions.has('EXT_float_blend');
    const caps = this.renderer.capabilities;
    this.uniformVectors = Math.min(
      gl.getParameter(gl.MAX_VERTEX_UNIFORM_VECTORS),
      gl.getParameter(gl.MAX_FRAGMENT_UNIFORM_VECTORS),
    );
    this.limits = {
      maxTextureSize: caps.maxTextureSize,
      uniformVectors: this.uniformVectors,
      shOrderLimitRGB: shOrderLimit(this.uniformVectors, 3),
      shOrderLimitMono: shOrderLimit(this.uniformVectors, 1),
      renderTarget: this.floatBlend ? 'RGBA32F' : 'RGBA16F',
    };

    const [shaders, scene] = await Promise.all([loadShaders(), loadPrtScene(sceneUrl, this.renderer)]);
    this.shaders = shaders;
    this.prtScene = scene;
    this.buildScene();
    this.setupCamera();
    this.buildDisplayPass();
    this.buildControls();
    this.resize();
    window.addEventListener('resize', () => {
      if (this.state.width === null) this.resize();
    });
    this.renderFrame();
    this.loop();
    return this.info();
  }

  /** One mesh per (node, set) sharing the node's geometry; a depth mesh per node. */
  buildScene() {
    const { nodes, sets } = this.prtScene;
    this.depthScene = new THREE.Scene();
    this.colorScene = new THREE.Scene();
    this.depthMaterial = new THREE.ShaderMaterial({
      glslVersion: THREE.GLSL3,
      vertexShader: this.shaders['prt.vert'],
      fragmentShader: this.shaders['depth.frag'],
      defines: { DEPTH_ONLY: '' },
      side: THREE.DoubleSide,
      colorWrite: false,
    });
    const setGeometries = new Map(); // root set -> geometry with its attributes
    let triangles = 0;
    for (const node of nodes) {
      const geometry = node.mesh.geometry;
      triangles += geometry.index ? geometry.index.count / 3 : geometry.getAttribute('position').count / 3;
      const depth = new THREE.Mesh(geometry, this.depthMaterial);
      this.placeMesh(depth, node);
      this.depthScene.add(depth);
      node.depthMesh = depth;
      for (const k of node.sets) {
        const set = sets[k];
        if (!set.lightGroup) continue; // unlit: contributes nothing
        this.checkLimits(set);
        if (!setGeometries.has(k)) setGeometries.set(k, this.setGeometry(geometry, set));
        const material = this.setMaterial(set, node);
        const mesh = new THREE.Mesh(setGeometries.get(k), material);
        this.placeMesh(mesh, node);
        this.colorScene.add(mesh);
        let pass = null;
        if (set.target === 'texel') pass = this.texelPass(set, material);
        else if (!set.cpca) pass = this.vertexPass(set, material);
        this.drawn.push({ node, set, mesh, material, pass });
      }
    }
    this.triangles = triangles;
    this.samples = sets.reduce((n, s) => n + (s ? s.samples : 0), 0);
    this.shOrders = [...new Set(sets.filter(Boolean).map((s) => s.shOrder))].sort((a, b) => a - b);
    this.maxShOrder = Math.max(...this.shOrders);
    const bounds = new THREE.Box3();
    for (const node of nodes) {
      const geometry = node.mesh.geometry;
      if (!geometry.boundingBox) geometry.computeBoundingBox();
      bounds.union(geometry.boundingBox.clone().applyMatrix4(node.mesh.matrixWorld));
    }
    this.bounds = bounds;
  }

  checkLimits(set) {
    if (set.cpca) return; // constants live in a texture
    const vectors = 3 * set.groups + UNIFORM_RESERVE;
    if (vectors > this.uniformVectors) {
      throw new Error(
        `${set.name}: SH order ${set.shOrder} x ${set.channels} channels needs ${vectors} uniform vectors, ` +
          `this GPU has ${this.uniformVectors} (limit: order ${shOrderLimit(this.uniformVectors, set.channels)})`,
      );
    }
  }

  placeMesh(mesh, node) {
    mesh.matrixAutoUpdate = false;
    mesh.matrix.copy(node.mesh.matrixWorld);
    mesh.matrixWorld.copy(node.mesh.matrixWorld);
    mesh.frustumCulled = false; // morph targets move the geometry past its bounds
    if (node.mesh.morphTargetInfluences) {
      mesh.updateMorphTargets();
      mesh.morphTargetInfluences = node.mesh.morphTargetInfluences.slice();
    }
  }

  setGeometry(geometry, set) {
    const g = new THREE.BufferGeometry();
    g.setIndex(geometry.index);
    for (const name of ['position', 'normal', 'uv']) {
      if (geometry.getAttribute(name)) g.setAttribute(name, geometry.getAttribute(name));
    }
    for (const [name, attribute] of Object.entries(set.attributes)) g.setAttribute(name, attribute);
    g.morphAttributes = geometry.morphAttributes;
    g.morphTargetsRelative = geometry.morphTargetsRelative;
    if ((set.target === 'texel' || set.defines.ALBEDO_TEXTURE !== undefined) && !g.getAttribute('uv')) {
      throw new Error(`${set.name}: texel targets or an albedo map need TEXCOORD_0`);
    }
    return g;
  }

  setMaterial(set, node) {
    const uniforms = { uScale: { value: 1.0 } };
    for (const [name, u] of Object.entries(set.uniforms)) uniforms[name] = { value: u.value };
    if (set.cpca) {
      const t = set.cpca.constantsTemplate;
      const constants = new THREE.DataTexture(
        new Float32Array(t.image.data.length), t.image.width, t.image.height, THREE.RGBAFormat, THREE.FloatType,
      );
      constants.minFilter = constants.magFilter = THREE.NearestFilter;
      constants.generateMipmaps = false;
      uniforms.uClusterConstants = { value: constants };
    } else {
      uniforms.uLightSH = { value: new Float32Array(12 * set.groups) };
    }
    return new THREE.ShaderMaterial({
      glslVersion: THREE.GLSL3,
      vertexShader: this.shaders['prt.vert'],
      fragmentShader: this.shaders['prt.frag'],
      defines: { ...set.defines },
      uniforms,
      side: THREE.DoubleSide,
      ...ADDITIVE,
      depthWrite: false,
      depthFunc: THREE.LessEqualDepth,
      name: `${node.name} / ${set.name}`,
    });
  }

  /** The texel radiance pass of a texel set's material: L·T of every texel of its W × H grid
   * into a float target (the set's own filtering rule then blends four of these), redone when
   * the lighting changes; the material reads the target instead of shading texels itself. */
  texelPass(set, material) {
    const [W, H] = set.json.texels.resolution;
    const target = new THREE.WebGLRenderTarget(W, H, {
      type: THREE.FloatType,
      format: THREE.RGBAFormat,
      minFilter: THREE.NearestFilter,
      magFilter: THREE.NearestFilter,
      depthBuffer: false,
      generateMipmaps: false,
    });
    const uniforms = {};
    for (const name of ['uTransfer', 'uTexelResolution', 'uBc3', 'uBc3Layer', 'uBc3Scale', 'uBc3Bias']) {
      if (material.uniforms[name]) uniforms[name] = material.uniforms[name];
    }
    // the lighting uniforms are shared objects: updateLighting writes them once for both
    for (const name of ['uLightSH', 'uClusterConstants']) {
      if (material.uniforms[name]) uniforms[name] = material.uniforms[name];
    }
    const defines = { ...set.defines, TEXEL_RADIANCE_PASS: '' };
    for (const name of ['ALBEDO_CONSTANT', 'ALBEDO_VERTEX', 'ALBEDO_TEXTURE']) delete defines[name];
    const passMaterial = new THREE.ShaderMaterial({
      glslVersion: THREE.GLSL3,
      vertexShader: this.shaders['texel_pass.vert'],
      fragmentShader: this.shaders['prt.frag'],
      defines,
      uniforms,
      depthTest: false,
      depthWrite: false,
      name: `${material.name} (texel radiance)`,
    });
    const scene = this.passScene(passMaterial);
    material.defines.TEXEL_RADIANCE_CACHED = '';
    material.uniforms.uTexelRadiance = { value: target.texture };
    return { target, scene };
  }

  /** The vertex radiance pass of a plain per-vertex set: L·T of every vertex into a float
   * target (one texel per vertex), redone when the lighting changes; the vertex shader then
   * fetches one texel instead of C·n²/4. */
  vertexPass(set, material) {
    const count = set.samples;
    const width = Math.min(4096, count);
    const height = Math.ceil(count / width);
    const target = new THREE.WebGLRenderTarget(width, height, {
      type: THREE.FloatType,
      format: THREE.RGBAFormat,
      minFilter: THREE.NearestFilter,
      magFilter: THREE.NearestFilter,
      depthBuffer: false,
      generateMipmaps: false,
    });
    const uniforms = {
      uTransfer: material.uniforms.uTransfer,
      uTransferWidth: material.uniforms.uTransferWidth,
      uLightSH: material.uniforms.uLightSH, // shared: updateLighting writes it once
      uRadianceWidth: { value: width },
      uVertexCount: { value: count },
    };
    const pass = this.passScene(
      new THREE.RawShaderMaterial({
        glslVersion: THREE.GLSL3,
        vertexShader: this.shaders['tonemap.vert'],
        fragmentShader: this.shaders['vertex_pass.frag'],
        defines: { GROUPS: set.groups },
        uniforms,
        depthTest: false,
        depthWrite: false,
        name: `${material.name} (vertex radiance)`,
      }),
    );
    material.defines.VERTEX_RADIANCE_CACHED = '';
    material.uniforms.uVertexRadiance = { value: target.texture };
    material.uniforms.uRadianceWidth = { value: width };
    return { target, scene: pass };
  }

  passScene(material) {
    if (!this.fullScreenGeometry) {
      this.fullScreenGeometry = new THREE.BufferGeometry();
      this.fullScreenGeometry.setAttribute('position', new THREE.Float32BufferAttribute([-1, -1, 0, 3, -1, 0, -1, 3, 0], 3));
    }
    const quad = new THREE.Mesh(this.fullScreenGeometry, material);
    quad.frustumCulled = false;
    const scene = new THREE.Scene();
    scene.add(quad);
    return scene;
  }

  /** The scene camera: the extension's `camera` (Mitsuba's: horizontal fov in degrees), a glTF
   * camera, or sushi-prt's default Camera(). */
  setupCamera() {
    const c = this.prtScene.camera;
    let camera;
    if (c && c.three) {
      const cam = c.three;
      const position = new THREE.Vector3().setFromMatrixPosition(cam.matrixWorld);
      const forward = new THREE.Vector3(0, 0, -1).transformDirection(cam.matrixWorld);
      const up = new THREE.Vector3(0, 1, 0).transformDirection(cam.matrixWorld);
      const aspect = cam.aspect || 1.5;
      const hfov = (2 * Math.atan(Math.tan(THREE.MathUtils.degToRad(cam.fov) / 2) * aspect) * 180) / Math.PI;
      camera = {
        origin: position.toArray(),
        target: position.clone().add(forward).toArray(),
        up: up.toArray(),
        fov: hfov,
        resolution: [Math.round(400 * aspect), 400],
      };
      this.cameraSource = 'glTF camera';
    } else if (c) {
      camera = { ...DEFAULT_CAMERA, ...c };
      this.cameraSource = 'SUSHI_prt camera';
    } else {
      camera = { ...DEFAULT_CAMERA };
      this.cameraSource = 'default (no camera in the scene)';
    }
    this.sceneCamera = camera;
    const radius = Math.max(this.bounds.getSize(new THREE.Vector3()).length() / 2, 1e-3);
    this.radius = radius;
    this.viewCamera = new THREE.PerspectiveCamera(50, 1, 0.01, 100);
    this.stateCamera = new THREE.PerspectiveCamera(50, 1, 0.01, 100);
    this.controls = new OrbitControls(this.viewCamera, this.renderer.domElement);
    this.controls.addEventListener('change', () => {
      this.dirty = true;
    });
    this.applyCamera(this.viewCamera, camera);
    this.controls.target.set(...camera.target);
    this.controls.update();
  }

  /** Place a three.js camera at {origin/position, target, up, fov (horizontal degrees)}. */
  applyCamera(cam, c) {
    const origin = c.origin || c.position;
    cam.position.set(...origin);
    cam.up.set(...(c.up || [0, 1, 0]));
    cam.lookAt(...c.target);
    cam.userData.hfov = c.fov || this.sceneCamera.fov;
    const centre = this.bounds.getCenter(new THREE.Vector3());
    const distance = cam.position.distanceTo(centre);
    cam.far = distance + 4 * this.radius;
    cam.near = Math.max(cam.far * 1e-4, Math.min(distance - this.radius, this.radius) * 0.02, 1e-4);
    this.setAspect(cam, this.width || 1, this.height || 1);
  }

  setAspect(cam, width, height) {
    const aspect = width / height;
    const hfov = THREE.MathUtils.degToRad(cam.userData.hfov);
    cam.aspect = aspect;
    cam.fov = THREE.MathUtils.radToDeg(2 * Math.atan(Math.tan(hfov / 2) / aspect)); // vertical
    cam.updateProjectionMatrix();
  }

  buildDisplayPass() {
    const geometry = new THREE.BufferGeometry();
    geometry.setAttribute('position', new THREE.Float32BufferAttribute([-1, -1, 0, 3, -1, 0, -1, 3, 0], 3));
    this.displayMaterial = new THREE.RawShaderMaterial({
      glslVersion: THREE.GLSL3,
      vertexShader: this.shaders['tonemap.vert'],
      fragmentShader: this.shaders['tonemap.frag'],
      uniforms: { uRadiance: { value: null }, uExposure: { value: 1.0 } },
      depthTest: false,
      depthWrite: false,
    });
    const quad = new THREE.Mesh(geometry, this.displayMaterial);
    quad.frustumCulled = false;
    this.displayScene = new THREE.Scene();
    this.displayScene.add(quad);
    this.displayCamera = new THREE.OrthographicCamera();
    this.accumulateMaterial = new THREE.RawShaderMaterial({
      glslVersion: THREE.GLSL3,
      vertexShader: this.shaders['tonemap.vert'],
      fragmentShader: this.shaders['accumulate.frag'],
      uniforms: { uRadiance: { value: null }, uWeight: { value: 1.0 } },
      depthTest: false,
      depthWrite: false,
      ...ADDITIVE,
    });
    const accumulateQuad = new THREE.Mesh(geometry, this.accumulateMaterial);
    accumulateQuad.frustumCulled = false;
    this.accumulateScene = new THREE.Scene();
    this.accumulateScene.add(accumulateQuad);
  }

  makeTarget(width, height) {
    const target = new THREE.WebGLRenderTarget(width, height, {
      type: this.floatBlend ? THREE.FloatType : THREE.HalfFloatType,
      format: THREE.RGBAFormat,
      minFilter: THREE.NearestFilter,
      magFilter: THREE.NearestFilter,
      depthBuffer: true,
      generateMipmaps: false,
    });
    return target;
  }

  resize() {
    const width = this.state.width ?? Math.max(1, window.innerWidth);
    const height = this.state.height ?? Math.max(1, window.innerHeight);
    this.width = width;
    this.height = height;
    this.renderer.setSize(width, height, true);
    if (!this.target || this.target.width !== width || this.target.height !== height) {
      this.target?.dispose();
      this.target = this.makeTarget(width, height);
    }
    this.setAspect(this.viewCamera, width, height);
    this.setAspect(this.stateCamera, width, height);
    this.dirty = true;
  }

  // ---- lighting (CPU) -----------------------------------------------------------------------

  /** A group's signal of `order` with the run-time controls: sun elevation, scale, rotation. */
  groupSignal(group, order, rotation) {
    let signal = group.signals.get(order);
    if (!signal) {
      const higher = [...group.signals.keys()].filter((o) => o > order).sort((a, b) => a - b)[0];
      if (higher === undefined) throw new Error(`light group ${group.name} has no signal of SH order ${order}`);
      signal = truncate(group.signals.get(higher), higher, order);
    }
    signal = Float64Array.from(signal);
    if (this.state.sunElevationDeg !== null && this.state.sunElevationDeg !== undefined) {
      this.reprojectSun(group, order, signal, this.state.sunElevationDeg);
    }
    const scale = this.state.groups[group.name] ?? 1.0;
    for (let k = 0; k < signal.length; ++k) signal[k] *= scale;
    const turns = this.state.rotateGroups === null || this.state.rotateGroups.includes(group.name);
    if (this.state.rotateDeg && turns) signal = prt.rotateSignal(signal, order, rotation(order));
    return signal;
  }

  /** Replace each directional light of the group by the same light at `elevation` degrees
   * (same azimuth), windowed as the group's signal (a `dering` group's window depends on the
   * whole signal and is not redone: the change is added unwindowed). */
  reprojectSun(group, order, signal, elevation) {
    const e = THREE.MathUtils.degToRad(elevation);
    for (const light of group.lights) {
      if (light.type !== 'directional') continue;
      const intensity = light.intensity ?? 1.0;
      const colour = typeof light.colour === 'number' ? [light.colour, light.colour, light.colour] : light.colour;
      const rgb = colour.map((v) => v * intensity);
      const d = light.direction;
      const length = Math.hypot(...d);
      const h = Math.hypot(d[0], d[2]);
      const [ax, az] = h > 1e-9 * length ? [d[0] / h, d[2] / h] : [0, 1];
      const moved = [Math.cos(e) * ax, Math.sin(e), Math.cos(e) * az];
      const delta = prt.directionalLight(moved, rgb, order);
      const baked = prt.directionalLight(d, rgb, order);
      for (let k = 0; k < delta.length; ++k) delta[k] -= baked[k];
      if (group.window === 'hann') prt.applyWindow(delta, order, prt.hannWindow(order));
      for (let k = 0; k < delta.length; ++k) signal[k] += delta[k];
    }
  }

  /** Recompute every drawn set's lighting uniforms (when the lighting state changed). */
  updateLighting() {
    const t0 = performance.now();
    const rotations = new Map();
    const rotation = (order) => {
      if (!rotations.has(order)) rotations.set(order, prt.shRotation(order, prt.rotationY(this.state.rotateDeg)));
      return rotations.get(order);
    };
    const signals = new Map(); // `${group}:${order}` -> signal
    const lit = new Map(); // `${node}:${group}:${order}` -> signal in the node's frame
    for (const { node, set, material } of this.drawn) {
      const group = set.lightGroup;
      const order = set.shOrder;
      const key = `${group.name}:${order}`;
      if (!signals.has(key)) signals.set(key, this.groupSignal(group, order, rotation));
      let L = signals.get(key);
      if (node.lightingRotation) {
        const nodeKey = `${node.index}:${key}`;
        if (!lit.has(nodeKey)) {
          const mKey = `${node.index}:${order}`;
          if (!this.instanceMatrices.has(mKey)) {
            this.instanceMatrices.set(mKey, prt.orthogonalShMatrix(order, node.lightingRotation));
          }
          lit.set(nodeKey, prt.signalTimesMatrix(L, order, this.instanceMatrices.get(mKey)));
        }
        L = lit.get(nodeKey);
      }
      if (set.cpca) {
        clusterConstants(set, L, material.uniforms.uClusterConstants.value);
      } else {
        packLightingMatrix(set, L, material.uniforms.uLightSH.value);
      }
    }
    this.cpuLightingMs = performance.now() - t0;
    this.lightingDirty = false;
    const r = this.renderer;
    if (!this.passCamera) this.passCamera = new THREE.OrthographicCamera();
    for (const { pass } of this.drawn) {
      if (!pass) continue;
      r.setRenderTarget(pass.target);
      r.render(pass.scene, this.passCamera);
    }
  }

  /** Key coefficients and morph weights of every blended node at the current state. */
  updateBlends() {
    for (const { node, set, material, mesh } of this.drawn) {
      let weight = 1.0;
      if (node.blend) {
        const c = this.coefficients(node);
        node.blend.keys.forEach((key, k) => {
          if (key.includes(set.index)) weight = c[k];
        });
        if (mesh.morphTargetInfluences) for (let j = 1; j < c.length; ++j) mesh.morphTargetInfluences[j - 1] = c[j];
      }
      material.uniforms.uScale.value = weight * set.factor;
    }
    for (const node of this.prtScene.nodes) {
      if (node.blend && node.depthMesh.morphTargetInfluences) {
        const c = this.coefficients(node);
        for (let j = 1; j < c.length; ++j) node.depthMesh.morphTargetInfluences[j - 1] = c[j];
      }
    }
  }

  coefficients(node) {
    const explicit = this.state.blend[node.name];
    return prt.blendCoefficients(node.blend.keys.length, explicit, node.blend.track, this.state.time);
  }

  // ---- rendering ----------------------------------------------------------------------------

  renderRadiance(camera, target) {
    if (this.lightingDirty) this.updateLighting();
    this.updateBlends();
    const r = this.renderer;
    r.setRenderTarget(target);
    r.setClearColor(0x000000, 0);
    r.clear(true, true, false);
    r.render(this.depthScene, camera);
    r.render(this.colorScene, camera);
  }

  /** Draw one frame to the canvas. Its time (CPU submission until the GPU is done) is taken
   * with a fence polled on later animation frames, never by stalling on readPixels. */
  renderFrame() {
    const t0 = performance.now();
    this.renderRadiance(this.viewCamera, this.target);
    const r = this.renderer;
    r.setRenderTarget(null);
    this.displayMaterial.uniforms.uRadiance.value = this.target.texture;
    this.displayMaterial.uniforms.uExposure.value = this.state.exposure;
    r.clear(true, true, false);
    r.render(this.displayScene, this.displayCamera);
    const gl = r.getContext();
    if (!this.pendingFrame) this.pendingFrame = { t0, sync: gl.fenceSync(gl.SYNC_GPU_COMMANDS_COMPLETE, 0) };
    gl.flush();
    this.dirty = false;
    this.updateOverlay();
  }

  /** Record the pending frame's time once its fence has signalled; true when it has. */
  pollFrame() {
    const pending = this.pendingFrame;
    if (!pending) return true;
    const gl = this.renderer.getContext();
    const status = gl.clientWaitSync(pending.sync, 0, 0);
    if (status === gl.TIMEOUT_EXPIRED) return false;
    gl.deleteSync(pending.sync);
    this.pendingFrame = null;
    this.frameTimes.push(performance.now() - pending.t0);
    if (this.frameTimes.length > FRAME_HISTORY) this.frameTimes.shift();
    return true;
  }

  loop() {
    let last = performance.now();
    const tick = (now) => {
      this.pollFrame();
      if (this.playing) {
        this.state.time += (now - last) / 1000;
        this.syncTime();
        this.dirty = true;
      }
      last = now;
      if ((this.dirty || this.lightingDirty) && !this.busy) this.renderFrame();
      requestAnimationFrame(tick);
    };
    requestAnimationFrame(tick);
  }

  /** Linear exit radiance from the state camera at the current size (no exposure, no tone
   * mapping): {width, height, encoding: 'base64-float32-rgb', data, samples}, rows top first.
   * Each pixel is the box-filtered mean of `supersample`² samples on a regular sub-pixel grid
   * (as the Python preview's box-filtered Mitsuba samples), pixels where no sample hits an
   * object are NaN, and partly covered pixels average in the black background, as Mitsuba's. */
  async renderLinear(options = {}) {
    const n = options.supersample ?? 4;
    if (!(Number.isInteger(n) && n >= 1 && n <= 8)) throw new Error('renderLinear: supersample must be 1..8');
    const { width, height } = this;
    const c = this.state.camera === 'scene' ? this.sceneCamera : this.state.camera;
    const camera = this.stateCamera;
    this.applyCamera(camera, c);
    const r = this.renderer;
    const pass = this.makeTarget(width, height);
    const accumulated = this.makeTarget(width, height);
    this.busy = true;
    try {
      r.setRenderTarget(accumulated);
      r.setClearColor(0x000000, 0);
      r.clear(true, true, false);
      this.accumulateMaterial.uniforms.uRadiance.value = pass.texture;
      this.accumulateMaterial.uniforms.uWeight.value = 1 / (n * n);
      for (let i = 0; i < n; ++i) {
        for (let j = 0; j < n; ++j) {
          // shift the image plane by a sub-pixel offset in (-1/2, 1/2)
          if (n > 1) camera.setViewOffset(width, height, (j + 0.5) / n - 0.5, (i + 0.5) / n - 0.5, width, height);
          this.renderRadiance(camera, pass);
          r.setRenderTarget(accumulated);
          r.render(this.accumulateScene, this.displayCamera);
        }
      }
      camera.clearViewOffset();
      const rgba = await readTarget(r, accumulated, width, height, this.floatBlend);
      const rgb = new Float32Array(width * height * 3);
      for (let y = 0; y < height; ++y) {
        const src = (height - 1 - y) * width; // GL rows are bottom first
        for (let x = 0; x < width; ++x) {
          const p = src + x;
          const o = (y * width + x) * 3;
          const covered = rgba[4 * p + 3] > 0;
          for (let k = 0; k < 3; ++k) rgb[o + k] = covered ? rgba[4 * p + k] : NaN;
        }
      }
      return {
        width,
        height,
        encoding: 'base64-float32-rgb',
        samples: n * n,
        data: base64(new Uint8Array(rgb.buffer)),
      };
    } finally {
      pass.dispose();
      accumulated.dispose();
      r.setRenderTarget(null);
      this.busy = false;
      this.dirty = true;
    }
  }

  // ---- state --------------------------------------------------------------------------------

  setState(patch) {
    const s = this.state;
    const known = ['rotateDeg', 'rotateGroups', 'sunElevationDeg', 'groups', 'blend', 'time', 'exposure', 'camera', 'width', 'height'];
    for (const key of Object.keys(patch)) {
      if (!known.includes(key)) throw new Error(`setState: unknown key ${key} (known: ${known.join(', ')})`);
    }
    const number = (key, value) => {
      if (typeof value !== 'number' || !Number.isFinite(value)) throw new Error(`setState: ${key} must be a finite number`);
      return value;
    };
    if ('rotateDeg' in patch) s.rotateDeg = number('rotateDeg', patch.rotateDeg);
    if ('rotateGroups' in patch) {
      const names = this.prtScene.lightGroups.map((g) => g.name);
      const chosen = patch.rotateGroups;
      if (chosen !== null && !(Array.isArray(chosen) && chosen.every((n) => names.includes(n)))) {
        throw new Error(`setState: rotateGroups must be null or a list of light groups (groups: ${names.join(', ')})`);
      }
      s.rotateGroups = chosen === null ? null : [...chosen];
    }
    if ('sunElevationDeg' in patch) {
      s.sunElevationDeg = patch.sunElevationDeg === null ? null : number('sunElevationDeg', patch.sunElevationDeg);
    }
    if ('groups' in patch) {
      const names = this.prtScene.lightGroups.map((g) => g.name);
      for (const [name, scale] of Object.entries(patch.groups || {})) {
        if (!names.includes(name)) throw new Error(`setState: no light group ${name} (groups: ${names.join(', ')})`);
        if (!(number(`groups.${name}`, scale) >= 0)) throw new Error(`setState: groups.${name} must be >= 0`);
        s.groups[name] = scale;
      }
    }
    if ('blend' in patch) {
      for (const [name, value] of Object.entries(patch.blend || {})) {
        const node = this.prtScene.nodes.find((n) => n.name === name);
        if (!node || !node.blend) throw new Error(`setState: ${name} is not a node with blend keys`);
        if (value === null) {
          delete s.blend[name];
          continue;
        }
        if (!Array.isArray(value) || value.length !== 3) throw new Error(`setState: blend.${name} must be [a, b, w]`);
        const [a, b, w] = value;
        const K = node.blend.keys.length;
        if (![a, b].every((k) => Number.isInteger(k) && k >= 0 && k < K)) {
          throw new Error(`setState: blend.${name}: keys must be integers in 0..${K - 1}`);
        }
        if (!(number(`blend.${name} weight`, w) >= 0 && w <= 1)) throw new Error(`setState: blend.${name}: w must be in [0, 1]`);
        s.blend[name] = [a, b, w];
      }
    }
    if ('time' in patch) {
      s.time = number('time', patch.time);
      this.playing = false;
    }
    if ('exposure' in patch) s.exposure = number('exposure', patch.exposure);
    if ('camera' in patch) {
      const c = patch.camera;
      if (c !== 'scene' && !(c && Array.isArray(c.position) && Array.isArray(c.target))) {
        throw new Error('setState: camera must be "scene" or {position: [3], target: [3]}');
      }
      s.camera = c === 'scene' ? 'scene' : { origin: c.position, target: c.target, up: c.up, fov: c.fov };
      const placed = s.camera === 'scene' ? this.sceneCamera : s.camera;
      this.applyCamera(this.viewCamera, placed);
      this.controls.target.set(...placed.target);
      this.controls.update();
    }
    if ('width' in patch || 'height' in patch) {
      s.width = patch.width ?? s.width;
      s.height = patch.height ?? s.height;
      for (const key of ['width', 'height']) {
        if (s[key] !== null && !(Number.isInteger(s[key]) && s[key] > 0)) throw new Error(`setState: ${key} must be a positive integer`);
      }
      this.resize();
    }
    this.lightingDirty = true;
    this.dirty = true;
    this.syncControls();
    return { ...s };
  }

  info() {
    const blends = {};
    for (const node of this.prtScene.nodes) if (node.blend) blends[node.name] = node.blend.keys.length;
    return {
      nodes: this.prtScene.nodes.length,
      triangles: this.triangles,
      samples: this.samples,
      shOrders: this.shOrders,
      lightGroups: this.prtScene.lightGroups.map((g) => g.name),
      blends,
      maxShOrder: this.maxShOrder,
      camera: { ...this.sceneCamera, source: this.cameraSource },
      limits: this.limits,
      three: THREE.REVISION,
    };
  }

  stats() {
    const sorted = [...this.frameTimes].sort((a, b) => a - b);
    return {
      frameMs: sorted.length ? sorted[Math.floor(sorted.length / 2)] : null,
      cpuLightingMs: this.cpuLightingMs,
      triangles: this.triangles,
      samples: this.samples,
      shOrder: this.maxShOrder,
      width: this.width,
      height: this.height,
    };
  }

  /** Render `frames` frames one after another, each waited for; the median frame time in ms. */
  async benchFrames(frames = 20) {
    this.busy = true;
    try {
      this.frameTimes = [];
      for (let k = 0; k < frames; ++k) {
        this.renderFrame();
        while (!this.pollFrame()) await new Promise((resolve) => setTimeout(resolve, 1));
      }
    } finally {
      this.busy = false;
    }
    return this.stats().frameMs;
  }

  /** The median CPU time (ms) of one light group's lighting update at `order`: its sun
   * re-projected, its signal rotated and, per instance rotation, carried into the instance's
   * frame — what updateLighting does per group, without the data of the scene. */
  benchLighting(order, repeats = 20) {
    const group = {
      name: 'bench',
      window: 'hann',
      lights: [{ type: 'directional', direction: [0.35, 0.85, 0.4], colour: [1, 0.9, 0.8], intensity: 2 }],
      signals: new Map([[order, prt.directionalLight([0.3, 1, 0.2], [1, 1, 1], order)]]),
    };
    const saved = { ...this.state };
    this.state.sunElevationDeg = 30;
    this.state.rotateDeg = 37;
    const times = [];
    const q = prt.rotationY(90);
    for (let k = 0; k < repeats; ++k) {
      const t0 = performance.now();
      const M = prt.shRotation(order, prt.rotationY(this.state.rotateDeg + k));
      const L = this.groupSignal(group, order, () => M);
      prt.signalTimesMatrix(L, order, prt.orthogonalShMatrix(order, q));
      times.push(performance.now() - t0);
    }
    Object.assign(this.state, saved);
    times.sort((a, b) => a - b);
    return times[Math.floor(times.length / 2)];
  }

  // ---- controls -----------------------------------------------------------------------------

  buildControls() {
    const panel = this.panel;
    panel.textContent = '';
    const row = (label, input, output) => {
      const div = document.createElement('div');
      div.className = 'row';
      const span = document.createElement('label');
      span.textContent = label;
      div.append(span, input);
      if (output) div.append(output);
      panel.append(div);
      return div;
    };
    const slider = (min, max, step, value) => {
      const input = document.createElement('input');
      Object.assign(input, { type: 'range', min, max, step, value });
      return input;
    };
    const out = () => document.createElement('output');
    const checkbox = (checked) => {
      const input = document.createElement('input');
      input.type = 'checkbox';
      input.checked = checked;
      return input;
    };
    this.ui = { groups: {}, blends: {} };

    const heading = (text) => {
      const h = document.createElement('h2');
      h.textContent = text;
      panel.append(h);
    };
    heading('Outdoor lighting');
    const rotate = slider(-180, 180, 1, 0);
    const rotateOut = out();
    row('rotate °', rotate, rotateOut);
    rotate.addEventListener('input', () => this.setState({ rotateDeg: Number(rotate.value) }));
    this.ui.rotate = [rotate, rotateOut];

    const sun = this.prtScene.lightGroups.flatMap((g) => g.lights).find((l) => l.type === 'directional');
    if (sun) {
      const d = sun.direction;
      const baked = THREE.MathUtils.radToDeg(Math.asin(d[1] / Math.hypot(...d)));
      const asBaked = checkbox(true);
      row('sun as baked', asBaked);
      const elevation = slider(-10, 90, 0.5, baked.toFixed(1));
      const elevationOut = out();
      row('sun elevation °', elevation, elevationOut);
      asBaked.addEventListener('change', () =>
        this.setState({ sunElevationDeg: asBaked.checked ? null : Number(elevation.value) }),
      );
      elevation.addEventListener('input', () => {
        asBaked.checked = false;
        this.setState({ sunElevationDeg: Number(elevation.value) });
      });
      this.ui.sun = { asBaked, elevation, elevationOut, baked };
    }

    heading('Light groups');
    for (const group of this.prtScene.lightGroups) {
      const on = checkbox(true);
      const scale = slider(0, 4, 0.05, 1);
      const scaleOut = out();
      const div = row(group.name, on, scaleOut);
      div.insertBefore(scale, scaleOut);
      const apply = () => this.setState({ groups: { [group.name]: on.checked ? Number(scale.value) : 0 } });
      on.addEventListener('change', apply);
      scale.addEventListener('input', () => {
        on.checked = true;
        apply();
      });
      this.ui.groups[group.name] = { on, scale, scaleOut };
    }

    const blended = this.prtScene.nodes.filter((n) => n.blend);
    if (blended.length) {
      heading('Blend sets');
      const play = checkbox(false);
      const timeOut = out();
      row('play tracks', play, timeOut);
      play.addEventListener('change', () => {
        this.playing = play.checked;
        if (play.checked) for (const node of blended) delete this.state.blend[node.name];
        this.dirty = true;
      });
      this.ui.play = [play, timeOut];
      for (const node of blended) {
        const K = node.blend.keys.length;
        const position = slider(0, K - 1, 0.01, 0);
        const positionOut = out();
        row(node.name, position, positionOut);
        position.addEventListener('input', () => {
          const w = Number(position.value);
          const a = Math.min(Math.floor(w), K - 2);
          play.checked = this.playing = false;
          this.setState({ blend: { [node.name]: [a, a + 1, w - a] } });
        });
        this.ui.blends[node.name] = { position, positionOut };
      }
    }

    heading('Display');
    const exposure = slider(-6, 6, 0.1, 0);
    const exposureOut = out();
    row('exposure (EV)', exposure, exposureOut);
    exposure.addEventListener('input', () => this.setState({ exposure: 2 ** Number(exposure.value) }));
    this.ui.exposure = [exposure, exposureOut];
    const reset = document.createElement('button');
    reset.textContent = 'scene camera';
    reset.addEventListener('click', () => this.setState({ camera: 'scene' }));
    panel.append(reset);
    this.syncControls();
  }

  /** Show the state in the controls (after setState from a script). */
  syncControls() {
    if (!this.ui) return;
    const s = this.state;
    this.ui.rotate[0].value = s.rotateDeg;
    this.ui.rotate[1].textContent = s.rotateDeg.toFixed(0);
    if (this.ui.sun) {
      const { asBaked, elevation, elevationOut, baked } = this.ui.sun;
      asBaked.checked = s.sunElevationDeg === null;
      if (s.sunElevationDeg !== null) elevation.value = s.sunElevationDeg;
      elevationOut.textContent = (s.sunElevationDeg ?? baked).toFixed(1);
    }
    for (const [name, { on, scale, scaleOut }] of Object.entries(this.ui.groups)) {
      const value = s.groups[name] ?? 1.0;
      on.checked = value > 0;
      if (value > 0) scale.value = value;
      scaleOut.textContent = value.toFixed(2);
    }
    this.syncTime();
    const ev = Math.log2(s.exposure);
    this.ui.exposure[0].value = ev;
    this.ui.exposure[1].textContent = `${ev >= 0 ? '+' : ''}${ev.toFixed(1)}`;
  }

  syncTime() {
    if (!this.ui) return;
    if (this.ui.play) this.ui.play[1].textContent = `t = ${this.state.time.toFixed(2)} s`;
    for (const [name, { position, positionOut }] of Object.entries(this.ui.blends)) {
      const node = this.prtScene.nodes.find((n) => n.name === name);
      const c = this.coefficients(node);
      const w = c.reduce((sum, value, k) => sum + value * k, 0); // the blend position
      position.value = w;
      positionOut.textContent = w.toFixed(2);
    }
  }

  updateOverlay() {
    const now = performance.now();
    if (this.overlayUpdated && now - this.overlayUpdated < 250) return;
    this.overlayUpdated = now;
    const st = this.stats();
    this.overlay.textContent =
      `${st.frameMs === null ? '-' : st.frameMs.toFixed(1)} ms/frame · lighting ${this.cpuLightingMs.toFixed(2)} ms (CPU)\n` +
      `SH order ${this.shOrders.join('/')} · ${this.triangles.toLocaleString('en')} triangles · ` +
      `${this.samples.toLocaleString('en')} samples · ${this.width}×${this.height}`;
  }
}

// ---- helpers ------------------------------------------------------------------------------

function truncate(signal, from, to) {
  const out = new Float64Array(3 * to * to);
  for (let c = 0; c < 3; ++c) out.set(signal.subarray(c * from * from, c * from * from + to * to), c * to * to);
  return out;
}

/** The set's (D × 3) lighting matrix M as 3 blocks of `groups` vec4: block c, column f is
 * M[f][c] (mono: L_c,f; C = 3: L_c,i where f = c·n² + i, else 0). */
function packLightingMatrix(set, L, out) {
  const n2 = set.shOrder * set.shOrder;
  const G4 = 4 * set.groups;
  out.fill(0);
  for (let c = 0; c < 3; ++c) {
    for (let f = 0; f < set.D; ++f) {
      if (set.channels === 1) out[c * G4 + f] = L[c * n2 + f];
      else if (Math.floor(f / n2) === c) out[c * G4 + f] = L[f];
    }
  }
}

/** CPCA cluster constants c_k0 = m_k·M, c_kj = b_kj·M (RGB) into the (1 + r) × k texture. */
function clusterConstants(set, L, texture) {
  const { clusters, r, mean, basis } = set.cpca;
  const n2 = set.shOrder * set.shOrder;
  const D = set.D;
  const data = texture.image.data;
  const dot = (table, offset, c) => {
    let sum = 0.0;
    if (set.channels === 1) for (let i = 0; i < n2; ++i) sum += table[offset + i] * L[c * n2 + i];
    else for (let i = 0; i < n2; ++i) sum += table[offset + c * n2 + i] * L[c * n2 + i];
    return sum;
  };
  for (let k = 0; k < clusters; ++k) {
    for (let j = 0; j <= r; ++j) {
      const offset = j === 0 ? k * D : (k * r + j - 1) * D;
      const table = j === 0 ? mean : basis;
      const texel = (k * (1 + r) + j) * 4;
      for (let c = 0; c < 3; ++c) data[texel + c] = dot(table, offset, c);
      data[texel + 3] = 0.0;
    }
  }
  texture.needsUpdate = true;
}

/** A render target's RGBA as a Float32Array (rows bottom first), read without stalling. */
async function readTarget(renderer, target, width, height, isFloat) {
  if (isFloat) {
    const out = new Float32Array(width * height * 4);
    await renderer.readRenderTargetPixelsAsync(target, 0, 0, width, height, out);
    return out;
  }
  const half = new Uint16Array(width * height * 4);
  await renderer.readRenderTargetPixelsAsync(target, 0, 0, width, height, half);
  return prt.halfToFloat(half);
}

function base64(bytes) {
  let text = '';
  const chunk = 0x8000;
  for (let k = 0; k < bytes.length; k += chunk) text += String.fromCharCode(...bytes.subarray(k, k + chunk));
  return btoa(text);
}

// ---- the page ------------------------------------------------------------------------------

/** Start the page: fill window.sushi (whose `ready` index.html made) with the API; `settle`
 * resolves or rejects `ready`, `fail(err)` shows an error in the page and rejects it. */
export function start(settle, fail) {
  const params = new URLSearchParams(window.location.search);
  const sceneUrl = params.get('scene') || '/scene/scene.glb';
  if (params.get('ui') === '0') document.getElementById('ui').classList.add('hidden-ui');
  const viewer = new SushiViewer(
    document.getElementById('view'),
    document.getElementById('overlay'),
    document.getElementById('panel'),
  );
  const whenReady = (fn) => (...args) => {
    if (!viewer.prtScene || !viewer.drawnOnce) throw new Error('the scene is not loaded yet (await window.sushi.ready)');
    return fn(...args);
  };
  Object.assign(window.sushi, {
    setState: whenReady((state) => viewer.setState(state)),
    renderLinear: whenReady((options) => viewer.renderLinear(options)),
    stats: whenReady(() => viewer.stats()),
    info: whenReady(() => viewer.info()),
    benchFrames: whenReady((n) => viewer.benchFrames(n)),
    benchLighting: whenReady((order, repeats) => viewer.benchLighting(order, repeats)),
    shRotation: (order, m) => {
      if (!(Number.isInteger(order) && order >= 1 && order <= 30)) throw new Error('shRotation: order must be 1..30');
      if (!m || m.length !== 9) throw new Error('shRotation: m must be 9 numbers (row-major 3x3)');
      return Array.from(prt.shRotation(order, Array.from(m, Number)));
    },
    viewer,
  });
  viewer.init(sceneUrl).then(
    (info) => {
      viewer.drawnOnce = true;
      settle.resolve(info);
    },
    fail,
  );
}
