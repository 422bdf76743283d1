// Submit forms: a scraping run, a training experiment, an evaluation. Fields, defaults and bounds
// come from the service's schema; what the service refuses is shown next to the field it names.

import { ApiError, get, post } from "../api.js";
import { fill, h } from "../dom.js";
import { ParamForm, parseIntList } from "../forms.js";
import { loadSchemas, property, propertyNames } from "../schema.js";
import { canWrite, onUserChange } from "../session.js";
import { ROBOT_KINDS } from "../widgets.js";

// Readable labels for the values the schema enumerates (a value without one shows as itself).
const ENVS = [
  ["scrapelab/PandaScrape-v0", "Experiment I: start at the top of the vial, inside (PandaScrape-v0)"],
  ["scrapelab/PandaInsertScrape-v0", "Experiment II: start outside, insert, then scrape (PandaInsertScrape-v0)"],
];
const PRESETS = [
  ["cpu", "cpu: small networks, tuned for a few CPU cores"],
  ["paper", "paper: the paper's hyperparameters (3 x 512, batch 2048)"],
];
/** The paper's curriculum over `steps`, as the service defines it (workflows/training/config.py). */
const paperCurriculum = (steps) => get(`/api/curricula/paper?steps=${Math.max(2, steps || 2)}`);

const FORMS = {
  scrape: { title: "Scraping run", build: scrapeForm },
  train: { title: "Training experiment", build: trainForm },
  evaluate: { title: "Evaluation", build: evaluateForm },
};

export async function submitPage(root, kind = "scrape") {
  await loadSchemas();
  const tabs = h(
    "nav",
    { class: "tabs", "aria-label": "Kind of job" },
    Object.entries(FORMS).map(([key, { title }]) =>
      h("a", { href: `#/new/${key}`, class: key === kind ? "tab active" : "tab", "aria-current": key === kind ? "page" : null }, title),
    ),
  );
  const spec = FORMS[kind] || FORMS.scrape;
  const form = new ParamForm(kind);
  const [trained, shipped, robots] = await Promise.all([trainedPolicies(), shippedPolicies(), kind === "scrape" ? configuredRobots() : []]);
  const policies = { trained, shipped };
  const body = spec.build(form, policies, robots);
  const submit = h("button", { type: "submit", class: "primary", "data-testid": "submit" }, `Start ${spec.title.toLowerCase()}`);
  const writeNote = h("p", { class: "note", role: "note" });
  const el = h(
    "form",
    { class: "job-form", novalidate: true, "aria-labelledby": "form-title" },
    h("h2", { id: "form-title" }, `New ${spec.title.toLowerCase()}`),
    form.formError,
    body,
    h("div", { class: "actions sticky-actions" }, writeNote, submit),
  );
  // The service is the one place that validates (the same message in the CLI, the API and here),
  // so the browser's own validation is off and every value goes to the service as typed.
  el.addEventListener("submit", async (event) => {
    event.preventDefault();
    form.clearErrors();
    submit.disabled = true;
    try {
      const job = await post("/api/jobs", { kind, params: form.params() });
      location.hash = `#/jobs/${job.id}`;
    } catch (err) {
      form.showError(err instanceof ApiError ? err : new ApiError(0, err.message));
    } finally {
      submit.disabled = !canWrite();
    }
  });
  fill(root, h("h1", {}, "Submit a job"), tabs, el);
  return onUserChange(() => {
    submit.disabled = !canWrite();
    writeNote.textContent = canWrite() ? "" : "Viewing only: sign in with an operator token to submit.";
  });
}

async function trainedPolicies() {
  try {
    const { items } = await get("/api/jobs?kind=train&state=succeeded&limit=100");
    return items.filter((job) => !job.params.seeds); // an experiment's seeds each have their own policy
  } catch {
    return [];
  }
}

/** The shipped policies by name (GET /api/policies): "default" names the one marked default. */
async function shippedPolicies() {
  try {
    return await get("/api/policies");
  } catch {
    return [];
  }
}

/** The robots a scraping run may name, with their states (GET /api/robots); the simulation if unknown. */
async function configuredRobots() {
  try {
    return await get("/api/robots");
  } catch {
    return [{ name: "sim", kind: "sim", address: null, port: null, state: "idle", job_id: null, queued: 0 }];
  }
}

const ROBOT_STATES = { idle: "idle", busy: "busy", unreachable: "unreachable" };

function robotLabel(robot) {
  if (robot.kind === "sim") return "sim · the built-in simulation (any number of runs at once)";
  const state = robot.state === "busy" ? `busy with job ${robot.job_id}` : ROBOT_STATES[robot.state] || robot.state;
  const queue = robot.queued ? `, ${robot.queued} queued` : "";
  return `${robot.name} · ${ROBOT_KINDS[robot.kind] || robot.kind} at ${robot.address} · ${state}${queue}`;
}

function robotSelect(form, robots) {
  const p = { ...property("ScrapeParams", "robot"), type: "enum", enum: robots.map((r) => r.name) };
  const field = form.field("robot", p, { label: "Robot", hint: "A robot runs one job at a time: a run for a busy robot waits in the queue until it is free." });
  field.classList.add("wide");
  field.input.dataset.testid = "robot-select";
  const byName = Object.fromEntries(robots.map((r) => [r.name, r]));
  for (const option of field.input.options) {
    const robot = byName[option.value];
    option.textContent = robotLabel(robot);
    option.dataset.state = robot.state;
  }
  return field;
}

function section(title, ...children) {
  return h("fieldset", {}, h("legend", {}, title), h("div", { class: "grid-fields" }, children));
}

function more(summary, ...children) {
  return h("details", { class: "more" }, h("summary", {}, summary), h("div", { class: "grid-fields" }, children));
}

/** Every field of a nested spec (VialSpec, ScraperSpec, PowderSpec) under `prefix`. */
function specFields(form, prefix, componentName, skip = []) {
  return propertyNames(componentName)
    .filter((name) => !skip.includes(name))
    .map((name) => form.field(`${prefix}.${name}`, property(componentName, name), { label: humanise(name) }));
}

function humanise(name) {
  const text = name.replaceAll("_", " ").replace(/ n$/, " (N)").replace(/ s$/, " (s)").replace(/ deg$/, " (°)");
  return text[0].toUpperCase() + text.slice(1);
}

function policySelect(form, policies, named) {
  const byDefault = policies.shipped.find((p) => p.default);
  const shipped = [
    ["default", byDefault ? `default · ${byDefault.name}: ${byDefault.description}` : "default · the shipped policy"],
    ...policies.shipped.map((p) => [p.name, `${p.name} · ${p.description}`]),
  ];
  const choices = [...shipped, ...named.choices];
  const trained = policies.trained.map((j) => [`job:${j.id}`, `job:${j.id} · ${j.params.algo} on ${j.params.env_id.split("/").pop()}, ${j.params.steps} steps, by ${j.submitted_by}`]);
  const p = { ...property(named.component, "policy"), type: "enum", enum: [...choices, ...trained].map(([v]) => v) };
  const field = form.field("policy", p, { label: "Policy", hint: "A shipped policy, the scripted controller, or the policy of a finished training job." });
  field.classList.add("wide");
  const labels = Object.fromEntries([...choices, ...trained]);
  for (const option of field.input.options) option.textContent = labels[option.value] || option.value;
  return field;
}

function scrapeForm(form, policies, robots) {
  const P = (name) => property("ScrapeParams", name);
  const faultRows = h("div", { class: "rows", "data-testid": "faults" });
  let faults = 0;
  const addFault = () => {
    const i = faults++;
    const row = h("div", { class: "row-fields", "data-fault": i });
    const F = (name) => property("StuckFault", name);
    const remove = h("button", { type: "button", class: "secondary small", "aria-label": `Remove stuck fault ${i + 1}` }, "Remove");
    row.append(
      form.field(`faults.${i}.region`, F("region"), { label: "Region (from 0)", initial: 0, hint: "" }),
      form.field(`faults.${i}.pass`, F("pass"), { label: "Pass (from 0)", initial: 0, hint: "" }),
      form.field(`faults.${i}.after_steps`, F("after_steps"), { label: "After control steps" }),
      remove,
    );
    row.querySelector("input")?.focus();
    // Each row's fields are read together below, as the list `faults`.
    for (const key of ["region", "pass", "after_steps"]) form.readers.delete(`faults.${i}.${key}`);
    row.readFault = () => ({
      kind: "stuck",
      region: numberOf(row, `faults.${i}.region`),
      pass: numberOf(row, `faults.${i}.pass`),
      after_steps: numberOf(row, `faults.${i}.after_steps`),
    });
    remove.addEventListener("click", () => {
      form.forget(`faults.${i}`);
      row.remove();
      addButton.focus();
    });
    faultRows.append(row);
  };
  const addButton = h("button", { type: "button", class: "secondary", onclick: addFault }, "Add a stuck scraper");
  const faultsError = h("p", { class: "field-error", "data-error-for": "faults" });
  form.value("faults", () => [...faultRows.children].map((row) => row.readFault()));
  form.target("faults", faultsError, addButton);

  const onlyRegions = form.field("only_regions", { ...P("only_regions"), type: "string" }, { label: "Only these regions (from 0)", hint: "Numbers separated by spaces or commas; empty: every region." });
  form.value("only_regions", () => parseIntList(onlyRegions.input.value));

  return [
    section(
      "Run",
      robotSelect(form, robots),
      policySelect(form, policies, { component: "ScrapeParams", choices: [["scripted", "scripted · the controller without learning"]] }),
      form.field("regions", P("regions"), { label: "Regions around the wall" }),
      form.field("passes", P("passes"), { label: "Passes per region" }),
      form.field("force_limit_n", P("force_limit_n"), { label: "|Fz| limit (N)" }),
      form.field("total_force_limit_n", P("total_force_limit_n"), { label: "|F| limit (N)", hint: "Empty: no limit on the total force." }),
      form.field("press_force_n", P("press_force_n"), { label: "Press force cap (N)", hint: "Normal force the controller lets the policy press with; empty: no cap." }),
      form.field("powder_target", P("powder_target"), { label: "Powder target (fraction)", hint: "A run that recovers less still succeeds, marked \"target not met\"." }),
    ),
    section(
      "Which regions",
      form.field("region_selection", P("region_selection"), { label: "Region selection", hint: "all: every region; powder: only regions that still hold powder." }),
      form.field("powder_threshold", P("powder_threshold"), { label: "Clean below (fraction left)" }),
      onlyRegions,
    ),
    section(
      "Powder",
      form.field("powder.profile", property("PowderSpec", "profile"), { label: "Powder profile", hint: "full: all round; one_side: half the wall; patches: random patches." }),
      more("More powder settings", specFields(form, "powder", "PowderSpec", ["profile"])),
    ),
    section("Vial (lengths in metres)", more("Vial geometry: a 20 mL scintillation vial by default", specFields(form, "vial", "VialSpec"))),
    section("Scraper (lengths in metres)", more("Scraper geometry", specFields(form, "scraper", "ScraperSpec"))),
    h(
      "fieldset",
      {},
      h("legend", {}, "Simulated faults"),
      h("p", { class: "hint" }, "A stuck scraper jams in the vial during the given region and pass; the run then waits for an operator."),
      faultRows,
      faultsError,
      addButton,
      more("Safety settings", form.field("stuck_timeout_s", P("stuck_timeout_s"), { label: "Stuck after (simulated s)" }), form.field("topple_angle_deg", P("topple_angle_deg"), { label: "Toppled beyond (°)" }), form.field("seed", P("seed"), { label: "Seed" })),
    ),
  ];
}

function numberOf(row, path) {
  const input = row.querySelector(`[name="${path}"]`);
  const text = input.value.trim();
  if (text === "") return undefined;
  return Number.isFinite(Number(text)) ? Number(text) : text;
}

function trainForm(form) {
  const P = (name) => property("TrainParams", name);
  const env = form.field("env_id", P("env_id"), { label: "Task" });
  for (const option of env.input.options) option.textContent = Object.fromEntries(ENVS)[option.value] || option.value;
  env.classList.add("wide");
  const preset = form.field("preset", P("preset"), { label: "Preset", hint: "Hyperparameters (workflows/training/hyperparams.yml)." });
  for (const option of preset.input.options) option.textContent = Object.fromEntries(PRESETS)[option.value] || option.value;
  const steps = form.field("steps", P("steps"), { label: "Steps per seed" });
  const seeds = form.field("seeds", { ...P("seeds"), type: "string" }, { label: "Seeds", initial: "0", hint: "One seed: a single run; several (e.g. 0 1 2): an experiment with mean ± s.e. curves." });
  // One seed is a plain run (its policy can be scraped with); several make an experiment.
  form.readers.delete("seeds");
  form.value("seeds", () => {
    const list = parseIntList(seeds.input.value);
    return list && list.length > 1 ? list : undefined;
  });
  form.value("seed", () => {
    const list = parseIntList(seeds.input.value);
    return list && list.length === 1 ? list[0] : undefined;
  });
  form.target("seed", seeds.querySelector(".field-error"), seeds.input);

  const curriculum = curriculumEditor(form, () => Number(steps.input.value) || 1);
  return [
    section("What to train", form.field("algo", P("algo"), { label: "Algorithm", hint: "TQC or SAC, with hindsight experience replay." }), env, preset, steps, seeds),
    curriculum,
    // Empty by default: a value sent here would override the preset's own evaluation settings.
    section(
      "Evaluation during training",
      form.field("eval.every", property("EvalConfig", "every"), { label: "Evaluate every (steps)", initial: "", hint: "Empty: the preset's value." }),
      form.field("eval.episodes", property("EvalConfig", "episodes"), { label: "Episodes per evaluation", initial: "", hint: "Empty: the preset's value." }),
    ),
  ];
}

/** Curriculum: none, the paper's two stages, or custom stages (prefilled with the paper's). */
function curriculumEditor(form, totalSteps) {
  const error = h("p", { class: "field-error", "data-error-for": "curriculum" });
  const stagesBox = h("div", { class: "rows", hidden: true, "data-testid": "stages" });
  const paperNote = h("p", { class: "hint", hidden: true });
  let count = 0;
  const S = (name) => property("CurriculumStage", name);
  const addStage = (stage) => {
    const i = count++;
    const row = h("fieldset", { class: "stage", "data-stage": i }, h("legend", {}, `Stage ${i + 1}`));
    const triple = (key, values) =>
      ["x", "y", "z"].map((axis, a) =>
        form.field(`curriculum.${i}.start.${key}.${a}`, { type: "number", title: `Start ${key} ${axis} (m)` }, { initial: values[a], hint: "" }),
      );
    const fields = h(
      "div",
      { class: "grid-fields" },
      form.field(`curriculum.${i}.name`, S("name"), { label: "Name", initial: stage.name, hint: "" }),
      form.field(`curriculum.${i}.max_steps`, S("max_steps"), { label: "Step budget", initial: stage.max_steps }),
      form.field(`curriculum.${i}.promote_at`, S("promote_at"), { label: "Promote at success", initial: stage.promote_at }),
      triple("low", stage.start.low),
      triple("high", stage.start.high),
    );
    const startError = h("p", { class: "field-error" });
    form.target(`curriculum.${i}.start`, startError, fields.querySelector(`[name="curriculum.${i}.start.low.0"]`));
    form.target(`curriculum.${i}`, startError, fields.querySelector("input"));
    const remove = h("button", { type: "button", class: "secondary small" }, `Remove stage ${i + 1}`);
    remove.addEventListener("click", () => {
      form.forget(`curriculum.${i}`);
      row.remove();
    });
    row.append(h("p", { class: "hint" }, "Episodes start anywhere in the box low..high, relative to the vial's floor centre."), fields, startError, remove);
    // The stage list is read as a whole below; the per-field readers only serve error placement.
    for (const key of [...form.readers.keys()]) if (key.startsWith(`curriculum.${i}.`)) form.readers.delete(key);
    row.readStage = () => {
      const get = (key) => {
        const text = row.querySelector(`[name="curriculum.${i}.${key}"]`).value.trim();
        return text === "" ? null : Number.isFinite(Number(text)) ? Number(text) : text;
      };
      return {
        name: row.querySelector(`[name="curriculum.${i}.name"]`).value.trim(),
        max_steps: get("max_steps"),
        promote_at: get("promote_at"),
        start: { low: [0, 1, 2].map((a) => get(`start.low.${a}`)), high: [0, 1, 2].map((a) => get(`start.high.${a}`)) },
      };
    };
    stagesBox.insertBefore(row, addButton);
  };
  const addButton = h("button", { type: "button", class: "secondary", onclick: async () => addStage((await paperCurriculum(totalSteps()))[1]) }, "Add a stage");
  stagesBox.append(addButton);

  const choice = (value, label) =>
    h("label", { class: "radio" }, h("input", { type: "radio", name: "curriculum-mode", value, checked: value === "none" }), label);
  const radios = h("div", { class: "radios", role: "radiogroup", "aria-label": "Curriculum" }, choice("none", "None: every episode from the task's own start"), choice("paper", "The paper's two stages"), choice("custom", "Custom stages"));
  const mode = () => radios.querySelector("input:checked").value;
  radios.addEventListener("change", async () => {
    stagesBox.hidden = mode() !== "custom";
    paperNote.hidden = mode() !== "paper";
    const stages = await paperCurriculum(totalSteps());
    const [top, outside] = stages;
    paperNote.textContent = `${top.name} (start inside, at the top) for up to ${top.max_steps} steps or until ${Math.round(top.promote_at * 100)} % evaluation success, then ${outside.name} (start above the vial) for ${outside.max_steps} steps.`;
    if (mode() === "custom" && count === 0) stages.forEach(addStage);
  });
  form.value("curriculum", () => {
    if (mode() === "paper") return "paper"; // the service expands it over the steps sent
    if (mode() === "custom") return [...stagesBox.querySelectorAll(".stage")].map((row) => row.readStage());
    return null;
  });
  form.target("curriculum", error, radios.querySelector("input"));
  return h("fieldset", { "data-testid": "curriculum" }, h("legend", {}, "Curriculum"), radios, paperNote, stagesBox, error, h("p", { class: "hint" }, "With a curriculum, the stages' budgets replace the steps per seed."));
}

function evaluateForm(form, policies) {
  const P = (name) => property("EvaluateParams", name);
  const env = form.field("env_id", { ...P("env_id"), type: "enum", enum: ["", ...ENVS.map(([v]) => v)] }, { label: "Task", initial: "" });
  env.input.options[0].textContent = "The task the policy was trained on";
  for (const option of [...env.input.options].slice(1)) option.textContent = Object.fromEntries(ENVS)[option.value];
  form.value("env_id", () => env.input.value || null);
  return [
    section(
      "Evaluate a policy",
      policySelect(form, policies, { component: "EvaluateParams", choices: [] }),
      form.field("episodes", P("episodes"), { label: "Episodes" }),
      form.field("seed", P("seed"), { label: "First episode's seed" }),
      env,
    ),
  ];
}
