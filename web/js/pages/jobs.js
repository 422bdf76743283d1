// The jobs list: every job with its state and progress, kept current by GET /api/stream
// (each job's record as it changes) without reloading; filtered by kind and state.

import { get } from "../api.js";
import { fill, fmtDuration, fmtTime, h } from "../dom.js";
import { Stream, streamBadge } from "../live.js";
import { component, loadSchemas } from "../schema.js";
import { KIND_WORDS, progressBar, progressSummary, stateBadge, targetBadge } from "../widgets.js";

const PAGE = 100;

export async function jobsPage(root, query) {
  await loadSchemas();
  const kinds = component("JobKind").enum;
  const states = component("JobState").enum;
  const filters = { kind: query.get("kind") || "", state: query.get("state") || "" };
  const select = (name, label, values, words) =>
    h(
      "div",
      { class: "field inline" },
      h("label", { for: `filter-${name}` }, label),
      h("select", { id: `filter-${name}`, name }, h("option", { value: "" }, "all"), values.map((v) => h("option", { value: v, selected: filters[name] === v }, words[v] || v.replaceAll("_", " ")))),
    );
  const filterBar = h("form", { class: "filters", role: "search", "aria-label": "Filter jobs" }, select("kind", "Kind", kinds, KIND_WORDS), select("state", "State", states, {}));
  filterBar.addEventListener("change", () => {
    const params = new URLSearchParams();
    for (const [key, value] of new FormData(filterBar)) if (value) params.set(key, value);
    location.hash = `#/${params.size ? `?${params}` : ""}`;
  });
  const status = streamBadge("Updates");
  const tbody = h("tbody", {});
  const count = h("p", { class: "note", "aria-live": "polite" });
  const table = h(
    "table",
    { class: "jobs", "data-testid": "jobs" },
    h("caption", { class: "visually-hidden" }, "Jobs, newest first"),
    h("thead", {}, h("tr", {}, ["Job", "Kind", "Robot", "State", "Progress", "Started", "Duration", "By"].map((c) => h("th", { scope: "col" }, c)))),
    tbody,
  );
  fill(
    root,
    h("div", { class: "page-head" }, h("h1", {}, "Jobs"), status.el),
    h("div", { class: "toolbar" }, filterBar, h("div", { class: "new-links" }, h("a", { class: "button", href: "#/new/scrape" }, "New scraping run"), h("a", { class: "button secondary", href: "#/new/train" }, "New training"), h("a", { class: "button secondary", href: "#/new/evaluate" }, "New evaluation"))),
    h("div", { class: "table-wrap" }, table),
    count,
  );

  const rows = new Map(); // job id -> {tr, job}
  let total = 0;
  const matches = (job) => (!filters.kind || job.kind === filters.kind) && (!filters.state || job.state === filters.state);

  function render(job) {
    const { text, fraction } = progressSummary(job);
    const tr = rows.get(job.id)?.tr || h("tr", { "data-job": job.id });
    fill(
      tr,
      h("td", {}, h("a", { href: `#/jobs/${job.id}` }, job.id)),
      h("td", {}, KIND_WORDS[job.kind] || job.kind),
      h("td", { "data-robot": job.robot?.name || "" }, job.robot?.name || "–"),
      h("td", {}, h("span", { class: "state-badges" }, stateBadge(job.state), targetBadge(job))),
      h("td", { class: "progress-cell" }, progressBar(fraction, `${job.id} progress`), h("span", {}, text)),
      h("td", {}, h("time", { datetime: job.started_at || "" }, fmtTime(job.started_at))),
      h("td", { class: "num", "data-duration": "" }, fmtDuration(job.duration_s)),
      h("td", {}, job.submitted_by),
    );
    rows.set(job.id, { tr, job, at: Date.now() });
    return tr;
  }

  function showCount() {
    fill(count, total > rows.size ? `Showing the newest ${rows.size} of ${total} jobs.` : `${rows.size} job${rows.size === 1 ? "" : "s"}.`);
    if (!rows.size) fill(tbody, h("tr", {}, h("td", { colspan: 8, class: "empty" }, "No jobs match. Start one with the buttons above.")));
  }

  // Subscribe before the first page loads, so a job that changes meanwhile is not missed.
  const pending = [];
  let loaded = false;
  const onJob = ({ job }) => {
    if (!loaded) return pending.push(job);
    if (rows.has(job.id)) {
      if (matches(job)) render(job);
      else {
        rows.get(job.id).tr.remove();
        rows.delete(job.id);
        total -= 1;
      }
    } else if (matches(job)) {
      if (!rows.size) tbody.replaceChildren();
      tbody.prepend(render(job)); // new jobs are the newest
      total += 1;
    }
    showCount();
  };
  const stream = new Stream("/api/stream", { job: onJob }, { onStatus: status.update, expectTraffic: () => false });

  const query2 = new URLSearchParams({ limit: PAGE });
  if (filters.kind) query2.set("kind", filters.kind);
  if (filters.state) query2.set("state", filters.state);
  const page = await get(`/api/jobs?${query2}`);
  total = page.count;
  tbody.replaceChildren(...page.items.map(render));
  loaded = true;
  pending.forEach((job) => onJob({ job }));
  showCount();

  // Running jobs' durations grow between records: count them up locally.
  const ticker = setInterval(() => {
    for (const { tr, job, at } of rows.values()) {
      if (job.started_at && !job.finished_at && Number.isFinite(job.duration_s)) {
        tr.querySelector("[data-duration]").textContent = fmtDuration(job.duration_s + (Date.now() - at) / 1000);
      }
    }
  }, 1000);
  return () => {
    stream.close();
    clearInterval(ticker);
  };
}
