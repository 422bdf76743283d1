// Line charts in SVG, drawn by hand: force traces, TCP height, training curves (with a ±s.e. band).
// Drawn at the container's pixel width and redrawn when it changes (a tablet turned round).

import { fill, h, svg } from "./dom.js";

const H = 240; // fixed pixel height; the width follows the container (text stays at its size)
const PAD = { left: 56, right: 14, top: 12, bottom: 36 };

/** Round numbers for axis ticks between lo and hi. */
function ticks(lo, hi, count = 5) {
  const span = hi - lo || 1;
  const raw = span / count;
  const magnitude = 10 ** Math.floor(Math.log10(raw));
  const step = [1, 2, 2.5, 5, 10].map((m) => m * magnitude).find((s) => s >= raw) || raw;
  const out = [];
  for (let v = Math.ceil(lo / step) * step; v <= hi + step * 1e-9; v += step) out.push(Number(v.toPrecision(12)));
  return out;
}

function fmtTick(v) {
  const a = Math.abs(v);
  if (a >= 10000) return `${(v / 1000).toFixed(0)}k`;
  if (a >= 100 || a === 0) return v.toFixed(0);
  if (a >= 1) return v.toFixed(1).replace(/\.0$/, "");
  return v.toPrecision(2);
}

/**
 * A chart object: chart.el to place in the page; chart.draw({series, bands, hlines, xLabel, yLabel, yMin, yMax});
 * chart.setEmpty(text, {starting}) changes what it says while it has no data.
 * series: [{name, color, points: [[x, y], ...], width, dash}]; bands: [{color, points: [[x, lo, hi], ...]}];
 * hlines: [{y, label, color}] (limit lines). A legend under the chart names the series.
 */
export function lineChart({ title, xLabel = "", yLabel = "", emptyText = "No data yet" }) {
  let empty = { text: emptyText, starting: false };
  const root = svg("svg", { class: "chart", role: "img", "aria-label": title });
  const legend = h("ul", { class: "legend" });
  const el = h("figure", { class: "chart-figure" }, root, legend);
  let last = {};
  let drawnWidth = 0;
  new ResizeObserver(() => {
    if (el.clientWidth && Math.abs(el.clientWidth - drawnWidth) > 4) draw(last);
  }).observe(el);

  function draw(spec = {}) {
    last = spec;
    const { series = [], bands = [], hlines = [], yMin, yMax, xMin, xMax } = spec;
    const W = Math.max(el.clientWidth || 640, 280);
    drawnWidth = el.clientWidth;
    root.setAttribute("viewBox", `0 0 ${W} ${H}`);
    root.setAttribute("height", H);
    root.replaceChildren();
    const xs = [];
    const ys = [];
    for (const s of series) for (const [x, y] of s.points) if (Number.isFinite(y)) xs.push(x), ys.push(y);
    for (const b of bands) for (const [x, lo, hi] of b.points) xs.push(x), ys.push(lo, hi);
    for (const line of hlines) ys.push(line.y);
    if (!xs.length) {
      root.append(svg("text", { x: W / 2, y: H / 2, class: empty.starting ? "chart-empty starting" : "chart-empty", "text-anchor": "middle", "data-testid": "chart-empty" }, empty.text));
      fill(legend);
      return;
    }
    let x0 = xMin ?? Math.min(...xs);
    let x1 = xMax ?? Math.max(...xs);
    if (x1 === x0) x1 = x0 + 1;
    let y0 = yMin ?? Math.min(...ys);
    let y1 = yMax ?? Math.max(...ys);
    if (y1 === y0) (y0 -= 1), (y1 += 1);
    const padY = yMin === undefined || yMax === undefined ? (y1 - y0) * 0.06 : 0;
    if (yMin === undefined) y0 -= padY;
    if (yMax === undefined) y1 += padY;
    const sx = (x) => PAD.left + ((x - x0) / (x1 - x0)) * (W - PAD.left - PAD.right);
    const sy = (y) => H - PAD.bottom - ((y - y0) / (y1 - y0)) * (H - PAD.top - PAD.bottom);

    const grid = svg("g", { class: "grid" });
    for (const t of ticks(y0, y1)) {
      grid.append(svg("line", { x1: PAD.left, x2: W - PAD.right, y1: sy(t), y2: sy(t) }));
      grid.append(svg("text", { x: PAD.left - 6, y: sy(t) + 4, "text-anchor": "end" }, fmtTick(t)));
    }
    for (const t of ticks(x0, x1, 6)) {
      grid.append(svg("text", { x: sx(t), y: H - PAD.bottom + 16, "text-anchor": "middle" }, fmtTick(t)));
    }
    grid.append(svg("text", { x: (PAD.left + W - PAD.right) / 2, y: H - 4, "text-anchor": "middle", class: "axis-label" }, xLabel));
    grid.append(
      svg("text", { x: 12, y: (PAD.top + H - PAD.bottom) / 2, "text-anchor": "middle", class: "axis-label", transform: `rotate(-90 12 ${(PAD.top + H - PAD.bottom) / 2})` }, yLabel),
    );
    root.append(grid);
    root.append(svg("rect", { x: PAD.left, y: PAD.top, width: W - PAD.left - PAD.right, height: H - PAD.top - PAD.bottom, class: "frame" }));

    for (const b of bands) {
      if (b.points.length < 2) continue;
      const upper = b.points.map(([x, , hi]) => `${sx(x)},${sy(hi)}`);
      const lower = b.points.map(([x, lo]) => `${sx(x)},${sy(lo)}`).reverse();
      root.append(svg("polygon", { points: [...upper, ...lower].join(" "), fill: b.color, "fill-opacity": 0.18, class: "band" }));
    }
    for (const line of hlines) {
      root.append(svg("line", { x1: PAD.left, x2: W - PAD.right, y1: sy(line.y), y2: sy(line.y), stroke: line.color, class: "limit" }));
      root.append(svg("text", { x: W - PAD.right - 4, y: sy(line.y) - 4, "text-anchor": "end", fill: line.color, class: "limit-label" }, line.label));
    }
    for (const s of series) {
      const pts = s.points.filter(([, y]) => Number.isFinite(y));
      if (!pts.length) continue;
      const attrs = { fill: "none", stroke: s.color, "stroke-width": s.width || 2, "stroke-dasharray": s.dash, class: "series", "data-series": s.name };
      root.append(svg("polyline", { ...attrs, points: pts.map(([x, y]) => `${sx(x)},${sy(y)}`).join(" ") }));
      if (pts.length === 1 || s.markers) for (const [x, y] of pts) root.append(svg("circle", { cx: sx(x), cy: sy(y), r: 3, fill: s.color }));
    }
    fill(
      legend,
      series
        .filter((s) => !s.hideInLegend)
        .map((s) =>
          h("li", {}, h("span", { class: `swatch${s.dash ? " dashed" : ""}`, style: `border-color: ${s.color}` }), s.name),
        ),
      hlines.filter((line) => !line.hideInLegend).map((line) => h("li", {}, h("span", { class: "swatch dashed", style: `border-color: ${line.color}` }), line.label)),
    );
  }

  /** What an empty chart says: `starting` while the job's worker has sent nothing yet. */
  function setEmpty(text, { starting = false } = {}) {
    if (text === empty.text && starting === empty.starting) return;
    empty = { text, starting };
    draw(last);
  }

  draw();
  return { el, draw, setEmpty };
}

/**
 * The powder left on the wall as a heat map: columns are angular sectors (around the vial),
 * rows are height bands (top of the vial at the top). cells[sector][band] in 0..1.
 */
export function powderMap(cells, regions) {
  const sectors = cells.length;
  const bands = sectors ? cells[0].length : 0;
  const cw = 600 / Math.max(sectors, 1);
  const ch = 180 / Math.max(bands, 1);
  const root = svg("svg", { viewBox: "0 0 640 220", class: "powder-map", role: "img", "aria-label": "Powder left on the wall, by angle and height" });
  for (let s = 0; s < sectors; s++) {
    for (let b = 0; b < bands; b++) {
      const left = cells[s][b];
      root.append(
        svg(
          "rect",
          { x: 30 + s * cw, y: 10 + (bands - 1 - b) * ch, width: cw + 0.5, height: ch + 0.5, fill: powderColour(left) },
          svg("title", {}, `sector ${s + 1}, band ${b + 1}: ${(left * 100).toFixed(0)} % left`),
        ),
      );
    }
  }
  if (regions > 0 && regions <= sectors) {
    for (let r = 0; r < regions; r++) {
      const x = 30 + (r * 600) / regions;
      root.append(svg("line", { x1: x, x2: x, y1: 6, y2: 194, class: "region-line" }));
      if (regions <= 24) root.append(svg("text", { x: x + 300 / regions, y: 210, "text-anchor": "middle", class: "region-label" }, `R${r + 1}`));
    }
  }
  root.append(svg("text", { x: 14, y: 100, "text-anchor": "middle", class: "axis-label", transform: "rotate(-90 14 100)" }, "height"));
  return root;
}

// Dark brown = powder still there, pale = clean glass (a sequential scale, readable in greyscale).
function powderColour(fraction) {
  const f = Math.min(Math.max(fraction, 0), 1);
  const clean = [236, 240, 243];
  const full = [122, 72, 22];
  const mix = clean.map((c, i) => Math.round(c + (full[i] - c) * f));
  return `rgb(${mix.join(",")})`;
}
