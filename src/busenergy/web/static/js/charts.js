// uPlot charts that follow their container's size; legends are our own HTML (accessible).
/* global uPlot */
import { h } from "./format.js";

export const COLORS = {
  projected: "#0b5cad",
  band: "rgba(11, 92, 173, 0.16)",
  normative: "#6b7280",
  measured: "#111827",
  estimated: "#c2410c",
  used: "#111827",
  reference: "#6b7280",
  base: "#0b5cad",
  updated: "#c2410c",
  speed: "#0f766e",
};

export function legend(items) {
  return h("ul", { class: "legend" },
    items.map(([label, color, dashed]) => h("li", {},
      h("span", { class: `swatch${dashed ? " dashed" : ""}`, style: `--c:${color}`, "aria-hidden": "true" }),
      label)));
}

// A chart in `host` (a sized block element). series: uPlot series specs after x.
export function makeChart(host, { series, xLabel, yLabel, xRange, yMin, bands, dark, height, ySpace }) {
  const axisColor = dark ? "#d1d5db" : "#374151";
  const gridColor = dark ? "rgba(255,255,255,0.12)" : "rgba(0,0,0,0.08)";
  const axis = (label, space) => ({
    label, stroke: axisColor, labelSize: 22, size: 48, ...(space ? { space } : {}),
    grid: { stroke: gridColor, width: 1 }, ticks: { stroke: gridColor, width: 1 },
    font: "13px system-ui, sans-serif", labelFont: "13px system-ui, sans-serif",
  });
  const size = () => ({
    width: Math.max(200, host.clientWidth),
    height: height || Math.max(140, host.clientHeight),
  });
  const opts = {
    ...size(),
    legend: { show: false },
    cursor: { drag: { x: false, y: false }, points: { show: false } },
    scales: {
      x: { time: false, ...(xRange ? { range: (u, min, max) => xRange(min, max) } : {}) },
      y: { range: (u, min, max) => {
        const lo = Math.min(yMin ?? min, min), hi = Math.max(max, lo + 1e-6);
        const pad = (hi - lo) * 0.06 || 0.5;
        return [yMin !== undefined ? Math.min(yMin, lo) : lo - pad, hi + pad];
      } },
    },
    axes: [axis(xLabel), axis(yLabel, ySpace)],
    series: [{}, ...series],
    bands: bands || [],
  };
  const data = [[], ...series.map(() => [])];
  const plot = new uPlot(opts, data, host);
  const ro = new ResizeObserver(() => plot.setSize(size()));
  ro.observe(host);
  return {
    plot,
    set(d) { plot.setData(d); },
    destroy() { ro.disconnect(); plot.destroy(); },
  };
}

export const line = (label, color, extra = {}) => ({ label, stroke: color, width: 2, spanGaps: true, points: { show: false }, ...extra });
