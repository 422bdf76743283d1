// Defaults, bounds and descriptions of the job parameters, read from the service's OpenAPI schema
// so that the forms follow the workflows' pydantic models instead of copies of them.

import { get } from "./api.js";

let schemas = null;

export async function loadSchemas() {
  if (!schemas) schemas = (await get("/openapi.json")).components.schemas;
  return schemas;
}

export function component(name) {
  const found = schemas?.[name];
  if (!found) throw new Error(`the service's schema has no ${name}: is the dashboard newer than the service?`);
  return found;
}

function deref(node) {
  if (node?.$ref) return component(node.$ref.split("/").pop());
  return node;
}

/**
 * One property of a component, flattened for a form field:
 * {name, type: "number"|"integer"|"boolean"|"string"|"enum"|"array"|"object", enum, min, max, exclusiveMin,
 *  exclusiveMax, maxLength, default, nullable, description, title, ref}.
 */
export function property(componentName, name) {
  const owner = component(componentName);
  const raw = owner.properties?.[name];
  if (!raw) throw new Error(`${componentName} has no field ${name}`);
  const options = raw.anyOf || [raw];
  const nullable = options.some((o) => o.type === "null");
  const main = deref(options.find((o) => o.type !== "null") || raw);
  const ref = (options.find((o) => o.$ref) || raw).$ref?.split("/").pop();
  return {
    name,
    type: main.enum ? "enum" : main.type || (main.properties ? "object" : "string"),
    enum: main.enum,
    min: main.minimum,
    max: main.maximum,
    exclusiveMin: main.exclusiveMinimum,
    exclusiveMax: main.exclusiveMaximum,
    maxLength: main.maxLength,
    items: main.items,
    default: raw.default !== undefined ? raw.default : main.default,
    nullable,
    required: (owner.required || []).includes(name),
    description: raw.description || main.description || "",
    title: raw.title || name,
    ref,
  };
}

export function propertyNames(componentName) {
  return Object.keys(component(componentName).properties || {});
}

/** "min 1, max 96" for a hint under a field. */
export function boundsText(p) {
  const parts = [];
  if (p.min !== undefined) parts.push(`≥ ${p.min}`);
  if (p.exclusiveMin !== undefined) parts.push(`> ${p.exclusiveMin}`);
  if (p.max !== undefined) parts.push(`≤ ${p.max}`);
  if (p.exclusiveMax !== undefined) parts.push(`< ${p.exclusiveMax}`);
  return parts.join(", ");
}
