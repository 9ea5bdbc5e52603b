// DOM and formatting helpers shared by every module of the page.

export const $ = (sel) => document.querySelector(sel);

export function fmt(v, digits = 2, unit = "") {
  if (v === null || v === undefined || v === "NaN" || (typeof v === "number" && !isFinite(v))) return "—";
  if (typeof v === "number") return v.toFixed(digits) + unit;
  return String(v) + unit;
}
export function esc(s) {
  return String(s).replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" }[c]));
}
export function nsToTime(ns) {
  const n = Number(ns);
  if (!n) return "—";
  return new Date(n / 1e6).toLocaleTimeString();
}
