// Who is signed in (GET /api/me), and the sign-in dialog. Pages ask `canWrite()` before
// enabling any button that changes something; the service checks again on every write.

import { ApiError, closeSession, get, getToken, onTokenChangedElsewhere, openSession, setToken } from "./api.js";
import { fill, h } from "./dom.js";

let me = { who: "anonymous", role: "viewer", can_write: false };
const listeners = new Set();

export const currentUser = () => me;
export const canWrite = () => Boolean(me.can_write);
/** A reader with a token or a session (the service starts some things, a 3D replay, only for one). */
export const isSignedIn = () => me.who !== "anonymous";
let signInDialog = null;

/** The sign-in dialog, opened from a page that asks the reader to sign in. */
export function askToSignIn() {
  if (signInDialog) openSignIn(signInDialog);
}

/** Call fn now and whenever the signed-in user changes; returns an unsubscribe function. */
export function onUserChange(fn) {
  listeners.add(fn);
  fn(me);
  return () => listeners.delete(fn);
}

function changed() {
  for (const fn of listeners) fn(me);
}

// The token is kept in this browser (localStorage, api.js) for the Authorization header of every
// REST call, shared by its tabs; the browser's session cookie (for event streams, api.js) follows
// it: opened with the token on every load, closed when a tab starts without one.
export async function loadUser() {
  if (getToken()) {
    try {
      me = await openSession(); // checks the token too
      changed();
      return;
    } catch (err) {
      if (err instanceof ApiError && err.status === 401) setToken(""); // a stale token from an old session
    }
  }
  if (!getToken()) await closeSession();
  me = await get("/api/me").catch(() => ({ who: "anonymous", role: "viewer", can_write: false }));
  changed();
}

// Another tab signed in or out: this one follows, so no tab shows buttons its user may no longer use.
onTokenChangedElsewhere(() => loadUser());

export async function signIn(token) {
  const who = await openSession(token); // throws on a bad token
  setToken(token);
  me = who;
  changed();
  return who;
}

export function signOut() {
  setToken("");
  me = { who: "anonymous", role: "viewer", can_write: false };
  changed();
  loadUser();
}

/** The header's corner: who you are, and sign in / sign out. */
export function mountUserBox(box, dialog) {
  signInDialog = dialog;
  onUserChange((user) => {
    const signedIn = Boolean(getToken());
    fill(
      box,
      h(
        "span",
        { class: "who", "data-testid": "who" },
        signedIn ? `${user.who} · ${user.role}` : "Not signed in · viewing only",
      ),
      signedIn
        ? h("button", { type: "button", class: "secondary", onclick: signOut }, "Sign out")
        : h("button", { type: "button", onclick: () => openSignIn(dialog) }, "Sign in"),
    );
  });
}

function openSignIn(dialog) {
  const input = h("input", {
    id: "token-input",
    type: "password",
    autocomplete: "off",
    required: true,
    "aria-describedby": "token-help token-error",
  });
  const error = h("p", { id: "token-error", class: "field-error", role: "alert" });
  const form = h(
    "form",
    { method: "dialog" },
    h("h2", {}, "Sign in"),
    h("label", { for: "token-input" }, "API token"),
    input,
    h("p", { id: "token-help", class: "hint" }, "Paste the token you were given. This browser keeps it, for all its tabs, until you sign out (at most 12 hours): sign out before you leave a shared tablet."),
    error,
    h(
      "div",
      { class: "actions" },
      h("button", { type: "button", class: "secondary", onclick: () => dialog.close() }, "Cancel"),
      h("button", { type: "submit" }, "Sign in"),
    ),
  );
  form.addEventListener("submit", async (event) => {
    event.preventDefault();
    try {
      await signIn(input.value.trim());
      dialog.close();
    } catch (err) {
      error.textContent = err.message;
      input.focus();
    }
  });
  fill(dialog, form);
  dialog.showModal();
  input.focus();
}
