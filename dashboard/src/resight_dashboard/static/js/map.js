// The top-down map: map points (the "map" binary frames), trajectories, vehicles, the deck, the
// covariance ellipse, drawn on a canvas every 150 ms when something changed (S.mapDirty).
import { $ } from "./dom.js";
import { S } from "./state.js";

const canvas = $("#map");
const ctx = canvas.getContext("2d");
let mapCache = null;   // offscreen canvas of the map points for the current view
let view = null;       // {cx, cy, scale}

// the map points changed: draw them again
export function invalidateMap() {
  mapCache = null;
  S.mapDirty = true;
}

function poseXY(topic) {
  const t = S.telemetry[topic];
  if (!t) return null;
  if (topic.startsWith("drone/")) {
    const p = t.position_m || {};
    return { x: p.x || 0, y: p.y || 0, yaw: t.yaw_rad || 0 };
  }
  if (t.x_m === undefined || t.x_m === null) return null;
  return { x: t.x_m, y: t.y_m, yaw: t.yaw_rad || 0 };
}

function computeView() {
  let xs = [], ys = [];
  const add = (x, y) => { if (isFinite(x) && isFinite(y)) { xs.push(x); ys.push(y); } };
  if (S.map) for (let i = 0; i < S.map.count; i += Math.max(1, Math.floor(S.map.count / 2000))) add(S.map.xy[2 * i], S.map.xy[2 * i + 1]);
  for (const t of Object.values(S.trajectories)) for (const [x, y] of t) add(x, y);
  for (const topic of Object.keys(S.telemetry)) {
    if (/^(rover\/[^/]+\/pose|drone\/[^/]+\/pose|truth\/)/.test(topic)) { const p = poseXY(topic); if (p) add(p.x, p.y); }
  }
  add(-1, -1); add(1, 1);
  const minx = Math.min(...xs), maxx = Math.max(...xs), miny = Math.min(...ys), maxy = Math.max(...ys);
  const w = canvas.width, h = canvas.height, pad = 30;
  const scale = Math.min((w - 2 * pad) / Math.max(0.5, maxx - minx), (h - 2 * pad) / Math.max(0.5, maxy - miny));
  return { cx: (minx + maxx) / 2, cy: (miny + maxy) / 2, scale };
}
function W(x, y) {   // world (x right, y up) -> canvas pixels
  return [canvas.width / 2 + (x - view.cx) * view.scale, canvas.height / 2 - (y - view.cy) * view.scale];
}
export function drawMap() {
  if (!S.mapDirty) return;
  S.mapDirty = false;
  const nv = computeView();
  if (!view || Math.abs(nv.scale - view.scale) / view.scale > 0.02 || Math.abs(nv.cx - view.cx) * nv.scale > 8 || Math.abs(nv.cy - view.cy) * nv.scale > 8) {
    view = nv;
    mapCache = null;
  }
  ctx.fillStyle = "#020617";
  ctx.fillRect(0, 0, canvas.width, canvas.height);
  drawGrid();
  if (S.map) {
    if (!mapCache) {
      mapCache = document.createElement("canvas");
      mapCache.width = canvas.width; mapCache.height = canvas.height;
      const c = mapCache.getContext("2d");
      const img = c.createImageData(canvas.width, canvas.height);
      const r = Math.max(1, Math.round(view.scale * 0.03 / 2));
      for (let i = 0; i < S.map.count; i++) {
        const [px, py] = W(S.map.xy[2 * i], S.map.xy[2 * i + 1]);
        for (let dy = -r + 1; dy < r; dy++) for (let dx = -r + 1; dx < r; dx++) {
          const u = Math.round(px) + dx, v = Math.round(py) + dy;
          if (u < 0 || v < 0 || u >= canvas.width || v >= canvas.height) continue;
          const o = 4 * (v * canvas.width + u);
          img.data[o] = S.map.rgb[3 * i]; img.data[o + 1] = S.map.rgb[3 * i + 1]; img.data[o + 2] = S.map.rgb[3 * i + 2]; img.data[o + 3] = 255;
        }
      }
      c.putImageData(img, 0, 0);
    }
    ctx.drawImage(mapCache, 0, 0);
  }
  const styles = {
    "rover/estimate": ["#3b82f6", []], "rover/odom": ["#9ca3af", []], "rover/truth": ["#60a5fa", [5, 4]],
    "drone/estimate": ["#f97316", []], "drone/truth": ["#facc15", [5, 4]],
  };
  for (const [name, pts] of Object.entries(S.trajectories)) {
    const parts = name.split("/");
    const st = styles[`${parts[0]}/${parts[2]}`] || ["#ffffff", []];
    if (pts.length < 2) continue;
    ctx.strokeStyle = st[0]; ctx.setLineDash(st[1]); ctx.lineWidth = 1.5;
    ctx.beginPath();
    pts.forEach(([x, y], i) => { const [u, v] = W(x, y); i ? ctx.lineTo(u, v) : ctx.moveTo(u, v); });
    ctx.stroke();
  }
  ctx.setLineDash([]);
  for (const r of S.meta.rovers) {
    const truth = poseXY(`truth/rover/${r}`);
    if (truth) drawRover(truth, "#60a5fa", true);
    const est = poseXY(`rover/${r}/pose`) || poseXY(`rover/${r}/odom`);
    if (est) drawRover(est, "#3b82f6", false);
    const det = S.telemetry[`rover/${r}/detection`];
    if (det && det.detected && det.position_world_m) {
      const [u, v] = W(det.position_world_m.x || 0, det.position_world_m.y || 0);
      ctx.strokeStyle = "#e879f9"; ctx.lineWidth = 2;
      ctx.beginPath(); ctx.moveTo(u - 5, v - 5); ctx.lineTo(u + 5, v + 5); ctx.moveTo(u + 5, v - 5); ctx.lineTo(u - 5, v + 5); ctx.stroke();
    }
  }
  for (const d of S.meta.drones) {
    const truth = poseXY(`truth/drone/${d}`);
    if (truth) drawDrone(truth, "#facc15", null);
    const p = S.telemetry[`drone/${d}/pose`];
    if (p) drawDrone(poseXY(`drone/${d}/pose`), "#f97316", p.ellipse_95);
  }
}
function drawGrid() {
  ctx.strokeStyle = "#1e293b"; ctx.lineWidth = 1;
  const x0 = view.cx - canvas.width / 2 / view.scale, x1 = view.cx + canvas.width / 2 / view.scale;
  const y0 = view.cy - canvas.height / 2 / view.scale, y1 = view.cy + canvas.height / 2 / view.scale;
  ctx.beginPath();
  for (let x = Math.ceil(x0); x <= x1; x++) { const [u] = W(x, 0); ctx.moveTo(u, 0); ctx.lineTo(u, canvas.height); }
  for (let y = Math.ceil(y0); y <= y1; y++) { const [, v] = W(0, y); ctx.moveTo(0, v); ctx.lineTo(canvas.width, v); }
  ctx.stroke();
  const [ou, ov] = W(0, 0);
  ctx.strokeStyle = "#475569"; ctx.beginPath(); ctx.moveTo(ou, ov); ctx.lineTo(ou + view.scale * 0.5, ov); ctx.moveTo(ou, ov); ctx.lineTo(ou, ov - view.scale * 0.5); ctx.stroke();
  ctx.fillStyle = "#64748b"; ctx.font = "11px system-ui"; ctx.fillText("1 m grid · origin = rover start", 8, canvas.height - 8);
}
function drawRover(p, color, dashed) {
  const [u, v] = W(p.x, p.y);
  const half = (S.meta.deck_size_m || 0.3) / 2 * view.scale;
  ctx.save(); ctx.translate(u, v); ctx.rotate(-p.yaw);
  ctx.setLineDash(dashed ? [4, 3] : []);
  ctx.strokeStyle = dashed ? color : "#22c55e"; ctx.lineWidth = 2;
  ctx.strokeRect(-half, -half, 2 * half, 2 * half);            // the 30 x 30 cm deck
  ctx.fillStyle = color;
  ctx.beginPath(); ctx.moveTo(half + 8, 0); ctx.lineTo(half, -5); ctx.lineTo(half, 5); ctx.closePath(); ctx.fill();
  ctx.restore();
}
function drawDrone(p, color, ell) {
  if (!p) return;
  const [u, v] = W(p.x, p.y);
  if (ell && ell.a_m !== null) {
    ctx.strokeStyle = color; ctx.lineWidth = 1.5;
    ctx.beginPath();
    ctx.ellipse(u, v, Math.max(1, ell.a_m * view.scale), Math.max(1, ell.b_m * view.scale), -(ell.angle_rad || 0), 0, 2 * Math.PI);
    ctx.stroke();
  }
  ctx.fillStyle = color;
  ctx.beginPath(); ctx.arc(u, v, 5, 0, 2 * Math.PI); ctx.fill();
  ctx.strokeStyle = color; ctx.lineWidth = 2;
  ctx.beginPath(); ctx.moveTo(u, v); ctx.lineTo(u + 14 * Math.cos(p.yaw), v - 14 * Math.sin(p.yaw)); ctx.stroke();
}

export function startMap() {
  setInterval(drawMap, 150);
}
