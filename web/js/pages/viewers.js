// The 3D view (viser) and the Rerun viewer of a job, with links to open them in a tab, and the .rrd
// recording to download. They come from job.viewers, which the service fills when telemetry is on;
// every entry may be null (or viewers absent on an older service).
//
// The viewers load only when asked ("Show 3D view"): each is a large WebGL page (Rerun's is a 43 MB
// wasm) that a chemist watching forces does not need, and a loaded viewer grabs the keyboard (the
// Rerun viewer focuses its canvas once it starts, and keeps Tab for itself). So an embedded viewer
// gets the focus only when a person clicks into it or tabs into it, and Tab / Shift+Tab always lead
// out of it again (`guardFocus`).

import { fill, h } from "../dom.js";
import { askToSignIn, isSignedIn, onUserChange } from "../session.js";

const FINISHED = ["succeeded", "failed", "aborted"];

export function viewersCard(job) {
  const body = h("div", { class: "viewers" });
  const toggle = h("button", { type: "button", class: "secondary", "aria-expanded": "false", "data-testid": "show-viewers" }, "Show 3D view");
  const note = h("p", { class: "hint" }, "The 3D view loads when you ask for it (a large page, drawn in your browser).");
  const controls = h("div", { class: "viewer-controls" }, toggle, note);
  const el = h("section", { class: "card wide", "aria-labelledby": "viewers-title", "data-testid": "viewers" }, h("h2", { id: "viewers-title" }, "3D view and recording"), controls, body);
  let shown = null;
  let open = false;
  let current = job;
  const guards = [];

  toggle.addEventListener("click", () => {
    open = !open;
    shown = null;
    render(current);
  });

  function update(next) {
    current = next;
    render(next);
  }

  function render(next) {
    const viewers = next.viewers || {};
    const finished = FINISHED.includes(next.state);
    // A finished run's 3D replay is a process the service starts for a signed-in reader only.
    const replayLocked = Boolean(finished && viewers.viser && !isSignedIn());
    const key = JSON.stringify([viewers.viser, viewers.rerun, viewers.recording, finished, open, replayLocked]);
    if (key === shown) return; // re-creating an iframe would reload the viewer
    shown = key;
    for (const dispose of guards.splice(0)) dispose();
    const parts = [];
    const embeds = [];
    const viewable = Boolean(viewers.viser || viewers.rerun);
    controls.hidden = !viewable;
    toggle.textContent = open ? "Hide 3D view" : "Show 3D view";
    toggle.setAttribute("aria-expanded", String(open));
    note.hidden = open;
    if (replayLocked) embeds.push(signInToReplay());
    else if (viewers.viser) embeds.push(embed("viser", viewers.viser, finished ? "3D replay (viser): drag the time slider to go through the run" : "Live 3D view (viser)", open));
    if (viewers.rerun) embeds.push(embed("rerun", viewers.rerun, finished ? "Rerun viewer: the recording of the run" : "Rerun viewer, live", open));
    if (open) for (const frame of embeds.map((figure) => figure.querySelector("iframe")).filter(Boolean)) guards.push(guardFocus(frame, toggle));
    if (viewers.recording) {
      parts.push(
        h(
          "p",
          { class: "download" },
          h("a", { class: "button secondary", href: viewers.recording, download: `${next.id}.rrd`, "data-testid": "recording" }, "Download the recording (.rrd)"),
          " Open it with ",
          h("code", {}, "rerun <file>.rrd"),
          ".",
        ),
      );
    }
    if (embeds.length) parts.unshift(h("div", { class: open ? "viewer-grid" : "viewer-links" }, embeds));
    if (!parts.length) {
      parts.push(
        h(
          "p",
          { class: "note", "data-testid": "no-viewers" },
          finished
            ? "No 3D replay or recording for this job: the service recorded none."
            : "No 3D view for this job: the service provides none (telemetry viewers are off).",
        ),
      );
    }
    fill(body, parts);
  }

  update(job);
  const unsubscribe = onUserChange(() => render(current)); // signing in unlocks a finished run's replay
  const dispose = () => {
    unsubscribe();
    for (const stop of guards.splice(0)) stop();
  };
  return { el, update, dispose };
}

/** In place of a finished run's 3D replay for a reader who has not signed in. */
function signInToReplay() {
  return h(
    "figure",
    { class: "viewer", "data-viewer": "viser", "data-testid": "replay-needs-sign-in" },
    h("figcaption", {}, "3D replay (viser)"),
    h(
      "p",
      { class: "note" },
      "Sign in to replay this run in 3D: the service starts a replay (a process of its own) for a signed-in reader only. ",
      h("button", { type: "button", class: "secondary", onclick: askToSignIn }, "Sign in"),
    ),
  );
}

/** A viewer: its title and "open in a new tab" link, and its frame once the viewers are shown. */
function embed(name, url, title, withFrame) {
  return h(
    "figure",
    { class: "viewer", "data-viewer": name },
    h("figcaption", {}, title, " · ", h("a", { href: url, target: "_blank", rel: "noopener", "data-testid": `open-${name}` }, "open in a new tab")),
    withFrame ? h("iframe", { src: url, title, allow: "fullscreen", "data-testid": `iframe-${name}` }) : null,
  );
}

// What the person did last, in the dashboard itself: a frame that takes the focus without either
// (its page's own script) is sent back.
let tabbedAt = -Infinity;
let lastFocused = null;
const guarded = new Map(); // frame -> where its stolen focus goes when nothing had the focus before
const pressedAt = new Map(); // a frame of this origin -> when a pointer last pressed in it (Date.now())
document.addEventListener("keydown", (event) => {
  if (event.key === "Tab") tabbedAt = performance.now();
}, true);
document.addEventListener("focusin", (event) => {
  if (!(event.target instanceof HTMLIFrameElement)) lastFocused = event.target;
});
// A frame's script that focuses its page moves the focus out of the dashboard without a focus
// event on the frame here: the dashboard's window only blurs.
window.addEventListener("blur", () => {
  setTimeout(() => {
    const frame = document.activeElement;
    if (!guarded.has(frame)) return;
    // A click into a frame of the dashboard's origin is seen there (the page around it moves while
    // a run is live, so a frame can slide under a pointer that clicked nothing); another origin's
    // frame (viser's port) hides its clicks: the pointer over it then stands for one.
    const pressed = pressedAt.get(frame);
    const clicked = pressed === undefined ? frame.matches(":hover") : Date.now() - pressed < 1000;
    const tabbed = performance.now() - tabbedAt < 1000;
    if (clicked || tabbed) return;
    const back = lastFocused?.isConnected && !lastFocused.closest("[hidden]") ? lastFocused : guarded.get(frame);
    back.focus({ preventScroll: true });
  });
});

const TABBABLE = "a[href], button:not(:disabled), input:not(:disabled), select:not(:disabled), textarea:not(:disabled), iframe, summary, [tabindex]:not([tabindex='-1'])";

/** The element Tab (or Shift+Tab, `back`) reaches after `from` in the dashboard. */
function neighbour(from, back) {
  const all = [...document.querySelectorAll(TABBABLE)].filter((el) => el.getClientRects().length && !el.closest("[hidden], [inert]"));
  const at = all.indexOf(from);
  return back ? all[at - 1] : all[at + 1];
}

/**
 * Keep `frame` from taking the keyboard: focus that enters it neither by a click (the pointer over
 * it) nor by Tab goes back where it was (or to `fallback`); in a frame of the dashboard's own
 * origin (the Rerun viewer), Tab and Shift+Tab leave it for the dashboard's next or previous
 * control. Returns a function that removes the guard.
 */
function guardFocus(frame, fallback) {
  // The frame's page keeps Tab for itself (egui does): take it back before its page sees it.
  const onFrameKey = (event) => {
    if (event.key !== "Tab") return;
    event.preventDefault();
    event.stopImmediatePropagation();
    tabbedAt = performance.now();
    (neighbour(frame, event.shiftKey) || fallback).focus();
  };
  const onFramePointer = () => pressedAt.set(frame, Date.now());
  let frameWindow = null;
  const onLoad = () => {
    try {
      frameWindow = frame.contentWindow;
      frameWindow.addEventListener("keydown", onFrameKey, true);
      frameWindow.addEventListener("pointerdown", onFramePointer, true);
      if (!pressedAt.has(frame)) pressedAt.set(frame, -Infinity);
    } catch {
      frameWindow = null; // another origin (viser's port): its page lets Tab leave by itself
    }
  };
  guarded.set(frame, fallback);
  frame.addEventListener("load", onLoad);
  return () => {
    guarded.delete(frame);
    pressedAt.delete(frame);
    frame.removeEventListener("load", onLoad);
    try {
      frameWindow?.removeEventListener("keydown", onFrameKey, true);
      frameWindow?.removeEventListener("pointerdown", onFramePointer, true);
    } catch {
      // gone with its frame
    }
  };
}
