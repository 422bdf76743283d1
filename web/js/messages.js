// The run-message vocabulary as the dashboard uses it. The service publishes it
// (GET /api/schemas/messages: message types, event kinds with their severity); the dashboard reads
// it once and names nothing the schema does not (tests/server/test_message_schema.py checks both ways).
//
// The convention: a page names a message type only as a key of the handlers it gives `onMessages`,
// and an event's importance only through `severityOf` (never by a list of kinds).

import { get } from "./api.js";

/** The run's message types some page shows. */
export const HANDLED_TYPES = Object.freeze(["state", "event", "progress", "telemetry", "powder", "metrics"]);

/** The run's message types no page shows, and why. */
export const IGNORED_TYPES = Object.freeze({
  heartbeat: "the run is alive while it waits: it only keeps the stream's status live",
  result: "the job's end: the pages show it from the job record that follows, with the result as stored",
});

/** Not a run message: the service's own record of the job, first on every job stream and after each change. */
export const JOB_RECORD = "job";

/** Severities an event may have that make it stand out in the event log. */
export const NOTABLE_SEVERITIES = Object.freeze(["warning", "error"]);

let schema = null;

/** The published vocabulary, fetched once per tab; null when the service does not publish one. */
export function loadMessageSchema() {
  schema ??= get("/api/schemas/messages").catch(() => {
    schema = null; // an older service, or unreachable: try again next time
    return null;
  });
  return schema;
}

/** "info", "warning" or "error" for an event kind; null when the schema is not loaded or lacks it. */
export function severityOf(vocabulary, kind) {
  return vocabulary?.event_kinds?.[kind] ?? null;
}

const noop = () => {};

/**
 * The handlers of a job stream (live.js `Stream`) or of a replay: `handlers` keyed by message type
 * (or JOB_RECORD); every other type the dashboard knows, or the loaded schema names, gets a listener
 * that does nothing, so that each message counts as traffic for the stream's status. `onRunMessage`
 * is called before the handler of every message of the run (not the job record). A key that is no
 * message type is a mistake in the page: it throws.
 */
export function onMessages(handlers, { vocabulary = null, onRunMessage = noop } = {}) {
  const known = new Set([JOB_RECORD, ...HANDLED_TYPES, ...Object.keys(IGNORED_TYPES), ...(vocabulary?.message_types || [])]);
  for (const type of Object.keys(handlers)) {
    if (!known.has(type)) throw new Error(`no run message is of type ${JSON.stringify(type)}: see web/js/messages.js`);
  }
  const all = {};
  for (const type of known) {
    const handler = handlers[type] || noop;
    all[type] =
      type === JOB_RECORD
        ? handler
        : (msg) => {
            onRunMessage(msg);
            handler(msg);
          };
  }
  return all;
}

/** The run's messages so far (its messages.jsonl) to `handlers` (from `onMessages`); a torn last
 * line is skipped. Resolves to how many there were. */
export async function replayMessages(jobId, handlers) {
  let text;
  try {
    const response = await fetch(`/api/jobs/${jobId}/files/messages.jsonl`);
    if (!response.ok) return 0;
    text = await response.text();
  } catch {
    return 0;
  }
  let count = 0;
  for (const line of text.split("\n")) {
    if (!line.trim()) continue;
    let msg;
    try {
      msg = JSON.parse(line);
    } catch {
      continue; // the line still being written
    }
    count += 1;
    (handlers[msg.type] || noop)(msg);
  }
  return count;
}
