// Live data: server-sent event streams that report when they go quiet or drop, and live values
// that show their age and grey out when stale.

import { getToken, openSession } from "./api.js";
import { h } from "./dom.js";

export const STALE_AFTER_S = 5; // a live value older than this is greyed

// Messages carry the sender's wall clock (`t`, seconds). The smallest (arrival - t) seen so far
// estimates the clock offset between service and browser (plus the network delay), so ages stay
// right on a tablet whose clock is off.
let offsetMs = null;

function observe(tSeconds) {
  if (!Number.isFinite(tSeconds)) return;
  const sample = Date.now() - tSeconds * 1000;
  offsetMs = offsetMs === null ? sample : Math.min(offsetMs, sample);
}

/** The browser-clock time (ms) of a service timestamp (seconds, or an ISO string). */
export function localTime(t) {
  const ms = typeof t === "string" ? Date.parse(t) : t * 1000;
  return Number.isFinite(ms) ? ms + (offsetMs ?? 0) : Date.now();
}

export function fmtAge(seconds) {
  if (seconds < 1.5) return "now";
  if (seconds < 90) return `${Math.round(seconds)} s ago`;
  if (seconds < 5400) return `${Math.round(seconds / 60)} min ago`;
  if (seconds < 172800) return `${Math.round(seconds / 3600)} h ago`;
  return `${Math.round(seconds / 86400)} d ago`;
}

/**
 * A value that shows its age: <span class="live"><span class="value">…</span> <small class="age">3 s ago</small></span>.
 * `set(text, t)` updates it; t is the service's timestamp of the data (seconds or ISO), or omitted for "now".
 */
export function liveValue(initial = "–", attrs = {}) {
  const value = h("span", { class: "value", ...attrs }, initial);
  const age = h("small", { class: "age" });
  const el = h("span", { class: "live" }, value, " ", age);
  el.dataset.at = "";
  return {
    el,
    value,
    set(text, t) {
      value.textContent = text;
      el.dataset.at = String(t === undefined || t === null ? Date.now() : localTime(t));
      tickOne(el, Date.now());
    },
  };
}

function tickOne(el, now) {
  if (!el.dataset.at) return;
  const seconds = (now - Number(el.dataset.at)) / 1000;
  const frozen = el.dataset.frozen === "true"; // a finished job: its last values are final, not stale
  el.querySelector(".age").textContent = frozen ? "final" : fmtAge(seconds);
  // A moment (e.g. "stuck since", "updated") is not a reading: it does not go stale. Nor do the
  // readings of a run that holds still on purpose (it waits for an operator: they are its state).
  const holding = Boolean(el.closest("[data-live-holding]"));
  el.classList.toggle("stale", !frozen && !holding && seconds > STALE_AFTER_S && !el.classList.contains("moment"));
}

/** While `holding`, the live values inside `root` keep their age but do not grey out: the run holds
 * still on purpose (it waits for a person), so its last readings are what it is, not stale. */
export function holdLive(root, holding) {
  if (holding) root.dataset.liveHolding = "";
  else delete root.dataset.liveHolding;
  const now = Date.now();
  for (const el of root.querySelectorAll(".live")) tickOne(el, now);
}

/** Mark every live value inside `root` final (the job ended, nothing more will come). */
export function freezeLive(root) {
  for (const el of root.querySelectorAll(".live")) {
    el.dataset.frozen = "true";
    tickOne(el, Date.now());
  }
}

setInterval(() => {
  const now = Date.now();
  for (const el of document.querySelectorAll(".live")) tickOne(el, now);
}, 1000);

const RETRY_MIN_MS = 1000;
const RETRY_MAX_MS = 30_000;

/**
 * An EventSource with a status that the page shows: connecting, live, quiet (no message for
 * `quietAfterS` while one is expected), lost (the connection dropped; EventSource retries) or ended.
 * handlers: {job: fn(msg), telemetry: fn(msg), ...}; onStatus(status, lastMessageAt).
 *
 * The stream is authorised by the browser's session cookie (api.js), which EventSource sends with
 * every reconnection. When the service refuses a reconnection (its session expired, or the service
 * restarted and forgot it: a 401), EventSource gives up for good; then the tab signs in again with
 * its token and opens a new EventSource, backing off while the service keeps refusing.
 */
export class Stream {
  constructor(path, handlers, { onStatus = () => {}, quietAfterS = 10, expectTraffic = () => true } = {}) {
    this.status = "connecting";
    this.lastAt = null;
    this.onStatus = onStatus;
    this.path = path;
    this.handlers = handlers;
    this.retryMs = RETRY_MIN_MS;
    this.retryTimer = null;
    this.closed = false;
    this.connect();
    this.watchdog = setInterval(() => {
      if (this.status === "live" && expectTraffic() && this.lastAt && Date.now() - this.lastAt > quietAfterS * 1000) {
        this.setStatus("quiet");
      }
    }, 1000);
  }

  connect() {
    const source = (this.source = new EventSource(this.path));
    source.onopen = () => {
      this.retryMs = RETRY_MIN_MS;
      this.setStatus("live");
    };
    source.onerror = () => {
      if (this.status === "ended") return;
      this.setStatus("lost");
      if (source.readyState === EventSource.CLOSED) this.reopenLater();
    };
    for (const [name, handler] of Object.entries(this.handlers)) {
      source.addEventListener(name, (event) => {
        let msg;
        try {
          msg = JSON.parse(event.data);
        } catch {
          return;
        }
        observe(msg.t);
        this.lastAt = Date.now();
        if (this.status !== "ended") this.setStatus("live");
        handler(msg);
      });
    }
  }

  reopenLater() {
    clearTimeout(this.retryTimer);
    this.retryTimer = setTimeout(async () => {
      if (this.status === "ended" || this.closed) return;
      if (getToken()) await openSession().catch(() => {}); // a refused token: session.js notices on reload
      if (this.status === "ended" || this.closed) return;
      this.connect();
    }, this.retryMs);
    this.retryMs = Math.min(this.retryMs * 2, RETRY_MAX_MS);
  }

  setStatus(status) {
    if (status === this.status) return;
    this.status = status;
    this.onStatus(status, this.lastAt);
  }

  /** The job ended: close, or EventSource would reconnect to a stream that ends at once, forever. */
  end() {
    this.close();
    this.setStatus("ended");
  }

  close() {
    this.closed = true;
    clearInterval(this.watchdog);
    clearTimeout(this.retryTimer);
    this.source.close();
  }
}

const STATUS_TEXT = {
  connecting: "connecting…",
  live: "live",
  quiet: "no data",
  waiting: "waiting for the first data",
  lost: "connection lost, retrying",
  ended: "job ended",
};

/** A pill showing a stream's status, for page headers. */
export function streamBadge(label = "Live data") {
  const text = h("span", {}, STATUS_TEXT.connecting);
  const el = h("span", { class: "stream-status connecting", role: "status", "data-testid": "stream-status" }, `${label}: `, text);
  return {
    el,
    update(status, lastAt) {
      el.className = `stream-status ${status}`;
      let words = STATUS_TEXT[status] || status;
      if ((status === "quiet" || status === "lost") && lastAt) words += ` (last message ${fmtAge((Date.now() - lastAt) / 1000)})`;
      text.textContent = words;
    },
  };
}
