// A scraping run: live forces with the |Fz| limit, TCP height, progress, powder, the stuck
// scraper banner with Reset/Abort, the 3D view and Rerun viewer, the event log and the files.

import { get, TERMINAL } from "../api.js";
import { fill, fmtDuration, fmtNumber, fmtPercent, h, throttle } from "../dom.js";
import { lineChart, powderMap } from "../chart.js";
import { freezeLive, liveValue, Stream, streamBadge } from "../live.js";
import { loadMessageSchema, onMessages, replayMessages } from "../messages.js";
import { eventLog, filesList, jobActions, jobHeader, powderText, powderUnmeasured, startingNotice, startingWatch } from "../widgets.js";
import { viewersCard } from "./viewers.js";

const MAX_POINTS = 1500; // telemetry frames kept for the traces (a full 24 x 5 run has a few thousand)
const COLORS = { fx: "#1f5fbf", fy: "#1b7a3a", fz: "#b3261e", limit: "#6b1fa3", z: "#1f5fbf", rim: "#6d6d6d" };

/** Why a run waits for a person, from its reason: what the banner says and asks. */
const WAITING_FOR = {
  stuck: { title: "The scraper is stuck: the run is waiting for you", todo: "Free the scraper by hand and check that the vial stands upright in its rack." },
  unreachable: { title: "The robot does not answer: the run is waiting for you", todo: "Check the arm's network cable and its control box; once the arm answers, Reset reconnects to it." },
  fault: { title: "The arm stopped itself: the run is waiting for you", todo: "Look at the arm and clear what it met (its lights and Desk say why it stopped)." },
};

function waitingKind(reason) {
  if (reason.includes("robot unreachable") || reason.includes("rig unreachable")) return "unreachable";
  if (reason.startsWith("the arm stopped")) return "fault";
  return "stuck";
}

export async function scrapePage(root, job) {
  let stream = null; // opened once the page is drawn; any handler may end it
  const status = streamBadge();
  const header = jobHeader(job, status.el);
  const errorBox = h("div", { class: "form-error", role: "alert" });
  const actions = jobActions(job, { onDone: (next) => update(next), onError: (msg) => fill(errorBox, msg) });
  const actionsHome = h("div", { class: "header-actions" }, actions.el);

  const reason = h("p", { class: "banner-reason", "data-testid": "run-reason" });
  const waitingSince = liveValue("");
  waitingSince.el.classList.add("moment");
  const banner = h(
    "section",
    { class: "banner stuck", role: "alert", hidden: true, "data-testid": "stuck-banner", "aria-labelledby": "stuck-title" },
    h("h2", { id: "stuck-title" }, "The scraper is stuck: the run is waiting for you"),
    reason,
    h(
      "ol",
      { class: "banner-steps" },
      h("li", {}, "Go to the robot. It holds still while it waits."),
      h("li", { "data-testid": "banner-what-to-do" }, "Free the scraper by hand and check that the vial stands upright in its rack."),
      h("li", {}, h("strong", {}, "Reset"), ": the robot re-homes and repeats the interrupted pass. Or ", h("strong", {}, "Abort"), " to end the run."),
    ),
    h("p", { class: "meta" }, "Stuck since ", waitingSince.el),
    h("div", { class: "banner-actions" }),
  );

  // Progress
  const region = liveValue("–", { "data-testid": "region" });
  const pass = liveValue("–", { "data-testid": "pass" });
  const robotState = liveValue("–");
  const powder = liveValue("–", { "data-testid": "powder-recovered" });
  const contact = liveValue("–");
  const progressStarting = startingNotice();
  const progressCard = h(
    "section",
    { class: "card", "aria-labelledby": "progress-title" },
    h("h2", { id: "progress-title" }, "Progress"),
    progressStarting.el,
    h(
      "dl",
      { class: "stats" },
      h("dt", {}, "Region"), h("dd", {}, region.el),
      h("dt", {}, "Pass"), h("dd", {}, pass.el),
      h("dt", {}, "Robot"), h("dd", {}, robotState.el),
      h("dt", {}, "Powder recovered"), h("dd", {}, powder.el),
      h("dt", {}, "Blade on the wall"), h("dd", {}, contact.el),
    ),
  );

  // Forces and height
  const limit = job.params.force_limit_n;
  const totalLimit = job.params.total_force_limit_n;
  const forceChart = lineChart({ title: "Contact forces on the scraper over simulated time", xLabel: "simulated time (s)", yLabel: "force (N)", emptyText: "No telemetry yet" });
  const forceNow = { fx: liveValue("–"), fy: liveValue("–"), fz: liveValue("–", { "data-testid": "fz" }) };
  const forceCard = h(
    "section",
    { class: "card wide", "aria-labelledby": "force-title" },
    h("h2", { id: "force-title" }, "Forces on the scraper"),
    h("p", { class: "readout" }, "Fx ", forceNow.fx.el, " · Fy ", forceNow.fy.el, " · Fz ", forceNow.fz.el),
    forceChart.el,
    h("p", { class: "hint" }, `A pass is cut when |Fz| exceeds ${limit} N${totalLimit ? ` or |F| exceeds ${totalLimit} N` : ""}.`),
  );
  const heightChart = lineChart({ title: "Height of the blade tip above the vial floor", xLabel: "simulated time (s)", yLabel: "TCP height (mm)", emptyText: "No telemetry yet" });
  const heightNow = liveValue("–");
  const heightCard = h("section", { class: "card", "aria-labelledby": "height-title" }, h("h2", { id: "height-title" }, "Blade tip height"), h("p", { class: "readout" }, "TCP ", heightNow.el), heightChart.el);

  const NO_POWDER_MAP = "No powder map yet (one comes after every pass).";
  const powderNote = h("p", { class: "note" }, NO_POWDER_MAP);
  const powderBox = h("div", { "data-testid": "powder-map" }, powderNote);
  const powderAge = liveValue("");
  const powderHint = h("p", { class: "hint", hidden: true }, "Around the vial (left to right, by region) and up its wall (bottom to top); darker is more powder. Updated ", powderAge.el);
  const powderCard = h(
    "section",
    { class: "card", "aria-labelledby": "powder-title" },
    h("h2", { id: "powder-title" }, "Powder left on the wall"),
    powderBox,
    powderHint,
  );

  const resultCard = h("section", { class: "card wide", hidden: true, "aria-labelledby": "result-title", "data-testid": "result" });
  const viewers = viewersCard(job);
  const events = eventLog(job.id);
  const files = filesList(job.id);

  fill(
    root,
    header.el,
    actionsHome,
    errorBox,
    banner,
    h("div", { class: "cards" }, resultCard, progressCard, powderCard, forceCard, heightCard, events.el, viewers.el, files.el),
  );

  const frames = []; // telemetry: the run's message file's, then the stream's
  const drawNow = () => {
    const shown = frames.slice(-MAX_POINTS);
    forceChart.draw({
      series: [
        { name: "Fx", color: COLORS.fx, points: shown.map((f) => [f.sim_time, f.force[0]]) },
        { name: "Fy", color: COLORS.fy, points: shown.map((f) => [f.sim_time, f.force[1]]), dash: "6 3" },
        { name: "Fz", color: COLORS.fz, points: shown.map((f) => [f.sim_time, f.force[2]]), width: 2.5 },
      ],
      hlines: [
        { y: limit, label: `|Fz| limit ${limit} N`, color: COLORS.limit },
        { y: -limit, label: `−${limit} N`, color: COLORS.limit, hideInLegend: true },
      ],
    });
    heightChart.draw({
      series: [{ name: "TCP height", color: COLORS.z, points: shown.map((f) => [f.sim_time, f.tcp[2] * 1000]) }],
      hlines: [{ y: job.params.vial.height * 1000, label: "vial rim", color: COLORS.rim }],
      yMin: 0,
    });
  };
  const redraw = throttle(drawNow, 250); // telemetry may come at 25 Hz; drawing 4 times a second is plenty

  function onTelemetry(msg) {
    if (!Array.isArray(msg.force) || !Array.isArray(msg.tcp)) return;
    if (frames.length && msg.sim_time <= frames.at(-1).sim_time) return; // already have it (history + stream overlap)
    frames.push(msg);
    if (frames.length > MAX_POINTS * 2) frames.splice(0, frames.length - MAX_POINTS);
    forceNow.fx.set(`${fmtNumber(msg.force[0], 1)} N`, msg.t);
    forceNow.fy.set(`${fmtNumber(msg.force[1], 1)} N`, msg.t);
    forceNow.fz.set(`${fmtNumber(msg.force[2], 1)} N`, msg.t);
    heightNow.set(`${fmtNumber(msg.tcp[2] * 1000, 1)} mm`, msg.t);
    contact.set(msg.contact ? "yes" : "no", msg.t);
    redraw();
  }

  // Until the run's first message its panels say that the worker is starting, not that data is missing.
  const starting = startingWatch(job, (text) => {
    progressStarting.set(text);
    for (const chart of [forceChart, heightChart]) chart.setEmpty(text || "No telemetry yet", { starting: Boolean(text) });
    powderNote.textContent = text || NO_POWDER_MAP;
    powderNote.classList.toggle("starting", Boolean(text));
  });

  function onPowder(msg) {
    if (!Array.isArray(msg.cells)) return;
    fill(powderBox, powderMap(msg.cells, job.params.regions));
    powderAge.set("", msg.t);
    powderHint.hidden = false;
  }

  function onProgress(p, t) {
    if (Number.isFinite(p.regions)) {
      region.set(`${p.region + 1} of ${p.regions}`, t);
      pass.set(`${p.pass + 1} of ${p.passes}`, t);
    }
    if (Number.isFinite(p.powder_recovered)) powder.set(fmtPercent(p.powder_recovered), t);
  }

  function onState(msg) {
    robotState.set(msg.state.replaceAll("_", " "), msg.t);
    if (msg.state === "needs_attention") waitingSince.set("", msg.t);
  }

  let current = job;
  function update(next) {
    current = next;
    starting.job(next);
    header.update(next);
    actions.update(next);
    viewers.update(next);
    onProgress(next.progress || {}, next.progress?.t);
    if (next.progress?.run_state) robotState.set(next.progress.run_state.replaceAll("_", " "), next.progress.t);
    const waiting = next.state === "needs_attention";
    banner.hidden = !waiting;
    // One set of buttons: inside the banner while the run waits, under the header otherwise.
    (waiting ? banner.querySelector(".banner-actions") : actionsHome).append(actions.el);
    if (waiting) {
      reason.textContent = next.progress?.run_reason || "The run stopped and waits for an operator.";
      const why = WAITING_FOR[waitingKind(reason.textContent)];
      banner.querySelector("#stuck-title").textContent = why.title;
      banner.querySelector("[data-testid=banner-what-to-do]").textContent = why.todo;
      if (!waitingSince.el.dataset.at) waitingSince.set("", next.progress?.t);
    } else waitingSince.el.dataset.at = "";
    if (TERMINAL.has(next.state)) finished(next);
  }

  function finished(next) {
    stream?.end();
    status.update("ended");
    if (next.result?.powder_recovered !== undefined) powder.set(powderText(next.result));
    if (powderUnmeasured(next.result) && powderBox.contains(powderNote)) powderNote.textContent = "No powder map: this robot cannot measure the powder (powder not measured).";
    freezeLive(root);
    showResult(resultCard, next);
    events.refresh();
    files.refresh();
  }

  const vocabulary = await loadMessageSchema();
  const onRunMessage = () => starting.heard();
  // The run's message file has every frame so far; the stream adds the rest.
  await replayMessages(job.id, onMessages({ telemetry: onTelemetry, powder: onPowder, progress: (msg) => onProgress(msg, msg.t), state: onState }, { vocabulary, onRunMessage }));
  drawNow();
  const refreshEvents = throttle(() => events.refresh(), 500);
  if (!TERMINAL.has(job.state)) {
    const handlers = onMessages(
      {
        job: (msg) => {
          update(msg.job);
          refreshEvents();
        },
        telemetry: onTelemetry,
        powder: onPowder,
        progress: (msg) => onProgress(msg, msg.t),
        state: (msg) => {
          onState(msg);
          refreshEvents();
        },
        event: refreshEvents,
      },
      { vocabulary, onRunMessage },
    );
    // Quiet is for a run that should be talking: not one whose worker is still starting.
    const expectTraffic = () => !starting.waiting && (current.state === "running" || current.state === "needs_attention");
    stream = new Stream(job.links.stream, handlers, { onStatus: status.update, quietAfterS: 8, expectTraffic });
  }
  update(job);
  return () => {
    stream?.close();
    actions.dispose();
  };
}

function targetWords(r) {
  if (powderUnmeasured(r)) return "not judged (powder not measured)";
  return r.target_met ? "met" : "not met";
}

function showResult(card, job) {
  const r = job.result;
  card.hidden = false;
  if (!r) {
    fill(card, h("h2", { id: "result-title" }, "Result"), h("p", {}, `The run ended ${job.state}: ${job.exit_reason || "no reason recorded"}.`));
    return;
  }
  const unmeasured = powderUnmeasured(r);
  fill(
    card,
    h("h2", { id: "result-title" }, "Result"),
    h(
      "dl",
      { class: "stats row" },
      h("dt", {}, "Outcome"), h("dd", {}, `${r.state}: ${r.reason}`),
      h("dt", {}, "Powder recovered"), h("dd", { "data-testid": "result-powder" }, powderText(r)),
      Number.isFinite(r.powder_target) ? [h("dt", {}, "Powder target"), h("dd", { "data-testid": "result-target" }, `${fmtPercent(r.powder_target, 0)}: ${targetWords(r)}`)] : null,
      h("dt", {}, "Passes"), h("dd", {}, `${r.passes_done} done, ${r.passes_reached_goal} reached the bottom${r.passes_cut ? `, ${r.passes_cut} cut by the force limit` : ""}`),
      h("dt", {}, "Regions"), h("dd", {}, `${(r.regions_scraped || []).length} scraped${r.regions_skipped?.length ? `, ${r.regions_skipped.length} skipped` : ""}`),
      h("dt", {}, "Duration"), h("dd", {}, `${fmtDuration(r.duration_s)} (${fmtNumber(r.sim_time_s, 1)} s simulated)`),
    ),
    r.per_region?.length
      ? h(
          "details",
          {},
          h("summary", {}, "Per region"),
          h(
            "table",
            { class: "files" },
            h("thead", {}, h("tr", {}, ["Region", "Passes", "Reached bottom", "Powder removed"].map((c) => h("th", { scope: "col" }, c)))),
            h("tbody", {}, r.per_region.map((row) => h("tr", {}, h("td", {}, row.region + 1), h("td", {}, row.passes), h("td", {}, row.reached_goal), h("td", {}, unmeasured ? "not measured" : fmtPercent(row.powder_removed))))),
          ),
        )
      : null,
  );
}
