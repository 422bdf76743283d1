// Runs side by side (#/compare?ids=a,b,...), picked in the jobs list: two or more runs of one kind,
// their parameters with the differences marked, and what they gave overlaid: powder recovered and
// forces (scraping runs), success curves (training), success rates (evaluations).

import { get } from "../api.js";
import { fill, fmtDuration, fmtPercent, fmtTime, h } from "../dom.js";
import { lineChart } from "../chart.js";
import { onMessages, replayMessages } from "../messages.js";
import { KIND_WORDS, powderText, stateBadge } from "../widgets.js";

const COLORS = ["#1f5fbf", "#b3541e", "#17663a", "#7b2d8e", "#a61b1b", "#0f6e77", "#6b5b00", "#3a424b"];
// The API's metres, shown in millimetres as the forms take them (web/js/pages/submit.js).
const LENGTHS_M = new Set(["vial.inner_radius", "vial.wall_thickness", "vial.height", "vial.floor_thickness", "scraper.length", "scraper.blade_length", "scraper.blade_width", "scraper.blade_thickness", "scraper.handle_radius", "powder.z_min", "powder.z_max"]);
const MAX_FORCE_POINTS = 1500;

/** Nested params as [dotted name, value] rows; lists stay whole. */
function flatten(params, prefix = "") {
  return Object.entries(params || {}).flatMap(([key, value]) =>
    value && typeof value === "object" && !Array.isArray(value) ? flatten(value, `${prefix}${key}.`) : [[`${prefix}${key}`, value]],
  );
}

function paramLabel(name) {
  const parts = name.split(".");
  const last = parts.at(-1).replace(/_n$/, " (N)").replace(/_s$/, " (s)").replace(/_deg$/, " (°)");
  return [...parts.slice(0, -1), last].map((part) => part.replaceAll("_", " ")).join(" · ");
}

function paramText(name, value) {
  if (value === undefined) return "–";
  if (LENGTHS_M.has(name) && Number.isFinite(value)) return `${Number((value * 1000).toPrecision(4))} mm`;
  if (name === "faults" && Array.isArray(value)) return value.length ? value.map((f) => `stuck in region ${f.region + 1}, pass ${f.pass + 1}`).join("; ") : "none";
  if (name === "only_regions" && Array.isArray(value)) return value.map((r) => r + 1).join(", ");
  if (value === null) return "–";
  if (typeof value === "boolean") return value ? "yes" : "no";
  if (Array.isArray(value)) return value.map((v) => (v && typeof v === "object" ? v.name ?? JSON.stringify(v) : v)).join(", ");
  return String(value);
}

const label = (job) => job.name || job.id;
const meanOf = (values) => (values.length ? values.reduce((a, b) => a + b, 0) / values.length : NaN);

export async function comparePage(root, query) {
  const ids = [...new Set((query.get("ids") || "").split(",").map((id) => id.trim()).filter(Boolean))];
  const back = h("p", { class: "crumbs" }, h("a", { href: "#/" }, "Jobs"), " / compare");
  if (ids.length < 2) {
    fill(root, back, h("h1", {}, "Compare runs"), h("p", { class: "note" }, "Pick two or more runs of one kind in the jobs list, then press Compare selected."), h("p", {}, h("a", { href: "#/" }, "To the jobs list")));
    return () => {};
  }
  const jobs = await Promise.all(ids.map((id) => get(`/api/jobs/${encodeURIComponent(id)}`)));
  const kinds = new Set(jobs.map((job) => job.kind));
  if (kinds.size > 1) {
    fill(root, back, h("h1", {}, "Compare runs"), h("p", { class: "form-error", role: "alert" }, `These are jobs of different kinds (${[...kinds].map((k) => KIND_WORDS[k] || k).join(", ")}): compare runs of one kind.`));
    return () => {};
  }
  const kind = jobs[0].kind;
  const colour = (i) => COLORS[i % COLORS.length];
  const legend = h("ul", { class: "legend compare-legend" }, jobs.map((job, i) => h("li", {}, h("span", { class: "swatch", style: `border-color:${colour(i)}` }), h("a", { href: `#/jobs/${job.id}` }, label(job)), job.sample ? ` · sample ${job.sample}` : "")));

  const sections = [outcomeTable(kind, jobs), paramsTable(jobs)];
  const charts = h("div", { class: "two-charts" });
  fill(
    root,
    back,
    h("h1", {}, `Compare ${jobs.length} ${KIND_WORDS[kind] || kind}s`),
    legend,
    h("section", { class: "card wide compare-charts", "aria-labelledby": "compare-charts" }, h("h2", { id: "compare-charts" }, kind === "scrape" ? "Powder and forces" : kind === "train" ? "Success while learning" : "Success"), charts),
    sections,
  );
  if (kind === "scrape") await scrapeCharts(jobs, charts, colour);
  else if (kind === "train") await trainCharts(jobs, charts, colour);
  else fill(charts, h("p", { class: "note" }, "Evaluations give one success rate each: see the table above."));
  return () => {};
}

function outcomeTable(kind, jobs) {
  const rows = [
    ["State", (job) => stateBadge(job.state)],
    ["Sample / vial id", (job) => job.sample || "–"],
    ["Submitted", (job) => fmtTime(job.created_at)],
    ["Running time", (job) => fmtDuration(job.duration_s)],
  ];
  if (kind === "scrape") {
    rows.push(
      ["Powder recovered", (job) => (job.result ? powderText(job.result) : "–")],
      ["Powder target met", (job) => (job.result?.target_met === true ? "yes" : job.result?.target_met === false ? "no" : "–")],
      ["Passes cut short", (job) => job.result?.passes_cut ?? "–"],
    );
  }
  if (kind === "evaluate") {
    rows.push(["Success within the force limits", (job) => fmtPercent(job.result?.success_rate, 0)]);
    rows.push(["Reached the goal (force not counted)", (job) => fmtPercent(job.result?.goal_rate, 0)]);
    rows.push(["Episodes over the |F| limit", (job) => fmtPercent(job.result?.over_limit, 0)]);
  }
  if (kind === "train") {
    rows.push(
      ["Seeds", (job) => (job.result?.table || []).length || "–"],
      ["Final success (mean of seeds)", (job) => fmtPercent(meanOf((job.result?.table || []).map((row) => row.final_success)), 0)],
    );
  }
  rows.push(["Why it ended", (job) => job.result?.reason || job.exit_reason || "–"]);
  return h(
    "section",
    { class: "card wide", "aria-labelledby": "compare-outcome" },
    h("h2", { id: "compare-outcome" }, "Outcome"),
    h("div", { class: "table-wrap", tabindex: 0, role: "region", "aria-label": "Outcome of each run" }, h("table", { class: "compare" }, head(jobs), h("tbody", {}, rows.map(([name, cell]) => h("tr", {}, h("th", { scope: "row" }, name), jobs.map((job) => h("td", {}, cell(job)))))))),
  );
}

function head(jobs) {
  return h("thead", {}, h("tr", {}, h("th", { scope: "col" }, "Run"), jobs.map((job) => h("th", { scope: "col" }, h("a", { href: `#/jobs/${job.id}` }, label(job))))));
}

function paramsTable(jobs) {
  const values = jobs.map((job) => new Map(flatten(job.params)));
  const names = [...new Set(values.flatMap((map) => [...map.keys()]))];
  const differs = (name) => new Set(values.map((map) => JSON.stringify(map.get(name) ?? null))).size > 1;
  const onlyDiff = h("input", { type: "checkbox", id: "only-differences" });
  const count = names.filter(differs).length;
  const tbody = h(
    "tbody",
    {},
    names.map((name) => {
      const different = differs(name);
      return h(
        "tr",
        { class: different ? "differs" : "same", "data-param": name },
        h("th", { scope: "row" }, paramLabel(name), different ? h("span", { class: "badge differs-badge" }, "differs") : null),
        values.map((map) => h("td", {}, paramText(name, map.get(name)))),
      );
    }),
  );
  onlyDiff.addEventListener("change", () => tbody.classList.toggle("only-differences", onlyDiff.checked));
  return h(
    "section",
    { class: "card wide", "aria-labelledby": "compare-params" },
    h("h2", { id: "compare-params" }, "Parameters"),
    h("p", { class: "note", "data-testid": "differences" }, count ? `${count} parameter${count === 1 ? "" : "s"} differ, marked "differs".` : "Every parameter is the same."),
    h("div", { class: "field checkbox" }, onlyDiff, h("label", { for: "only-differences" }, "Show only the parameters that differ")),
    h("div", { class: "table-wrap", tabindex: 0, role: "region", "aria-label": "Parameters of each run" }, h("table", { class: "compare", "data-testid": "compare-params" }, head(jobs), tbody)),
  );
}

/** Powder recovered after each pass, and |F| over simulated time, one line per run. */
async function scrapeCharts(jobs, box, colour) {
  const powder = lineChart({ title: "Powder recovered after each pass, per run", xLabel: "passes done", yLabel: "powder recovered (%)", emptyText: "No pass recorded" });
  const forces = lineChart({ title: "Total force |F| on the blade over simulated time, per run", xLabel: "simulated time (s)", yLabel: "|F| (N)", emptyText: "No force recorded" });
  fill(box, h("div", {}, h("h3", {}, "Powder recovered"), powder.el), h("div", {}, h("h3", {}, "Force |F|"), forces.el));
  const data = await Promise.all(jobs.map((job) => Promise.all([get(`/api/jobs/${job.id}/metrics`).catch(() => ({})), telemetry(job.id)])));
  powder.draw({
    series: data.map(([metrics], i) => ({ name: label(jobs[i]), color: colour(i), width: 2, points: (metrics.passes || []).filter((p) => Number.isFinite(p.powder_recovered)).map((p, k) => [k, p.powder_recovered * 100]) })),
    yMin: 0,
    yMax: 100,
  });
  const limits = [...new Set(jobs.map((job) => job.params.total_force_limit_n).filter(Number.isFinite))];
  forces.draw({
    series: data.map(([, frames], i) => ({ name: label(jobs[i]), color: colour(i), width: 1.5, points: frames })),
    hlines: limits.map((y) => ({ y, label: `|F| limit ${y} N`, color: "#a61b1b" })),
    yMin: 0,
  });
}

/** [[simulated time, |F|], ...] of a run (its messages.jsonl), thinned to at most MAX_FORCE_POINTS. */
async function telemetry(jobId) {
  const points = [];
  const handlers = onMessages({
    telemetry: (msg) => {
      if (Array.isArray(msg.force)) points.push([msg.sim_time, Math.hypot(...msg.force.slice(0, 3))]);
    },
  });
  await replayMessages(jobId, handlers);
  const step = Math.max(1, Math.ceil(points.length / MAX_FORCE_POINTS));
  return points.filter((_, k) => k % step === 0);
}

/** Success rate over training steps: each run's mean over its seeds. */
async function trainCharts(jobs, box, colour) {
  const success = lineChart({ title: "Evaluation success over training steps, per run", xLabel: "environment steps (per seed)", yLabel: "success (%)", emptyText: "No evaluation yet" });
  fill(box, h("div", { class: "wide-chart" }, success.el, h("p", { class: "hint" }, "An experiment over several seeds shows the mean of its seeds.")));
  const all = await Promise.all(jobs.map((job) => get(`/api/jobs/${job.id}/metrics`).catch(() => ({}))));
  success.draw({
    series: all.map((metrics, i) => {
      const mean = metrics.mean?.success_rate || [];
      const seeds = Object.values(metrics.seeds || {});
      const points = mean.length ? mean.map((m) => [m.steps, m.mean * 100]) : (seeds[0]?.evals || []).map((e) => [e.steps, e.success_rate * 100]);
      return { name: label(jobs[i]), color: colour(i), width: 2, markers: true, points };
    }),
    yMin: 0,
    yMax: 100,
  });
}
