// The diffav avatar viewer: three.js, its GLTFLoader and OrbitControls, bundled by esbuild into
// one script (tools/build_viewer.sh -> diffav/assets/viewer/viewer.js) that diffav view inlines
// into a self-contained HTML page. Nothing is fetched: the page carries the GLB (base64, in
// <script id="avatar-glb">) and the segmentation texture (a data: URL in <script id="avatar-seg">).
//
// window.diffavViewer exposes the state for scripted checks: ready, clips, play(name), pause(),
// showSegmentation(bool), time(), frames (rendered so far), error. The page's URL fragment sets
// the start: #clip=walk plays a clip (&t=0.5 holds it at 0.5 s), #seg=1 shows the segmentation
// (viewer.html#clip=walk&seg=1).
import * as THREE from "three";
import { GLTFLoader } from "three/examples/jsm/loaders/GLTFLoader.js";
import { OrbitControls } from "three/examples/jsm/controls/OrbitControls.js";

const state = { ready: false, clips: [], frames: 0, error: null };
window.diffavViewer = state;

function decodeBase64(text) {
  const bin = atob(text.trim());
  const out = new Uint8Array(bin.length);
  for (let i = 0; i < bin.length; i++) out[i] = bin.charCodeAt(i);
  return out.buffer;
}

function fail(message) {
  state.error = String(message);
  const el = document.getElementById("status");
  if (el) el.textContent = "error: " + state.error;
}

function main() {
  const canvas = document.getElementById("view");
  // preserveDrawingBuffer: a screenshot (or a test reading pixels) sees the last frame.
  const renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
  renderer.setPixelRatio(window.devicePixelRatio || 1);
  renderer.outputColorSpace = THREE.SRGBColorSpace;
  const scene = new THREE.Scene();
  scene.background = new THREE.Color(0x9a9a9a);
  scene.add(new THREE.HemisphereLight(0xffffff, 0x666666, 2.2));
  const sun = new THREE.DirectionalLight(0xffffff, 1.2);
  sun.position.set(1, 2, 3);
  scene.add(sun);
  const camera = new THREE.PerspectiveCamera(35, 1, 0.01, 100);
  const controls = new OrbitControls(camera, canvas);
  controls.enableDamping = true;
  const clock = new THREE.Clock();
  let mixer = null;
  let action = null;
  let materials = [];
  let photoMaps = [];
  let segMap = null;

  function resize() {
    const w = canvas.clientWidth || window.innerWidth;
    const h = canvas.clientHeight || window.innerHeight;
    renderer.setSize(w, h, false);
    camera.aspect = w / h;
    camera.updateProjectionMatrix();
  }
  window.addEventListener("resize", resize);
  resize();

  const segText = document.getElementById("avatar-seg");
  if (segText && segText.textContent.trim()) {
    segMap = new THREE.TextureLoader().load(segText.textContent.trim());
    segMap.flipY = false; // glTF's convention: row 0 of the image at v = 0
    segMap.colorSpace = THREE.SRGBColorSpace;
    segMap.magFilter = THREE.NearestFilter;
    segMap.minFilter = THREE.NearestFilter;
  }

  const select = document.getElementById("clip");
  const playButton = document.getElementById("play");
  const segButton = document.getElementById("seg");

  state.play = (name) => {
    if (!mixer) return false;
    if (action) action.stop();
    action = null;
    const clip = state.gltfClips.find((c) => c.name === name);
    if (clip) {
      action = mixer.clipAction(clip);
      action.reset().play();
    }
    select.value = clip ? name : "";
    playButton.textContent = clip ? "pause" : "play";
    return Boolean(clip);
  };
  state.pause = () => {
    if (action) action.paused = !action.paused;
    playButton.textContent = action && !action.paused ? "pause" : "play";
  };
  state.time = () => (action ? action.time : 0);
  state.showSegmentation = (on) => {
    if (!segMap) return false;
    materials.forEach((m, i) => {
      m.map = on ? segMap : photoMaps[i];
      m.needsUpdate = true;
    });
    segButton.textContent = on ? "texture" : "segmentation";
    state.segmentation = on;
    return true;
  };

  const glbText = document.getElementById("avatar-glb").textContent;
  new GLTFLoader().parse(decodeBase64(glbText), "", (gltf) => {
    scene.add(gltf.scene);
    gltf.scene.traverse((o) => {
      if (o.isMesh) {
        o.frustumCulled = false; // the skinned pose leaves the bind pose's bounds
        materials.push(o.material);
        photoMaps.push(o.material.map);
      }
    });
    const box = new THREE.Box3().setFromObject(gltf.scene, true);
    const center = box.getCenter(new THREE.Vector3());
    const size = box.getSize(new THREE.Vector3()).length();
    controls.target.copy(center);
    camera.position.copy(center).add(new THREE.Vector3(0, size * 0.1, size * 1.6));
    camera.near = size / 100;
    camera.far = size * 20;
    camera.updateProjectionMatrix();
    controls.update();
    mixer = new THREE.AnimationMixer(gltf.scene);
    state.gltfClips = gltf.animations;
    state.clips = gltf.animations.map((c) => c.name);
    for (const name of state.clips) {
      const opt = document.createElement("option");
      opt.value = name;
      opt.textContent = name;
      select.appendChild(opt);
    }
    select.addEventListener("change", () => state.play(select.value));
    playButton.addEventListener("click", () => (action ? state.pause() : state.play(state.clips[0])));
    segButton.disabled = !segMap;
    segButton.addEventListener("click", () => state.showSegmentation(!state.segmentation));
    document.getElementById("status").textContent = state.clips.length
      ? `${state.clips.length} clip(s): ${state.clips.join(", ")}`
      : "no clips";
    const start = new URLSearchParams(window.location.hash.slice(1));
    if (start.get("clip") && state.play(start.get("clip")) && start.get("t") !== null) {
      // #clip=walk&t=0.5: that clip held at 0.5 s (a reproducible frame for a screenshot).
      action.time = parseFloat(start.get("t")) || 0;
      action.paused = true;
      playButton.textContent = "play";
      mixer.update(0);
    }
    if (start.get("seg") === "1") state.showSegmentation(true);
    state.ready = true;
  }, fail);

  renderer.setAnimationLoop(() => {
    const dt = clock.getDelta();
    if (mixer) mixer.update(dt);
    controls.update();
    renderer.render(scene, camera);
    state.frames += 1;
  });
}

try {
  main();
} catch (err) {
  fail(err);
}
