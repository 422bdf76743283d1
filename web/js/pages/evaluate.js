// An evaluation: the policy's success rate and each episode (GET /api/jobs/{id}/metrics).

import { get, TERMINAL } from "../api.js";
import { fill, fmtNumber, fmtPercent, h } from "../dom.js";
import { freezeLive, Stream, streamBadge } from "../live.js";
import { loadMessageSchema, onMessages } from "../messages.js";
import { eventLog, filesList, jobActions, jobHeader, KIND_WORDS, startingWatch } from "../widgets.js";
import { runAlerts } from "../alerts.js";
import { viewersCard } from "./viewers.js";

export async function evaluatePage(root, job) {
  let stream = null; // opened once the page is drawn; any handler may end it
  const status = streamBadge();
  const header = jobHeader(job, status.el);
  const errorBox = h("div", { class: "form-error", role: "alert" });
  const actions = jobActions(job, { onDone: (next) => update(next), onError: (msg) => fill(errorBox, msg) });
  const resultNote = h("p", { class: "note", "data-testid": "evaluating" }, "Evaluating…");
  const resultCard = h("section", { class: "card wide", "aria-labelledby": "eval-result" }, h("h2", { id: "eval-result" }, "Result"), resultNote);
  const alerts = runAlerts(job, { kindWords: KIND_WORDS.evaluate });
  const events = eventLog(job.id);
  const files = filesList(job.id);
  const viewers = viewersCard(job); // the Rerun recording of its episodes, where the job has one
  fill(root, header.el, h("div", { class: "header-actions" }, actions.el), h("div", { class: "header-alerts" }, alerts.el), errorBox, h("div", { class: "cards" }, resultCard, viewers.el, events.el, files.el));

  // Until the run's first message: the worker is starting (the policy, the environment), not evaluating yet.
  const starting = startingWatch(job, (text) => {
    resultNote.textContent = text || "Evaluating…";
    resultNote.classList.toggle("starting", Boolean(text));
    if (text) resultNote.dataset.testid = "starting";
    else resultNote.dataset.testid = "evaluating";
  });

  async function showResult(next) {
    const metrics = await get(`/api/jobs/${job.id}/metrics`).catch(() => null);
    const r = next.result || {};
    fill(
      resultCard,
      h("h2", { id: "eval-result" }, "Result"),
      h(
        "dl",
        { class: "stats row" },
        h("dt", {}, "Policy"), h("dd", {}, next.params.policy),
        h("dt", {}, "Task"), h("dd", {}, r.env_id || next.params.env_id || "the policy's own"),
        h("dt", {}, "Success within the force limits"), h("dd", { "data-testid": "success-rate" }, fmtPercent(r.success_rate, 0)),
        Number.isFinite(r.goal_rate) ? [h("dt", {}, "Reached the goal (force not counted)"), h("dd", { "data-testid": "goal-rate" }, fmtPercent(r.goal_rate, 0))] : null,
        Number.isFinite(r.over_fz_limit) ? [h("dt", {}, `Over the |Fz| limit (${fmtNumber(r.force_limit_n, 0)} N)`), h("dd", { "data-testid": "over-fz-limit" }, `${fmtPercent(r.over_fz_limit, 0)} of episodes, peak ${fmtNumber(r.peak_fz_n, 1)} N`)] : null,
        Number.isFinite(r.over_limit) ? [h("dt", {}, `Over the |F| limit (${fmtNumber(r.total_force_limit_n, 0)} N)`), h("dd", { "data-testid": "over-limit" }, `${fmtPercent(r.over_limit, 0)} of episodes, peak ${fmtNumber(r.peak_force_n, 1)} N`)] : null,
        h("dt", {}, "Mean return"), h("dd", {}, fmtNumber(r.mean_return, 1)),
        h("dt", {}, "Mean length"), h("dd", {}, `${fmtNumber(r.mean_length, 1)} steps`),
      ),
      metrics?.episodes?.length
        ? h(
            "table",
            { class: "files episodes" },
            h("thead", {}, h("tr", {}, ["Seed", "Success", "Peak |F| (N)", "Return", "Steps", "Powder removed"].map((c, i) => h("th", { scope: "col", class: i > 1 ? "num" : null }, c)))),
            h("tbody", {}, metrics.episodes.map((e) => h("tr", {}, h("td", {}, e.seed), h("td", {}, episodeVerdict(e)), h("td", { class: "num" }, fmtNumber(e.peak_force_n, 1)), h("td", { class: "num" }, fmtNumber(e.return, 1)), h("td", { class: "num" }, e.length), h("td", { class: "num" }, fmtPercent(e.powder_removed))))),
          )
        : null,
    );
  }

  function update(next) {
    starting.job(next);
    header.update(next);
    actions.update(next);
    viewers.update(next);
    alerts.update(next);
    if (TERMINAL.has(next.state)) {
      stream?.end();
      status.update("ended");
      freezeLive(root);
      if (next.state === "succeeded") showResult(next);
      else fill(resultCard, h("h2", { id: "eval-result" }, "Result"), h("p", {}, `Ended ${next.state}: ${next.exit_reason || ""}`));
      events.refresh();
      files.refresh();
    }
  }
  if (!TERMINAL.has(job.state)) {
    const handlers = onMessages({ job: (msg) => update(msg.job), event: () => events.refresh() }, { vocabulary: await loadMessageSchema(), onRunMessage: () => starting.heard() });
    stream = new Stream(job.links.stream, handlers, { onStatus: status.update, expectTraffic: () => false });
  }
  update(job);
  return () => {
    stream?.close();
    actions.dispose();
    alerts.dispose();
    viewers.dispose();
  };
}

/** An episode's success as the evaluation counts it: an episode over a force limit is not one. */
function episodeVerdict(e) {
  if (e.success) return "yes";
  return e.reached_goal && e.within_limits === false ? "no: over a force limit" : "no";
}
