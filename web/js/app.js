// The dashboard's entry point: hash routes -> pages. Each page returns a cleanup function
// (streams closed, timers stopped) that runs before the next page is shown.
//   #/            jobs list (?kind=&state=)
//   #/new/<kind>  submit a scraping run, training or evaluation (?policy=<name>: that policy chosen)
//   #/jobs/<id>   one job: the page for its kind
//   #/jobs/<id>/report   a finished run's report (prints well; the same as a file to download)
//   #/compare?ids=a,b,...   runs of one kind side by side

import { ApiError, get } from "./api.js";
import { fill, h } from "./dom.js";
import { comparePage } from "./pages/compare.js";
import { evaluatePage } from "./pages/evaluate.js";
import { jobsPage } from "./pages/jobs.js";
import { reportPage } from "./pages/report.js";
import { scrapePage } from "./pages/scrape.js";
import { submitPage } from "./pages/submit.js";
import { trainPage } from "./pages/train.js";
import { loadUser, mountUserBox } from "./session.js";

const JOB_PAGES = { scrape: scrapePage, train: trainPage, evaluate: evaluatePage };
const main = document.getElementById("main");
let cleanup = null;
let generation = 0;

async function route() {
  const token = ++generation;
  if (typeof cleanup === "function") cleanup();
  cleanup = null;
  const [path, queryText = ""] = location.hash.replace(/^#/, "").split("?");
  const parts = path.split("/").filter(Boolean);
  const query = new URLSearchParams(queryText);
  const page = document.createElement("div");
  page.className = "page";
  fill(main, page);
  markNav(parts[0] || "jobs");
  try {
    let done;
    if (parts[0] !== "jobs") document.title = "scrapelab";
    if (parts[0] === "new") done = await submitPage(page, parts[1], query);
    else if (parts[0] === "compare") done = await comparePage(page, query);
    else if (parts[0] === "jobs" && parts[1]) {
      const job = await get(`/api/jobs/${encodeURIComponent(parts[1])}`);
      document.title = `${job.name || `${job.kind} ${job.id}`} · scrapelab`;
      done = await (parts[2] === "report" ? reportPage : JOB_PAGES[job.kind] || scrapePage)(page, job);
    } else done = await jobsPage(page, query);
    if (token !== generation) done?.(); // the user moved on while this page was loading
    else cleanup = done;
  } catch (err) {
    const missing = err instanceof ApiError && err.status === 404;
    fill(page, h("h1", {}, missing ? "Not found" : "Something went wrong"), h("p", { class: "form-error", role: "alert" }, err.message), h("p", {}, h("a", { href: "#/" }, "Back to the jobs")));
  }
  main.focus({ preventScroll: true }); // screen readers start at the new page
}

function markNav(section) {
  for (const link of document.querySelectorAll("[data-nav]")) {
    const active = link.dataset.nav === section || (section === "jobs" && link.dataset.nav === "jobs");
    if (active) link.setAttribute("aria-current", "page");
    else link.removeAttribute("aria-current");
  }
}

// A printed page shows every section: folded ones open for the printout (and stay open after),
// those the page adds while printing too (a result that arrives after the dialog opened).
const openAllSections = () => {
  for (const details of document.querySelectorAll("main details:not([open])")) details.open = true;
};
const whilePrinting = new MutationObserver(openAllSections);
window.addEventListener("beforeprint", () => {
  openAllSections();
  whilePrinting.observe(document.querySelector("main"), { childList: true, subtree: true });
});
window.addEventListener("afterprint", () => whilePrinting.disconnect());

mountUserBox(document.getElementById("user"), document.getElementById("signin"));
window.addEventListener("hashchange", route);
loadUser().finally(route);
