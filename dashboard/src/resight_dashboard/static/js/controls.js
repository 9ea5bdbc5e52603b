// Controls: REST calls with "Authorization: Bearer <token>" (the token from the URL's #token=… or typed,
// kept for the tab) and "X-Operator"; each outcome shown and logged on the page.
import { $ } from "./dom.js";
import { nameButtons } from "./layout.js";
import { renderMission, renderReady } from "./panels.js";
import { refreshRecordings } from "./recordings.js";
import { S } from "./state.js";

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

export async function control(label, path, body) {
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
const START_WAIT_READY_S = 20;  // about what a stack coming up needs (each press; press again to wait longer)
$("#btn-start").onclick = () => control(`start mission, drone ${selDrone()} (waiting up to ${START_WAIT_READY_S} s for the stack)`,
  "/api/mission/start", { ...oneDrone(), wait_ready_s: START_WAIT_READY_S });
$("#btn-abort").onclick = () => control(`abort mission (land), drone ${selDrone()}`, "/api/mission/abort", { mode: "land", ...oneDrone() });
$("#btn-abort-hover").onclick = () => control(`abort mission (hover), drone ${selDrone()}`, "/api/mission/abort", { mode: "hover", ...oneDrone() });
$("#btn-park").onclick = () => control(`park drone ${selDrone()}`, "/api/mission/park", { drone_id: $("#drone-select").value || "0" });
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
