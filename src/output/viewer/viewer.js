// voxcap viewer: the skeleton, the surface voxels and the camera frusta in 3D,
// drawn on a 2D canvas with a small perspective camera of its own (no
// libraries, nothing fetched but this page's WebSocket). World frame: mm, Z up.
"use strict";

const state = { hello: null, pose: null, voxels: null, poses: 0, voxelMessages: 0, errors: [] };
window.voxcapViewer = state;

const canvas = document.getElementById("view");
const ctx = canvas.getContext("2d");
const orbit = { yaw: -0.6, pitch: 0.35, dist: 6500, target: [0, 0, 900] };
const times = [];

function resize() {
  const dpr = window.devicePixelRatio || 1;
  canvas.width = Math.round(canvas.clientWidth * dpr);
  canvas.height = Math.round(canvas.clientHeight * dpr);
}
window.addEventListener("resize", () => { resize(); draw(); });
resize();

// Camera: orbit around the target; returns a projector world mm → canvas px.
function projector() {
  const cy = Math.cos(orbit.yaw), sy = Math.sin(orbit.yaw);
  const cp = Math.cos(orbit.pitch), sp = Math.sin(orbit.pitch);
  const eye = [orbit.target[0] + orbit.dist * cp * cy, orbit.target[1] + orbit.dist * cp * sy, orbit.target[2] + orbit.dist * sp];
  // Basis: forward f (eye → target), right r, up u.
  const f = norm(sub(orbit.target, eye));
  const r = norm(cross(f, [0, 0, 1]));
  const u = cross(r, f);
  const focal = 0.9 * Math.min(canvas.width, canvas.height);
  const cx = canvas.width / 2, cyy = canvas.height / 2;
  return (p) => {
    const d = sub(p, eye);
    const z = dot(d, f);
    if (z < 50) return null;
    return [cx + focal * dot(d, r) / z, cyy - focal * dot(d, u) / z, z];
  };
}
function sub(a, b) { return [a[0] - b[0], a[1] - b[1], a[2] - b[2]]; }
function dot(a, b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
function cross(a, b) { return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]; }
function norm(a) { const l = Math.hypot(a[0], a[1], a[2]) || 1; return [a[0] / l, a[1] / l, a[2] / l]; }

function line(P, a, b) {
  const pa = P(a), pb = P(b);
  if (!pa || !pb) return;
  ctx.beginPath(); ctx.moveTo(pa[0], pa[1]); ctx.lineTo(pb[0], pb[1]); ctx.stroke();
}

function draw() {
  const P = projector();
  const dpr = window.devicePixelRatio || 1;
  ctx.fillStyle = "#111418";
  ctx.fillRect(0, 0, canvas.width, canvas.height);
  // Floor grid: 0.5 m squares over the volume (or 4 × 4 m).
  const vol = state.hello ? state.hello.volume : { min_mm: [-2000, -2000, 0], max_mm: [2000, 2000, 2200] };
  ctx.strokeStyle = "#2a313a"; ctx.lineWidth = dpr;
  for (let x = Math.ceil(vol.min_mm[0] / 500) * 500; x <= vol.max_mm[0]; x += 500) line(P, [x, vol.min_mm[1], 0], [x, vol.max_mm[1], 0]);
  for (let y = Math.ceil(vol.min_mm[1] / 500) * 500; y <= vol.max_mm[1]; y += 500) line(P, [vol.min_mm[0], y, 0], [vol.max_mm[0], y, 0]);
  // World axes: X red, Y green, Z blue, 0.5 m.
  for (const [d, c] of [[[500, 0, 0], "#d04040"], [[0, 500, 0], "#40b040"], [[0, 0, 500], "#4060e0"]]) {
    ctx.strokeStyle = c; ctx.lineWidth = 2 * dpr; line(P, [0, 0, 0], d);
  }
  if (state.hello) {
    const live = new Set(state.pose ? state.pose.cameras : []);
    for (const cam of state.hello.cameras) {
      ctx.strokeStyle = live.has(cam.id) ? "#5a8f6a" : "#6a5050"; ctx.lineWidth = dpr;
      const fr = cam.frustum_mm;
      for (let i = 0; i < fr.length; i++) { line(P, cam.centre_mm, fr[i]); line(P, fr[i], fr[(i + 1) % fr.length]); }
    }
  }
  if (state.voxels) {
    ctx.fillStyle = "rgba(120, 160, 220, 0.55)";
    const pts = state.voxels.points, s = Math.max(1, 1.5 * dpr);
    for (let i = 0; i + 2 < pts.length; i += 3) {
      const p = P([pts[i], pts[i + 1], pts[i + 2]]);
      if (p) ctx.fillRect(p[0] - s / 2, p[1] - s / 2, s, s);
    }
  }
  if (state.pose && state.hello) {
    const j = state.pose.joints, names = state.hello.skeleton.joints, parents = state.hello.skeleton.parents;
    ctx.strokeStyle = state.pose.lost ? "#f85149" : "#ff9d2e"; ctx.lineWidth = 5 * dpr; ctx.lineCap = "round";
    for (let i = 0; i < names.length; i++) if (parents[i] >= 0) line(P, j[names[parents[i]]], j[names[i]]);
    ctx.fillStyle = "#ffd7a0";
    for (const n of names) {
      const p = P(j[n]);
      if (p) { ctx.beginPath(); ctx.arc(p[0], p[1], 4 * dpr, 0, 2 * Math.PI); ctx.fill(); }
    }
  }
}

function text(id, v) { document.getElementById(id).textContent = v; }

function onHello(h) {
  state.hello = h;
  const cams = document.getElementById("cams");
  cams.replaceChildren();
  for (const c of h.cameras) {
    const el = document.createElement("span");
    el.className = "cam"; el.id = "cam-" + c.id; el.textContent = c.id;
    cams.appendChild(el);
  }
  text("conn", `connected · ${h.cameras.length} cameras · ${h.rate_hz} Hz`);
}

function onPose(p) {
  state.pose = p; state.poses += 1;
  const now = performance.now();
  times.push(now);
  while (times.length > 1 && now - times[0] > 2000) times.shift();
  if (times.length > 1) text("fps", ((times.length - 1) * 1000 / (now - times[0])).toFixed(1));
  text("pulse", p.pulse);
  text("latency", p.latency_ms === undefined ? "–" : p.latency_ms.toFixed(1));
  const live = new Set(p.cameras);
  for (const c of state.hello ? state.hello.cameras : []) {
    const el = document.getElementById("cam-" + c.id);
    if (el) el.className = "cam " + (live.has(c.id) ? "live" : "out");
  }
}

function connect() {
  const ws = new WebSocket(`ws://${location.host}/ws?voxels=1`);
  ws.onmessage = (ev) => {
    const m = JSON.parse(ev.data);
    if (m.type === "hello") onHello(m);
    else if (m.type === "pose") onPose(m);
    else if (m.type === "voxels") { state.voxels = m; state.voxelMessages += 1; text("voxels", m.surface); }
  };
  ws.onclose = () => { text("conn", "disconnected; retrying…"); setTimeout(connect, 1000); };
}

// Mouse orbit and zoom.
let drag = null;
canvas.addEventListener("mousedown", (e) => { drag = [e.clientX, e.clientY]; });
window.addEventListener("mouseup", () => { drag = null; });
window.addEventListener("mousemove", (e) => {
  if (!drag) return;
  orbit.yaw -= (e.clientX - drag[0]) * 0.01;
  orbit.pitch = Math.max(-0.2, Math.min(1.5, orbit.pitch + (e.clientY - drag[1]) * 0.01));
  drag = [e.clientX, e.clientY];
});
canvas.addEventListener("wheel", (e) => { orbit.dist = Math.max(1000, Math.min(20000, orbit.dist * Math.exp(e.deltaY * 0.001))); e.preventDefault(); }, { passive: false });

function frame() { draw(); requestAnimationFrame(frame); }
connect();
requestAnimationFrame(frame);
