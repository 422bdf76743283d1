// A training job or experiment: success rate and return over steps for each seed and as mean ±
// standard error (GET /api/jobs/{id}/metrics), curriculum stages, steps/s and ETA, saved models.

import { get, TERMINAL } from "../api.js";
import { fill, fmtDuration, fmtNumber, fmtPercent, h, throttle } from "../dom.js";
import { lineChart } from "../chart.js";
import { freezeLive, liveValue, Stream, streamBadge } from "../live.js";
import { loadMessageSchema, onMessages } from "../messages.js";
import { eventLog, filesList, jobActions, jobHeader, KIND_WORDS, progressBar, startingNotice, startingWatch } from "../widgets.js";
import { runAlerts } from "../alerts.js";
import { viewersCard } from "./viewers.js";

const SEED_COLORS = ["#1f5fbf", "#b3261e", "#1b7a3a", "#8a4f00", "#6b1fa3", "#00707a", "#a3004f", "#4d5b00"];
const MEAN_COLOR = "#111111";
const GOAL_COLOR = "#6b6f76"; // the goal reached, force not counted (the paper's success)

export async function trainPage(root, job) {
  let stream = null; // opened once the page is drawn; any handler may end it
  const status = streamBadge();
  const header = jobHeader(job, status.el);
  const errorBox = h("div", { class: "form-error", role: "alert" });
  const actions = jobActions(job, { onDone: (next) => update(next), onError: (msg) => fill(errorBox, msg) });
  const alerts = runAlerts(job, { kindWords: KIND_WORDS.train });

  const steps = liveValue("–", { "data-testid": "steps" });
  const rate = liveValue("–", { "data-testid": "steps-per-s" });
  const eta = liveValue("–", { "data-testid": "eta" });
  const stage = liveValue("–");
  const bar = h("div", {});
  const seedsTable = h("div", {});
  const progressStarting = startingNotice();
  const progressCard = h(
    "section",
    { class: "card", "aria-labelledby": "train-progress" },
    h("h2", { id: "train-progress" }, "Progress"),
    progressStarting.el,
    bar,
    h("dl", { class: "stats" }, h("dt", {}, "Steps"), h("dd", {}, steps.el), h("dt", {}, "Speed"), h("dd", {}, rate.el), h("dt", {}, "Time left"), h("dd", {}, eta.el), h("dt", {}, "Stage"), h("dd", {}, stage.el)),
    seedsTable,
  );

  const successChart = lineChart({ title: "Evaluation success within the force limits over training steps", xLabel: "environment steps (per seed)", yLabel: "success rate (%)", emptyText: "No evaluation yet", xName: "steps" });
  const returnChart = lineChart({ title: "Mean evaluation return over training steps", xLabel: "environment steps (per seed)", yLabel: "mean return", emptyText: "No evaluation yet", xName: "steps" });
  const seedCount = (job.params.seeds || [job.params.seed]).length;
  const explain = seedCount > 1 ? `Thin lines: each of the ${seedCount} seeds; thick line: their mean, shaded ± one standard error.` : "One seed.";
  const metricsAge = liveValue("");
  metricsAge.el.classList.add("moment"); // when the curves were fetched: evaluations come minutes apart, the curves are not stale between them
  const chartsCard = h(
    "section",
    { class: "card wide", "aria-labelledby": "curves-title", "data-testid": "curves" },
    h("h2", { id: "curves-title" }, "Learning curves"),
    h("p", { class: "hint" }, explain, " Updated ", metricsAge.el),
    h("div", { class: "two-charts" }, h("div", {}, h("h3", {}, "Success within the force limits"), successChart.el), h("div", {}, h("h3", {}, "Return"), returnChart.el)),
  );
  const stagesCard = h("section", { class: "card", "aria-labelledby": "stages-title", "data-testid": "curriculum" });
  const models = filesList(job.id, { title: "Saved models", filter: (f) => f.path.endsWith(".zip"), emptyText: "No model saved yet (the first checkpoint comes after a few thousand steps)." });
  const files = filesList(job.id, { title: "All files", filter: (f) => !f.path.endsWith(".zip") });
  files.el.classList.add("wide");
  const events = eventLog(job.id);
  const viewers = viewersCard(job); // the Rerun recording of its evaluations, where the job has one
  const policiesCard = h("section", { class: "card wide", "aria-labelledby": "policies-title", "data-testid": "trained-policies" });

  fill(root, header.el, h("div", { class: "header-actions" }, actions.el), h("div", { class: "header-alerts" }, alerts.el), errorBox, h("div", { class: "cards" }, progressCard, stagesCard, chartsCard, policiesCard, models.el, events.el, viewers.el, files.el));

  // Until the run's first message its panels say that the worker is starting (torch, the
  // environments: seconds), not that there is no evaluation.
  const starting = startingWatch(job, (text) => {
    progressStarting.set(text);
    for (const chart of [successChart, returnChart]) chart.setEmpty(text || "No evaluation yet", { starting: Boolean(text) });
  });

  let metrics = null;
  let current = job;
  async function loadMetrics() {
    try {
      metrics = await get(`/api/jobs/${job.id}/metrics`);
    } catch {
      return;
    }
    metricsAge.set("");
    drawCurves(metrics, successChart, returnChart);
    renderStages(stagesCard, current, metrics);
  }
  const refreshMetrics = throttle(loadMetrics, 2000);
  const refreshFiles = throttle(() => models.refresh(), 15000);

  function onProgress(p, t) {
    if (!Number.isFinite(p.total_steps)) return;
    fill(bar, progressBar(p.total_steps ? p.steps / p.total_steps : 0, "training progress"));
    steps.set(`${p.steps.toLocaleString()} of ${p.total_steps.toLocaleString()}`, t);
    if (Number.isFinite(p.steps_per_s)) rate.set(`${fmtNumber(p.steps_per_s, 0)} steps/s`, t);
    if (Number.isFinite(p.eta_s)) eta.set(fmtDuration(p.eta_s), t);
    const perSeed = Object.entries(p.seeds || {});
    const stages = [...new Set(perSeed.map(([, s]) => s.stage).filter(Boolean))];
    stage.set(stages.join(", ") || p.stage || "–", t);
    if (perSeed.length > 1) {
      fill(
        seedsTable,
        h(
          "table",
          { class: "files" },
          h("thead", {}, h("tr", {}, ["Seed", "State", "Steps", "Stage", "Steps/s"].map((c) => h("th", { scope: "col" }, c)))),
          h("tbody", {}, perSeed.map(([name, s]) => h("tr", {}, h("td", {}, name.replace("seed_", "")), h("td", {}, s.state), h("td", { class: "num" }, s.steps?.toLocaleString()), h("td", {}, s.stage || "–"), h("td", { class: "num" }, fmtNumber(s.steps_per_s, 0))))),
        ),
      );
    }
  }

  function update(next) {
    current = next;
    starting.job(next);
    header.update(next);
    actions.update(next);
    viewers.update(next);
    alerts.update(next);
    onProgress(next.progress || {}, next.progress?.t);
    if (TERMINAL.has(next.state)) {
      // The last progress record's speed is that of its final moment (often 0): the average says more.
      const done = next.progress?.steps;
      if (Number.isFinite(done) && next.duration_s > 0) rate.set(`${fmtNumber(done / next.duration_s, 0)} steps/s on average`);
      eta.set(next.state === "succeeded" ? "none: done" : `none: ${next.state}`);
      stream?.end();
      status.update("ended");
      loadMetrics().then(() => freezeLive(root));
      freezeLive(root);
      models.refresh();
      files.refresh();
      events.refresh();
      showPolicies(policiesCard, next);
    }
  }

  renderStages(stagesCard, job, null);
  showPolicies(policiesCard, job);
  await loadMetrics();
  if (!TERMINAL.has(job.state)) {
    const handlers = onMessages(
      {
        job: (msg) => {
          update(msg.job);
          events.refresh();
        },
        progress: (msg) => onProgress(msg, msg.t),
        metrics: () => {
          refreshMetrics();
          refreshFiles();
        },
        event: () => events.refresh(),
      },
      { vocabulary: await loadMessageSchema(), onRunMessage: () => starting.heard() },
    );
    const expectTraffic = () => !starting.waiting && current.state === "running";
    stream = new Stream(job.links.stream, handlers, { onStatus: status.update, quietAfterS: 10, expectTraffic });
  }
  update(job);
  return () => {
    stream?.close();
    actions.dispose();
    alerts.dispose();
    viewers.dispose();
  };
}

function drawCurves(metrics, successChart, returnChart) {
  const seeds = Object.entries(metrics.seeds || {});
  const many = seeds.length > 1;
  const curve = (key, scale) => {
    const series = seeds.map(([name, data], i) => ({
      name: `seed ${name.replace("seed_", "")}`,
      color: SEED_COLORS[i % SEED_COLORS.length],
      width: many ? 1.25 : 2.5,
      markers: !many,
      unit: scale === 100 ? "%" : "",
      points: data.evals.map((e) => [e.steps, e[key] * scale]),
    }));
    const mean = metrics.mean?.[key] || [];
    const bands = [];
    if (many && mean.length) {
      series.push({ name: "mean ± s.e.", color: MEAN_COLOR, width: 3, markers: true, unit: scale === 100 ? "%" : "", points: mean.map((m) => [m.steps, m.mean * scale]) });
      bands.push({ color: MEAN_COLOR, points: mean.map((m) => [m.steps, (m.mean - m.stderr) * scale, (m.mean + m.stderr) * scale]) });
    }
    return { series, bands };
  };
  // Success counts force (an episode over a limit is not one); beside it, the paper's criterion.
  const success = curve("success_rate", 100);
  const goal = many
    ? (metrics.mean?.goal_rate || []).map((m) => [m.steps, m.mean * 100])
    : (seeds[0]?.[1].evals || []).filter((e) => Number.isFinite(e.goal_rate)).map((e) => [e.steps, e.goal_rate * 100]);
  if (goal.length) success.series.push({ name: many ? "mean goal reached, force not counted" : "goal reached, force not counted", color: GOAL_COLOR, width: 1.5, markers: false, unit: "%", points: goal });
  successChart.draw({ ...success, yMin: 0, yMax: 100 });
  returnChart.draw(curve("mean_return", 1));
}

function renderStages(card, job, metrics) {
  const planned = job.params.curriculum;
  const stages = planned?.length ? planned : [{ name: "main", max_steps: job.params.steps, promote_at: null, start: null }];
  // Where each seed is: its last stage record (stage entered / stage ended) from the metrics.
  const seedStages = Object.entries(metrics?.seeds || {}).map(([name, data]) => [name.replace("seed_", ""), data.stages || []]);
  const box = (start) => (start ? `start in x ${start.low[0]}…${start.high[0]}, y ${start.low[1]}…${start.high[1]}, z ${start.low[2]}…${start.high[2]} m` : "the task's own start");
  fill(
    card,
    h("h2", { id: "stages-title" }, "Curriculum"),
    planned?.length ? null : h("p", { class: "note" }, "No curriculum: one stage on the task's own start."),
    h(
      "ol",
      { class: "stages" },
      stages.map((s) => {
        const reached = seedStages.filter(([, records]) => records.some((r) => r.stage === s.name && r.type === "stage"));
        const ended = seedStages.filter(([, records]) => records.some((r) => r.stage === s.name && r.type === "stage_end"));
        const status = !metrics ? "" : ended.length && ended.length === seedStages.length ? "done" : reached.length ? "current" : "to come";
        return h(
          "li",
          { class: `stage-${status.replace(" ", "-")}` },
          h("strong", {}, s.name),
          ` · up to ${s.max_steps.toLocaleString()} steps`,
          s.promote_at !== null && s.promote_at !== undefined ? `, promoted at ${fmtPercent(s.promote_at, 0)} success` : "",
          h("br"),
          h("small", {}, box(s.start)),
          status ? h("span", { class: "stage-status" }, ` ${status}${reached.length && seedStages.length > 1 ? ` (seeds ${reached.map(([n]) => n).join(", ")})` : ""}`) : null,
        );
      }),
    ),
  );
}

/** The policies the job offers once it has ended (GET /api/policies: `job:<id>`, or each seed and
 * the best of an experiment), each with "Evaluate" and "Scrape with this policy": the submit form
 * with that policy chosen. */
async function showPolicies(card, job) {
  const title = h("h2", { id: "policies-title" }, "Policies it learnt");
  if (!TERMINAL.has(job.state)) {
    fill(card, title, h("p", { class: "note" }, "Offered here once the training has ended: each seed's policy and the best one, to evaluate or to scrape with."));
    return;
  }
  let listed = [];
  try {
    listed = (await get("/api/policies")).filter((p) => p.name === `job:${job.id}` || p.name.startsWith(`job:${job.id}/`));
  } catch {
    listed = [];
  }
  if (!listed.length) {
    fill(card, title, h("p", { class: "note" }, "This job saved no policy to offer."));
    return;
  }
  const link = (kind, policy, text) => h("a", { class: "button secondary", href: `#/new/${kind}?policy=${encodeURIComponent(policy)}` }, text);
  fill(
    card,
    title,
    h(
      "table",
      { class: "files" },
      h("thead", {}, h("tr", {}, ["Policy", "What it is", "Use it"].map((c) => h("th", { scope: "col" }, c)))),
      h(
        "tbody",
        {},
        listed.map((p) =>
          h(
            "tr",
            { "data-policy": p.name },
            h("td", {}, h("code", {}, p.name)),
            h("td", {}, p.description),
            h("td", { class: "row-actions" }, link("evaluate", p.name, "Evaluate"), " ", link("scrape", p.name, "Scrape with this policy")),
          ),
        ),
      ),
    ),
  );
}
