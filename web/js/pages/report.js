// A finished run's report (#/jobs/<id>/report): the service writes it (GET /api/jobs/{id}/report.html,
// server/report.py) and this page shows the same document, so the page and the file to download
// never differ. Times are shown in the reader's time zone; event wording as the event log words it.
// Printing leaves out the navigation (style.css, @media print).

import { ApiError, getText, TERMINAL } from "../api.js";
import { fill, fmtTime, h } from "../dom.js";
import { capitalise, KIND_WORDS } from "../widgets.js";
import { eventTitle, plainWords } from "../wording.js";

/** The report's own stylesheet (also inlined into the file), loaded once per tab. */
function useReportStyles() {
  if (document.querySelector('link[data-report-css]')) return;
  document.head.append(h("link", { rel: "stylesheet", href: "report.css", "data-report-css": "" }));
}

export async function reportPage(root, job) {
  useReportStyles();
  const back = h("p", { class: "crumbs no-print" }, h("a", { href: "#/" }, "Jobs"), " / ", h("a", { href: `#/jobs/${job.id}` }, job.name || job.id), " / report");
  if (!TERMINAL.has(job.state)) {
    fill(root, back, h("h1", {}, "Report not ready"), h("p", { class: "note", role: "status" }, `${capitalise(KIND_WORDS[job.kind] || job.kind)} ${job.name || job.id} is still ${job.state.replaceAll("_", " ")}: its report is written once it has ended.`), h("p", {}, h("a", { href: `#/jobs/${job.id}` }, "Back to the run")));
    return () => {};
  }
  const url = `/api/jobs/${encodeURIComponent(job.id)}/report.html`;
  let text;
  try {
    text = await getText(url);
  } catch (err) {
    throw err instanceof ApiError ? err : new ApiError(0, String(err));
  }
  // The service escaped every text a person or a run wrote; the parsed document runs no script.
  // Its <style> (the file's copy of report.css, loaded above as a file) is left out: the dashboard's
  // Content-Security-Policy refuses inline style elements, even in a parsed, unshown document.
  const parsed = new DOMParser().parseFromString(text.replace(/<style>[\s\S]*?<\/style>/, ""), "text/html");
  const report = document.importNode(parsed.getElementById("report"), true);
  for (const time of report.querySelectorAll("time[datetime]")) time.textContent = fmtTime(time.getAttribute("datetime"));
  for (const kind of report.querySelectorAll("#report-events [data-kind]")) kind.textContent = eventTitle(kind.dataset.kind);
  for (const message of report.querySelectorAll("#report-events .event-message")) message.textContent = plainWords(message.textContent);
  // The event log and the tables may be wider than a phone: they scroll in their own box there.
  for (const table of report.querySelectorAll("table")) {
    const caption = table.querySelector("caption")?.textContent || "Table";
    const box = h("div", { class: "report-scroll", tabindex: 0, role: "region", "aria-label": caption });
    table.before(box);
    box.append(table);
  }
  const tools = h(
    "div",
    { class: "report-tools no-print" },
    h("button", { type: "button", class: "primary", onclick: () => window.print(), "data-testid": "print" }, "Print"),
    h("a", { class: "button secondary", href: url, download: `scrapelab-report-${job.id}.html`, "data-testid": "download-report" }, "Download the report (HTML file)"),
  );
  fill(root, back, tools, report);
  document.title = `Report · ${job.name || job.id} · scrapelab`;
  return () => {};
}
