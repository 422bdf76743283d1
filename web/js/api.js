// The service's REST API: every request goes through here, with the signed-in operator's token.

const TOKEN_KEY = "scrapelab.token";

export class ApiError extends Error {
  constructor(status, detail) {
    super(typeof detail === "string" ? detail : `request failed (${status})`);
    this.status = status;
    this.detail = detail; // a string, or for a 422 a list of {loc: [...], msg}
  }
}

// sessionStorage: a token pasted on a shared lab tablet is gone when the tab closes.
export function getToken() {
  return sessionStorage.getItem(TOKEN_KEY) || "";
}

export function setToken(token) {
  if (token) sessionStorage.setItem(TOKEN_KEY, token);
  else sessionStorage.removeItem(TOKEN_KEY);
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
export const post = (path, body) => request("POST", path, body);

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
