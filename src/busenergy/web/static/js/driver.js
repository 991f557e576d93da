// Driver view (SYSTEM.md 11): one bus, full screen, readable at arm's length on a tablet.
import { getJSON, LiveStream, poll } from "./api.js";
import { loadChecks } from "./checks.js";
import { makeChart, line, legend } from "./charts.js";
import { makeMap, drawGeoJSON, busIcon } from "./map.js";
import { h, kwh, km, pct, signedPct, ago, isNum, dash } from "./format.js";

const SPEED_WINDOW_S = 300;

export function driverView(main, vehicleId) {
  document.body.dataset.theme = "dark";
  const st = {
    vehicle: null, pred: null, checks: [], trip: null, length: null,
    series: { d: [], proj: [], norm: [], meas: [], est: [], lo: [], hi: [] },
    speed: { t: [], v: [] }, lastSpeedT: null, routeDrawn: null, ended: null,
  };

  const el = (id) => main.querySelector(`#${id}`);
  const big = (id, label, unit, sub) => h("div", { class: "figure", id },
    h("div", { class: "figure-label" }, label),
    h("div", { class: "figure-value" }, h("span", { class: "v", "data-field": id }, dash), h("span", { class: "unit" }, unit)),
    sub);
  const lights = h("ul", { class: "lights", id: "check-lights", "aria-label": "System checks", tabindex: "0" });

  main.append(h("div", { class: "driver", "data-vehicle": vehicleId },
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
      h("h2", { id: "checks-h" }, "System checks"), lights)));

  // --- charts
  const energy = makeChart(el("energy-chart"), {
    dark: true, xLabel: "distance [km]", yLabel: "energy [kWh]", yMin: 0,
    xRange: (min, max) => [0, Math.max(max, st.length ? st.length / 1000 : max, 0.1)],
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
    el("energy-chart").dataset.points = String(x.length);
    el("energy-chart").dataset.trip = st.trip || "";
    const band = s.lo.some(isNum);
    const li = main.querySelector(".d-chart .legend li:last-child");
    if (li) li.hidden = !band;
  }
  function drawSpeed() {
    const now = st.speed.t.length ? st.speed.t[st.speed.t.length - 1] : 0;
    const keep = st.speed.t.findIndex((t) => t >= now - SPEED_WINDOW_S);
    if (keep > 0) { st.speed.t.splice(0, keep); st.speed.v.splice(0, keep); }
    speed.set([st.speed.t.map((t) => (t - now) / 60), st.speed.v.map((v) => v * 3.6)]);
    el("speed-chart").dataset.points = String(st.speed.t.length);
  }

  function resetTrip(trip) {
    st.trip = trip;
    for (const k of Object.keys(st.series)) st.series[k] = [];
    st.ended = null;
  }

  function addPoint(p) {
    if (p.trip !== st.trip) resetTrip(p.trip);
    const s = st.series;
    const n = s.d.length;
    if (n && p.distance < s.d[n - 1]) return; // older than what is drawn
    s.d.push(p.distance); s.proj.push(p.projected_kwh); s.norm.push(p.normative_kwh);
    s.meas.push(p.measured_kwh); s.est.push(p.estimated_kwh);
    s.lo.push(isNum(p.projected_low_kwh) ? p.projected_low_kwh : null);
    s.hi.push(isNum(p.projected_high_kwh) ? p.projected_high_kwh : null);
    if (isNum(p.progress) && p.progress > 0.02) st.length = p.distance / p.progress;
  }

  function setText(field, text) {
    for (const n of main.querySelectorAll(`[data-field="${field}"]`)) n.textContent = text;
  }
  function setRaw(field, v) {
    for (const n of main.querySelectorAll(`[data-field="${field}"]`)) n.dataset.value = isNum(v) ? String(v) : "";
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
          h("span", { class: "light-label" }, c.label, h("span", { class: "sr-only" }, `: ${word}`)),
          h("span", { class: "light-meaning" }, state === "fail" ? `FAILED: ${c.meaning}` : c.meaning)));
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
    const toGo = onTrip && st.length ? Math.max(0, st.length - p.distance) : null;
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
    main.querySelector(".driver").dataset.stale = stale ? "true" : "false";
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
    try {
      const fc = await getJSON(`/api/routes/${encodeURIComponent(routeId)}/geometry`);
      if (st.routeLayer) st.routeLayer.remove();
      st.routeLayer = drawGeoJSON(map, fc);
    } catch { st.routeDrawn = null; }
  }

  function takePrediction(p) {
    if (st.pred && p.trip === st.pred.trip && p.time < st.pred.time) return;
    st.pred = p;
    if (st.vehicle) { st.vehicle.state = "on_trip"; st.vehicle.route_id = p.route_id; }
    addPoint(p);
    dirtyChart = true;
  }

  let dirtyChart = false;
  const stops = [];
  let stream = null;
  (async () => {
    try { st.checks = await loadChecks(); } catch { /* retried by the poll */ }
    try {
      const tr = await getJSON(`/api/vehicles/${encodeURIComponent(vehicleId)}/trace`);
      if (tr.trace) {
        resetTrip(tr.trace.trip);
        const d = tr.trace.data;
        for (let i = 0; i < d.distance.length; i++) {
          addPoint(Object.fromEntries(tr.trace.columns.map((c) => [c, d[c][i]]).concat([["trip", tr.trace.trip]])));
        }
        dirtyChart = true;
      }
      for (const [t, , , v] of tr.recent || []) if (isNum(t) && isNum(v)) { st.speed.t.push(t); st.speed.v.push(v); st.lastSpeedT = t; }
    } catch (err) {
      if (err.status === 404) {
        main.querySelector(".driver").prepend(h("p", { class: "notice", role: "alert" }, `No data from bus ${vehicleId} yet: ${err.message}. The view fills in when it reports.`));
      }
    }
    stops.push(poll(async () => {
      let v;
      try { v = await getJSON(`/api/vehicles/${encodeURIComponent(vehicleId)}`); } catch (err) { if (err.status === 404) return; throw err; }
      const notice = main.querySelector(".notice"); if (notice) notice.remove();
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
      trip: (t) => { st.ended = t; st.pred = null; if (st.vehicle) st.vehicle.state = "idle"; render(); },
    });
  })();
  const timer = setInterval(() => { if (dirtyChart) { dirtyChart = false; drawChart(); render(); } }, 250);

  return () => {
    delete document.body.dataset.theme;
    clearInterval(timer);
    for (const s of stops) s();
    if (stream) stream.close();
    energy.destroy(); speed.destroy(); destroyMap();
  };
}
