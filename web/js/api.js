// The service's REST API: every request goes through here, with the signed-in operator's token.

const TOKEN_KEY = "scrapelab.token";

export class ApiError extends Error {
  constructor(status, detail) {
    super(typeof detail === "string" ? detail : `request failed (${status})`);
    this.status = status;
    this.detail = detail; // a string, or for a 422 a list of {loc: [...], msg}
  }
}

// localStorage: the sign-in holds for every tab of this browser (a job opened in a new tab is still
// signed in), until the operator signs out (in any tab: every tab hears it) or SIGN_IN_HOURS pass;
// a token the service no longer takes is dropped on the next load. The page's Content-Security-Policy
// (no inline or foreign scripts) is what keeps other code from reading it. See web/README.md.
const SIGN_IN_HOURS = 12; // the service's own browser sessions last as long by default (session_ttl_s)

export function getToken() {
  let saved = null;
  try {
    saved = JSON.parse(localStorage.getItem(TOKEN_KEY) || "null");
  } catch {
    saved = null;
  }
  if (!saved || typeof saved.token !== "string") return "";
  if (!(saved.until > Date.now())) {
    localStorage.removeItem(TOKEN_KEY); // expired: a tablet left signed in does not stay so
    return "";
  }
  return saved.token;
}

export function setToken(token) {
  if (token) localStorage.setItem(TOKEN_KEY, JSON.stringify({ token, until: Date.now() + SIGN_IN_HOURS * 3600_000 }));
  else localStorage.removeItem(TOKEN_KEY);
}

/** Call fn() when another tab of this browser signs in or out. */
export function onTokenChangedElsewhere(fn) {
  window.addEventListener("storage", (event) => {
    if (event.key === TOKEN_KEY || event.key === null) fn();
  });
}

export async function request(method, path, body, token = getToken()) {
  const headers = { Accept: "application/json" };
  if (token) headers.Authorization = `Bearer ${token}`;
  if (body !== undefined) headers["Content-Type"] = "application/json";
  let response;
  try {
    response = await fetch(path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
  } catch (err) {
    throw new ApiError(0, `the service cannot be reached (${err.message}): is it running?`);
  }
  const text = await response.text();
  let data = null;
  try {
    data = text ? JSON.parse(text) : null;
  } catch {
    data = text;
  }
  if (!response.ok) throw new ApiError(response.status, data && data.detail !== undefined ? data.detail : text);
  return data;
}

export const get = (path) => request("GET", path);

/** A text document from the service (a report), with the operator's token like every request. */
export async function getText(path, token = getToken()) {
  const headers = token ? { Authorization: `Bearer ${token}` } : {};
  let response;
  try {
    response = await fetch(path, { headers });
  } catch (err) {
    throw new ApiError(0, `the service cannot be reached (${err.message}): is it running?`);
  }
  const text = await response.text();
  if (!response.ok) {
    let detail = text;
    try {
      detail = JSON.parse(text).detail ?? text;
    } catch {
      // not JSON: the text says it
    }
    throw new ApiError(response.status, detail);
  }
  return text;
}
export const post = (path, body) => request("POST", path, body);
export const patch = (path, body) => request("PATCH", path, body);

// EventSource cannot send headers, and a token in a URL ends up in logs and history: the browser
// signs in once with the token in a header (POST /api/session) and gets an HttpOnly cookie that
// the service takes for reads only. EventSource sends it again with every reconnection.

/** Sign this browser in for streams (and check the token): resolves to who it is, as /api/me. */
export function openSession(token = getToken()) {
  return request("POST", "/api/session", undefined, token);
}

/** Sign this browser out of streams; never fails (signing out must always work). */
export async function closeSession() {
  try {
    await fetch("/api/session", { method: "DELETE" });
  } catch {
    // the service is unreachable: its session expires by itself
  }
}

export const TERMINAL = new Set(["succeeded", "failed", "aborted"]);
