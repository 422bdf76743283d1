// The 3D view (viser) and the Rerun viewer of a job, embedded, with links to open them in a tab,
// and the .rrd recording to download. They come from job.viewers, which the service fills when
// telemetry is on; every entry may be null (or viewers absent on an older service).

import { fill, h } from "../dom.js";

export function viewersCard(job) {
  const body = h("div", { class: "viewers" });
  const el = h("section", { class: "card wide", "aria-labelledby": "viewers-title", "data-testid": "viewers" }, h("h2", { id: "viewers-title" }, "3D view and recording"), body);
  let shown = null;

  function update(next) {
    const viewers = next.viewers || {};
    const finished = ["succeeded", "failed", "aborted"].includes(next.state);
    const key = JSON.stringify([viewers.viser, viewers.rerun, viewers.recording, finished]);
    if (key === shown) return; // re-creating an iframe would reload the viewer
    shown = key;
    const parts = [];
    const embeds = [];
    if (viewers.viser) embeds.push(embed("viser", viewers.viser, finished ? "3D replay (viser): drag the time slider to go through the run" : "Live 3D view (viser)"));
    if (viewers.rerun) embeds.push(embed("rerun", viewers.rerun, finished ? "Rerun viewer: the recording of the run" : "Rerun viewer, live"));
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
    if (embeds.length) parts.unshift(h("div", { class: "viewer-grid" }, embeds));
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
  return { el, update };
}

function embed(name, url, title) {
  return h(
    "figure",
    { class: "viewer", "data-viewer": name },
    h("figcaption", {}, title, " · ", h("a", { href: url, target: "_blank", rel: "noopener", "data-testid": `open-${name}` }, "open in a new tab")),
    h("iframe", { src: url, title, loading: "lazy", allow: "fullscreen", "data-testid": `iframe-${name}` }),
  );
}
