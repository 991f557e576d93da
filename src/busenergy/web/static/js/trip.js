// Trip view: a finished trip replayed — its prediction over distance against the energy it
// used, from the stored trip (and, for trips of this service run, the recorded predictions).
import { getJSON, setConnection } from "./api.js";
import { makeChart, line, legend, COLORS } from "./charts.js";
import { makeMap, drawGeoJSON } from "./map.js";
import { h, kwh, km, clock, duration, signedPct, fix, dash, isNum } from "./format.js";

export function tripView(main, tripId) {
  const head = h("div", { class: "panel-head" }, h("h1", {}, "Trip ", h("span", { class: "mono" }, tripId)), h("p", { class: "muted", id: "trip-sub" }));
  const facts = h("dl", { class: "tiles", id: "trip-facts", "aria-label": "Trip facts" });
  const chartHost = h("div", { class: "chart-host trip-chart", id: "trip-chart", role: "img", "aria-label": "Prediction over distance against the energy used" });
  const note = h("p", { class: "small muted", id: "trip-note" });
  const mapHost = h("div", { class: "route-map", id: "trip-map", role: "region", "aria-label": "Map of the trip" });
  main.append(h("div", { class: "trip-view" },
    h("section", { class: "panel" }, head, facts),
    h("div", { class: "trip-main" },
      h("section", { class: "panel", "aria-labelledby": "tchart-h" },
        h("div", { class: "chart-head" }, h("h2", { id: "tchart-h" }, "Prediction over distance"),
          legend([["projected", COLORS.projected], ["normative", COLORS.normative, true], ["measured", COLORS.measured], ["estimated", COLORS.estimated], ["used (trip profile)", "#15803d"], ["reference at unladen mass", "#a855f7", true]])),
        chartHost, note),
      h("section", { class: "panel", "aria-labelledby": "tmap-h" }, h("h2", { id: "tmap-h" }, "Where it ran"), mapHost))));

  const { map, destroy: destroyMap } = makeMap(mapHost);
  let chart = null;
  let alive = true; // false once the view is left: a late answer draws nothing

  (async () => {
    let r;
    try { r = await getJSON(`/api/trips/${encodeURIComponent(tripId)}/replay`); } catch (e) {
      if (!alive) return;
      head.append(h("p", { class: "notice", role: "alert" }, `Cannot load trip ${tripId}: ${e.message}`));
      return;
    }
    if (!alive) return;
    setConnection("live");
    const s = r.summary || (r.trace && r.trace.summary) || {};
    main.querySelector("#trip-sub").replaceChildren(
      "Bus ", h("a", { href: `#/vehicle/${encodeURIComponent(s.vehicle_id || "")}` }, s.vehicle_id || dash),
      " on route ", h("a", { href: `#/route/${encodeURIComponent(r.route_id)}` }, r.route_id));
    const err = (x) => (isNum(x) && isNum(s.measured_kwh) && s.measured_kwh ? signedPct((x - s.measured_kwh) / s.measured_kwh * 100) : dash);
    const tiles = [
      ["Status", s.status || (r.summary ? dash : "running")],
      ["Start", isNum(s.start_time) ? h("span", { class: "nowrap" }, clock(s.start_time).slice(11, 19),
        h("span", { class: "muted tile-sub" }, `${clock(s.start_time).slice(0, 10)} UTC`)) : dash],
      ["Duration", isNum(s.end_time) && isNum(s.start_time) ? duration(s.end_time - s.start_time) : dash],
      ["Distance", `${km(s.distance_m)} km`],
      ["Measured", `${kwh(s.measured_kwh)} kWh`],
      ["Normative", `${kwh(s.normative_kwh)} kWh (${err(s.normative_kwh)} %)`],
      ["Final projection", `${kwh(s.final_projected_kwh)} kWh (${err(s.final_projected_kwh)} %)`],
      ["Mass estimate", isNum(s.mass_kg) ? `${fix(s.mass_kg / 1000, 1)} t` : dash],
      ["Aux gain", fix(s.aux_gain, 2)],
      ["Profile used", s.profile || dash],
    ];
    if (s.flags) tiles.push(["Flags", s.flags]);
    facts.replaceChildren(...tiles.map(([k, v]) => h("div", { class: "tile" }, h("dt", {}, k), h("dd", {}, v))));

    // one x grid (km) for all series: the recorded trace's distances, then the profile's
    const xs = new Map();
    const put = (d, idx, v) => { const k = Math.round(d); if (!xs.has(k)) xs.set(k, new Array(6).fill(null)); xs.get(k)[idx] = v; };
    const tr = r.trace;
    if (tr) {
      const d = tr.data;
      d.distance.forEach((x, i) => { put(x, 0, d.projected_kwh[i]); put(x, 1, d.normative_kwh[i]); put(x, 2, d.measured_kwh[i]); put(x, 3, d.estimated_kwh[i]); });
    } else if (isNum(s.normative_kwh) && isNum(s.distance_m)) {
      put(0, 1, s.normative_kwh); put(s.distance_m, 1, s.normative_kwh);
      if (isNum(s.final_projected_kwh)) put(s.distance_m, 0, s.final_projected_kwh);
    }
    if (r.used) r.used.distance_m.forEach((x, i) => put(x, 4, r.used.used_kwh[i]));
    if (r.reference) r.reference.distance_m.forEach((x, i) => put(x, 5, r.reference.normative_kwh[i]));
    const keys = [...xs.keys()].sort((a, b) => a - b);
    const data = [keys.map((k) => k / 1000), ...[0, 1, 2, 3, 4, 5].map((j) => keys.map((k) => xs.get(k)[j]))];
    chart = makeChart(chartHost, {
      xLabel: "distance [km]", yLabel: "energy [kWh]", yMin: 0,
      series: [
        line("projected", COLORS.projected, { width: 2.5 }),
        line("normative", COLORS.normative, { dash: [8, 6] }),
        line("measured", COLORS.measured, { width: 2.5 }),
        line("estimated", COLORS.estimated),
        line("used (trip profile)", "#15803d", { width: 2 }),
        line("reference", "#a855f7", { dash: [3, 4] }),
      ],
    });
    chart.set(data);
    chartHost.dataset.points = String(keys.length);
    note.textContent = (tr
      ? `Projected, measured and estimated energy as predicted live (${tr.data.distance.length} points recorded by this service run). `
      : "This trip ran before the service started: the store keeps its trip profile and summary, not its live predictions, so only the normative and the final projection are drawn. ")
      + (r.used ? `Used: the trip profile's drive-train energy (RCI at the estimated ${fix(r.used.mass_kg / 1000, 1)} t) plus auxiliaries, over distance. ` : "")
      + (r.reference ? `Reference: the route's current ${r.reference.kind} profile at the unladen mass.` : "");

    if (tr && tr.track.length > 1) {
      const coords = tr.track.filter((p) => isNum(p[1]) && isNum(p[2])).map((p) => [p[2], p[1]]);
      drawGeoJSON(map, { type: "FeatureCollection", features: [{ type: "Feature", properties: { kind: "route" }, geometry: { type: "LineString", coordinates: coords } }] });
      try { drawGeoJSON(map, await getJSON(`/api/routes/${encodeURIComponent(r.route_id)}/geometry`), { fit: false }); } catch { /* none */ }
    } else {
      try { drawGeoJSON(map, await getJSON(`/api/routes/${encodeURIComponent(r.route_id)}/geometry`)); } catch { /* none */ }
    }
  })();
  return () => { alive = false; if (chart) chart.destroy(); destroyMap(); };
}
