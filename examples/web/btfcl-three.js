// Loads a btfcl web export (`btfcl web ... -o DIR`: materials.json, raw texture files and
// GLSL ES 3.0 shaders) into three.js: textures as DataTexture / DataArrayTexture (with mip
// levels: DataTexture mipmaps / an uncompressed CompressedArrayTexture), and per
// material a RawShaderMaterial running btfcl's mesh shader (local frame from the mesh's
// normal and tangent, a light list) or its quad probe (one texel per pixel). Layout of the
// export: docs/glsl-runtime.md, "three.js".
import * as THREE from 'three';

const FORMATS = {
  rgba16f: { array: Uint16Array, format: THREE.RGBAFormat, type: THREE.HalfFloatType,
             internal: 'RGBA16F' },
  rgba32f: { array: Float32Array, format: THREE.RGBAFormat, type: THREE.FloatType,
             internal: 'RGBA32F' },
  r32ui: { array: Uint32Array, format: THREE.RedIntegerFormat, type: THREE.UnsignedIntType,
           internal: 'R32UI', channels: 1 },
  r16ui: { array: Uint16Array, format: THREE.RedIntegerFormat, type: THREE.UnsignedShortType,
           internal: 'R16UI', channels: 1 },
  rgba8snorm: { array: Int8Array, format: THREE.RGBAFormat, type: THREE.ByteType,
                internal: 'RGBA8_SNORM' },
  rgb9e5: { array: Uint32Array, format: THREE.RGBFormat, type: THREE.UnsignedInt5999Type,
            internal: 'RGB9_E5', channels: 1 },
};

// World-space position, normal and glTF tangent for btfcl's mesh shader (uniformly scaled
// models: the normal turns with mat3(modelMatrix)).
export const MESH_VERTEX_SHADER = `#version 300 es
in vec3 position;
in vec3 normal;
in vec4 tangent;
in vec2 uv;
uniform mat4 modelMatrix;
uniform mat4 viewMatrix;
uniform mat4 projectionMatrix;
out vec3 btf_world_position;
out vec3 btf_world_normal;
out vec4 btf_world_tangent;
out vec2 btf_mesh_uv;
void main() {
    vec4 world = modelMatrix * vec4(position, 1.0);
    mat3 turn = mat3(modelMatrix);
    btf_world_position = world.xyz;
    btf_world_normal = turn * normal;
    btf_world_tangent = vec4(turn * tangent.xyz, tangent.w);
    btf_mesh_uv = uv;
    gl_Position = projectionMatrix * viewMatrix * world;
}
`;

// A quad covering the target, for the probe shader (its uv comes from gl_FragCoord).
const QUAD_VERTEX_SHADER = `#version 300 es
in vec3 position;
void main() { gl_Position = vec4(position.xy, 0.0, 1.0); }
`;

// three.js writes the #version line itself (glslVersion) before its own #defines
const VERSION_LINE = '#version 300 es\n';
function withoutVersion(source) {
  if (!source.startsWith(VERSION_LINE)) throw new Error('expected a GLSL ES 3.0 shader');
  return source.slice(VERSION_LINE.length);
}

function shaderMaterial(vertexShader, fragmentShader, uniforms) {
  return new THREE.RawShaderMaterial({
    glslVersion: THREE.GLSL3, uniforms,
    vertexShader: withoutVersion(vertexShader), fragmentShader: withoutVersion(fragmentShader),
  });
}

async function fetchOk(url) {
  const response = await fetch(url);
  if (!response.ok) throw new Error(`${url}: HTTP ${response.status}`);
  return response;
}

// The values of one texture file (an array or one of its mip levels), checked for size.
async function loadLevel(base, entry, kind, channels) {
  const bytes = await (await fetchOk(new URL(entry.file, base))).arrayBuffer();
  const data = new kind.array(bytes);
  const expected = entry.width * entry.height * entry.layers * channels;
  if (data.length !== expected) {
    throw new Error(`${entry.file}: ${data.length} values, the index says ${expected}`);
  }
  return { data, width: entry.width, height: entry.height };
}

async function loadArray(base, entry, samplerType) {
  const kind = FORMATS[entry.format];
  if (!kind) throw new Error(`${entry.file}: unknown texture format ${entry.format}`);
  const channels = kind.channels || 4;
  const levels = await Promise.all([entry, ...(entry.levels || [])].map(
    (level) => loadLevel(base, { ...level, layers: entry.layers }, kind, channels)));
  const { data } = levels[0];
  let texture;
  if (samplerType === 'usampler2D') {
    texture = new THREE.DataTexture(data, entry.width, entry.height);
    if (levels.length > 1) texture.mipmaps = levels;
  } else if (levels.length > 1) {
    // three.js uploads the levels of an array texture only for CompressedArrayTexture,
    // which takes uncompressed RGBA data level by level (texSubImage3D)
    texture = new THREE.CompressedArrayTexture(levels, entry.width, entry.height,
                                               entry.layers, kind.format, kind.type);
  } else {
    texture = new THREE.DataArrayTexture(data, entry.width, entry.height, entry.layers);
  }
  texture.format = kind.format;
  texture.type = kind.type;
  texture.internalFormat = kind.internal;
  // the runtime uses texelFetch, each level chosen by the shader
  texture.minFilter = levels.length > 1 ? THREE.NearestMipmapNearestFilter : THREE.NearestFilter;
  texture.magFilter = THREE.NearestFilter;
  texture.generateMipmaps = false;
  texture.flipY = false;                                          // first row of a layer first
  texture.unpackAlignment = 1;
  texture.needsUpdate = true;
  return texture;
}

// One material of the export: its index entry, textures and shader sources.
export class BtfMaterial {
  constructor(entry, samplers, shaders) {
    this.entry = entry;
    this.name = entry.name;
    this.samplerUniforms = samplers;
    this.shaders = shaders;
  }

  // Free the material's textures (the shader materials made from it are the caller's).
  dispose() {
    for (const value of Object.values(this.samplerUniforms)) {
      for (const texture of [value].flat()) texture.dispose();
    }
  }

  uniforms() {
    const uniforms = {};
    for (const [name, value] of Object.entries(this.samplerUniforms)) uniforms[name] = { value };
    for (const [name, value] of Object.entries(this.entry.uniforms)) uniforms[name] = { value };
    return uniforms;
  }

  // The material on a mesh (geometry with normal, tangent and uv attributes), lit by up to
  // max_lights lights (setLights); `linear` writes linear RGB instead of sRGB.
  meshMaterial({ linear = false, uvScale = [1, 1], uvOffset = [0, 0], uvRotation = 0 } = {}) {
    const uniforms = this.uniforms();
    const max = this.entry.max_lights;
    Object.assign(uniforms, {
      btf_camera: { value: new THREE.Vector4() },
      btf_uv_scale_offset: { value: new THREE.Vector4(...uvScale, ...uvOffset) },
      btf_uv_rotation: { value: uvRotation },
      btf_light_count: { value: 0 },
      btf_light_vectors: { value: Array.from({ length: max }, () => new THREE.Vector4()) },
      btf_light_intensities: { value: Array.from({ length: max }, () => new THREE.Vector4()) },
      btf_levels: { value: this.entry.mip_levels || 0 },
    });
    const material = shaderMaterial(MESH_VERTEX_SHADER,
                                    linear ? this.shaders.mesh_linear : this.shaders.mesh,
                                    uniforms);
    material.onBeforeRender = (renderer, scene, camera) => {
      camera.getWorldPosition(uniforms.btf_camera.value);
    };
    return material;
  }

  // The quad probe: renders the model at every texel for local unit directions view and
  // light (arrays of 3), as btfcl's fragment_source does.
  quadMaterial(view, light) {
    const uniforms = this.uniforms();
    uniforms.btf_view = { value: view };
    uniforms.btf_light = { value: light };
    return shaderMaterial(QUAD_VERTEX_SHADER, this.shaders.quad, uniforms);
  }
}

// Point (w = 1, at xyz) and directional (w = 0, from xyz) lights for meshMaterial:
// [{ vector: [x, y, z, w], intensity: [r, g, b] }, ...].
export function setLights(material, lights) {
  const u = material.uniforms;
  const max = u.btf_light_vectors.value.length;
  if (lights.length > max) throw new Error(`${lights.length} lights; the shader takes ${max}`);
  u.btf_light_count.value = lights.length;
  lights.forEach((light, i) => {
    u.btf_light_vectors.value[i].fromArray(light.vector);
    u.btf_light_intensities.value[i].set(...light.intensity, 0);
  });
}

// Every material of the export at `url` (a folder holding materials.json).
export async function loadExport(url) {
  const base = new URL(url.endsWith('/') ? url : `${url}/`, window.location.href);
  const index = await (await fetchOk(new URL('materials.json', base))).json();
  if (index.format !== 'btfcl-web' || index.version !== 1) {
    throw new Error(`${base}materials.json is not a btfcl web export (version 1)`);
  }
  const materials = {};
  for (const entry of index.materials) {
    const samplers = {};
    for (const sampler of entry.samplers) {
      const textures = await Promise.all(sampler.arrays.map((a) => loadArray(base, a, sampler.type)));
      samplers[sampler.uniform] = sampler.count > 0 ? textures : textures[0];
    }
    const shaders = {};
    for (const [kind, file] of Object.entries(entry.shaders)) {
      shaders[kind] = await (await fetchOk(new URL(file, base))).text();
    }
    materials[entry.name] = new BtfMaterial(entry, samplers, shaders);
  }
  return materials;
}
