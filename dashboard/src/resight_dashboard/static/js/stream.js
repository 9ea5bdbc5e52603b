// The live stream: one WebSocket (/ws) carrying JSON telemetry as text and images / the map as binary
// frames (topics.js lists them); reconnects with a back-off.
import { $ } from "./dom.js";
import { onMapFrame, showImage } from "./images.js";
import { layout, refreshPlaceholders } from "./layout.js";
import { renderDrone, renderMission, renderReady, renderServices } from "./panels.js";
import { S, figs } from "./state.js";

export function onTelemetry(topic, data) {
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

let ws = null, backoff = 500;
export function connect() {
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
