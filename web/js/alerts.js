// Alerts in the page for a job that needs a person: a short sound (made with WebAudio, no file), a
// browser notification where the person allowed them, and the tab's title ("⚠ Needs attention — …"),
// which goes back once the run resumes. A chemist does not watch a 90-minute run; a tab in the
// background, or a laptop across the lab, must still say so.
//
// The browser asks for permission only from the button ("Notify me on this computer"), never on
// load; sound plays once the person touched the page (browsers keep audio off until then).

import { h } from "./dom.js";

const ALERTING = {
  needs_attention: { mark: "⚠", words: "Needs attention" },
  failed: { mark: "✖", words: "Failed" },
};

let audio = null;
function audioContext() {
  const Context = window.AudioContext || window.webkitAudioContext;
  if (!Context) return null;
  audio ??= new Context();
  return audio;
}

// Browsers start an AudioContext suspended until the person touched the page: resume it then.
for (const kind of ["pointerdown", "keydown"]) {
  document.addEventListener(kind, () => audio?.state === "suspended" && audio.resume().catch(() => {}), { capture: true });
}

/** Two short rising tones (about half a second), generated: nothing to download, nothing to load. */
export function chime() {
  const ctx = audioContext();
  if (!ctx) return;
  ctx.resume?.().catch(() => {});
  const start = ctx.currentTime + 0.02;
  [660, 880].forEach((frequency, i) => {
    const osc = ctx.createOscillator();
    const gain = ctx.createGain();
    osc.type = "sine";
    osc.frequency.value = frequency;
    const t = start + i * 0.22;
    gain.gain.setValueAtTime(0.0001, t);
    gain.gain.exponentialRampToValueAtTime(0.25, t + 0.02);
    gain.gain.exponentialRampToValueAtTime(0.0001, t + 0.2);
    osc.connect(gain).connect(ctx.destination);
    osc.start(t);
    osc.stop(t + 0.21);
  });
}

function notificationsSupported() {
  return typeof window.Notification === "function";
}

/** "the scraping run 3f2a…" or the run's own name: what the title and the notification call it. */
function runName(job, kindWords) {
  return job.name || `${kindWords} ${job.id}`;
}

/**
 * The alerts of one job page: `el` (the notifications button and what it says) for the page's
 * header; `update(job)` with every record; `dispose()` when the page goes (the title is restored).
 * `reasonOf(job)` says why the run waits (the notification's body).
 */
export function runAlerts(job, { kindWords = "job", reasonOf = (j) => j.exit_reason || "" } = {}) {
  const baseTitle = document.title;
  const status = h("span", { class: "alerts-status", "data-testid": "alerts-status", role: "status" });
  const ask = h("button", { type: "button", class: "secondary small", "data-testid": "enable-notifications" }, "Notify me on this computer");
  const el = h("div", { class: "alerts" }, ask, status);
  let previous = job.state;
  let alerting = null;

  function showPermission() {
    if (!notificationsSupported()) {
      ask.hidden = true;
      status.textContent = "This browser shows no notifications: the tab's title and a sound will alert you.";
      return;
    }
    const permission = Notification.permission;
    ask.hidden = permission !== "default";
    status.textContent =
      permission === "granted"
        ? "You will be notified (and hear a sound) when this run needs you."
        : permission === "denied"
          ? "Notifications are blocked for this site: the tab's title and a sound will alert you."
          : "";
  }

  ask.addEventListener("click", async () => {
    audioContext()?.resume?.().catch(() => {}); // this click also lets the page play its sound later
    try {
      await Notification.requestPermission();
    } catch {
      // an old browser wants a callback; the status below says what it decided
    }
    showPermission();
  });

  function notify(current, how) {
    if (!notificationsSupported() || Notification.permission !== "granted") return;
    try {
      const note = new Notification(`${how.words}: ${runName(current, kindWords)}`, { body: reasonOf(current), tag: `scrapelab-${current.id}` });
      note.onclick = () => {
        window.focus();
        location.hash = `#/jobs/${current.id}`;
        note.close();
      };
    } catch {
      // some browsers allow notifications only from a service worker: the title and sound remain
    }
  }

  function update(next) {
    const how = ALERTING[next.state] || null;
    if (how) {
      document.title = `${how.mark} ${how.words} — ${runName(next, kindWords)}`;
      // A state the page saw the run enter (not one it was already in when the page opened).
      if (alerting !== next.state && previous !== next.state) {
        chime();
        notify(next, how);
      }
    } else if (alerting) document.title = baseTitle;
    alerting = how ? next.state : null;
    previous = next.state;
  }

  showPermission();
  update(job);
  return {
    el,
    update,
    dispose() {
      if (alerting) document.title = baseTitle;
    },
  };
}
