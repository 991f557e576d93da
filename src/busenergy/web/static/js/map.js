// Leaflet maps on a plain background: no tile server, only our GeoJSON.
/* global L */

const STYLES = {
  route: { color: "#0b5cad", weight: 5, opacity: 0.85 },
  track: { color: "#64748b", weight: 3, opacity: 0.7, dashArray: "4 6" },
  start_zone: { color: "#15803d", weight: 2, fillOpacity: 0.25 },
  stop_zone: { color: "#b91c1c", weight: 2, fillOpacity: 0.25 },
};

export function makeMap(host, { dark = false } = {}) {
  host.classList.add("map", dark ? "map-dark" : "map-light");
  const map = L.map(host, {
    zoomControl: true, attributionControl: true, preferCanvas: false,
    zoomSnap: 0.25, minZoom: 3, maxZoom: 20,
  });
  map.attributionControl.setPrefix("Leaflet · no tiles: route geometry only");
  map.setView([51.44, 5.47], 13);
  const ro = new ResizeObserver(() => map.invalidateSize());
  ro.observe(host);
  return { map, destroy() { ro.disconnect(); map.removed = true; map.remove(); } };
}

// Label rows for markers [{ key, lat, lon, label }]: a label goes to the first row (0: beside
// the pin, 1: above, 2: below, 3: higher) where it overlaps no other label (nor, beside the
// pin, another pin).
export function labelRows(map, items) {
  const rows = [];
  const out = new Map();
  const placed = items.map((it) => {
    const p = map.latLngToContainerPoint([it.lat, it.lon]);
    return { key: it.key, x0: p.x + 15, x1: p.x + 15 + 8 * String(it.label).length + 12, y: p.y };
  }).sort((a, b) => a.x0 - b.x0);
  const pinHides = (it) => placed.some((o) => o !== it && Math.abs(o.y - it.y) < 22 && o.x0 - 15 + 13 > it.x0 && o.x0 - 15 - 13 < it.x1);
  for (const it of placed) {
    let r = pinHides(it) ? 1 : 0; // beside the pin only when no other pin covers the label
    while (r < 3 && rows[r] && rows[r].some((o) => o.x1 > it.x0 && Math.abs(o.y - it.y) < 22)) r += 1;
    (rows[r] = rows[r] || []).push(it);
    out.set(it.key, r);
  }
  return out;
}

// Draw a FeatureCollection (nothing on a map already removed: its view was left while
// the GeoJSON was on its way).
export function drawGeoJSON(map, fc, { fit = true } = {}) {
  if (map.removed) return null;
  const layer = L.geoJSON(fc, {
    style: (f) => STYLES[f.properties.kind] || STYLES.route,
    pointToLayer: (f, latlng) => L.circleMarker(latlng, {
      radius: 5, color: "#0b5cad", weight: 2, fillColor: "#fff", fillOpacity: 1,
    }).bindTooltip(f.properties.name || "stop"),
  }).addTo(map);
  if (fit) {
    const b = layer.getBounds();
    if (b.isValid()) map.fitBounds(b, { padding: [24, 24], maxZoom: 17 });
  }
  return layer;
}

// A bus marker: a heading arrow with the bus id, coloured by state; `row` moves the id
// label up or down (see labelRows) so that buses close together keep readable labels.
export function busIcon(label, state, heading, row = 0) {
  const rot = Number.isFinite(heading) ? heading : 0;
  const html = `<div class="bus-pin bus-${state} row-${row}"><svg viewBox="0 0 24 24" width="26" height="26" style="transform:rotate(${rot}deg)" aria-hidden="true"><circle cx="12" cy="12" r="10"/><path d="M12 4l5 12-5-3-5 3z"/></svg><span>${label}</span></div>`;
  return L.divIcon({ html, className: "bus-icon", iconSize: [26, 26], iconAnchor: [13, 13] });
}

// The energy map (GET /api/routes/{id}/energy-map): each segment coloured by its kWh/km,
// green (lowest of the route) to red (highest), with its figures as a tooltip.
export function drawEnergyMap(map, fc) {
  if (map.removed || !fc.features.length) return null;
  const vals = fc.features.map((f) => f.properties.total_kwh_per_km);
  const lo = Math.min(...vals);
  const span = Math.max(...vals) - lo || 1;
  const colour = (v) => `hsl(${Math.round(120 * (1 - (v - lo) / span))}, 75%, 40%)`;
  return L.geoJSON(fc, {
    style: (f) => ({ color: colour(f.properties.total_kwh_per_km), weight: 7, opacity: 0.9 }),
    onEachFeature: (f, layer) => {
      const p = f.properties;
      layer.bindTooltip(`${(p.start_distance_m / 1000).toFixed(1)}-${(p.end_distance_m / 1000).toFixed(1)} km: `
        + `${p.total_kwh_per_km.toFixed(2)} kWh/km (drive ${p.drive_kwh_per_km.toFixed(2)}, aux ${p.aux_kwh_per_km.toFixed(2)})`);
    },
  }).addTo(map);
}
