// Form fields built from the OpenAPI schema, read back into a job's params, and the service's
// 422 errors shown next to the field they name (their `loc` ends with the field's path).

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
    this.targets = new Map(); // path -> {errorEl, focusEl}
    this.formError = h("div", { class: "form-error", role: "alert", "data-testid": "form-error" });
  }

  /** A value of the params, read when the form is sent. */
  value(path, read) {
    this.readers.set(path, read);
  }

  /** Where errors about `path` (or anything below it) are shown. */
  target(path, errorEl, focusEl) {
    this.targets.set(path, { errorEl, focusEl });
  }

  forget(prefix) {
    for (const map of [this.readers, this.targets]) {
      for (const key of [...map.keys()]) if (key === prefix || key.startsWith(`${prefix}.`)) map.delete(key);
    }
  }

  /** A labelled input for schema property `p`, at `path` of the params. */
  field(path, p, { label, hint, unit, initial, onChange } = {}) {
    const id = `f-${this.kind}-${path.replaceAll(".", "-")}-${++uid}`;
    const value = initial !== undefined ? initial : p.default;
    const hintText = [hint ?? p.description, boundsText(p) && `(${boundsText(p)}${unit ? ` ${unit}` : ""})`]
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
        return Number.isFinite(Number(text)) ? Number(text) : text;
      };
    } else {
      input = h("input", { id, type: "text", name: path, "aria-describedby": described, autocomplete: "off" });
      if (value !== null && value !== undefined) input.value = String(value);
      read = () => (input.value.trim() === "" ? (p.nullable ? null : undefined) : input.value.trim());
    }
    if (onChange) input.addEventListener("change", onChange);
    this.value(path, read);
    this.target(path, errorEl, input);
    const title = label ?? p.title;
    const labelEl = h("label", { for: id }, unit ? `${title} (${unit})` : title);
    const wrapper =
      p.type === "boolean"
        ? h("div", { class: "field checkbox", "data-field": path }, input, labelEl, hintEl, errorEl)
        : h("div", { class: "field", "data-field": path }, labelEl, input, hintEl, errorEl);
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
      const loc = (item.loc || []).map(String);
      const at = loc.lastIndexOf("params");
      const path = at >= 0 ? loc.slice(at + 1) : [];
      const msg = String(item.msg || "").replace(/^Value error, /, "");
      let target = null;
      for (let n = path.length; n > 0 && !target; n--) target = this.targets.get(path.slice(0, n).join("."));
      if (!target) {
        general.push(path.length ? `${path.join(".")}: ${msg}` : msg);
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
}

/** A comma- or space-separated list of integers ("0 1 2"), or null when empty. */
export function parseIntList(text) {
  const parts = text.split(/[\s,]+/).filter(Boolean);
  if (!parts.length) return null;
  return parts.map((part) => (/^-?\d+$/.test(part) ? Number(part) : part));
}
