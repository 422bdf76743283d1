// Form fields built from the OpenAPI schema, read back into a job's params, and the service's
// 422 errors shown next to the field they name (their `loc` ends with the field's path). Checks
// that span fields (a fault outside the run, z_min above z_max, a seed twice) run here before the
// form is sent, so that each lands at the field it concerns, in the form's own words and counting.

import { fill, h } from "./dom.js";
import { boundsText } from "./schema.js";

let uid = 0;

function setPath(target, path, value) {
  const keys = path.split(".");
  let node = target;
  for (const key of keys.slice(0, -1)) node = node[key] ??= {};
  node[keys.at(-1)] = value;
}

export class ParamForm {
  constructor(kind) {
    this.kind = kind;
    this.readers = new Map(); // path -> () => value (undefined: leave it to the service's default)
    this.topReaders = new Map(); // job fields beside params (name, sample, notes) -> () => value
    this.targets = new Map(); // path -> {errorEl, focusEl, label, scale}
    this.shown = new Map(); // path -> {input, scale, initial}: a field's input, to show a value in it
    this.checks = []; // () => [{path, msg}]: cross-field checks, run before sending
    this.locators = []; // [pattern, path]: a service message about no one field, placed at `path`
    this.formError = h("div", { class: "form-error", role: "alert", "data-testid": "form-error" });
  }

  /** A field of the job itself (beside `params`): name, sample, notes. */
  top(name, read) {
    this.topReaders.set(name, read);
  }

  /** A check over several fields, run before the form is sent: returns [{path, msg}] (empty: fine). */
  check(fn) {
    this.checks.push(fn);
  }

  /** A refusal the service gives about the params as a whole (no field in its `loc`) whose message
   * matches `pattern` is shown at `path` instead of at the top. */
  locate(pattern, path) {
    this.locators.push([pattern, path]);
  }

  /** The cross-field problems of what is typed now. */
  problems() {
    return this.checks.flatMap((fn) => fn() || []);
  }

  /** Show problems from `problems()` at their fields (the first focused). */
  showProblems(list) {
    this.showError({ status: 422, message: "", detail: list.map(({ path, msg }) => ({ loc: ["params", ...path.split(".")], msg })) });
  }

  /** The job's own fields (name, sample, notes) that are filled in. */
  topFields() {
    const out = {};
    for (const [name, read] of this.topReaders) {
      const value = read();
      if (value !== undefined) out[name] = value;
    }
    return out;
  }

  /** Whether the form has a field at `path` that a value can be shown in. */
  has(path) {
    return this.shown.has(path);
  }

  /** The value the field at `path` started with (its default, in the service's units). */
  initialOf(path) {
    return this.shown.get(path)?.initial;
  }

  /** Show `value` (in the service's units: a field in mm shows it in mm) in the field at `path`. */
  setShown(path, value) {
    const field = this.shown.get(path);
    if (!field) return;
    const { input, scale } = field;
    if (input.type === "checkbox") input.checked = Boolean(value);
    else if (value === null || value === undefined) input.value = "";
    else input.value = String(scale !== 1 && Number.isFinite(value) ? toDisplay(value, scale) : value);
  }

  /** A value of the params, read when the form is sent. */
  value(path, read) {
    this.readers.set(path, read);
  }

  /** Where errors about `path` (or anything below it) are shown. */
  target(path, errorEl, focusEl, { label, scale } = {}) {
    this.targets.set(path, { errorEl, focusEl, label, scale });
  }

  forget(prefix) {
    for (const map of [this.readers, this.targets]) {
      for (const key of [...map.keys()]) if (key === prefix || key.startsWith(`${prefix}.`)) map.delete(key);
    }
  }

  /** A labelled input for schema property `p`, at `path` of the params. */
  /** `scale`: shown in another unit than the API's (1000: millimetres for the API's metres). */
  field(path, p, { label, hint, unit, initial, onChange, scale = 1 } = {}) {
    const id = `f-${this.kind}-${path.replaceAll(".", "-")}-${++uid}`;
    const given = initial !== undefined ? initial : p.default;
    const value = scale !== 1 && Number.isFinite(given) ? toDisplay(given, scale) : given;
    const bounds = boundsText(scale === 1 ? p : scaledBounds(p, scale));
    const hintText = [hint ?? p.description, bounds && `(${bounds}${unit ? ` ${unit}` : ""})`]
      .filter(Boolean)
      .join(" ");
    const hintEl = hintText ? h("p", { class: "hint", id: `${id}-hint` }, hintText) : null;
    const errorEl = h("p", { class: "field-error", id: `${id}-error`, "data-error-for": path });
    const described = [hintEl && `${id}-hint`, `${id}-error`].filter(Boolean).join(" ");
    let input;
    let read;
    if (p.type === "boolean") {
      input = h("input", { id, type: "checkbox", name: path, "aria-describedby": described });
      input.checked = Boolean(value);
      read = () => input.checked;
    } else if (p.type === "enum") {
      input = h("select", { id, name: path, "aria-describedby": described }, p.enum.map((option) => h("option", { value: option }, option)));
      input.value = value ?? p.enum[0];
      read = () => input.value;
    } else if (p.type === "number" || p.type === "integer") {
      input = h("input", {
        id,
        type: "number",
        name: path,
        inputmode: p.type === "integer" ? "numeric" : "decimal",
        step: p.type === "integer" ? "1" : "any",
        "aria-describedby": described,
      });
      if (value !== null && value !== undefined) input.value = String(value);
      read = () => {
        const text = input.value.trim();
        if (text === "") return p.nullable ? null : undefined;
        // A number the browser could not parse reaches the service as text, which names the problem.
        if (!Number.isFinite(Number(text))) return text;
        return scale === 1 ? Number(text) : Number((Number(text) / scale).toPrecision(12));
      };
    } else {
      input = h("input", { id, type: "text", name: path, "aria-describedby": described, autocomplete: "off" });
      if (value !== null && value !== undefined) input.value = String(value);
      read = () => (input.value.trim() === "" ? (p.nullable ? null : undefined) : input.value.trim());
    }
    if (onChange) input.addEventListener("change", onChange);
    this.value(path, read);
    this.shown.set(path, { input, scale, initial: given });
    const title = label ?? p.title;
    this.target(path, errorEl, input, { label: title, scale });
    const labelEl = h("label", { for: id }, unit ? `${title} (${unit})` : title);
    const wrapper =
      p.type === "boolean"
        ? h("div", { class: "field checkbox", "data-field": path }, input, labelEl, hintEl, errorEl)
        : h("div", { class: "field", "data-field": path }, labelEl, input, hintEl, errorEl);
    wrapper.input = input;
    return wrapper;
  }

  /** A free-text field of the job itself (name, sample, notes): `multiline` gives a text area. */
  textField(name, { label, hint, multiline = false, maxLength } = {}) {
    const id = `f-${this.kind}-${name}-${++uid}`;
    const hintEl = hint ? h("p", { class: "hint", id: `${id}-hint` }, hint) : null;
    const errorEl = h("p", { class: "field-error", id: `${id}-error`, "data-error-for": name });
    const described = [hintEl && `${id}-hint`, `${id}-error`].filter(Boolean).join(" ");
    const input = multiline
      ? h("textarea", { id, name, rows: 3, maxlength: maxLength, "aria-describedby": described })
      : h("input", { id, type: "text", name, maxlength: maxLength, autocomplete: "off", "aria-describedby": described });
    this.top(name, () => (input.value.trim() === "" ? undefined : input.value.trim()));
    this.target(name, errorEl, input, { label });
    const wrapper = h("div", { class: multiline ? "field wide" : "field", "data-field": name }, h("label", { for: id }, label), input, hintEl, errorEl);
    wrapper.input = input;
    return wrapper;
  }

  params() {
    const params = {};
    for (const [path, read] of this.readers) {
      const value = read();
      if (value !== undefined) setPath(params, path, value);
    }
    return params;
  }

  clearErrors() {
    fill(this.formError);
    for (const { errorEl } of this.targets.values()) {
      errorEl.textContent = "";
      errorEl.closest(".field, fieldset")?.classList.remove("invalid");
    }
    for (const el of document.querySelectorAll("[aria-invalid]")) el.removeAttribute("aria-invalid");
  }

  /** Show an ApiError: each 422 item next to its field (the deepest one registered), the rest on top. */
  showError(err) {
    this.clearErrors();
    const items = Array.isArray(err.detail) ? err.detail : [{ loc: [], msg: err.message }];
    let first = null;
    const general = [];
    for (const item of items) {
      const path = this.pathOf((item.loc || []).map(String));
      const raw = String(item.msg || "").replace(/^Value error, /, "");
      let target = null;
      for (let n = path.length; n > 0 && !target; n--) target = this.targets.get(path.slice(0, n).join("."));
      if (!target && item.loc?.length) target = this.located(raw);
      const msg = plainMessage(raw, target?.scale);
      if (!target) {
        general.push(path.length ? `${this.labelOf(path)}: ${msg}` : msg);
        continue;
      }
      target.errorEl.textContent = target.errorEl.textContent ? `${target.errorEl.textContent} ${msg}` : msg;
      target.errorEl.closest(".field, fieldset")?.classList.add("invalid");
      target.focusEl?.setAttribute("aria-invalid", "true");
      first ??= target;
    }
    if (general.length) {
      fill(this.formError, h("p", {}, err.status === 422 ? "The service refused these parameters:" : "Not submitted:"), h("ul", {}, general.map((m) => h("li", {}, m))));
    }
    // Reveal a field hidden in a collapsed section before moving focus to it.
    const focus = general.length ? this.formError : first?.focusEl;
    let details = focus?.closest("details");
    while (details) {
      details.open = true;
      details = details.parentElement?.closest("details");
    }
    if (focus === this.formError) this.formError.setAttribute("tabindex", "-1");
    focus?.focus();
  }

  /** The form's path of a 422 `loc`: below `params`, or a field of the job itself (["body", kind, "name"]). */
  pathOf(loc) {
    const at = loc.lastIndexOf("params");
    if (at >= 0) return loc.slice(at + 1);
    const last = loc.at(-1);
    return last && this.topReaders.has(last) ? [last] : [];
  }

  located(message) {
    for (const [pattern, path] of this.locators) {
      if (pattern.test(message) && this.targets.has(path)) return this.targets.get(path);
    }
    return null;
  }

  /** A field's label for a message at the top ("Powder · Lowest coated height"), never its code name. */
  labelOf(path) {
    for (let n = path.length; n > 0; n--) {
      const label = this.targets.get(path.slice(0, n).join("."))?.label;
      if (label) return label;
    }
    return path.map((part) => String(part).replaceAll("_", " ")).join(", ");
  }
}

const toDisplay = (value, scale) => Number((value * scale).toPrecision(10));

function scaledBounds(p, scale) {
  const s = (v) => (v === undefined ? undefined : toDisplay(v, scale));
  return { ...p, min: s(p.min), max: s(p.max), exclusiveMin: s(p.exclusiveMin), exclusiveMax: s(p.exclusiveMax) };
}

/** pydantic's wording ("Input should be greater than or equal to 0.006") in a form's words, in the
 * field's own unit. */
export function plainMessage(msg, scale = 1) {
  const n = (text) => (scale === 1 ? text : String(toDisplay(Number(text), scale)));
  return msg
    .replace(/^Input should be greater than or equal to (-?[\d.e+-]+)$/, (_, v) => `must be at least ${n(v)}`)
    .replace(/^Input should be less than or equal to (-?[\d.e+-]+)$/, (_, v) => `must be at most ${n(v)}`)
    .replace(/^Input should be greater than (-?[\d.e+-]+)$/, (_, v) => `must be more than ${n(v)}`)
    .replace(/^Input should be less than (-?[\d.e+-]+)$/, (_, v) => `must be less than ${n(v)}`)
    .replace(/^Input should be a valid (number|integer).*$/, (_, kind) => (kind === "integer" ? "enter a whole number" : "enter a number"))
    .replace(/^Field required$/, "fill this in")
    .replace(/^Extra inputs are not permitted$/, "this service does not take this field: is the dashboard newer than the service?");
}

/** A comma- or space-separated list of integers ("0 1 2"), or null when empty. */
export function parseIntList(text) {
  const parts = text.split(/[\s,]+/).filter(Boolean);
  if (!parts.length) return null;
  return parts.map((part) => (/^-?\d+$/.test(part) ? Number(part) : part));
}
