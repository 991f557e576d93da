// Number and time formatting, one place for units (kWh, km, %, s).

export const isNum = (v) => typeof v === "number" && Number.isFinite(v);
export const dash = "–";

export function fix(v, digits = 2) { return isNum(v) ? v.toFixed(digits) : dash; }
export function kwh(v, digits = 2) { return isNum(v) ? `${v.toFixed(digits)}` : dash; }
export function km(m, digits = 2) { return isNum(m) ? (m / 1000).toFixed(digits) : dash; }
export function pct(v, digits = 0) { return isNum(v) ? `${v.toFixed(digits)}` : dash; }
export function signedPct(v, digits = 1) {
  if (!isNum(v)) return dash;
  const s = v.toFixed(digits);
  return v > 0 ? `+${s}` : s;
}
export function ago(epochS, nowS = Date.now() / 1000) {
  if (!isNum(epochS)) return "never";
  const d = Math.max(0, nowS - epochS);
  if (d < 1.5) return "now";
  if (d < 90) return `${Math.round(d)} s ago`;
  if (d < 5400) return `${Math.round(d / 60)} min ago`;
  if (d < 129600) return `${Math.round(d / 3600)} h ago`;
  return `${Math.round(d / 86400)} d ago`;
}
export function age(seconds) {
  if (!isNum(seconds)) return dash;
  if (seconds < 90) return `${Math.round(seconds)} s`;
  if (seconds < 5400) return `${Math.round(seconds / 60)} min`;
  if (seconds < 129600) return `${(seconds / 3600).toFixed(1)} h`;
  return `${(seconds / 86400).toFixed(1)} d`;
}
export function clock(epochS) {
  if (!isNum(epochS)) return dash;
  const d = new Date(epochS * 1000);
  return d.toISOString().replace("T", " ").slice(0, 19) + " UTC";
}
export function duration(s) {
  if (!isNum(s)) return dash;
  const m = Math.floor(s / 60), r = Math.round(s % 60);
  return `${m} min ${String(r).padStart(2, "0")} s`;
}

// Tiny DOM helper: h("div", {class: "x", onclick}, child, "text", ...)
export function h(tag, attrs = {}, ...children) {
  const el = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v === undefined || v === null || v === false) continue;
    if (k.startsWith("on") && typeof v === "function") el.addEventListener(k.slice(2), v);
    else if (k === "class") el.className = v;
    else if (k === "html") el.innerHTML = v;
    else if (k === "dataset") Object.assign(el.dataset, v);
    else el.setAttribute(k, v === true ? "" : v);
  }
  for (const c of children.flat()) {
    if (c === undefined || c === null || c === false) continue;
    el.append(c instanceof Node ? c : document.createTextNode(String(c)));
  }
  return el;
}

export function esc(s) {
  return String(s).replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" }[c]));
}
