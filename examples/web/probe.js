// The quad probe (probe.html): every material of the export, rendered one texel per pixel
// at given local view and light directions into an RGBA float target, read back to Python.
import * as THREE from 'three';
import { loadExport } from './btfcl-three.js';

const exportUrl = new URLSearchParams(window.location.search).get('export') || 'export/';
const renderer = new THREE.WebGLRenderer();
const camera = new THREE.OrthographicCamera(-1, 1, 1, -1, 0, 1);
const quad = new THREE.Mesh(new THREE.PlaneGeometry(2, 2));
quad.frustumCulled = false;
const scene = new THREE.Scene();
scene.add(quad);

window.btfclReady = loadExport(exportUrl).then((materials) => {
  // RGBA float pixels of material `name`, rows bottom to top (GL order), as an array
  window.btfclProbe = (name, view, light) => {
    const material = materials[name];
    if (!material) throw new Error(`no material ${name} in the export`);
    const { width, height } = material.entry;
    const target = new THREE.WebGLRenderTarget(width, height, {
      type: THREE.FloatType, format: THREE.RGBAFormat, depthBuffer: false,
      minFilter: THREE.NearestFilter, magFilter: THREE.NearestFilter,
    });
    quad.material = material.quadMaterial(view, light);
    renderer.setRenderTarget(target);
    renderer.render(scene, camera);
    const pixels = new Float32Array(width * height * 4);
    renderer.readRenderTargetPixels(target, 0, 0, width, height, pixels);
    renderer.setRenderTarget(null);
    quad.material.dispose();
    target.dispose();
    return Array.from(pixels);
  };
  return Object.keys(materials);
});
