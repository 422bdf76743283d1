// Line charts in SVG, drawn by hand: force traces, TCP height, training curves (with a ±s.e. band).
// Drawn at the container's pixel width and redrawn when it changes (a tablet turned round).
// A chart reads out its values under the pointer (or the arrow keys, once focused), and zooms into
// the span dragged across it (+ / − with the keyboard); "Reset zoom", a double click or Escape
// shows everything again.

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

function fmtValue(v) {
  if (!Number.isFinite(v)) return "–";
  const a = Math.abs(v);
  if (a >= 1000) return Math.round(v).toLocaleString();
  if (a >= 10) return v.toFixed(1);
  return v.toFixed(2);
}

/** The point of `points` (sorted by x) nearest to x, or null. */
function nearest(points, x) {
  if (!points.length) return null;
  let lo = 0;
  let hi = points.length - 1;
  while (hi - lo > 1) {
    const mid = (lo + hi) >> 1;
    if (points[mid][0] < x) lo = mid;
    else hi = mid;
  }
  return Math.abs(points[lo][0] - x) <= Math.abs(points[hi][0] - x) ? points[lo] : points[hi];
}

/**
 * A chart object: chart.el to place in the page; chart.draw({series, bands, hlines, xLabel, yLabel, yMin, yMax});
 * chart.setEmpty(text, {starting}) changes what it says while it has no data.
 * series: [{name, color, points: [[x, y], ...], width, dash, unit}]; bands: [{color, points: [[x, lo, hi], ...]}];
 * hlines: [{y, label, color}] (limit lines). A legend under the chart names the series.
 * `xName` and `xUnit` name the x axis in the read-out ("t 12.3 s").
 */
export function lineChart({ title, xLabel = "", yLabel = "", emptyText = "No data yet", xName = "x", xUnit = "" }) {
  let empty = { text: emptyText, starting: false };
  const root = svg("svg", { class: "chart", role: "img", "aria-label": title, tabindex: 0, "data-testid": "chart" });
  const legend = h("ul", { class: "legend" });
  const readout = h("p", { class: "chart-readout", "data-testid": "chart-readout" }, "\u00a0");
  const resetZoom = h("button", { type: "button", class: "secondary small", hidden: true, "data-testid": "reset-zoom" }, "Reset zoom");
  const tools = h("div", { class: "chart-tools" }, readout, resetZoom);
  const el = h("figure", { class: "chart-figure" }, root, tools, legend);
  let last = {};
  let drawnWidth = 0;
  let zoom = null; // [x0, x1] shown, or null for everything
  let frame = null; // the last drawing's scales: {sx, sy, ix, x0, x1, series}
  let cursor = null; // x of the read-out, in data units
  new ResizeObserver(() => {
    if (el.clientWidth && Math.abs(el.clientWidth - drawnWidth) > 4) draw(last);
  }).observe(el);

  function draw(spec = {}) {
    last = spec;
    const { bands = [], hlines = [], yMin, yMax, xMin, xMax } = spec;
    const W = Math.max(el.clientWidth || 640, 280);
    drawnWidth = el.clientWidth;
    root.setAttribute("viewBox", `0 0 ${W} ${H}`);
    root.setAttribute("height", H);
    root.replaceChildren();
    frame = null;
    const inView = (x) => !zoom || (x >= zoom[0] && x <= zoom[1]);
    const series = (spec.series || []).map((s) => ({ ...s, points: s.points.filter(([x, y]) => Number.isFinite(y) && inView(x)) }));
    const xs = [];
    const ys = [];
    for (const s of series) for (const [x, y] of s.points) xs.push(x), ys.push(y);
    for (const b of bands) for (const [x, lo, hi] of b.points) if (inView(x)) xs.push(x), ys.push(lo, hi);
    for (const line of hlines) ys.push(line.y);
    if (!xs.length) {
      root.append(svg("text", { x: W / 2, y: H / 2, class: empty.starting ? "chart-empty starting" : "chart-empty", "text-anchor": "middle", "data-testid": "chart-empty" }, zoom ? "Nothing in this span: reset the zoom" : empty.text));
      fill(legend);
      return;
    }
    const x0 = zoom ? zoom[0] : xMin ?? Math.min(...xs);
    let x1 = zoom ? zoom[1] : xMax ?? Math.max(...xs);
    if (x1 === x0) x1 = x0 + 1;
    let y0 = yMin ?? Math.min(...ys);
    let y1 = yMax ?? Math.max(...ys);
    if (y1 === y0) (y0 -= 1), (y1 += 1);
    const padY = yMin === undefined || yMax === undefined ? (y1 - y0) * 0.06 : 0;
    if (yMin === undefined) y0 -= padY;
    if (yMax === undefined) y1 += padY;
    const sx = (x) => PAD.left + ((x - x0) / (x1 - x0)) * (W - PAD.left - PAD.right);
    const sy = (y) => H - PAD.bottom - ((y - y0) / (y1 - y0)) * (H - PAD.top - PAD.bottom);
    const ix = (px) => x0 + ((px - PAD.left) / (W - PAD.left - PAD.right)) * (x1 - x0); // pixel -> data x
    frame = { sx, sy, ix, x0, x1, W, series };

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
    // Lines that leave the plot (zoomed in) are cut at its edge.
    const clipId = `clip-${Math.random().toString(36).slice(2)}`;
    root.append(svg("clipPath", { id: clipId }, svg("rect", { x: PAD.left, y: PAD.top, width: W - PAD.left - PAD.right, height: H - PAD.top - PAD.bottom })));
    const plot = svg("g", { "clip-path": `url(#${clipId})` });
    root.append(plot);

    for (const b of bands) {
      const pts = b.points.filter(([x]) => inView(x));
      if (pts.length < 2) continue;
      const upper = pts.map(([x, , hi]) => `${sx(x)},${sy(hi)}`);
      const lower = pts.map(([x, lo]) => `${sx(x)},${sy(lo)}`).reverse();
      plot.append(svg("polygon", { points: [...upper, ...lower].join(" "), fill: b.color, "fill-opacity": 0.18, class: "band" }));
    }
    for (const line of hlines) {
      plot.append(svg("line", { x1: PAD.left, x2: W - PAD.right, y1: sy(line.y), y2: sy(line.y), stroke: line.color, class: "limit", "data-limit": line.label }));
      plot.append(svg("text", { x: W - PAD.right - 4, y: sy(line.y) - 4, "text-anchor": "end", fill: line.color, class: "limit-label" }, line.label));
    }
    for (const s of series) {
      const pts = s.points;
      if (!pts.length) continue;
      const attrs = { fill: "none", stroke: s.color, "stroke-width": s.width || 2, "stroke-dasharray": s.dash, class: "series", "data-series": s.name };
      plot.append(svg("polyline", { ...attrs, points: pts.map(([x, y]) => `${sx(x)},${sy(y)}`).join(" ") }));
      if (pts.length === 1 || s.markers) for (const [x, y] of pts) plot.append(svg("circle", { cx: sx(x), cy: sy(y), r: 3, fill: s.color }));
    }
    root.append(svg("g", { class: "chart-cursor" }));
    root.append(svg("rect", { class: "chart-selection", x: 0, y: PAD.top, width: 0, height: H - PAD.top - PAD.bottom, hidden: "" }));
    fill(
      legend,
      series
        .filter((s) => !s.hideInLegend)
        .map((s) =>
          h("li", {}, h("span", { class: `swatch${s.dash ? " dashed" : ""}`, style: `border-color: ${s.color}` }), s.name),
        ),
      hlines.filter((line) => !line.hideInLegend).map((line) => h("li", {}, h("span", { class: "swatch dashed", style: `border-color: ${line.color}` }), line.label)),
    );
    resetZoom.hidden = !zoom;
    if (cursor !== null) showCursor(cursor);
  }

  /** The read-out at data x: a vertical line, a dot on each series, their values in words. */
  function showCursor(x) {
    const layer = root.querySelector(".chart-cursor");
    if (!frame || !layer) return;
    const x0 = Math.max(frame.x0, Math.min(frame.x1, x));
    cursor = x0;
    const parts = [];
    layer.replaceChildren(svg("line", { x1: frame.sx(x0), x2: frame.sx(x0), y1: PAD.top, y2: H - PAD.bottom, class: "cursor-line" }));
    let at = x0;
    for (const s of frame.series) {
      const p = nearest(s.points, x0);
      if (!p) continue;
      at = p[0];
      layer.append(svg("circle", { cx: frame.sx(p[0]), cy: frame.sy(p[1]), r: 4, fill: s.color, class: "cursor-dot" }));
      parts.push(`${s.name} ${fmtValue(p[1])}${s.unit ? ` ${s.unit}` : ""}`);
    }
    readout.textContent = parts.length ? `${xName} ${fmtValue(at)}${xUnit ? ` ${xUnit}` : ""}: ${parts.join(" · ")}` : "\u00a0";
  }

  function hideCursor() {
    cursor = null;
    root.querySelector(".chart-cursor")?.replaceChildren();
    readout.textContent = "\u00a0";
  }

  function setZoom(span) {
    zoom = span;
    draw(last);
  }

  // Pointer: hover reads out; a drag across the plot zooms into what it covered.
  const toPlotX = (event) => {
    const box = root.getBoundingClientRect();
    return ((event.clientX - box.left) / box.width) * (frame?.W || box.width);
  };
  let dragFrom = null;
  root.addEventListener("pointermove", (event) => {
    if (!frame) return;
    const px = toPlotX(event);
    showCursor(frame.ix(px));
    if (dragFrom !== null) {
      const sel = root.querySelector(".chart-selection");
      sel.removeAttribute("hidden");
      sel.setAttribute("x", Math.min(dragFrom, px));
      sel.setAttribute("width", Math.abs(px - dragFrom));
    }
  });
  root.addEventListener("pointerleave", () => {
    if (dragFrom === null) hideCursor();
  });
  root.addEventListener("pointerdown", (event) => {
    if (!frame || event.button !== 0) return;
    dragFrom = toPlotX(event);
    root.setPointerCapture?.(event.pointerId);
  });
  root.addEventListener("pointerup", (event) => {
    if (dragFrom === null || !frame) return;
    const px = toPlotX(event);
    const from = dragFrom;
    dragFrom = null;
    root.querySelector(".chart-selection")?.setAttribute("hidden", "");
    if (Math.abs(px - from) < 8) return; // a click, not a drag
    const a = frame.ix(Math.min(from, px));
    const b = frame.ix(Math.max(from, px));
    setZoom([a, b]);
  });
  root.addEventListener("dblclick", () => setZoom(null));
  resetZoom.addEventListener("click", () => setZoom(null));

  // Keyboard: arrows move the read-out, + and − zoom around it, Escape or 0 shows everything.
  root.addEventListener("keydown", (event) => {
    if (!frame) return;
    const span = frame.x1 - frame.x0;
    const here = cursor ?? (frame.x0 + frame.x1) / 2;
    if (event.key === "ArrowRight" || event.key === "ArrowLeft") {
      const step = span / (event.shiftKey ? 10 : 50);
      showCursor(here + (event.key === "ArrowRight" ? step : -step));
    } else if (event.key === "+" || event.key === "=") setZoom([here - span / 4, here + span / 4]);
    else if (event.key === "-") setZoom(zoom ? [here - span, here + span] : null);
    else if (event.key === "Escape" || event.key === "0") setZoom(null);
    else return;
    event.preventDefault();
  });
  root.addEventListener("blur", hideCursor);

  /** What an empty chart says: `starting` while the job's worker has sent nothing yet. */
  function setEmpty(text, { starting = false } = {}) {
    if (text === empty.text && starting === empty.starting) return;
    empty = { text, starting };
    draw(last);
  }

  draw();
  return { el, draw, setEmpty, zoomTo: setZoom };
}

/**
 * Which region of the run each powder-map sector belongs to, by the procedure's own rule
 * (workflows/scraping/procedure.py `region_sectors`): the region whose angular span holds the
 * sector's centre. Region r is centred on the angle r * 2π / regions, so region 1 (the first)
 * straddles angle 0: half of it is at the end of the sector list.
 */
export function sectorRegion(sector, sectors, regions) {
  const width = (2 * Math.PI) / regions;
  const centre = (sector * 2 * Math.PI) / sectors;
  return Math.floor((centre + width / 2 + 1e-9) / width) % regions;
}

/**
 * The powder left on the wall as a heat map: columns are angular sectors (around the vial, grouped
 * by the region they belong to, R1 first), rows are height bands (top of the vial at the top), and a
 * colour bar says what the shades mean. cells[sector][band] in 0..1.
 */
export function powderMap(cells, regions) {
  const sectors = cells.length;
  const bands = sectors ? cells[0].length : 0;
  const cw = 600 / Math.max(sectors, 1);
  const ch = 180 / Math.max(bands, 1);
  const root = svg("svg", { viewBox: "0 0 720 220", class: "powder-map", role: "img", "aria-label": "Powder left on the wall, by region around the vial and by height" });
  const grouped = regions > 0 && regions <= sectors;
  // Column order: the sectors of region 1, from its start angle on, then region 2's, and so on.
  const offset = (s) => {
    const width = (2 * Math.PI) / regions;
    const r = sectorRegion(s, sectors, regions);
    return (((s * 2 * Math.PI) / sectors - r * width + Math.PI) % (2 * Math.PI) + 2 * Math.PI) % (2 * Math.PI) - Math.PI;
  };
  const order = [...Array(sectors).keys()];
  if (grouped) order.sort((a, b) => sectorRegion(a, sectors, regions) - sectorRegion(b, sectors, regions) || offset(a) - offset(b));
  order.forEach((s, column) => {
    const region = grouped ? sectorRegion(s, sectors, regions) + 1 : null;
    for (let b = 0; b < bands; b++) {
      const left = cells[s][b];
      root.append(
        svg(
          "rect",
          { x: 30 + column * cw, y: 10 + (bands - 1 - b) * ch, width: cw + 0.5, height: ch + 0.5, fill: powderColour(left), "data-sector": s, "data-region": region, "data-left": left },
          svg("title", {}, `${region ? `region ${region}, ` : ""}sector ${s + 1}, band ${b + 1}: ${(left * 100).toFixed(0)} % left`),
        ),
      );
    }
  });
  if (grouped) {
    let start = 0;
    for (let r = 0; r < regions; r++) {
      const count = order.filter((s) => sectorRegion(s, sectors, regions) === r).length;
      const x = 30 + start * cw;
      root.append(svg("line", { x1: x, x2: x, y1: 6, y2: 194, class: "region-line", "data-region": r + 1 }));
      if (regions <= 24 && count) root.append(svg("text", { x: x + (count * cw) / 2, y: 210, "text-anchor": "middle", class: "region-label", "data-region": r + 1 }, `R${r + 1}`));
      start += count;
    }
    root.append(svg("line", { x1: 630, x2: 630, y1: 6, y2: 194, class: "region-line" }));
  }
  root.append(svg("text", { x: 14, y: 100, "text-anchor": "middle", class: "axis-label", transform: "rotate(-90 14 100)" }, "height"));
  root.append(colourBar(650, 10, 16, 180));
  return root;
}

/** The scale beside the map: dark at the top (all the powder still there), pale at the bottom (clean). */
function colourBar(x, y, width, height) {
  const steps = 20;
  const g = svg("g", { class: "colour-bar", "data-testid": "colour-bar" });
  for (let i = 0; i < steps; i++) {
    const fraction = 1 - i / (steps - 1);
    g.append(svg("rect", { x, y: y + (i * height) / steps, width, height: height / steps + 0.5, fill: powderColour(fraction) }));
  }
  g.append(svg("rect", { x, y, width, height, class: "frame" }));
  g.append(svg("text", { x: x + width + 4, y: y + 9, class: "bar-label" }, "100 %"));
  g.append(svg("text", { x: x + width + 4, y: y + height / 2 + 4, class: "bar-label" }, "50 %"));
  g.append(svg("text", { x: x + width + 4, y: y + height, class: "bar-label" }, "0 %"));
  g.append(svg("text", { x: x + width / 2, y: y + height + 24, "text-anchor": "middle", class: "bar-label" }, "powder left"));
  return g;
}

// Dark brown = powder still there, pale = clean glass (a sequential scale, readable in greyscale).
function powderColour(fraction) {
  const f = Math.min(Math.max(fraction, 0), 1);
  const clean = [236, 240, 243];
  const full = [122, 72, 22];
  const mix = clean.map((c, i) => Math.round(c + (full[i] - c) * f));
  return `rgb(${mix.join(",")})`;
}
