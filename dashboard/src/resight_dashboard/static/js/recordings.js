// The recordings list (GET /api/recordings, every 5 s and after a recording control).
import { $, esc, fmt } from "./dom.js";

export async function refreshRecordings() {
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
