// A scraping run: live forces (along the tool, into the wall) with their limits, TCP height, progress, powder, the stuck
// scraper banner with Reset/Abort, the 3D view and Rerun viewer, the event log and the files.

import { get, TERMINAL } from "../api.js";
import { fill, fmtDuration, fmtNumber, fmtPercent, h, throttle } from "../dom.js";
import { runAlerts } from "../alerts.js";
import { lineChart, powderMap } from "../chart.js";
import { freezeLive, holdLive, liveValue, Stream, streamBadge } from "../live.js";
import { loadMessageSchema, NOTABLE_SEVERITIES, onMessages, replayMessages, severityOf } from "../messages.js";
import { eventLog, filesList, jobActions, jobHeader, KIND_WORDS, powderText, powderUnmeasured, startingNotice, startingWatch } from "../widgets.js";
import { viewersCard } from "./viewers.js";

const MAX_POINTS = 1500; // telemetry frames kept for the traces (a full 24 x 5 run has a few thousand)
const COLORS = { fx: "#1f5fbf", fy: "#1b7a3a", fz: "#b3261e", total: "#5a3d00", limit: "#6b1fa3", z: "#1f5fbf", rim: "#6d6d6d" };
const WAITING_FOR_DATA = "Waiting for the first data…"; // the run has started, its first readings are on their way

/** How a pass ended, from the run's summary (`per_pass`), in words. */
function passOutcome(p) {
  const cut = { force_limit: "cut by the |Fz| limit", total_force_limit: "cut by the |F| limit" }[p.cut_by] || (p.cut_by ? `cut: ${p.cut_by.replaceAll("_", " ")}` : null);
  const words = cut || (p.reached_goal ? "reached the bottom" : "stopped before the bottom");
  return p.resumed_after_reset ? `${words} (repeated after a reset)` : words;
}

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
  let current = job; // the latest record
  const badge = streamBadge();
  // A run that has started but sent no reading yet is not "no data": its first readings are coming.
  let gotData = false;
  const status = { el: badge.el, update: (state, lastAt) => badge.update(state === "quiet" && !gotData ? "waiting" : state, lastAt) };
  const alerts = runAlerts(job, { kindWords: KIND_WORDS.scrape, reasonOf: (j) => j.progress?.run_reason || j.exit_reason || "" });
  const header = jobHeader(job, status.el);
  const errorBox = h("div", { class: "form-error", role: "alert" });
  const actions = jobActions(job, { onDone: (next) => update(next), onError: (msg) => fill(errorBox, msg) });
  const actionsHome = h("div", { class: "header-actions" }, actions.el);
  const alertsHome = h("div", { class: "header-alerts" }, alerts.el);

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
  const eta = liveValue("–", { "data-testid": "eta" });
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
      h("dt", {}, "Time left"), h("dd", {}, eta.el),
      h("dt", {}, "Robot"), h("dd", {}, robotState.el),
      h("dt", {}, "Powder recovered"), h("dd", {}, powder.el),
      h("dt", {}, "Blade on the wall"), h("dd", {}, contact.el),
    ),
  );

  // Forces and height
  const limit = job.params.force_limit_n;
  const totalLimit = job.params.total_force_limit_n;
  // Forces are the contact force on the scraper in world axes: z up, the tool's axis while it is held
  // vertical (the paper's F/T sensor sits on the flange, its z along the tool). So Fz is the drag of
  // the blade sliding down the wall, and the force into the glass is horizontal (Fx, Fy: the wall's
  // normal is horizontal). The |Fz| limit (the paper's) goes on the Fz chart only; Fx, Fy and |F|
  // have a chart of their own, with the |F| limit where one is set.
  const chartOptions = { xLabel: "simulated time (s)", xName: "t", xUnit: "s", emptyText: "No telemetry yet" };
  const forceChart = lineChart({ ...chartOptions, title: "Force along the tool, Fz (the blade's drag as it slides), over simulated time, with its limit", yLabel: "Fz (N)" });
  const dragChart = lineChart({ ...chartOptions, title: "Force into the wall, Fx and Fy (horizontal), and the total force |F|, over simulated time", yLabel: "force (N)" });
  const forceNow = { fx: liveValue("–"), fy: liveValue("–"), fz: liveValue("–", { "data-testid": "fz" }) };
  const forceCard = h(
    "section",
    { class: "card wide", "aria-labelledby": "force-title", "data-testid": "forces" },
    h("h2", { id: "force-title" }, "Forces on the scraper"),
    h("p", { class: "readout" }, "Fx ", forceNow.fx.el, " · Fy ", forceNow.fy.el, " · Fz ", forceNow.fz.el),
    h("div", { class: "two-charts" }, h("div", { "data-testid": "fz-chart" }, h("h3", {}, `Along the tool: Fz, limit ±${limit} N`), forceChart.el), h("div", { "data-testid": "drag-chart" }, h("h3", {}, totalLimit ? `Into the wall: Fx, Fy and |F|, limit ${totalLimit} N` : "Into the wall: Fx, Fy and |F| (no limit set)"), dragChart.el)),
    h("p", { class: "hint" }, `A pass is cut when |Fz| exceeds ${limit} N${totalLimit ? ` or |F| exceeds ${totalLimit} N` : ""}. Point at a chart to read its values; drag across it to zoom in.`),
    h(
      "p",
      { class: "hint safety", "data-testid": "glass-note" },
      "Forces are in world axes, z up: the tool's axis while it is held vertical, as the paper's F/T sensor on the flange measures it. ",
      `For a glass vial: the force into the glass is horizontal (Fx, Fy: the wall's normal is horizontal), and it is what can crack the glass or push the vial over. The paper's 20 N limit is on Fz, along the tool: the drag of the blade sliding down, not its press. ${totalLimit ? `The |F| limit (${totalLimit} N) bounds the press too.` : "Nothing limits the press unless |F| has a limit: set one (total_force_limit_n) for glass, lower for thin-walled vials."}`,
    ),
  );
  const heightChart = lineChart({ ...chartOptions, title: "Height of the blade tip above the vial floor", yLabel: "TCP height (mm)" });
  const heightNow = liveValue("–");
  const heightCard = h("section", { class: "card", "aria-labelledby": "height-title" }, h("h2", { id: "height-title" }, "Blade tip height"), h("p", { class: "readout" }, "TCP ", heightNow.el), heightChart.el);

  const NO_POWDER_MAP = "No powder map yet (one comes after every pass).";
  const powderNote = h("p", { class: "note" }, NO_POWDER_MAP);
  const powderBox = h("div", { "data-testid": "powder-map" }, powderNote);
  const powderAge = liveValue("");
  powderAge.el.classList.add("moment"); // when the map came: one comes after each pass, it does not go stale
  const powderHint = h("p", { class: "hint", hidden: true }, "Around the vial (left to right, region by region: each region's columns under its label) and up its wall (bottom to top); darker is more powder (the bar on the right). Updated ", powderAge.el);
  const powderCard = h(
    "section",
    { class: "card", "aria-labelledby": "powder-title" },
    h("h2", { id: "powder-title" }, "Powder left on the wall"),
    powderBox,
    powderHint,
  );

  const resultCard = h("section", { class: "card wide", hidden: true, "aria-labelledby": "result-title", "data-testid": "result" });
  const passesBody = h("div", {}, h("p", { class: "note" }, "No pass yet."));
  const passesCard = h("section", { class: "card wide", "aria-labelledby": "passes-title", "data-testid": "passes" }, h("h2", { id: "passes-title" }, "Passes"), passesBody);
  const viewers = viewersCard(job);
  const events = eventLog(job.id);
  const files = filesList(job.id);

  fill(
    root,
    header.el,
    actionsHome,
    alertsHome,
    errorBox,
    banner,
    h("div", { class: "cards" }, resultCard, progressCard, powderCard, forceCard, heightCard, passesCard, events.el, viewers.el, files.el),
  );

  const frames = []; // telemetry: the run's message file's, then the stream's
  const drawNow = () => {
    const shown = frames.slice(-MAX_POINTS);
    forceChart.draw({
      series: [{ name: "Fz", color: COLORS.fz, unit: "N", points: shown.map((f) => [f.sim_time, f.force[2]]), width: 2.5 }],
      hlines: [
        { y: limit, label: `|Fz| limit ${limit} N`, color: COLORS.limit },
        { y: -limit, label: `−${limit} N`, color: COLORS.limit, hideInLegend: true },
      ],
    });
    dragChart.draw({
      series: [
        { name: "Fx", color: COLORS.fx, unit: "N", points: shown.map((f) => [f.sim_time, f.force[0]]) },
        { name: "Fy", color: COLORS.fy, unit: "N", points: shown.map((f) => [f.sim_time, f.force[1]]), dash: "6 3" },
        { name: "|F|", color: COLORS.total, unit: "N", points: shown.map((f) => [f.sim_time, Math.hypot(...f.force)]), width: 1.5 },
      ],
      hlines: totalLimit ? [{ y: totalLimit, label: `|F| limit ${totalLimit} N`, color: COLORS.limit }] : [],
    });
    heightChart.draw({
      series: [{ name: "TCP height", color: COLORS.z, unit: "mm", points: shown.map((f) => [f.sim_time, f.tcp[2] * 1000]) }],
      hlines: [{ y: job.params.vial.height * 1000, label: "vial rim", color: COLORS.rim }],
      yMin: 0,
    });
  };
  const redraw = throttle(drawNow, 250); // telemetry may come at 25 Hz; drawing 4 times a second is plenty

  // The passes so far, from the telemetry (when, peak forces) and the run's events (what cut one);
  // the run's summary replaces them at the end. Keyed "region/pass", in the order they ran.
  const passes = new Map();
  let summaryPasses = null;
  const drawPasses = throttle(() => renderPasses(passesBody, summaryPasses, passes), 500);

  function onTelemetry(msg) {
    if (!Array.isArray(msg.force) || !Array.isArray(msg.tcp)) return;
    if (frames.length && msg.sim_time <= frames.at(-1).sim_time) return; // already have it (history + stream overlap)
    gotData = true;
    frames.push(msg);
    if (Number.isInteger(msg.region) && Number.isInteger(msg.pass)) {
      const key = `${msg.region}/${msg.pass}`;
      const entry = passes.get(key) || { region: msg.region, pass: msg.pass, from: msg.sim_time, to: msg.sim_time, wallFrom: msg.t, wallTo: msg.t, peak: 0, peakFz: 0, outcome: null };
      entry.to = msg.sim_time;
      entry.wallTo = msg.t;
      entry.peak = Math.max(entry.peak, Math.hypot(...msg.force));
      entry.peakFz = Math.max(entry.peakFz, Math.abs(msg.force[2]));
      passes.set(key, entry);
      drawPasses();
    }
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
    showEmpty(text);
    powderNote.textContent = text || NO_POWDER_MAP;
    powderNote.classList.toggle("starting", Boolean(text));
  });
  // An empty chart of a run that runs says its data is on its way, not that there is none.
  function showEmpty(text = "") {
    const waiting = !text && !TERMINAL.has(current.state);
    for (const chart of [forceChart, dragChart, heightChart]) chart.setEmpty(text || (waiting ? WAITING_FOR_DATA : "No telemetry"), { starting: Boolean(text) || waiting });
  }

  function onEvent(msg, vocabulary) {
    if (!Number.isInteger(msg.region) || !Number.isInteger(msg.pass)) return;
    const entry = passes.get(`${msg.region}/${msg.pass}`);
    // What cut a pass (or stopped it): the run's own warnings and errors about it.
    if (entry && NOTABLE_SEVERITIES.includes(severityOf(vocabulary, msg.kind))) {
      entry.outcome = msg.message;
      drawPasses();
    }
  }

  function onPowder(msg) {
    if (!Array.isArray(msg.cells)) return;
    fill(powderBox, powderMap(msg.cells, job.params.regions));
    powderAge.set("", msg.t);
    powderHint.hidden = false;
  }

  function onProgress(p, t) {
    if (Number.isFinite(p.regions)) {
      gotData = true;
      region.set(`${p.region + 1} of ${p.regions}`, t);
      pass.set(`${p.pass + 1} of ${p.passes}`, t);
      showEta(p, t);
    }
    if (Number.isFinite(p.powder_recovered)) powder.set(fmtPercent(p.powder_recovered), t);
  }

  // Time left: the passes still to run at the pace of those done (wall clock, from the telemetry
  // of each pass), as training shows its ETA. Regions skipped as clean make it shorter.
  function showEta(p, t) {
    if (TERMINAL.has(current.state)) return;
    const planned = (job.params.only_regions?.length || p.regions) * p.passes;
    const selected = job.params.only_regions?.length ? job.params.only_regions : null;
    const regionsBefore = selected ? Math.max(selected.indexOf(p.region), 0) : p.region;
    const started = regionsBefore * p.passes + p.pass; // passes before the current one
    const timed = [...passes.values()].filter((e) => Number.isFinite(e.wallFrom) && Number.isFinite(e.wallTo) && e.wallTo > e.wallFrom);
    const done = timed.slice(0, -1); // the last one is still running
    if (!done.length || started <= 0) {
      eta.set("estimated after the first pass", t);
      return;
    }
    const perPass = done.reduce((sum, e) => sum + (e.wallTo - e.wallFrom), 0) / done.length;
    eta.set(`about ${fmtDuration(perPass * Math.max(planned - started, 0))}`, t);
  }

  function onState(msg) {
    robotState.set(msg.state.replaceAll("_", " "), msg.t);
    if (msg.state === "needs_attention") waitingSince.set("", msg.t);
  }

  function update(next) {
    current = next;
    starting.job(next);
    header.update(next);
    actions.update(next);
    viewers.update(next);
    alerts.update(next);
    onProgress(next.progress || {}, next.progress?.t);
    if (next.progress?.run_state) robotState.set(next.progress.run_state.replaceAll("_", " "), next.progress.t);
    const waiting = next.state === "needs_attention";
    banner.hidden = !waiting;
    holdLive(root, waiting); // the run holds still while it waits: its readings are not stale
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
    eta.set(next.state === "succeeded" ? "none: done" : `none: ${next.state}`);
    const showPasses = (perPass) => {
      summaryPasses = perPass;
      renderPasses(passesBody, summaryPasses, passes);
    };
    if (Array.isArray(next.result?.per_pass)) showPasses(next.result.per_pass);
    else if (next.result) {
      // The job record's result is compact: every pass's outcome is in the run's summary.json.
      get(`/api/jobs/${encodeURIComponent(next.id)}/files/summary.json`)
        .then((summary) => Array.isArray(summary?.per_pass) && showPasses(summary.per_pass))
        .catch(() => {}); // no summary (a run that never started): the table keeps what the page saw
    }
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
  await replayMessages(job.id, onMessages({ telemetry: onTelemetry, powder: onPowder, progress: (msg) => onProgress(msg, msg.t), state: onState, event: (msg) => onEvent(msg, vocabulary) }, { vocabulary, onRunMessage }));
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
        event: (msg) => {
          onEvent(msg, vocabulary);
          refreshEvents();
        },
      },
      { vocabulary, onRunMessage },
    );
    // Quiet is for a run that should be talking: not one whose worker is still starting.
    const expectTraffic = () => !starting.waiting && (current.state === "running" || current.state === "needs_attention");
    stream = new Stream(job.links.stream, handlers, { onStatus: status.update, quietAfterS: 8, expectTraffic });
  }
  update(job);
  showEmpty(starting.text); // "Starting the worker…" until the run's first message, not "Waiting for the first data…"
  return () => {
    stream?.close();
    actions.dispose();
    alerts.dispose();
    viewers.dispose();
  };
}

/** The passes table: from the run's summary once it ended (`per_pass`), else what the page saw. */
function renderPasses(body, summary, seen) {
  const rows = summary
    ? summary.map((p) => {
        const timed = seen.get(`${p.region}/${p.pass_index}`);
        return { region: p.region, pass: p.pass_index, peak: p.peak_force_n, peakFz: p.peak_fz_n, outcome: passOutcome(p), duration: timed ? timed.to - timed.from : null };
      })
    : [...seen.values()].map((e, i, all) => ({ ...e, duration: e.to - e.from, outcome: e.outcome || (i === all.length - 1 ? "running" : "done") }));
  if (!rows.length) {
    fill(body, h("p", { class: "note" }, "No pass yet."));
    return;
  }
  fill(
    body,
    h(
      "div",
      { class: "table-scroll", tabindex: 0, role: "region", "aria-label": "Passes of the run" },
      h(
        "table",
        { class: "files passes", "data-testid": "passes-table" },
        h("thead", {}, h("tr", {}, ["Region", "Pass", "Peak |F|", "Peak |Fz|", "Outcome: what ended it", "Duration (simulated)"].map((c, i) => h("th", { scope: "col", class: i > 1 && i < 4 ? "num" : i === 5 ? "num" : null }, c)))),
        h(
          "tbody",
          {},
          rows.map((r) =>
            h(
              "tr",
              { "data-region": r.region + 1, "data-pass": r.pass + 1 },
              h("td", {}, r.region + 1),
              h("td", {}, r.pass + 1),
              h("td", { class: "num" }, `${fmtNumber(r.peak, 1)} N`),
              h("td", { class: "num" }, `${fmtNumber(r.peakFz, 1)} N`),
              h("td", {}, r.outcome),
              h("td", { class: "num" }, Number.isFinite(r.duration) ? fmtDuration(r.duration) : "–"),
            ),
          ),
        ),
      ),
    ),
  );
}

function targetWords(r) {
  if (powderUnmeasured(r)) return "not judged (powder not measured)";
  if (r.target_met) return "met";
  return r.passes_cut > 0 ? "not met (passes were cut by a force limit)" : "not met";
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
      // Two clocks, each named: how long the job took (as the jobs list shows it) and the robot's own time.
      h("dt", {}, "Run time (wall clock)"), h("dd", { "data-testid": "result-wall-time" }, fmtDuration(Number.isFinite(job.duration_s) ? job.duration_s : r.duration_s)),
      h("dt", {}, "Simulated time"), h("dd", { "data-testid": "result-sim-time" }, fmtDuration(r.sim_time_s)),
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
