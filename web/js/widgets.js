// Pieces shared by the job pages: state badges, the confirmation dialog, operator actions,
// the event log (who did what, when) and the files list.

import { ApiError, get, post, TERMINAL } from "./api.js";
import { fill, fmtBytes, fmtPercent, fmtTime, h } from "./dom.js";
import { loadMessageSchema, NOTABLE_SEVERITIES, severityOf } from "./messages.js";
import { canWrite, onUserChange } from "./session.js";
import { eventTitle, plainWords } from "./wording.js";

const STATE_WORDS = {
  queued: "queued",
  running: "running",
  needs_attention: "needs attention",
  succeeded: "succeeded",
  failed: "failed",
  aborted: "aborted",
};

export function stateBadge(state) {
  return h("span", { class: `badge state-${state}`, "data-testid": "state", "data-state": state }, STATE_WORDS[state] || state);
}

/** A scraping run's result says so when its robot could not measure the powder (a real arm has no
 * sensor for it: `powder_measured` false, `powder_recovered` and `target_met` null). */
export function powderUnmeasured(result) {
  return Boolean(result) && (result.powder_measured === false || (result.powder_measured === undefined && result.powder_recovered === null));
}

export const POWDER_NOT_MEASURED = "powder not measured";

/** The powder a run recovered, as a figure, or "powder not measured". */
export function powderText(result) {
  return powderUnmeasured(result) ? POWDER_NOT_MEASURED : fmtPercent(result?.powder_recovered);
}

/** Beside a succeeded scraping run: "N of M passes cut" when a force limit cut any of its passes
 * (it did not scrape within its limits, so its target is not met); "target not met" with both
 * figures when it recovered less powder than its target; "powder not measured" when its robot could
 * not measure the powder. Nothing for a run that met its target within its limits, nor for any other job. */
export function targetBadge(job) {
  const r = job.result;
  if (job.kind !== "scrape" || job.state !== "succeeded") return null;
  const cut = r?.passes_cut > 0
    ? h(
        "span",
        { class: "badge passes-cut", "data-testid": "passes-cut", title: "A force limit cut these passes: the run did not scrape within its limits, so its target is not met. See its reason." },
        `${r.passes_cut} of ${r.passes_done} passes cut`,
      )
    : null;
  if (powderUnmeasured(r)) {
    return [
      cut,
      h(
        "span",
        { class: "badge powder-not-measured", "data-testid": "powder-not-measured", title: "The robot has no sensor for the powder: the run could not judge its target. Look at the vial." },
        POWDER_NOT_MEASURED,
      ),
    ];
  }
  const short = Number.isFinite(r?.powder_recovered) && Number.isFinite(r?.powder_target) && r.powder_recovered < r.powder_target;
  if (r?.target_met !== false || !short) return cut;
  const figures = `${fmtPercent(r.powder_recovered)} recovered, target ${fmtPercent(r.powder_target, 0)}`;
  return [
    cut,
    h(
      "span",
      { class: "badge target-not-met", "data-testid": "target-not-met", title: "Less powder was recovered than the run's target: see its reason." },
      "target not met",
      h("span", { class: "badge-figures" }, ` · ${figures}`),
    ),
  ];
}

export const KIND_WORDS = { scrape: "scraping run", train: "training", evaluate: "evaluation" };

/** One line for a job's progress (the jobs list; the page headers). */
export function progressSummary(job) {
  const p = job.progress || {};
  if (job.kind === "scrape" && Number.isFinite(p.regions)) {
    const text = `region ${p.region + 1} of ${p.regions}, pass ${p.pass + 1} of ${p.passes}`;
    const powder = job.result?.powder_recovered ?? p.powder_recovered;
    const said = Number.isFinite(powder) ? ` · powder ${fmtPercent(powder)}` : powderUnmeasured(job.result) ? ` · ${POWDER_NOT_MEASURED}` : "";
    return { text: text + said, fraction: scrapeFraction(p, job) };
  }
  if (job.kind === "train" && Number.isFinite(p.total_steps)) {
    const fraction = p.total_steps ? p.steps / p.total_steps : 0;
    return { text: `${p.steps.toLocaleString()} of ${p.total_steps.toLocaleString()} steps`, fraction: job.state === "succeeded" ? 1 : fraction };
  }
  if (job.kind === "evaluate" && job.result && Number.isFinite(job.result.success_rate)) {
    return { text: `success ${fmtPercent(job.result.success_rate, 0)} within the force limits over ${job.result.episodes} episodes`, fraction: 1 };
  }
  return { text: job.state === "queued" ? job.queue_reason || "waiting for a free slot" : TERMINAL.has(job.state) ? "" : "starting…", fraction: job.state === "succeeded" ? 1 : null };
}

function scrapeFraction(p, job) {
  if (job.state === "succeeded") return 1;
  const total = p.regions * p.passes;
  return total ? (p.region * p.passes + p.pass) / total : null;
}

export function progressBar(fraction, label) {
  if (fraction === null || fraction === undefined) return null;
  const value = Math.round(Math.min(Math.max(fraction, 0), 1) * 100);
  return h("progress", { max: 100, value, "aria-label": label || `${value} %` }, `${value} %`);
}

/**
 * A modal confirmation. Resolves true when confirmed. Focus starts on Cancel (the safe choice)
 * and returns to the button that opened it.
 */
export function confirmDialog({ title, body, confirmLabel, danger = false }) {
  const dialog = document.getElementById("dialog");
  const opener = document.activeElement;
  return new Promise((resolve) => {
    const cancel = h("button", { type: "button", class: "secondary", value: "cancel" }, "Cancel");
    const confirm = h("button", { type: "button", class: danger ? "danger" : "primary", value: "confirm", "data-testid": "confirm" }, confirmLabel);
    let answered = false;
    const done = (answer) => {
      if (answered) return;
      answered = true;
      dialog.close();
      opener?.focus?.();
      resolve(answer);
    };
    cancel.addEventListener("click", () => done(false));
    confirm.addEventListener("click", () => done(true));
    dialog.addEventListener("close", () => done(false), { once: true });
    fill(
      dialog,
      h("h2", { id: "dialog-title" }, title),
      h("div", { class: "dialog-body" }, body),
      h("div", { class: "actions" }, cancel, confirm),
    );
    dialog.setAttribute("aria-labelledby", "dialog-title");
    dialog.showModal();
    cancel.focus();
  });
}

/**
 * Reset and Abort for a job, enabled only for operators and only in the states that allow them.
 * Returns {el, update(job)}. onDone(job) gets the record the service answers with.
 */
export function jobActions(job, { onDone = () => {}, onError = () => {} } = {}) {
  let current = job;
  const note = h("p", { class: "note", "data-testid": "actions-note" });
  const reset = h("button", { type: "button", class: "primary", "data-testid": "reset" }, "Reset");
  const abort = h("button", { type: "button", class: "danger", "data-testid": "abort" }, "Abort");
  reset.addEventListener("click", async () => {
    const ok = await confirmDialog({
      title: "Resume the run?",
      body: [h("p", {}, "Only confirm once the scraper is free: nothing holds it in the vial and the vial stands upright in its rack."), h("p", {}, "The robot re-homes and repeats the interrupted pass.")],
      confirmLabel: "The scraper is free: reset",
    });
    if (ok) act("reset");
  });
  abort.addEventListener("click", async () => {
    const what = current.kind === "scrape" ? "The robot retreats if it can and puts the tool back; the run ends as aborted." : "The job stops (training saves a checkpoint) and ends as aborted.";
    const ok = await confirmDialog({ title: `Abort ${KIND_WORDS[current.kind] || "job"} ${current.id}?`, body: h("p", {}, what), confirmLabel: "Abort the job", danger: true });
    if (ok) act("abort");
  });
  async function act(action) {
    reset.disabled = abort.disabled = true;
    try {
      onDone(await post(`/api/jobs/${current.id}/${action}`));
    } catch (err) {
      onError(err instanceof ApiError && err.status === 409 ? `${action} refused: ${err.message}` : err.message);
    } finally {
      update(current);
    }
  }
  const el = h("div", { class: "job-actions" }, reset, abort, note);
  function update(next) {
    current = next;
    const waiting = current.state === "needs_attention";
    reset.hidden = current.kind !== "scrape" || !waiting;
    abort.hidden = TERMINAL.has(current.state);
    const resetting = waiting && Boolean(current.reset_requested_by);
    reset.disabled = !canWrite() || !waiting || resetting || Boolean(current.abort_requested_by);
    abort.disabled = !canWrite() || Boolean(current.abort_requested_by) || resetting;
    note.textContent = TERMINAL.has(current.state)
      ? ""
      : !canWrite()
        ? "Viewing only: sign in with an operator token to reset or abort."
        : current.abort_requested_by
          ? `Abort requested by ${current.abort_requested_by}; stopping…`
          : resetting
            ? `Reset requested by ${current.reset_requested_by}; the robot re-homes and resumes…`
            : "";
  }
  const unsubscribe = onUserChange(() => update(current));
  update(job);
  return { el, update, dispose: unsubscribe };
}

export const STARTING_TEXT = "Starting the worker…";

/**
 * What a job's panels say while its run has said nothing yet: queued, then "Starting the worker…"
 * (its process starts, imports, builds the simulation: a second or more), then nothing once the
 * first message of the run came. `onChange(text)` gets "" once the run is heard from; a page calls
 * `job(record)` with each record and `heard()` on the run's first message.
 */
export function startingWatch(job, onChange) {
  let heard = Object.keys(job.progress || {}).length > 0; // a record with progress: the run has spoken
  let current = job;
  let shown = null;
  const text = () => (heard || TERMINAL.has(current.state) ? "" : current.state === "queued" ? queuedText(current) : STARTING_TEXT);
  const show = () => {
    const next = text();
    if (next !== shown) onChange((shown = next));
  };
  show();
  return {
    heard() {
      heard = true;
      show();
    },
    job(next) {
      current = next;
      if (Object.keys(next.progress || {}).length) heard = true;
      show();
    },
    get waiting() {
      return text() !== "";
    },
    /** What the panels say now: "" once the run was heard from. */
    get text() {
      return text();
    },
  };
}

/** Why a queued job waits: for its robot (the service says which job holds it), else for a slot. */
export function queuedText(job) {
  return job.queue_reason ? `Queued: ${job.queue_reason}.` : "Queued: waiting for a free slot…";
}

/** "panda-1 (Franka at 10.0.0.2:1337)", "the simulation": where a scraping job runs; "" for other jobs. */
export function robotText(robot) {
  if (!robot) return "";
  if (robot.kind === "sim") return "the simulation";
  return `${robot.name} (${ROBOT_KINDS[robot.kind] || robot.kind} at ${robot.address}:${robot.port})`;
}

export const ROBOT_KINDS = { sim: "simulation", franka: "Franka" };

/** A notice for the top of a panel, shown while `startingWatch` says something. */
export function startingNotice() {
  const el = h("p", { class: "note starting", role: "status", "data-testid": "starting", hidden: true });
  return {
    el,
    set(text) {
      el.textContent = text;
      el.hidden = !text;
    },
  };
}

/** The job's events from the store (who acted, when), refreshed on demand; newest at the top. */
export function eventLog(jobId) {
  const list = h("ol", { class: "event-log", "data-testid": "event-log", reversed: true });
  // A scrolling box a keyboard can reach and scroll (arrows, Page Down), named for screen readers.
  const scroller = h("div", { class: "event-scroll", tabindex: 0, role: "region", "aria-label": "Event log, newest first", "data-testid": "event-scroll" }, list);
  const el = h("section", { class: "card", "aria-labelledby": `events-${jobId}` }, h("h2", { id: `events-${jobId}` }, "Event log"), scroller);
  let after = 0;
  const rows = [];
  // One request at a time: two in flight with the same `after` would list the same events twice.
  let running = null;
  let again = false;
  function refresh() {
    if (running) {
      again = true;
      return running;
    }
    running = load().finally(() => {
      running = null;
      if (again) {
        again = false;
        refresh();
      }
    });
    return running;
  }
  async function load() {
    let events;
    try {
      events = await get(`/api/jobs/${jobId}/events?after=${after}`);
    } catch {
      return; // the next refresh tries again
    }
    const vocabulary = await loadMessageSchema();
    for (const event of events) {
      after = Math.max(after, event.id);
      // The run's own judgement (the schema's severity of the kind), and a run that waits for a person.
      const severity = event.data?.to === "needs_attention" ? "error" : severityOf(vocabulary, event.kind);
      const notable = NOTABLE_SEVERITIES.includes(severity);
      rows.unshift(
        h(
          "li",
          { class: notable ? `important severity-${severity}` : "", "data-severity": severity || "unknown" },
          h("time", { datetime: event.created_at }, fmtTime(event.created_at)),
          h("span", { class: "event-kind", "data-kind": event.kind }, eventTitle(event.kind)),
          event.by ? h("strong", { class: "event-by" }, event.by) : null,
          h("span", { class: "event-message" }, plainWords(event.message)),
        ),
      );
    }
    if (events.length) fill(list, rows);
  }
  refresh();
  return { el, refresh };
}

/** The job's files with download links; models first. */
export function filesList(jobId, { title = "Files", filter = () => true, emptyText = "No files yet." } = {}) {
  const body = h("div", {});
  const el = h("section", { class: "card", "aria-label": title }, h("h2", {}, title), body);
  async function refresh() {
    let files;
    try {
      files = (await get(`/api/jobs/${jobId}/files`)).filter(filter);
    } catch (err) {
      fill(body, h("p", { class: "note" }, `Files unavailable: ${err.message}`));
      return [];
    }
    if (!files.length) {
      fill(body, h("p", { class: "note" }, emptyText));
      return files;
    }
    fill(
      body,
      h(
        "table",
        { class: "files" },
        h("thead", {}, h("tr", {}, h("th", { scope: "col" }, "File"), h("th", { scope: "col", class: "num" }, "Size"), h("th", { scope: "col" }, "Written"))),
        h(
          "tbody",
          {},
          files.map((file) =>
            h("tr", {}, h("td", {}, h("a", { href: file.url, download: file.path.split("/").pop() }, file.path)), h("td", { class: "num" }, fmtBytes(file.size)), h("td", {}, fmtTime(file.modified))),
          ),
        ),
      ),
    );
    return files;
  }
  refresh();
  return { el, refresh };
}

/** Title, state, who and when, and the stream status, for the top of a job page. */
export function jobHeader(job, streamStatusEl) {
  const badge = h("span", { class: "state-badges" }, stateBadge(job.state), targetBadge(job));
  const meta = h("p", { class: "meta" });
  const el = h("header", { class: "job-header" }, h("div", {}, h("p", { class: "crumbs" }, h("a", { href: "#/" }, "Jobs"), " / ", job.id), h("h1", {}, `${capitalise(KIND_WORDS[job.kind] || job.kind)} ${job.id} `, badge), meta), streamStatusEl);
  function update(next) {
    fill(badge, stateBadge(next.state), targetBadge(next));
    fill(
      meta,
      `Submitted by ${next.submitted_by} at ${fmtTime(next.created_at)}`,
      next.robot ? h("span", { "data-testid": "job-robot" }, ` · on ${robotText(next.robot)}`) : "",
      next.state === "queued" && next.queue_reason ? h("span", { class: "queue-reason", "data-testid": "queue-reason" }, ` · ${next.queue_reason}`) : "",
      next.started_at ? ` · started ${fmtTime(next.started_at)}` : "",
      next.finished_at ? ` · ended ${fmtTime(next.finished_at)}` : "",
      next.exit_reason ? h("span", { class: "exit-reason" }, ` · ${next.exit_reason}`) : "",
      TERMINAL.has(next.state) ? h("span", { class: "no-print" }, " · ", h("a", { href: `#/jobs/${next.id}/report`, "data-testid": "report-link" }, "Report")) : "",
    );
  }
  update(job);
  return { el, update };
}

export function capitalise(text) {
  return text ? text[0].toUpperCase() + text.slice(1) : text;
}
