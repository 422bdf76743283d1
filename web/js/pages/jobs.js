// The jobs list: every job with its name, sample, state and progress, kept current by
// GET /api/stream (each job's record as it changes) without reloading; searched and filtered by the
// service (GET /api/jobs: q, name, sample, kind, state, since, until). Two or more runs of one kind
// can be picked for comparison (#/compare?ids=...). On a phone each job is a card, not a wide row.

import { get } from "../api.js";
import { fill, fmtDuration, fmtTime, h, throttle } from "../dom.js";
import { Stream, streamBadge } from "../live.js";
import { component, loadSchemas } from "../schema.js";
import { KIND_WORDS, progressBar, progressSummary, stateBadge, targetBadge } from "../widgets.js";

const PAGE = 100;
// The service's job states, for a service whose schema does not publish them as an enum (its list
// filters take several values: GET /api/jobs?state=a,b).
const JOB_STATES = ["queued", "running", "needs_attention", "succeeded", "failed", "aborted"];

function enumOf(name, fallback) {
  try {
    return component(name).enum || fallback;
  } catch {
    return fallback;
  }
}
const TEXT_FILTERS = ["q", "name", "sample"];
const DATE_FILTERS = ["since", "until"];
const COLUMNS = ["Compare", "Run", "Sample", "Kind", "Robot", "State", "Progress", "Submitted", "Duration", "By"];

/** A day typed in a date field as the moment it starts (since) or ends (until), in this browser's zone. */
function dayBound(day, end) {
  if (!/^\d{4}-\d{2}-\d{2}$/.test(day)) return null;
  const moment = new Date(`${day}T${end ? "23:59:59.999" : "00:00:00"}`);
  return Number.isNaN(moment.getTime()) ? null : moment.toISOString();
}

export async function jobsPage(root, query) {
  await loadSchemas();
  const kinds = enumOf("JobKind", Object.keys(KIND_WORDS));
  const states = enumOf("JobState", JOB_STATES);
  const filters = Object.fromEntries(["kind", "state", ...TEXT_FILTERS, ...DATE_FILTERS].map((key) => [key, query.get(key) || ""]));
  const select = (name, label, values, words) =>
    h(
      "div",
      { class: "field inline" },
      h("label", { for: `filter-${name}` }, label),
      h("select", { id: `filter-${name}`, name }, h("option", { value: "" }, "all"), values.map((v) => h("option", { value: v, selected: filters[name] === v }, words[v] || v.replaceAll("_", " ")))),
    );
  const input = (name, label, type, extra = {}) =>
    h("div", { class: "field inline" }, h("label", { for: `filter-${name}` }, label), h("input", { id: `filter-${name}`, name, type, value: filters[name], autocomplete: "off", ...extra }));
  const filterBar = h(
    "form",
    { class: "filters", role: "search", "aria-label": "Search and filter jobs" },
    input("q", "Search", "search", { placeholder: "name, sample, notes or id", "data-testid": "search" }),
    select("kind", "Kind", kinds, KIND_WORDS),
    select("state", "State", states, {}),
    h(
      "details",
      { class: "more-filters", open: ["name", "sample", ...DATE_FILTERS].some((key) => filters[key]) },
      h("summary", {}, "Name, sample, dates"),
      h("div", { class: "filters" }, input("name", "Name", "text"), input("sample", "Sample / vial id", "text"), input("since", "Submitted from", "date"), input("until", "to", "date")),
    ),
    h("div", { class: "filter-actions" }, h("button", { type: "submit", class: "secondary" }, "Search"), h("a", { href: "#/", class: "button secondary" }, "Clear")),
  );
  const apply = (event) => {
    event?.preventDefault();
    const params = new URLSearchParams();
    for (const [key, value] of new FormData(filterBar)) if (String(value).trim()) params.set(key, String(value).trim());
    location.hash = `#/${params.size ? `?${params}` : ""}`;
  };
  filterBar.addEventListener("submit", apply);
  filterBar.addEventListener("change", (event) => {
    if (event.target.tagName === "SELECT" || event.target.type === "date") apply();
  });
  const status = streamBadge("Updates");
  const tbody = h("tbody", {});
  const count = h("p", { class: "note", "aria-live": "polite" });
  const compareButton = h("button", { type: "button", class: "secondary", "data-testid": "compare", disabled: true }, "Compare selected");
  const compareNote = h("p", { class: "note", id: "compare-note", "aria-live": "polite" }, "Tick two or more runs of one kind to compare them.");
  const picked = new Set();
  const table = h(
    "table",
    { class: "jobs", "data-testid": "jobs" },
    h("caption", { class: "visually-hidden" }, "Jobs, newest first"),
    h("thead", {}, h("tr", {}, COLUMNS.map((c) => h("th", { scope: "col" }, c === "Compare" ? h("span", { class: "visually-hidden" }, c) : c)))),
    tbody,
  );
  fill(
    root,
    h("div", { class: "page-head" }, h("h1", {}, "Jobs"), status.el),
    h("div", { class: "new-links" }, h("a", { class: "button", href: "#/new/scrape" }, "New scraping run"), h("a", { class: "button secondary", href: "#/new/train" }, "New training"), h("a", { class: "button secondary", href: "#/new/evaluate" }, "New evaluation")),
    h("div", { class: "toolbar" }, filterBar),
    h("div", { class: "compare-bar" }, compareButton, compareNote),
    h("div", { class: "table-wrap" }, table),
    count,
  );

  const rows = new Map(); // job id -> {tr, job}
  let total = 0;
  const serverFiltered = [...TEXT_FILTERS, ...DATE_FILTERS].some((key) => filters[key]);
  const matches = (job) => (!filters.kind || job.kind === filters.kind) && (!filters.state || job.state === filters.state);

  function updateCompare() {
    const chosen = [...picked].map((id) => rows.get(id)?.job).filter(Boolean);
    const oneKind = new Set(chosen.map((job) => job.kind)).size === 1;
    compareButton.disabled = chosen.length < 2 || !oneKind;
    compareNote.textContent =
      chosen.length < 2 ? "Tick two or more runs of one kind to compare them." : oneKind ? `${chosen.length} ${KIND_WORDS[chosen[0].kind]}s picked.` : "Runs of different kinds cannot be compared: pick one kind.";
  }
  compareButton.addEventListener("click", () => {
    location.hash = `#/compare?ids=${[...picked].filter((id) => rows.has(id)).join(",")}`;
  });

  function render(job) {
    const { text, fraction } = progressSummary(job);
    const tr = rows.get(job.id)?.tr || h("tr", { "data-job": job.id });
    const pick = h("input", { type: "checkbox", "aria-label": `Compare ${job.name || job.id}`, checked: picked.has(job.id), "data-testid": "pick" });
    pick.addEventListener("change", () => {
      if (pick.checked) picked.add(job.id);
      else picked.delete(job.id);
      updateCompare();
    });
    const cell = (label, attrs, ...children) => h("td", { "data-label": label, ...attrs }, ...children);
    fill(
      tr,
      cell("Compare", { class: "pick-cell" }, pick),
      cell("Run", { class: "run-cell" }, h("a", { href: `#/jobs/${job.id}`, class: "job-name" }, job.name || job.id), job.name ? h("span", { class: "job-id" }, job.id) : null),
      cell("Sample", { "data-sample": job.sample || "" }, job.sample || "–"),
      cell("Kind", {}, KIND_WORDS[job.kind] || job.kind),
      cell("Robot", { "data-robot": job.robot?.name || "" }, job.robot?.name || "–"),
      cell("State", {}, h("span", { class: "state-badges" }, stateBadge(job.state), targetBadge(job))),
      cell("Progress", { class: "progress-cell" }, progressBar(fraction, `${job.id} progress`), h("span", {}, text)),
      cell("Submitted", {}, h("time", { datetime: job.created_at || "" }, fmtTime(job.created_at))),
      cell("Duration", { class: "num", "data-duration": "" }, fmtDuration(job.duration_s)),
      cell("By", {}, job.submitted_by),
    );
    rows.set(job.id, { tr, job, at: Date.now() });
    return tr;
  }

  function showCount() {
    fill(count, total > rows.size ? `Showing the newest ${rows.size} of ${total} jobs.` : `${rows.size} job${rows.size === 1 ? "" : "s"}.`);
    if (!rows.size) fill(tbody, h("tr", {}, h("td", { colspan: COLUMNS.length, class: "empty" }, serverFiltered || filters.kind || filters.state ? "No jobs match these filters." : "No jobs yet. Start one with the buttons above.")));
  }

  const listQuery = new URLSearchParams({ limit: PAGE });
  for (const key of ["kind", "state", ...TEXT_FILTERS]) if (filters[key]) listQuery.set(key, filters[key]);
  if (filters.since && dayBound(filters.since, false)) listQuery.set("since", dayBound(filters.since, false));
  if (filters.until && dayBound(filters.until, true)) listQuery.set("until", dayBound(filters.until, true));
  const load = async () => {
    const page = await get(`/api/jobs?${listQuery}`);
    total = page.count;
    rows.clear();
    tbody.replaceChildren(...page.items.map(render));
    for (const id of [...picked]) if (!rows.has(id)) picked.delete(id);
    updateCompare();
    showCount();
  };
  // A new job, with text or date filters on: whether it matches is the service's to say.
  const reload = throttle(() => load().catch(() => {}), 1000);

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
    } else if (serverFiltered) {
      return reload();
    } else if (matches(job)) {
      if (!rows.size) tbody.replaceChildren();
      tbody.prepend(render(job)); // new jobs are the newest
      total += 1;
    }
    showCount();
  };
  const stream = new Stream("/api/stream", { job: onJob }, { onStatus: status.update, expectTraffic: () => false });

  await load();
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
