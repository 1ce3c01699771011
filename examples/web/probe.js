// The probes (probe.html): every material of the export rendered into an RGBA float target
// and read back to Python, one texel per pixel: by the quad shader at given local view and
// light directions (btfclProbe), or by the mesh shader on a unit square of the plane z = 0
// seen from a camera position and lit by a light list (btfclProbeMesh).
import * as THREE from 'three';
import { loadExport, setLights } from './btfcl-three.js';

const exportUrl = new URLSearchParams(window.location.search).get('export') || 'export/';
const renderer = new THREE.WebGLRenderer();
const camera = new THREE.OrthographicCamera(-1, 1, 1, -1, 0, 1);
const quad = new THREE.Mesh(new THREE.PlaneGeometry(2, 2));
quad.frustumCulled = false;
const scene = new THREE.Scene();
scene.add(quad);

function readBack(material, width, height, view) {
  const target = new THREE.WebGLRenderTarget(width, height, {
    type: THREE.FloatType, format: THREE.RGBAFormat, depthBuffer: false,
    minFilter: THREE.NearestFilter, magFilter: THREE.NearestFilter,
  });
  try {
    renderer.setRenderTarget(target);
    renderer.render(view.scene, view.camera);
    const pixels = new Float32Array(width * height * 4);
    renderer.readRenderTargetPixels(target, 0, 0, width, height, pixels);
    return Array.from(pixels);
  } finally {
    renderer.setRenderTarget(null);
    material.dispose();
    target.dispose();
  }
}

// the unit square of z = 0 (u along +x, v along +y), seen straight down by an orthographic
// camera at `eye` (the mesh shader's camera position), covering the target exactly
const square = new THREE.PlaneGeometry(1, 1);
square.computeTangents();
const plane = new THREE.Mesh(square);
plane.position.set(0.5, 0.5, 0);
const planeScene = new THREE.Scene();
planeScene.add(plane);

window.btfclReady = loadExport(exportUrl).then((materials) => {
  // RGBA float pixels of material `name` on the plane, rows bottom to top, for lights
  // [[x, y, z, w], [r, g, b]] seen from `eye` [x, y, z] (z > 0), on a target of one pixel
  // per texel of mip level `level` (the mesh shader's level of detail is `level` there)
  window.btfclProbeMesh = (name, eye, lights, level = 0) => {
    const material = materials[name];
    if (!material) throw new Error(`no material ${name} in the export`);
    const width = material.entry.width >> level, height = material.entry.height >> level;
    const [x, y, z] = eye;
    const camera = new THREE.OrthographicCamera(-x, 1 - x, 1 - y, -y, 0.01, 2 * z);
    camera.position.set(x, y, z);
    camera.updateMatrixWorld();
    plane.material = material.meshMaterial({ linear: true });
    setLights(plane.material, lights.map(([vector, intensity]) => ({ vector, intensity })));
    return readBack(plane.material, width, height, { scene: planeScene, camera });
  };

  // RGBA float pixels of material `name`, rows bottom to top (GL order), as an array
  window.btfclProbe = (name, view, light) => {
    const material = materials[name];
    if (!material) throw new Error(`no material ${name} in the export`);
    const { width, height } = material.entry;
    quad.material = material.quadMaterial(view, light);
    return readBack(quad.material, width, height, { scene, camera });
  };
  return Object.keys(materials);
});
