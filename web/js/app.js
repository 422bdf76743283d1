// The dashboard's entry point: hash routes -> pages. Each page returns a cleanup function
// (streams closed, timers stopped) that runs before the next page is shown.
//   #/            jobs list (?kind=&state=)
//   #/new/<kind>  submit a scraping run, training or evaluation
//   #/jobs/<id>   one job: the page for its kind

import { ApiError, get } from "./api.js";
import { fill, h } from "./dom.js";
import { evaluatePage } from "./pages/evaluate.js";
import { jobsPage } from "./pages/jobs.js";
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
    if (parts[0] === "new") done = await submitPage(page, parts[1]);
    else if (parts[0] === "jobs" && parts[1]) {
      const job = await get(`/api/jobs/${encodeURIComponent(parts[1])}`);
      document.title = `${job.kind} ${job.id} · scrapelab`;
      done = await (JOB_PAGES[job.kind] || scrapePage)(page, job);
    } else done = await jobsPage(page, query);
    if (token !== generation) done?.(); // the user moved on while this page was loading
    else cleanup = done;
    if (parts[0] !== "jobs") document.title = "scrapelab";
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

mountUserBox(document.getElementById("user"), document.getElementById("signin"));
window.addEventListener("hashchange", route);
loadUser().finally(route);
