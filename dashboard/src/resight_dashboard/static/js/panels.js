// The panels fed by JSON topics: the mission, the readiness pill, each drone, the services table.
import { $, esc, fmt, nsToTime } from "./dom.js";
import { refreshPlaceholders } from "./layout.js";
import { S, figs } from "./state.js";

export function renderMission(latest) {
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
export function renderReady(data) {
  const r = (data.drones || {})[$("#drone-select").value || "0"];
  const pill = $("#ready-pill");
  if (!r) { pill.textContent = "ready: —"; pill.className = "pill"; pill.title = ""; return; }
  pill.textContent = r.ready ? "ready for a mission" : `waiting for: ${r.waiting_for.join(", ")}`;
  pill.className = "pill " + (r.ready ? "ok" : "warn");
  pill.title = r.summary;
}

export function renderDrone(d) {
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

export function renderServices(list) {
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
