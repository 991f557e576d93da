// Fleet view: every bus at a glance, sortable and filterable, the ones needing attention
// on top, and a map of the fleet.
import { getJSON, LiveStream, poll } from "./api.js";
import { loadChecks, failed } from "./checks.js";
import { makeMap, drawGeoJSON, busIcon, labelRows } from "./map.js";
import { h, kwh, pct, signedPct, ago, isNum, dash } from "./format.js";

const COLUMNS = [
  ["vehicle_id", "Bus"],
  ["route_id", "Route"],
  ["trip", "Trip"],
  ["progress", "Progress"],
  ["normative_kwh", "Normative kWh"],
  ["projected_kwh", "Projected kWh"],
  ["deviation_pct", "Deviation %"],
  ["reliability", "Reliability %"],
  ["soc", "SoC %"],
  ["last_seen", "Last seen"],
  ["failed", "Failed checks"],
];

// Attention first: stale, then failing checks, then the largest deviation.
function attention(v) {
  let score = 0;
  if (v.stale) score += 1e6;
  score += (v._failed?.length || 0) * 1e4;
  if (isNum(v.deviation_pct)) score += Math.min(9999, Math.abs(v.deviation_pct) * 10);
  return score;
}

// "T-A-bus1-000004" -> "#4" (the full id is the cell's title)
function shortTrip(trip) {
  const m = /(\d+)$/.exec(trip || "");
  return m ? `#${Number(m[1])}` : trip;
}

export function fleetView(main) {
  const state = {
    vehicles: new Map(), checks: [], routes: [],
    sort: { key: "attention", dir: -1 }, filter: { text: "", route: "", status: "" },
  };
  let dirty = true;

  const tbody = h("tbody");
  const summary = h("dl", { class: "tiles", "aria-label": "Fleet summary" });
  const heads = COLUMNS.map(([key, label]) => {
    const btn = h("button", { type: "button", class: "sort", onclick: () => setSort(key) }, label);
    return h("th", { scope: "col", "data-key": key }, btn);
  });
  const routeSel = h("select", { id: "f-route", onchange: (e) => { state.filter.route = e.target.value; dirty = true; } },
    h("option", { value: "" }, "all routes"));
  const statusSel = h("select", { id: "f-status", onchange: (e) => { state.filter.status = e.target.value; dirty = true; } },
    h("option", { value: "" }, "all buses"),
    h("option", { value: "on_trip" }, "on a trip"),
    h("option", { value: "idle" }, "idle"),
    h("option", { value: "stale" }, "stale (no data)"),
    h("option", { value: "failing" }, "failing a check"),
    h("option", { value: "deviating" }, "deviating > 5 %"));
  const sortSel = h("select", { id: "f-sort", onchange: (e) => setSort(e.target.value, true) },
    h("option", { value: "attention" }, "needs attention first"),
    ...COLUMNS.map(([k, l]) => h("option", { value: k }, l)));
  const search = h("input", { id: "f-text", type: "search", placeholder: "bus or route", autocomplete: "off",
    oninput: (e) => { state.filter.text = e.target.value.trim().toLowerCase(); dirty = true; } });
  const count = h("p", { class: "muted", id: "fleet-count", "aria-live": "polite" });
  const mapHost = h("div", { class: "fleet-map", id: "fleet-map", role: "region", "aria-label": "Map of the fleet" });

  main.append(
    h("div", { class: "fleet" },
      h("section", { class: "panel fleet-list", "aria-labelledby": "fleet-h" },
        h("div", { class: "panel-head" }, h("h1", { id: "fleet-h" }, "Fleet"), count),
        summary,
        h("form", { class: "filters", role: "search", onsubmit: (e) => e.preventDefault() },
          h("label", { for: "f-text" }, "Search"), search,
          h("label", { for: "f-route" }, "Route"), routeSel,
          h("label", { for: "f-status" }, "Show"), statusSel,
          h("label", { for: "f-sort" }, "Sort"), sortSel),
        h("div", { class: "table-wrap", tabindex: "0", role: "region", "aria-label": "Buses" },
          h("table", { class: "fleet-table", id: "fleet-table" },
            h("caption", { class: "sr-only" }, "Every bus: route, trip, progress, energy, reliability, state of charge, last seen and failed checks"),
            h("thead", {}, h("tr", {}, heads)), tbody))),
      h("section", { class: "panel fleet-side", "aria-labelledby": "map-h" },
        h("h2", { id: "map-h" }, "Map"), mapHost,
        h("p", { class: "muted small" }, "Route zones (green start, red stop) and recent tracks; no map tiles."))));

  function setSort(key, fromSelect) {
    if (state.sort.key === key && !fromSelect) state.sort.dir *= -1;
    else state.sort = { key, dir: key === "attention" || key === "deviation_pct" || key === "failed" ? -1 : 1 };
    sortSel.value = key;
    dirty = true;
  }

  function merge(v) {
    const old = state.vehicles.get(v.vehicle_id) || {};
    // keep a newer streamed prediction than the polled one
    const keepPred = old._pred && isNum(old.time) && (!isNum(v.time) || old.time > v.time) && v.state === "on_trip";
    const next = { ...old, ...v };
    if (keepPred) for (const k of Object.keys(old._pred)) next[k] = old._pred[k];
    next._failed = next.state === "on_trip" ? failed(state.checks, next.checks) : [];
    state.vehicles.set(v.vehicle_id, next);
  }

  function onPrediction(p) {
    const v = state.vehicles.get(p.vehicle_id);
    if (!v) return;
    if (isNum(v.time) && p.time < v.time) return;
    Object.assign(v, p, { state: "on_trip", _pred: p });
    v._failed = failed(state.checks, v.checks);
    dirty = true;
  }

  function value(v, key) {
    if (key === "attention") return attention(v);
    if (key === "failed") return v._failed.length;
    if (key === "deviation_pct") return isNum(v.deviation_pct) ? Math.abs(v.deviation_pct) : -1;
    const x = v[key];
    return x === null || x === undefined ? (typeof x === "string" ? "" : -Infinity) : x;
  }

  function visible() {
    const { text, route, status } = state.filter;
    return [...state.vehicles.values()].filter((v) => {
      if (text && !(`${v.vehicle_id} ${v.route_id}`.toLowerCase().includes(text))) return false;
      if (route && v.route_id !== route) return false;
      if (status === "on_trip" && v.state !== "on_trip") return false;
      if (status === "idle" && v.state !== "idle") return false;
      if (status === "stale" && !v.stale) return false;
      if (status === "failing" && !v._failed.length) return false;
      if (status === "deviating" && !(isNum(v.deviation_pct) && Math.abs(v.deviation_pct) > 5)) return false;
      return true;
    }).sort((a, b) => {
      const x = value(a, state.sort.key), y = value(b, state.sort.key);
      const c = typeof x === "string" || typeof y === "string" ? String(x).localeCompare(String(y)) : x - y;
      return c * state.sort.dir || a.vehicle_id.localeCompare(b.vehicle_id);
    });
  }

  function row(v) {
    const on = v.state === "on_trip";
    const dev = v.deviation_pct;
    const devCls = !on || !isNum(dev) ? "" : Math.abs(dev) > 10 ? "bad" : Math.abs(dev) > 5 ? "warn" : "ok";
    const rel = v.reliability;
    const relCls = !on || !isNum(rel) ? "" : rel > 80 ? "ok" : rel > 50 ? "warn" : "bad";
    const prog = on && isNum(v.progress) ? Math.max(0, Math.min(1, v.progress)) : null;
    const cls = [v.stale ? "is-stale" : "", v._failed.length ? "is-failing" : ""].join(" ").trim();
    return h("tr", { class: cls, "data-vehicle": v.vehicle_id, "data-stale": v.stale ? "true" : "false", "data-state": v.state },
      h("th", { scope: "row" }, h("a", { href: `#/vehicle/${encodeURIComponent(v.vehicle_id)}` }, v.vehicle_id)),
      h("td", {}, v.route_id ? h("a", { href: `#/route/${encodeURIComponent(v.route_id)}` }, v.route_id) : dash),
      h("td", { class: "trip-cell" }, on ? h("span", { class: "pill pill-on" }, "on trip") : h("span", { class: "pill" }, "idle"),
        on ? h("span", { class: "small muted trip-id", title: v.trip }, shortTrip(v.trip)) : null),
      h("td", {}, prog === null ? dash : h("div", { class: "progress" },
        h("div", { class: "bar", role: "progressbar", "aria-label": `progress of ${v.vehicle_id}`, "aria-valuemin": "0", "aria-valuemax": "100", "aria-valuenow": Math.round(prog * 100) },
          h("span", { style: `width:${(prog * 100).toFixed(1)}%` })),
        h("span", { class: "num" }, `${Math.round(prog * 100)} %`))),
      h("td", { class: "num" }, on ? kwh(v.normative_kwh) : dash),
      h("td", { class: "num" }, on ? kwh(v.projected_kwh) : dash,
        on && isNum(v.projected_low_kwh) && isNum(v.projected_high_kwh)
          ? h("span", { class: "small muted band" }, ` ${kwh(v.projected_low_kwh)}–${kwh(v.projected_high_kwh)}`) : null),
      h("td", { class: `num ${devCls}` }, on ? signedPct(dev) : dash),
      h("td", { class: `num ${relCls}` }, on ? pct(rel) : dash),
      h("td", { class: "num" }, pct(v.soc)),
      h("td", {}, v.stale ? h("span", { class: "pill pill-stale" }, "stale") : null, " ",
        h("span", { class: "small nowrap" }, ago(v.last_seen))),
      h("td", { class: "checks-cell" }, v._failed.length
        ? v._failed.map((c) => h("span", { class: "chip chip-fail", title: c.failure || c.meaning }, c.label))
        : on ? h("span", { class: "small ok-text" }, "all OK") : dash));
  }

  function render() {
    if (!dirty) return;
    dirty = false;
    const rows = visible();
    tbody.replaceChildren(...(rows.length ? rows.map(row)
      : [h("tr", {}, h("td", { colspan: COLUMNS.length, class: "muted empty" },
        state.vehicles.size ? "No bus matches the filter." : "No bus has reported yet."))]));
    for (const th of heads) {
      const key = th.dataset.key;
      if (key === state.sort.key) th.setAttribute("aria-sort", state.sort.dir > 0 ? "ascending" : "descending");
      else th.removeAttribute("aria-sort");
    }
    const all = [...state.vehicles.values()];
    const onTrip = all.filter((v) => v.state === "on_trip");
    const devs = onTrip.map((v) => v.deviation_pct).filter(isNum);
    const tiles = [
      ["Buses", all.length, ""],
      ["On a trip", onTrip.length, ""],
      ["Stale", all.filter((v) => v.stale).length, all.some((v) => v.stale) ? "bad" : ""],
      ["Failing a check", all.filter((v) => v._failed.length).length, all.some((v) => v._failed.length) ? "bad" : ""],
      ["Mean deviation", devs.length ? `${signedPct(devs.reduce((a, b) => a + b, 0) / devs.length)} %` : dash, ""],
    ];
    summary.replaceChildren(...tiles.map(([k, val, cls]) => h("div", { class: `tile ${cls}` }, h("dt", {}, k), h("dd", {}, val))));
    count.textContent = `${rows.length} of ${all.length} buses shown`;
    drawMarkers();
  }

  // --- the map
  const { map, destroy: destroyMap } = makeMap(mapHost);
  const markers = new Map();
  let fitted = false;
  function drawMarkers() {
    const pts = [];
    const located = [...state.vehicles.values()].filter((v) => isNum(v.lat) && isNum(v.lon));
    const rows = labelRows(map, located.map((v) => ({ key: v.vehicle_id, lat: v.lat, lon: v.lon, label: v.vehicle_id })));
    for (const v of located) {
      const st = v.stale ? "stale" : v._failed.length ? "fail" : v.state === "on_trip" ? "on" : "idle";
      const icon = busIcon(v.vehicle_id, st, v.heading, rows.get(v.vehicle_id) || 0);
      let m = markers.get(v.vehicle_id);
      if (!m) {
        m = L.marker([v.lat, v.lon], { icon, keyboard: false, title: v.vehicle_id }).addTo(map);
        m.on("click", () => { location.hash = `#/vehicle/${encodeURIComponent(v.vehicle_id)}`; });
        markers.set(v.vehicle_id, m);
      } else {
        m.setLatLng([v.lat, v.lon]);
        m.setIcon(icon);
      }
      pts.push([v.lat, v.lon]);
    }
    if (!fitted && pts.length) {
      fitted = true;
      if (!zoneBounds) map.fitBounds(L.latLngBounds(pts), { padding: [30, 30], maxZoom: 16 });
    }
  }
  let zoneBounds = null;

  const stops = [];
  // Set up after the checks came; a view left before that starts nothing (no poll, no
  // stream, no drawing on its removed map).
  let alive = true;
  const aborter = new AbortController();
  const get = (path) => getJSON(path, { signal: aborter.signal });
  (async () => {
    try { state.checks = await loadChecks(); } catch { /* the poll shows the connection state */ }
    if (!alive) return;
    stops.push(poll(async () => {
      const list = await get("/api/vehicles");
      if (!alive) return;
      for (const v of list) merge(v);
      dirty = true;
    }, 2000));
    stream = new LiveStream({ kind: "prediction,trip", interval: 1 }, { prediction: onPrediction, trip: () => { dirty = true; } });
    try { state.routes = await get("/api/routes"); } catch { state.routes = []; }
    if (!alive) return;
    for (const r of state.routes) routeSel.append(h("option", { value: r.route_id }, r.route_id));
    const layers = await Promise.all(state.routes.map((r) =>
      get(`/api/routes/${encodeURIComponent(r.route_id)}/geometry`)
        .then((fc) => (alive ? drawGeoJSON(map, fc, { fit: false }) : null)).catch(() => null)));
    if (!alive) return;
    const b = L.latLngBounds([]);
    for (const l of layers) if (l && l.getBounds().isValid()) b.extend(l.getBounds());
    if (b.isValid()) { zoneBounds = b; map.fitBounds(b, { padding: [30, 30], maxZoom: 16 }); }
  })();
  let stream = null;
  const timer = setInterval(render, 500);
  const agoTimer = setInterval(() => { dirty = true; }, 5000);

  return () => {
    alive = false;
    aborter.abort();
    clearInterval(timer); clearInterval(agoTimer);
    for (const s of stops) s();
    if (stream) stream.close();
    destroyMap();
  };
}
