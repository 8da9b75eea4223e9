// A .glb as engines and the web see it: the Khronos glTF validator must report no errors, then
// three.js's GLTFLoader loads it in headless Chromium, plays its animation and draws it.
//
//   node tests/web/gltf_check.mjs FILE.glb [--frames N] [--chromium PATH]
//
// Prints the validator's summary and what the page saw; exits 1 on any failure.
import { spawn } from 'node:child_process';
import fs from 'node:fs';
import http from 'node:http';
import path from 'node:path';
import { fileURLToPath } from 'node:url';
import validator from 'gltf-validator';

const here = path.dirname(fileURLToPath(import.meta.url));
const args = process.argv.slice(2);
const option = (name, fallback) => {
  const i = args.indexOf(name);
  return i >= 0 ? args[i + 1] : fallback;
};
const file = args[0];
const frames = Number(option('--frames', '0'));
const chromium = option('--chromium', '/usr/bin/chromium');
if (!file || file.startsWith('--')) {
  console.error('usage: node gltf_check.mjs FILE.glb [--frames N] [--chromium PATH]');
  process.exit(2);
}
const failures = [];

// 1. The validator.
const bytes = new Uint8Array(fs.readFileSync(file));
const report = await validator.validateBytes(bytes, { maxIssues: 100 });
const issues = report.issues;
console.log(`validator ${report.validatorVersion}: ${issues.numErrors} errors, ${issues.numWarnings} ` +
            `warnings, ${issues.numInfos} infos, ${issues.numHints} hints`);
for (const m of issues.messages)
  if (m.severity <= 1) console.log(`  ${m.severity === 0 ? 'error' : 'warning'} ${m.code} ${m.pointer || ''}: ${m.message}`);
if (issues.numErrors > 0) failures.push('the validator reports errors');

// 2. The page, served over HTTP (module scripts do not load from file://).
const page = `<!doctype html><html><head><title>loading</title>
<script type="importmap">{"imports": {"three": "/three/build/three.module.js",
  "three/addons/": "/three/examples/jsm/"}}</script></head>
<body style="margin:0;background:#808080">
<script type="module">
import * as THREE from 'three';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
const report = (o) => { document.title = 'SAGE_GLTF ' + JSON.stringify(o); };
try {
  const renderer = new THREE.WebGLRenderer({ preserveDrawingBuffer: true });
  renderer.setSize(400, 400);
  document.body.appendChild(renderer.domElement);
  const scene = new THREE.Scene();
  scene.background = new THREE.Color(0x808080);
  scene.add(new THREE.HemisphereLight(0xffffff, 0x444444, 3));
  new GLTFLoader().load('/model.glb', (gltf) => {
    scene.add(gltf.scene);
    let skinned = null;
    gltf.scene.traverse((o) => { if (o.isSkinnedMesh) skinned = o; });
    const clip = gltf.animations[0];
    const mixer = new THREE.AnimationMixer(gltf.scene);
    mixer.clipAction(clip).play();
    const head = gltf.scene.getObjectByName('head');
    const at = (t) => { mixer.setTime(t); gltf.scene.updateMatrixWorld(true);
                        return head.getWorldPosition(new THREE.Vector3()).toArray(); };
    const headStart = at(0), headEnd = at(clip.duration * 0.999);
    mixer.setTime(clip.duration / 2);
    gltf.scene.updateMatrixWorld(true);
    const box = new THREE.Box3().setFromObject(gltf.scene);
    const center = box.getCenter(new THREE.Vector3());
    const camera = new THREE.PerspectiveCamera(40, 1, 0.01, 100);
    camera.position.set(center.x, center.y, center.z + 4);
    camera.lookAt(center);
    renderer.render(scene, camera);
    const gl = renderer.getContext();
    const pixels = new Uint8Array(400 * 400 * 4);
    gl.readPixels(0, 0, 400, 400, gl.RGBA, gl.UNSIGNED_BYTE, pixels);
    let drawn = 0;
    for (let i = 0; i < pixels.length; i += 4)
      drawn += pixels[i] > pixels[i + 2] + 40 && pixels[i] > pixels[i + 1] + 20;  // the orange body
    report({ ok: true, bones: skinned ? skinned.skeleton.bones.length : 0,
             names: skinned ? skinned.skeleton.bones.map((b) => b.name) : [],
             duration: clip.duration, tracks: clip.tracks.length, headStart, headEnd, drawn });
  }, undefined, (e) => report({ ok: false, error: String(e && e.message || e) }));
} catch (e) { report({ ok: false, error: String(e && e.message || e) }); }
</script></body></html>`;

const threeRoot = path.join(here, 'node_modules', 'three');
const server = http.createServer((request, response) => {
  const url = decodeURIComponent(request.url.split('?')[0]);
  let target = null, type = 'application/octet-stream';
  if (url === '/page.html') { response.writeHead(200, { 'Content-Type': 'text/html' }); response.end(page); return; }
  if (url === '/model.glb') target = path.resolve(file), type = 'model/gltf-binary';
  else if (url.startsWith('/three/')) {
    target = path.join(threeRoot, path.normalize(url.slice('/three/'.length)));
    if (!target.startsWith(threeRoot)) target = null;
    type = 'text/javascript';
  }
  if (!target || !fs.existsSync(target)) { response.writeHead(404); response.end(); return; }
  response.writeHead(200, { 'Content-Type': type });
  fs.createReadStream(target).pipe(response);
});
await new Promise((resolve) => server.listen(0, '127.0.0.1', resolve));
const port = server.address().port;
const profile = fs.mkdtempSync(path.join(process.env.TMPDIR || '/tmp', 'sage-gltf-'));
const browser = spawn(chromium, [
  '--headless', '--no-sandbox', '--disable-gpu', '--disable-background-networking',
  '--disable-component-update', '--disable-sync', '--no-first-run', `--user-data-dir=${profile}`,
  '--virtual-time-budget=20000', '--dump-dom', `http://127.0.0.1:${port}/page.html`]);
let dom = '', log = '';
browser.stdout.on('data', (d) => { dom += d; });
browser.stderr.on('data', (d) => { log += d; });
const timer = setTimeout(() => browser.kill('SIGKILL'), 120000);
await new Promise((resolve) => browser.on('close', resolve));
clearTimeout(timer);
server.close();
fs.rmSync(profile, { recursive: true, force: true });

const match = dom.match(/<title>SAGE_GLTF (.*?)<\/title>/s);
if (!match) {
  failures.push('the page reported nothing');
  console.log(log.split('\n').slice(-15).join('\n'));
} else {
  const seen = JSON.parse(match[1].replace(/&quot;/g, '"').replace(/&amp;/g, '&'));
  if (!seen.ok) failures.push('three.js: ' + seen.error);
  else {
    const moved = Math.hypot(...seen.headEnd.map((v, i) => v - seen.headStart[i]));
    console.log(`three.js: ${seen.bones} bones, ${seen.tracks} tracks, ${seen.duration.toFixed(3)} s, ` +
                `head moved ${moved.toFixed(3)} m, ${seen.drawn} body pixels drawn`);
    if (seen.bones !== 22) failures.push(`expected 22 bones, got ${seen.bones}`);
    for (const name of ['pelvis', 'head', 'l_wrist', 'r_wrist'])
      if (!seen.names.includes(name)) failures.push(`no bone named ${name}`);
    if (seen.tracks !== 23) failures.push(`expected 23 tracks (22 rotations, root translation), got ${seen.tracks}`);
    if (frames > 0 && Math.abs(seen.duration - (frames - 1) / 60) > 1e-3)
      failures.push(`expected ${((frames - 1) / 60).toFixed(3)} s at 60 fps, got ${seen.duration}`);
    if (!(moved > 0.01)) failures.push('the animation does not move the head');
    if (seen.drawn < 300) failures.push(`only ${seen.drawn} body pixels drawn`);
  }
}
for (const f of failures) console.log('FAIL: ' + f);
process.exit(failures.length ? 1 : 0);
