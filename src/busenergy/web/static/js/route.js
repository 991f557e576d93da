// Route view: base and updated reference profiles, trip count and age, past trips' errors,
// and the route on the map. #/routes lists the routes.
import { getJSON, LiveStream, setConnection } from "./api.js";
import { makeChart, line, legend, COLORS } from "./charts.js";
import { makeMap, drawGeoJSON, drawEnergyMap } from "./map.js";
import { h, kwh, km, age, clock, signedPct, fix, dash, isNum } from "./format.js";

export function routesView(main) {
  const list = h("tbody");
  main.append(h("section", { class: "panel", "aria-labelledby": "routes-h" },
    h("h1", { id: "routes-h" }, "Routes"),
    h("div", { class: "table-wrap", tabindex: "0", role: "region", "aria-label": "Routes" },
      h("table", { class: "data-table" },
        h("thead", {}, h("tr", {}, ["Route", "Name", "Base profile", "Updated profile", "Trips stored", "Buses now"].map((t) => h("th", { scope: "col" }, t)))),
        list))));
  const prof = (p) => (p ? `${p.trip_count} trips, ${age(p.age_s)} old` : "none yet");
  getJSON("/api/routes").then((routes) => {
    setConnection("live");
    list.replaceChildren(...routes.map((r) => h("tr", {},
      h("th", { scope: "row" }, h("a", { href: `#/route/${encodeURIComponent(r.route_id)}` }, r.route_id)),
      h("td", {}, r.name), h("td", {}, prof(r.profiles.base)), h("td", {}, prof(r.profiles.updated)),
      h("td", { class: "num" }, r.trips), h("td", {}, r.vehicles.join(", ") || dash))));
  }).catch((e) => list.replaceChildren(h("tr", {}, h("td", { colspan: 6 }, `Cannot load the routes: ${e.message}`))));
}

export function routeView(main, routeId) {
  const charts = [];
  const head = h("div", { class: "panel-head" }, h("h1", {}, `Route ${routeId}`), h("p", { class: "muted", id: "route-name" }));
  const meta = h("dl", { class: "tiles", id: "route-meta", "aria-label": "Route facts" });
  const chartHost = (id, label) => h("div", { class: "chart-host small-chart", id, role: "img", "aria-label": label });
  const tripsBody = h("tbody");
  const mapHost = h("div", { class: "route-map", id: "route-map", role: "region", "aria-label": `Map of route ${routeId}` });
  const geoNote = h("p", { class: "small muted", id: "geo-note" });
  main.append(h("div", { class: "route-view" },
    h("section", { class: "panel" }, head, meta),
    h("section", { class: "panel profiles", "aria-labelledby": "prof-h" },
      h("div", { class: "chart-head" }, h("h2", { id: "prof-h" }, "Reference profiles over distance"),
        legend([["base", COLORS.base], ["updated", COLORS.updated]])),
      h("div", { class: "profile-grid" },
        h("figure", {}, h("figcaption", {}, "RCI [m/s²] (binned mean)"), chartHost("chart-rci", "RCI over distance, base and updated")),
        h("figure", {}, h("figcaption", {}, "Auxiliary power [kW]"), chartHost("chart-aux", "Auxiliary power over distance, base and updated")),
        h("figure", {}, h("figcaption", {}, "Time since trip start [min]"), chartHost("chart-time", "Time over distance, base and updated")))),
    h("div", { class: "route-bottom" },
      h("section", { class: "panel", "aria-labelledby": "past-h" },
        h("h2", { id: "past-h" }, "Past trips: errors against the measured energy"),
        h("div", { class: "table-wrap", tabindex: "0", role: "region", "aria-label": "Past trips" },
          h("table", { class: "data-table", id: "trips-table" },
            h("thead", {}, h("tr", {}, ["Trip", "Bus", "Start (UTC)", "Profile", "Status", "Measured kWh", "Offline", "At 50 %", "At 90 %", "Final"].map((t) => h("th", { scope: "col" }, t)))),
            tripsBody)),
        h("p", { class: "small muted" }, "Errors in % of the measured energy. Offline: the normative estimate. At 50 % / 90 %: the projection made when the bus had driven that share of the route (recorded for trips of this service run). Final: the last projection.")),
      h("section", { class: "panel", "aria-labelledby": "rmap-h" }, h("h2", { id: "rmap-h" }, "Route"), mapHost, geoNote))));

  const { map, destroy: destroyMap } = makeMap(mapHost);
  const errCls = (v) => (!isNum(v) ? "" : Math.abs(v) > 10 ? "bad" : Math.abs(v) > 5 ? "warn" : "ok");
  const errCell = (v) => h("td", { class: `num ${errCls(v)}` }, signedPct(v));

  function profileSeries(p, key, scale = 1) {
    if (!p) return [[], []];
    return [p.data.distance_m.map((d) => d / 1000), p.data[key].map((v) => (isNum(v) ? v * scale : null))];
  }
  // base and updated on one x grid: uPlot needs one x array, so we join them by distance
  function joined(base, upd, key, scale) {
    const [bx, by] = profileSeries(base, key, scale);
    const [ux, uy] = profileSeries(upd, key, scale);
    const xs = [...new Set([...bx, ...ux])].sort((a, b) => a - b);
    const at = (x, y) => { const m = new Map(x.map((v, i) => [v, y[i]])); return xs.map((v) => (m.has(v) ? m.get(v) : null)); };
    return [xs, at(bx, by), at(ux, uy)];
  }

  let alive = true; // false once the view is left: late answers are dropped
  async function load() {
    const r = await getJSON(`/api/routes/${encodeURIComponent(routeId)}?points=240`);
    if (!alive) return;
    main.querySelector("#route-name").textContent = r.name;
    const b = r.profiles.base, u = r.profiles.updated;
    const length = b ? b.length_m : u ? u.length_m : null;
    const tiles = [
      ["Length", `${km(length)} km`],
      ["Unladen mass", `${fix(r.unladen_mass_kg / 1000, 1)} t`],
      ["Normative (base)", b ? `${kwh(b.normative_kwh)} kWh` : dash],
      ["Base profile", b ? `${b.trip_count} trips · ${age(b.age_s)} old` : "none"],
      ["Updated profile", u ? `${u.trip_count} trips · ${age(u.age_s)} old` : "none yet"],
      ["Trips stored", r.trips.length],
      ["Buses on route", r.vehicles.length ? r.vehicles.join(", ") : "none"],
    ];
    meta.replaceChildren(...tiles.map(([k, v]) => h("div", { class: "tile" }, h("dt", {}, k), h("dd", {}, v))));
    for (const c of charts) c.destroy();
    charts.length = 0;
    const mk = (id, key, scale, yLabel) => {
      const c = makeChart(main.querySelector(`#${id}`), { xLabel: "distance [km]", yLabel, series: [line("base", COLORS.base, { width: 1.5 }), line("updated", COLORS.updated, { width: 1.5 })] });
      c.set(joined(b, u, key, scale));
      charts.push(c);
    };
    mk("chart-rci", "rci_m_s2", 1, "m/s²");
    mk("chart-aux", "aux_power_w", 1 / 1000, "kW");
    mk("chart-time", "time_s", 1 / 60, "min");
    const trips = [...r.trips].sort((x, y) => (y.start_time || 0) - (x.start_time || 0));
    tripsBody.replaceChildren(...(trips.length ? trips.map((t) => h("tr", {},
      h("th", { scope: "row", class: "nowrap" }, h("a", { href: `#/trip/${encodeURIComponent(t.trip)}` }, t.trip)),
      h("td", {}, t.vehicle_id), h("td", { class: "small nowrap", title: clock(t.start_time) }, clock(t.start_time).slice(11, 19)), h("td", {}, t.profile),
      h("td", {}, t.status), h("td", { class: "num" }, kwh(t.measured_kwh)),
      errCell(t.offline_error_pct), errCell(t.forecast_50_error_pct), errCell(t.forecast_90_error_pct), errCell(t.final_error_pct)))
      : [h("tr", {}, h("td", { colspan: 10, class: "muted empty" }, "No trip of this route is stored yet."))]));
  }
  async function loadMap() {
    const fc = await getJSON(`/api/routes/${encodeURIComponent(routeId)}/geometry`);
    if (!alive) return;
    if (st.layer) st.layer.remove();
    st.layer = drawGeoJSON(map, fc, { fit: !st.layer });
    geoNote.textContent = fc.properties.source === "builtin"
      ? "Route line and stops from the built-in route geometry; start (green) and stop (red) zones from the routes file."
      : "The routes file has only the start (green) and stop (red) zones: the dashed lines are the tracks buses drove on this route during this service run.";
    try {
      const em = await getJSON(`/api/routes/${encodeURIComponent(routeId)}/energy-map`);
      if (!alive) return;
      if (st.energy) st.energy.remove();
      st.energy = drawEnergyMap(map, em);
      if (st.energy) geoNote.textContent += ` Coloured line: reference energy per ${em.features[0].properties.length_m.toFixed(0)} m segment, green ${Math.min(...em.features.map((f) => f.properties.total_kwh_per_km)).toFixed(2)} to red ${Math.max(...em.features.map((f) => f.properties.total_kwh_per_km)).toFixed(2)} kWh/km.`;
    } catch { /* no profile yet: no energy map */ }
  }
  const st = { layer: null, energy: null };
  load().catch((e) => head.append(h("p", { class: "notice", role: "alert" }, `Cannot load route ${routeId}: ${e.message}`)));
  loadMap().catch(() => {});
  // a trip of this route that ends changes the errors, the trip count, maybe the profile
  const stream = new LiveStream({ kind: "trip", route_id: routeId, snapshot: false }, {
    trip: () => { load().catch(() => {}); loadMap().catch(() => {}); },
  });
  return () => { alive = false; stream.close(); for (const c of charts) c.destroy(); destroyMap(); };
}
