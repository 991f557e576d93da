// Driver view (SYSTEM.md 11): one bus, full screen, readable at arm's length on a tablet.
import { getJSON, LiveStream, poll } from "./api.js";
import { loadChecks } from "./checks.js";
import { makeChart, line, legend } from "./charts.js";
import { makeMap, drawGeoJSON, busIcon } from "./map.js";
import { h, kwh, km, pct, signedPct, ago, isNum, dash } from "./format.js";

const SPEED_WINDOW_S = 300;
// A prediction of the same trip this much closer to the start than the last one drawn,
// and newer, means the trip was re-anchored (the engine restarted it at the terminal):
// the chart starts again [m].
const REANCHOR_M = 20;
// Joining a trip farther than this from its start, the view fetches the trip's history
// (/api/vehicles/{id}/trace) to draw the chart from 0 km [m].
const HISTORY_AFTER_M = 30;

export function driverView(main, vehicleId) {
  document.body.dataset.theme = "dark";
  const st = {
    vehicle: null, pred: null, checks: [], trip: null, length: null, routeLength: null,
    series: { t: [], d: [], proj: [], norm: [], meas: [], est: [], lo: [], hi: [] },
    history: null, // trip whose trace was merged into the chart
    speed: { t: [], v: [] }, lastSpeedT: null, routeDrawn: null, ended: null,
  };

  // The view's own root: a view that was left must not touch the next one's page, so
  // everything below looks up elements in `root` (not in the shared `main`), and every
  // asynchronous step checks `alive` (see the returned cleanup).
  let alive = true;
  const aborter = new AbortController();
  const signal = aborter.signal;
  const get = (path) => getJSON(path, { signal });
  let root = null;
  const el = (id) => root.querySelector(`#${id}`);
  const big = (id, label, unit, sub) => h("div", { class: "figure", id },
    h("div", { class: "figure-label" }, label),
    h("div", { class: "figure-value" }, h("span", { class: "v", "data-field": id }, dash), h("span", { class: "unit" }, unit)),
    sub);
  const lights = h("ul", { class: "lights", id: "check-lights", "aria-label": "System checks", tabindex: "0" });

  root = h("div", { class: "driver", "data-vehicle": vehicleId },
    h("section", { class: "d-head", "aria-label": "Bus and trip" },
      h("div", { class: "ident" },
        h("h1", {}, h("span", { class: "label" }, "Route "), h("span", { id: "d-route" }, dash),
          h("span", { class: "sep", "aria-hidden": "true" }, " · "),
          h("span", { class: "label" }, "Bus "), h("span", { id: "d-vehicle" }, vehicleId)),
        h("div", { class: "small muted", id: "d-trip" }, "")),
      h("div", { class: "trip-light", id: "trip-light", "data-state": "unknown" },
        h("span", { class: "lamp", "aria-hidden": "true" }), h("span", { id: "trip-light-text" }, "waiting for data")),
      h("div", { class: "rel-meter" },
        h("label", { for: "rel-meter", class: "figure-label" }, "Reliability"),
        h("meter", { id: "rel-meter", min: "0", max: "100", low: "50", high: "80", optimum: "100", value: "0" }),
        h("span", { class: "rel-value" }, h("span", { "data-field": "reliability" }, dash), " %"))),
    h("section", { class: "d-figures", "aria-label": "Energy" },
      big("normative", "Offline estimate", "kWh",
        h("div", { class: "figure-sub" }, "to go ", h("span", { "data-field": "to-go" }, dash), " km")),
      big("projected", "Online projection", "kWh",
        h("div", { class: "figure-sub" }, "done ", h("span", { "data-field": "done" }, dash), " km",
          h("span", { class: "sep" }, " · "), "deviation ", h("span", { "data-field": "deviation" }, dash), " %")),
      big("measured", "Used so far", "kWh",
        h("div", { class: "figure-sub" }, "estimated ", h("span", { "data-field": "estimated" }, dash), " kWh")),
      big("soc", "Battery", "%",
        h("div", { class: "figure-sub" }, "speed ", h("span", { "data-field": "speed" }, dash), " km/h"))),
    h("section", { class: "d-chart panel-dark", "aria-labelledby": "chart-h" },
      h("div", { class: "chart-head" }, h("h2", { id: "chart-h" }, "Energy over distance"),
        legend([["projected", "#60a5fa"], ["normative", "#9ca3af", true], ["measured", "#f9fafb"], ["estimated", "#fb923c"], ["90 % band", "rgba(96,165,250,0.5)"]])),
      h("div", { class: "chart-host", id: "energy-chart", "data-points": "0", role: "img", "aria-label": "Chart of projected, normative, measured and estimated energy over distance" })),
    h("section", { class: "d-map panel-dark", "aria-labelledby": "dmap-h" },
      h("h2", { id: "dmap-h", class: "sr-only" }, "Position"),
      h("div", { class: "map-host", id: "driver-map", role: "region", "aria-label": "Live position on the route map" })),
    h("section", { class: "d-speed panel-dark", "aria-labelledby": "speed-h" },
      h("h2", { id: "speed-h" }, "Speed (last 5 min)"),
      h("div", { class: "chart-host", id: "speed-chart", role: "img", "aria-label": "Speed trace" })),
    h("section", { class: "d-checks panel-dark", "aria-labelledby": "checks-h" },
      h("h2", { id: "checks-h" }, "System checks"), lights));
  main.append(root);

  // --- charts
  const energy = makeChart(el("energy-chart"), {
    dark: true, xLabel: "distance [km]", yLabel: "energy [kWh]", yMin: 0,
    xRange: (min, max) => [0, Math.max(max, tripLength() ? tripLength() / 1000 : max, 0.1)],
    series: [
      line("low", "rgba(96,165,250,0.0)", { width: 0 }),
      line("high", "rgba(96,165,250,0.0)", { width: 0 }),
      line("projected", "#60a5fa", { width: 3 }),
      line("normative", "#9ca3af", { dash: [8, 6] }),
      line("measured", "#f9fafb", { width: 3 }),
      line("estimated", "#fb923c"),
    ],
    bands: [{ series: [2, 1], fill: "rgba(96,165,250,0.22)" }],
  });
  const speed = makeChart(el("speed-chart"), {
    dark: true, xLabel: "minutes ago", yLabel: "km/h", yMin: 0, ySpace: 18,
    series: [line("speed", "#2dd4bf", { width: 2, fill: "rgba(45,212,191,0.12)" })],
  });

  // --- map
  const { map, destroy: destroyMap } = makeMap(el("driver-map"), { dark: true });
  let marker = null;

  function drawChart() {
    const s = st.series;
    const x = s.d.map((d) => d / 1000);
    energy.set([x, s.lo, s.hi, s.proj, s.norm, s.meas, s.est]);
    const host = el("energy-chart");
    host.dataset.points = String(x.length);
    host.dataset.trip = st.trip || "";
    host.dataset.from = s.d.length ? String(s.d[0]) : ""; // [m], for the tests
    host.dataset.to = s.d.length ? String(s.d[s.d.length - 1]) : "";
    const band = s.lo.some(isNum);
    const li = root.querySelector(".d-chart .legend li:last-child");
    if (li) li.hidden = !band;
  }
  function drawSpeed() {
    const now = st.speed.t.length ? st.speed.t[st.speed.t.length - 1] : 0;
    const keep = st.speed.t.findIndex((t) => t >= now - SPEED_WINDOW_S);
    if (keep > 0) { st.speed.t.splice(0, keep); st.speed.v.splice(0, keep); }
    speed.set([st.speed.t.map((t) => (t - now) / 60), st.speed.v.map((v) => v * 3.6)]);
    el("speed-chart").dataset.points = String(st.speed.t.length);
  }

  function clearSeries() {
    for (const k of Object.keys(st.series)) st.series[k] = [];
  }

  function resetTrip(trip) {
    st.trip = trip;
    clearSeries();
    st.history = null;
    st.length = null;
    st.ended = null;
  }

  const lastOf = (a) => (a.length ? a[a.length - 1] : null);

  // Add one prediction to the chart. Predictions come from three places (the trace, the
  // stream, the poll), so late and repeated ones are dropped by their sample time; a newer
  // one of another trip starts that trip's chart (an older one is a late event of a trip
  // already left and is ignored). Returns whether it was added.
  function addPoint(p) {
    if (!isNum(p.distance) || !isNum(p.time)) return false;
    const s = st.series;
    const lastT = lastOf(s.t);
    if (p.trip !== st.trip) {
      if (st.trip && lastT !== null && p.time <= lastT) return false;
      resetTrip(p.trip);
    } else if (lastT !== null) {
      if (p.time <= lastT) return false;
      if (p.distance < lastOf(s.d) - REANCHOR_M) clearSeries(); // re-anchored
      else if (p.distance < lastOf(s.d)) return false;
    }
    s.t.push(p.time); s.d.push(p.distance); s.proj.push(p.projected_kwh); s.norm.push(p.normative_kwh);
    s.meas.push(p.measured_kwh); s.est.push(p.estimated_kwh);
    s.lo.push(isNum(p.projected_low_kwh) ? p.projected_low_kwh : null);
    s.hi.push(isNum(p.projected_high_kwh) ? p.projected_high_kwh : null);
    if (isNum(p.progress) && p.progress > 0.02) st.length = p.distance / p.progress;
    return true;
  }

  // The route's length: from the trip's progress once it is 2 % along, before that from
  // the route's stored profile (so "to go" and the chart's x axis are right from 0 km).
  function tripLength() { return st.length || st.routeLength; }

  // The running trip's history from the recorder, merged under what is already drawn:
  // its points older than the first drawn one come first. Fetched when the view joins a
  // trip away from its start (opened mid-trip); retried on the next poll if it fails.
  let historyBusy = false;
  let historyFailedAt = -Infinity;
  async function loadHistory() {
    const trip = st.trip;
    if (historyBusy || !trip || st.history === trip || Date.now() - historyFailedAt < 2000) return;
    historyBusy = true;
    try {
      const tr = await get(`/api/vehicles/${encodeURIComponent(vehicleId)}/trace`);
      if (!alive || st.trip !== trip) return;
      st.history = trip; // asked: what the recorder has of this trip (maybe nothing) is in
      if (!tr.trace || tr.trace.trip !== trip) return;
      const kept = { ...st.series }; // the arrays drawn so far (clearSeries makes new ones)
      clearSeries();
      const d = tr.trace.data;
      const firstLive = kept.t.length ? kept.t[0] : Infinity;
      for (let i = 0; i < d.distance.length && d.time[i] < firstLive; i++) {
        addPoint(Object.fromEntries(tr.trace.columns.map((c) => [c, d[c][i]]).concat([["trip", trip]])));
      }
      for (let i = 0; i < kept.t.length; i++) {
        addPoint({
          trip, time: kept.t[i], distance: kept.d[i], projected_kwh: kept.proj[i], normative_kwh: kept.norm[i],
          measured_kwh: kept.meas[i], estimated_kwh: kept.est[i], projected_low_kwh: kept.lo[i], projected_high_kwh: kept.hi[i],
        });
      }
      dirtyChart = true;
    } catch (err) {
      if (!(err && err.name === "AbortError")) historyFailedAt = Date.now(); // tried again soon
    } finally {
      historyBusy = false;
    }
  }

  function setText(field, text) {
    for (const n of root.querySelectorAll(`[data-field="${field}"]`)) n.textContent = text;
  }
  function setRaw(field, v) {
    for (const n of root.querySelectorAll(`[data-field="${field}"]`)) n.dataset.value = isNum(v) ? String(v) : "";
  }

  function renderLights(p, onTrip, stale) {
    lights.replaceChildren(...st.checks.map((c) => {
      const known = onTrip && p && typeof p.checks === "number";
      const ok = known && (p.checks & c.bit) !== 0;
      const state = stale ? "unknown" : known ? (ok ? "ok" : "fail") : "off";
      const word = { ok: "OK", fail: "FAILED", off: "not running", unknown: "no data" }[state];
      return h("li", { class: "light", "data-check": c.name, "data-state": state },
        h("span", { class: "lamp", "aria-hidden": "true" }),
        h("span", { class: "light-text" },
          h("span", { class: "light-label" }, c.label, h("span", { class: "sr-only" }, `: ${word}`),
            state === "fail" ? h("span", { class: "light-badge", "aria-hidden": "true" }, "FAILED") : null),
          h("span", { class: "light-meaning", title: state === "fail" ? `should be: ${c.meaning}` : c.meaning },
            state === "fail" ? (c.failure || `not: ${c.meaning}`) : c.meaning)));
    }));
  }

  function render() {
    const v = st.vehicle;
    if (!v) return;
    const p = st.pred;
    const onTrip = v.state === "on_trip" && p;
    const stale = !!v.stale;
    el("d-route").textContent = v.route_id || dash;
    el("d-trip").textContent = onTrip ? `trip ${p.trip}` : st.ended ? `last trip ${st.ended.trip}: ${kwh(st.ended.measured_kwh)} kWh measured, ${kwh(st.ended.final_projected_kwh)} kWh projected` : "no trip running";
    const light = el("trip-light");
    const ls = stale ? "stale" : onTrip ? "on" : "idle";
    light.dataset.state = ls;
    el("trip-light-text").textContent = stale ? `no data since ${ago(v.last_seen)}` : onTrip ? "on trip — estimating" : "waiting for trip start";
    const val = (k) => (onTrip ? p[k] : null);
    setText("normative", kwh(val("normative_kwh")));
    setRaw("normative", val("normative_kwh"));
    setText("projected", kwh(val("projected_kwh")));
    setRaw("projected", val("projected_kwh"));
    setText("measured", kwh(val("measured_kwh")));
    setRaw("measured", val("measured_kwh"));
    setText("estimated", kwh(val("estimated_kwh")));
    setRaw("estimated", val("estimated_kwh"));
    setText("done", km(val("distance")));
    setRaw("done", val("distance"));
    const toGo = onTrip && tripLength() ? Math.max(0, tripLength() - p.distance) : null;
    setText("to-go", km(toGo));
    setRaw("to-go", toGo);
    setText("deviation", signedPct(val("deviation_pct")));
    setRaw("deviation", val("deviation_pct"));
    setText("reliability", pct(val("reliability")));
    setRaw("reliability", val("reliability"));
    el("rel-meter").value = onTrip && isNum(p.reliability) ? p.reliability : 0;
    setText("soc", pct(v.soc));
    setRaw("soc", v.soc);
    setText("speed", isNum(v.speed) ? (v.speed * 3.6).toFixed(0) : dash);
    setRaw("speed", v.speed);
    root.dataset.stale = stale ? "true" : "false";
    renderLights(p, onTrip, stale);
    // marker
    if (isNum(v.lat) && isNum(v.lon)) {
      const icon = busIcon(v.vehicle_id, stale ? "stale" : onTrip ? "on" : "idle", v.heading);
      if (!marker) {
        marker = L.marker([v.lat, v.lon], { icon, keyboard: false, title: v.vehicle_id }).addTo(map);
        if (!st.routeDrawn) map.setView([v.lat, v.lon], 16);
      } else { marker.setLatLng([v.lat, v.lon]); marker.setIcon(icon); }
      const host = el("driver-map");
      host.dataset.lat = String(v.lat); host.dataset.lon = String(v.lon);
    }
  }

  async function drawRoute(routeId) {
    if (!routeId || st.routeDrawn === routeId) return;
    st.routeDrawn = routeId;
    st.routeLength = null;
    try {
      const [fc, routes] = await Promise.all([
        get(`/api/routes/${encodeURIComponent(routeId)}/geometry`),
        get("/api/routes"),
      ]);
      if (!alive || st.routeDrawn !== routeId) return;
      if (st.routeLayer) st.routeLayer.remove();
      st.routeLayer = drawGeoJSON(map, fc);
      const r = routes.find((x) => x.route_id === routeId);
      const prof = r && r.profiles ? (r.profiles.updated || r.profiles.base || r.profiles.prior) : null;
      if (prof && isNum(prof.length_m) && prof.length_m > 0) { st.routeLength = prof.length_m; dirtyChart = true; }
    } catch (err) { if (!(err && err.name === "AbortError")) st.routeDrawn = null; }
  }

  // A prediction of this bus (from the stream or the poll): the newest is shown.
  function takePrediction(p) {
    if (!alive || p.vehicle_id !== vehicleId) return;
    if (st.pred && p.trip === st.pred.trip && p.time < st.pred.time) return;
    if (st.pred && p.trip !== st.pred.trip && p.time < st.pred.time) return; // a late one of a trip left
    st.pred = p;
    if (st.vehicle) { st.vehicle.state = "on_trip"; st.vehicle.route_id = p.route_id; }
    if (addPoint(p)) dirtyChart = true;
    if (st.history !== st.trip && st.series.d.length && st.series.d[0] > HISTORY_AFTER_M) loadHistory();
  }

  let dirtyChart = false;
  const stops = [];
  let stream = null;
  (async () => {
    try { st.checks = await loadChecks(); } catch { /* retried by the poll */ }
    if (!alive) return; // left before it started: start nothing
    try {
      const tr = await get(`/api/vehicles/${encodeURIComponent(vehicleId)}/trace`);
      if (!alive) return;
      if (tr.trace) {
        resetTrip(tr.trace.trip);
        const d = tr.trace.data;
        for (let i = 0; i < d.distance.length; i++) {
          addPoint(Object.fromEntries(tr.trace.columns.map((c) => [c, d[c][i]]).concat([["trip", tr.trace.trip]])));
        }
        st.history = tr.trace.trip;
        dirtyChart = true;
      }
      for (const [t, , , v] of tr.recent || []) if (isNum(t) && isNum(v)) { st.speed.t.push(t); st.speed.v.push(v); st.lastSpeedT = t; }
    } catch (err) {
      if (!alive) return;
      if (err.status === 404) {
        root.prepend(h("p", { class: "notice", role: "alert" }, `No data from bus ${vehicleId} yet: ${err.message}. The view fills in when it reports.`));
      } /* otherwise the history is fetched again when the first prediction comes */
    }
    stops.push(poll(async () => {
      let v;
      try { v = await get(`/api/vehicles/${encodeURIComponent(vehicleId)}`); } catch (err) { if (err.status === 404) return; throw err; }
      if (!alive) return;
      const notice = root.querySelector(".notice"); if (notice) notice.remove();
      st.vehicle = v;
      if (v.state === "on_trip" && isNum(v.time) && (!st.pred || st.pred.trip !== v.trip || v.time >= st.pred.time)) {
        takePrediction(Object.fromEntries(Object.entries(v)));
      } else if (v.state !== "on_trip") {
        st.pred = null;
      }
      if (isNum(v.sample_time) && isNum(v.speed) && v.sample_time !== st.lastSpeedT) {
        st.lastSpeedT = v.sample_time; st.speed.t.push(v.sample_time); st.speed.v.push(v.speed); drawSpeed();
      }
      drawRoute(v.route_id);
      render();
    }, 1000));
    stream = new LiveStream({ vehicle_id: vehicleId, interval: 0.2 }, {
      prediction: (p) => { takePrediction(p); },
      trip: (t) => {
        if (!alive || t.vehicle_id !== vehicleId) return;
        st.ended = t; st.pred = null; if (st.vehicle) st.vehicle.state = "idle"; render();
      },
    });
  })();
  const timer = setInterval(() => { if (dirtyChart) { dirtyChart = false; drawChart(); render(); } }, 250);

  return () => {
    alive = false;
    aborter.abort();
    delete document.body.dataset.theme;
    clearInterval(timer);
    for (const s of stops) s();
    if (stream) stream.close();
    energy.destroy(); speed.destroy(); destroyMap();
  };
}
