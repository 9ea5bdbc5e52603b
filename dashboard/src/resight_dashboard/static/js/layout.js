// The page's layout from the "meta" topic: a camera figure per stream, a panel per drone, the selects.
import { $, esc } from "./dom.js";
import { S, figs, noData } from "./state.js";

export function camFigure(stream, title) {
  if (figs[stream]) return figs[stream];
  const fig = $("#tpl-cam").content.firstElementChild.cloneNode(true);
  fig.id = "cam-" + stream.replace(/[^A-Za-z0-9_-]/g, "-");
  fig.dataset.panel = stream;
  fig.querySelector(".title").textContent = title;
  figs[stream] = fig;
  return fig;
}
export function layout() {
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
export function fillSelect(sel, ids) {
  const cur = sel.value;
  sel.innerHTML = ids.map((i) => `<option value="${esc(i)}">${esc(i)}</option>`).join("");
  if (ids.includes(cur)) sel.value = cur;
}
export function refreshPlaceholders() {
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
export function hasTrajectories() {
  return Object.values(S.trajectories).some((t) => t.length > 0);
}

export function nameButtons() {  // the controls name the drone they act on
  for (const b of document.querySelectorAll("[data-names-drone]")) b.textContent = `${b.dataset.namesDrone} ${$("#drone-select").value}`;
}
