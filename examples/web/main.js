// The example page (index.html): the export's materials on a sphere, a draped cloth and a
// flat tile, lit by two point lights circling above them. ?export=URL picks the export
// (default export/), ?materials=a,b,c the materials of the sphere, cloth and tile (default:
// the export's, in order), ?still=1 draws one frame at a fixed time, and again when the
// view is turned (for screenshots and software renderers).
import * as THREE from 'three';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';
import { loadExport, setLights } from './btfcl-three.js';

const params = new URLSearchParams(window.location.search);
const status = document.getElementById('status');
const renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
renderer.setPixelRatio(window.devicePixelRatio);
renderer.setSize(window.innerWidth, window.innerHeight);
renderer.setClearColor(0x15171a);
document.body.appendChild(renderer.domElement);

const scene = new THREE.Scene();
const camera = new THREE.PerspectiveCamera(40, window.innerWidth / window.innerHeight, 0.1, 50);
camera.position.set(0, 2.2, 4.2);
const controls = new OrbitControls(camera, renderer.domElement);
controls.target.set(0, 0.35, 0);
controls.update();

// a cloth hanging over a bar: a plane sagging between its pinned top corners, in folds
function clothGeometry() {
  const geometry = new THREE.PlaneGeometry(1.3, 1.3, 64, 64);
  const p = geometry.attributes.position;
  for (let i = 0; i < p.count; i += 1) {
    const x = p.getX(i);
    const y = p.getY(i);
    const down = 0.65 - y;                     // 0 at the bar, 1.3 at the hem
    p.setZ(i, 0.11 * Math.sin(10 * x) * Math.min(1, down * 1.5) + 0.25 * down * down);
  }
  geometry.computeVertexNormals();
  geometry.computeTangents();
  return geometry;
}

function withTangents(geometry) {
  geometry.computeTangents();
  return geometry;
}

const shapes = [
  { name: 'sphere', geometry: withTangents(new THREE.SphereGeometry(0.55, 96, 48)),
    position: [-1.45, 0.55, 0], uvScale: [3, 1.5] },
  { name: 'cloth', geometry: clothGeometry(), position: [0, 0.75, -0.1],
    rotation: [0, -0.35, 0], uvScale: [2, 2] },
  { name: 'tile', geometry: withTangents(new THREE.PlaneGeometry(1.1, 1.1, 1, 1)),
    position: [1.45, 0.02, 0.1], rotation: [-Math.PI / 2, 0, 0], uvScale: [2, 2] },
];

const lightMarkers = [0xffd9a8, 0xa8c8ff].map((color) => {
  const marker = new THREE.Mesh(new THREE.SphereGeometry(0.04, 16, 8),
                                new THREE.MeshBasicMaterial({ color }));
  scene.add(marker);
  return marker;
});

function lightsAt(seconds) {
  return [
    { phase: 0.0, radius: 2.0, height: 2.2, intensity: [5.5, 4.6, 3.6] },
    { phase: Math.PI, radius: 1.6, height: 1.4, intensity: [2.4, 3.0, 4.4] },
  ].map((light, i) => {
    const angle = light.phase + 0.5 * seconds * (i === 0 ? 1 : -0.7);
    const position = [light.radius * Math.cos(angle), light.height, light.radius * Math.sin(angle)];
    lightMarkers[i].position.fromArray(position);
    return { vector: [...position, 1], intensity: light.intensity };
  });
}

const still = params.has('still');
const timer = new THREE.Timer();
function frame() {
  timer.update();
  const lights = lightsAt(still ? 2.0 : timer.getElapsed());
  for (const material of materials) setLights(material, lights);
  renderer.render(scene, camera);
}

const materials = [];
loadExport(params.get('export') || 'export/').then((loaded) => {
  const names = params.get('materials') ? params.get('materials').split(',') : Object.keys(loaded);
  const unknown = names.filter((name) => !(name in loaded));
  if (unknown.length) throw new Error(`no material ${unknown.join(', ')} in the export`);
  shapes.forEach((shape, i) => {
    const btf = loaded[names[i % names.length]];
    const material = btf.meshMaterial({ uvScale: shape.uvScale });
    const mesh = new THREE.Mesh(shape.geometry, material);
    mesh.position.fromArray(shape.position);
    if (shape.rotation) mesh.rotation.set(...shape.rotation);
    scene.add(mesh);
    materials.push(material);
    shape.label = `${shape.name}: ${btf.name} (${btf.entry.model})`;
  });
  status.textContent = shapes.map((s) => s.label).join(' \u00b7 ');
  // a still frame is drawn once (software renderers take seconds a frame), else animated
  if (still) {
    frame();
    controls.addEventListener('change', frame);
  } else {
    renderer.setAnimationLoop(frame);
  }
  document.body.dataset.ready = 'true';
}).catch((error) => {
  status.textContent = `could not load the export: ${error.message}`;
  document.body.dataset.error = error.message;
});

window.addEventListener('resize', () => {
  camera.aspect = window.innerWidth / window.innerHeight;
  camera.updateProjectionMatrix();
  renderer.setSize(window.innerWidth, window.innerHeight);
  if (still && materials.length) frame();
});
