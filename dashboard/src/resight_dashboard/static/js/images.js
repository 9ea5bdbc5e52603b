// Binary frames: a camera image (JPEG) into its figure, the map's points into S.map.
import { $ } from "./dom.js";
import { refreshPlaceholders } from "./layout.js";
import { invalidateMap } from "./map.js";
import { S, figs, markSeen } from "./state.js";

const objectUrls = {};
export function showImage(header, payload) {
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

export function onMapFrame(header, payload) {
  const n = header.count;
  const xy = new Float32Array(payload.slice(0, n * 8));
  const rgb = new Uint8Array(payload.slice(n * 8, n * 8 + n * 3));
  S.map = { xy, rgb, count: n, map_version: header.map_version, source_points: header.source_points };
  $("#map-info").textContent = `${n} cells of ${header.source_points} points, map v${header.map_version}`;
  invalidateMap();
  refreshPlaceholders();
}
