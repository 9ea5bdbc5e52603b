// resight operator page: one WebSocket (/ws) carries JSON telemetry (text) and images / the map
// (binary: 4-byte big-endian header length, JSON header, payload). Controls are REST calls with
// "Authorization: Bearer <token>".
"use strict";

const $ = (sel) => document.querySelector(sel);
const S = {
  meta: { drones: [], rovers: [], panels: {}, deck_size_m: 0.3 },
  telemetry: {},           // topic -> data
  trajectories: {},        // name -> [[x, y], ...]
  map: null,               // {xy: Float32Array, rgb: Uint8Array, count, map_version}
  mapDirty: true,
  frames: {},              // stream -> count
  seen: new Set(),         // panels that received data
};

// ---------------------------------------------------------------------------------------------
// token / operator
const tokenInput = $("#token");
const operatorInput = $("#operator");
(function initToken() {
  const m = location.hash.match(/token=([^&]+)/);
  if (m) {
    tokenInput.value = decodeURIComponent(m[1]);
    history.replaceState(null, "", location.pathname);
  } else {
    tokenInput.value = sessionStorage.getItem("resight-token") || "";
  }
  operatorInput.value = localStorage.getItem("resight-operator") || "";
  tokenInput.addEventListener("change", () => sessionStorage.setItem("resight-token", tokenInput.value));
  operatorInput.addEventListener("change", () => localStorage.setItem("resight-operator", operatorInput.value));
})();

// ---------------------------------------------------------------------------------------------
// helpers
function fmt(v, digits = 2, unit = "") {
  if (v === null || v === undefined || v === "NaN" || (typeof v === "number" && !isFinite(v))) return "—";
  if (typeof v === "number") return v.toFixed(digits) + unit;
  return String(v) + unit;
}
function esc(s) {
  return String(s).replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" }[c]));
}
function nsToTime(ns) {
  const n = Number(ns);
  if (!n) return "—";
  return new Date(n / 1e6).toLocaleTimeString();
}
function noData(panel) {
  const key = S.meta.panels[panel];
  return key ? `no data on ${key} yet` : "no data yet";
}
function markSeen(panel) {
  S.seen.add(panel);
}

// ---------------------------------------------------------------------------------------------
// layout from meta
const figs = {};          // stream -> <figure>
function camFigure(stream, title) {
  if (figs[stream]) return figs[stream];
  const fig = $("#tpl-cam").content.firstElementChild.cloneNode(true);
  fig.id = "cam-" + stream.replace(/[^A-Za-z0-9_-]/g, "-");
  fig.dataset.panel = stream;
  fig.querySelector(".title").textContent = title;
  figs[stream] = fig;
  return fig;
}
function layout() {
  const rc = $("#rover-cams");
  for (const r of S.meta.rovers) {
    rc.appendChild(camFigure(`rover/${r}/color`, `Rover ${r} — colour`));
    rc.appendChild(camFigure(`rover/${r}/depth`, `Rover ${r} — depth`));
  }
  const dc = $("#drone-cams");
  for (const d of S.meta.drones) {
    dc.appendChild(camFigure(`drone/${d}/video`, `Drone ${d} — camera`));
    dc.appendChild(camFigure(`drone/${d}/render`, `Drone ${d} — renderer's view from the fused pose`));
  }
  fillSelect($("#drone-select"), S.meta.drones);
  nameButtons();
  fillSelect($("#rover-select"), S.meta.rovers);
  const dp = $("#drone-panels");
  for (const d of S.meta.drones) {
    if (document.getElementById(`drone-${d}`)) continue;
    const div = document.createElement("div");
    div.id = `drone-${d}`;
    div.innerHTML = `<h2>Drone ${esc(d)}</h2><div class="placeholder"></div><dl class="kv"></dl>`;
    dp.appendChild(div);
  }
  refreshPlaceholders();
}
function fillSelect(sel, ids) {
  const cur = sel.value;
  sel.innerHTML = ids.map((i) => `<option value="${esc(i)}">${esc(i)}</option>`).join("");
  if (ids.includes(cur)) sel.value = cur;
}
function refreshPlaceholders() {
  for (const [panel, fig] of Object.entries(figs)) {
    const ph = fig.querySelector(".placeholder");
    ph.textContent = S.seen.has(panel) ? "" : noData(panel);
  }
  $("#ph-map").textContent = S.map || hasTrajectories() ? "" : noData("map");
  $("#ph-mission").textContent = S.telemetry["mission/status"] ? "" : noData("mission/status");
  $("#ph-services").textContent = S.telemetry["services"] && S.telemetry["services"].services.length ? "" : noData("services");
  for (const d of S.meta.drones) {
    const el = document.getElementById(`drone-${d}`);
    if (el) el.querySelector(".placeholder").textContent = S.telemetry[`drone/${d}/state`] ? "" : noData(`drone/${d}/state`);
  }
}
function hasTrajectories() {
  return Object.values(S.trajectories).some((t) => t.length > 0);
}

// ---------------------------------------------------------------------------------------------
// images
const objectUrls = {};
function showImage(header, payload) {
  const stream = header.stream;             // e.g. rover/0/color
  const fig = figs[stream];
  if (!fig) return;
  const img = fig.querySelector("img");
  const url = URL.createObjectURL(new Blob([payload], { type: header.mime || "image/jpeg" }));
  const old = objectUrls[stream];
  img.onload = () => { if (old) URL.revokeObjectURL(old); };
  img.src = url;
  objectUrls[stream] = url;
  S.frames[stream] = (S.frames[stream] || 0) + 1;
  img.dataset.frames = String(S.frames[stream]);
  img.dataset.seq = String(header.seq ?? "");
  img.dataset.stamp = String(header.stamp_ns ?? "");
  let info = `#${header.seq ?? "?"} ${header.width}×${header.height}`;
  if (header.valid_ratio !== undefined && header.valid_ratio !== null) info += ` valid ${(100 * header.valid_ratio).toFixed(0)} %`;
  if (header.median_m) info += ` median ${header.median_m.toFixed(2)} m`;
  if (header.render_ms !== undefined && header.render_ms !== null) info += ` ${header.render_ms.toFixed(0)} ms, map v${header.map_version}`;
  fig.querySelector(".info").textContent = info;
  if (!S.seen.has(stream)) { markSeen(stream); refreshPlaceholders(); }
}

function onMapFrame(header, payload) {
  const n = header.count;
  const xy = new Float32Array(payload.slice(0, n * 8));
  const rgb = new Uint8Array(payload.slice(n * 8, n * 8 + n * 3));
  S.map = { xy, rgb, count: n, map_version: header.map_version, source_points: header.source_points };
  $("#map-info").textContent = `${n} cells of ${header.source_points} points, map v${header.map_version}`;
  mapCache = null;
  S.mapDirty = true;
  refreshPlaceholders();
}

// ---------------------------------------------------------------------------------------------
// telemetry
function onTelemetry(topic, data) {
  S.telemetry[topic] = data;
  if (topic === "meta") {
    S.meta = data;
    layout();
    return;
  }
  if (topic === "trajectories") {
    S.trajectories = data.trajectories;
    S.mapDirty = true;
    refreshPlaceholders();
    return;
  }
  if (topic === "mission/status") return renderMission(data);
  if (topic === "services") return renderServices(data.services);
  if (topic === "ready") return renderReady(data);
  if (topic === "map/status") {
    if (!data.ok) $("#map-info").textContent = data.error;
    return;
  }
  let m = topic.match(/^drone\/([^/]+)\/(state|pose|link|render_status)$/);
  if (m) {
    if (m[2] === "render_status" && !data.ok) {
      const fig = figs[`drone/${m[1]}/render`];
      if (fig) fig.querySelector(".info").textContent = data.error;
    }
    if (m[2] === "pose") S.mapDirty = true;
    return renderDrone(m[1]);
  }
  if (/^(rover\/[^/]+\/(pose|odom|detection)|truth\/)/.test(topic)) S.mapDirty = true;
}

function renderMission(latest) {
  refreshPlaceholders();
  // one status per drone (the mission service flies each drone's mission): the selected drone's in full
  S.missions = S.missions || {};
  S.missions[latest.drone_id || "0"] = latest;
  const ids = Object.keys(S.missions).sort();
  $("#mission-drones").textContent = ids.length > 1
    ? ids.map((d) => `drone ${d}: ${S.missions[d].state || "—"}`).join(" · ") : "";
  const st = S.missions[$("#drone-select").value] || latest;
  $("#mission-state").textContent = st.state || "—";
  $("#mission-reason").textContent = (st.reason || "") + (st.holding ? ` — waiting: ${st.holding}` : "");
  const extra = [];
  if (st.mission_id) extra.push(`mission ${st.mission_id}`);
  extra.push(st.active ? "active" : "idle");
  if (st.landed) extra.push("landed");
  if (st.landing_error_m !== undefined && st.landing_error_m !== "NaN") extra.push(`landing error ${fmt(st.landing_error_m, 3, " m")}`);
  $("#mission-extra").textContent = extra.join(" · ");
  const pill = $("#mission-pill");
  pill.textContent = `mission: ${st.state || "—"}`;
  pill.className = "pill " + (st.active ? "warn" : "");
  const ol = $("#timeline");
  ol.innerHTML = (st.history || []).slice().reverse().map((t) =>
    `<li><span class="t">${nsToTime(t.stamp_ns)}</span> ${esc(t.from_state || "∅")} → <b>${esc(t.to_state)}</b>` +
    `${t.drone_id ? ` <small>(drone ${esc(t.drone_id)})</small>` : ""}<br><small>${esc(t.reason || "")}</small></li>`).join("");
}

// whether the selected drone's mission could start now (resight.readiness, as `resight status` says it)
function renderReady(data) {
  const r = (data.drones || {})[$("#drone-select").value || "0"];
  const pill = $("#ready-pill");
  if (!r) { pill.textContent = "ready: —"; pill.className = "pill"; pill.title = ""; return; }
  pill.textContent = r.ready ? "ready for a mission" : `waiting for: ${r.waiting_for.join(", ")}`;
  pill.className = "pill " + (r.ready ? "ok" : "warn");
  pill.title = r.summary;
}

function renderDrone(d) {
  const el = document.getElementById(`drone-${d}`);
  if (!el) return;
  refreshPlaceholders();
  const s = S.telemetry[`drone/${d}/state`] || {};
  const p = S.telemetry[`drone/${d}/pose`];
  const l = S.telemetry[`drone/${d}/link`];
  const batt = typeof s.battery_pct === "number" ? s.battery_pct : null;
  const rows = [
    ["battery", batt === null ? "—" : `<span class="bar"><i style="width:${Math.max(0, Math.min(100, batt))}%;background:${batt < 20 ? "var(--bad)" : "var(--ok)"}"></i></span> <span id="drone-${esc(d)}-battery">${batt.toFixed(0)} %</span>`],
    ["height", `<span id="drone-${esc(d)}-height">${fmt(s.height_m, 2, " m")}</span>`],
    ["ToF", `<span id="drone-${esc(d)}-tof">${fmt(s.tof_m, 2, " m")}</span>`],
    ["flying", s.flying === undefined ? "—" : (s.flying ? "yes" : "no") + (s.stale ? " (STALE)" : "")],
    ["yaw", fmt(typeof s.yaw_rad === "number" ? s.yaw_rad * 180 / Math.PI : null, 1, "°")],
  ];
  if (l) rows.push(["link", (l.connected ? "connected" : "DISCONNECTED") + (l.last_error ? ` — ${esc(l.last_error)}` : "")]);
  if (p) {
    const pos = p.position_m || {};
    rows.push(["fused", `${fmt(pos.x)} ${fmt(pos.y)} ${fmt(pos.z)} m` + (p.lost ? " <b>LOST</b>" : "")]);
    rows.push(["sources", `${p.vo_used ? "VO" : ""} ${p.rover_used ? "rover" : ""} (${p.vo_features || 0} features)`]);
    if (p.ellipse_95) rows.push(["95 % ellipse", `${fmt(p.ellipse_95.a_m, 3)} × ${fmt(p.ellipse_95.b_m, 3)} m`]);
  }
  el.querySelector("dl").innerHTML = rows.map(([k, v]) => `<dt>${k}</dt><dd>${v}</dd>`).join("");
}

function renderServices(list) {
  S.telemetry["services"] = { services: list };
  refreshPlaceholders();
  const tb = $("#services tbody");
  tb.innerHTML = list.map((s) => {
    const rates = (s.rates || []).filter((r) => r.count > 0).slice(0, 8)
      .map((r) => `${r.outgoing ? "→" : "←"} ${esc(r.key)} ${fmt(r.rate_hz, 1)} Hz${r.dropped ? ` (${r.dropped} dropped)` : ""}${r.rejected ? ` <b>${r.rejected} rejected</b>` : ""}`).join("<br>");
    return `<tr><td>${esc(s.service)}/${esc(s.instance)}</td><td><span class="dot ${s.alive ? "on" : ""}"></span></td>` +
      `<td>${esc(s.status || (s.alive ? "alive" : "gone"))}</td><td>${fmt(s.cpu_pct, 0)}</td><td>${fmt(s.rss_mb, 0)}</td>` +
      `<td>${fmt(s.uptime_s, 0)}</td><td class="rates">${rates}</td></tr>`;
  }).join("");
}

// ---------------------------------------------------------------------------------------------
// top-down map
const canvas = $("#map");
const ctx = canvas.getContext("2d");
let mapCache = null;   // offscreen canvas of the map points for the current view
let view = null;       // {cx, cy, scale}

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
function drawMap() {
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
setInterval(drawMap, 150);

// ---------------------------------------------------------------------------------------------
// WebSocket
let ws = null, backoff = 500;
function connect() {
  const proto = location.protocol === "https:" ? "wss:" : "ws:";
  ws = new WebSocket(`${proto}//${location.host}/ws`);
  ws.binaryType = "arraybuffer";
  ws.onopen = () => { $("#conn").textContent = "live"; $("#conn").className = "pill ok"; backoff = 500; };
  ws.onclose = () => {
    $("#conn").textContent = "disconnected — retrying"; $("#conn").className = "pill bad";
    setTimeout(connect, backoff); backoff = Math.min(8000, backoff * 2);
  };
  ws.onmessage = (ev) => {
    if (typeof ev.data === "string") {
      const msg = JSON.parse(ev.data);
      onTelemetry(msg.topic, msg.data);
      return;
    }
    const dv = new DataView(ev.data);
    const n = dv.getUint32(0, false);
    const header = JSON.parse(new TextDecoder().decode(new Uint8Array(ev.data, 4, n)));
    const payload = ev.data.slice(4 + n);
    if (header.type === "image") showImage(header, payload);
    else if (header.type === "map") onMapFrame(header, payload);
  };
}

// ---------------------------------------------------------------------------------------------
// controls
async function control(label, path, body) {
  const headers = { "Content-Type": "application/json" };
  const tok = tokenInput.value.trim();
  if (tok) headers["Authorization"] = `Bearer ${tok}`;
  if (operatorInput.value.trim()) headers["X-Operator"] = operatorInput.value.trim();
  const out = $("#control-result");
  out.className = "result muted";
  out.textContent = `${label}…`;
  let text;
  let status = 0;
  try {
    const resp = await fetch(path, { method: "POST", headers, body: body === undefined ? undefined : JSON.stringify(body) });
    status = resp.status;
    const data = await resp.json().catch(() => ({}));
    let detail = data.detail;
    if (Array.isArray(detail)) detail = detail.map((e) => `${(e.loc || []).join(".")}: ${e.msg}`).join("; ");
    if (resp.ok) text = `${status} ${label}: ${data.detail || "ok"}`;
    else text = `${status} ${label} refused: ${detail || (data.ok === false ? "service refused" : resp.statusText)}`;
    out.className = "result " + (resp.ok ? "ok" : "err");
  } catch (err) {
    text = `${label} failed: ${err}`;
    out.className = "result err";
  }
  out.textContent = text;
  out.dataset.status = String(status);
  const li = document.createElement("li");
  li.textContent = `${new Date().toLocaleTimeString()} ${text}`;
  $("#control-log").prepend(li);
  if (path.startsWith("/api/recordings")) refreshRecordings();
  return status;
}
const selDrone = () => encodeURIComponent($("#drone-select").value || "0");
const selRover = () => encodeURIComponent($("#rover-select").value || "0");
const oneDrone = () => ({ drone_ids: [$("#drone-select").value || "0"] });
// a start while the stack is still coming up waits for its inputs (the map, the drone's video, ...) up to this long
const START_WAIT_READY_S = 60;
$("#btn-start").onclick = () => control(`start mission, drone ${selDrone()} (waiting up to ${START_WAIT_READY_S} s for the stack)`,
  "/api/mission/start", { ...oneDrone(), wait_ready_s: START_WAIT_READY_S });
$("#btn-abort").onclick = () => control(`abort mission (land), drone ${selDrone()}`, "/api/mission/abort", { mode: "land", ...oneDrone() });
$("#btn-abort-hover").onclick = () => control(`abort mission (hover), drone ${selDrone()}`, "/api/mission/abort", { mode: "hover", ...oneDrone() });
$("#btn-park").onclick = () => control(`park drone ${selDrone()}`, "/api/mission/park", { drone_id: $("#drone-select").value || "0" });
function nameButtons() {  // the controls name the drone they act on
  for (const b of document.querySelectorAll("[data-names-drone]")) b.textContent = `${b.dataset.namesDrone} ${$("#drone-select").value}`;
}
$("#drone-select").onchange = () => {
  nameButtons();
  const st = (S.missions || {})[$("#drone-select").value];
  if (st) renderMission(st);
  if (S.telemetry["ready"]) renderReady(S.telemetry["ready"]);
};
$("#btn-land").onclick = () => control(`land drone ${selDrone()}`, `/api/drones/${selDrone()}/land`);
$("#btn-emergency").onclick = () => control(`EMERGENCY drone ${selDrone()}`, `/api/drones/${selDrone()}/emergency`);
for (const b of document.querySelectorAll("[data-drive]")) {
  b.onclick = () => {
    const [lin, ang] = b.dataset.drive.split(",").map(Number);
    const body = {
      linear_mps: lin * Number($("#drive-speed").value || 0),
      angular_radps: ang * Number($("#drive-turn").value || 0),
      duration_s: Number($("#drive-dur").value || 0),
    };
    control(`drive rover ${selRover()} ${b.textContent}`, `/api/rovers/${selRover()}/drive`, body);
  };
}
$("#btn-rec-start").onclick = () => {
  const name = $("#rec-name").value.trim();
  control("start recording", "/api/recordings/start", name ? { name } : {});
};
$("#btn-rec-stop").onclick = () => control("stop recording", "/api/recordings/stop");

async function refreshRecordings() {
  try {
    const r = await fetch("/api/recordings");
    const data = await r.json();
    const st = data.status;
    $("#rec-status").textContent = !st.enabled ? "recording disabled" : !st.installed ? "recorder not installed"
      : st.recording ? `recording ${st.name} (${fmt(st.elapsed_s, 0)} s, ${(st.bytes / 1e6).toFixed(1)} MB)` : "idle";
    $("#recordings").innerHTML = data.recordings.map((f) =>
      `<li><a href="/api/recordings/${encodeURIComponent(f.name)}">${esc(f.name)}</a> ${(f.bytes / 1e6).toFixed(1)} MB` +
      `${f.recording ? " <b>●</b>" : ""} <small>${new Date(f.modified_ns / 1e6).toLocaleString()}</small></li>`).join("")
      || `<li class="muted">none in ${esc(data.directory)}</li>`;
  } catch (err) {
    $("#rec-status").textContent = `cannot list recordings: ${err}`;
  }
}

layout();
connect();
refreshRecordings();
setInterval(refreshRecordings, 5000);
