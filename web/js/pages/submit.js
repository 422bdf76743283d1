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

export async function submitPage(root, kind = "scrape", query = new URLSearchParams()) {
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
  const [listed, robots] = await Promise.all([listedPolicies(), kind === "scrape" ? configuredRobots() : []]);
  const shipped = listed.filter((p) => !p.name.startsWith("job:"));
  const worlds = Object.fromEntries(listed.map((p) => [p.name, p.world || {}]));
  worlds.default = shipped.find((p) => p.default)?.world || {};
  const policies = { trained: await trainedPolicies(listed), shipped, worlds };
  const body = spec.build(form, policies, robots);
  const submit = h("button", { type: "submit", class: "primary", "data-testid": "submit" }, `Start ${spec.title.toLowerCase()}`);
  const writeNote = h("p", { class: "note", role: "note" });
  const el = h(
    "form",
    { class: "job-form", novalidate: true, "aria-labelledby": "form-title" },
    h("h2", { id: "form-title" }, `New ${spec.title.toLowerCase()}`),
    form.formError,
    aboutSection(form, kind),
    body,
    h("div", { class: "actions sticky-actions" }, writeNote, submit),
  );
  // "Evaluate" / "Scrape with this policy" on a training page open the form with its policy chosen.
  const asked = query.get("policy");
  const policyInput = el.querySelector('[data-field="policy"] select');
  if (asked && policyInput && [...policyInput.options].some((option) => option.value === asked)) policyInput.value = asked;
  policyInput?.dispatchEvent(new Event("change", { bubbles: true })); // the chosen policy's world, shown
  // The service is the one place that validates (the same message in the CLI, the API and here),
  // so the browser's own validation is off and every value goes to the service as typed.
  el.addEventListener("submit", async (event) => {
    event.preventDefault();
    form.clearErrors();
    const problems = form.problems();
    if (problems.length) return form.showProblems(problems);
    submit.disabled = true;
    try {
      const job = await post("/api/jobs", { kind, ...form.topFields(), params: form.params() });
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

/** Policies of finished training jobs: single runs from the jobs list (`job:<id>`); an experiment's
 * seeds (`job:<id>/seed:<n>`) and its best one (`job:<id>/best`) as GET /api/policies lists them. */
async function trainedPolicies(listed) {
  const fromPolicies = listed.filter((p) => p.name.startsWith("job:")).map((p) => [p.name, `${p.name} · ${p.description}`]);
  let single = [];
  try {
    const { items } = await get("/api/jobs?kind=train&state=succeeded&limit=100");
    single = items.filter((job) => !job.params.seeds).map((j) => [`job:${j.id}`, `job:${j.id} · ${j.name ? `${j.name}: ` : ""}${j.params.algo} on ${j.params.env_id.split("/").pop()}, ${j.params.steps} steps, by ${j.submitted_by}`]);
  } catch {
    single = [];
  }
  const seen = new Set(fromPolicies.map(([value]) => value));
  return [...fromPolicies, ...single.filter(([value]) => !seen.has(value))];
}

/** Every policy the service lists (GET /api/policies): shipped ones by name, trained ones as `job:…`. */
async function listedPolicies() {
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

// The nested specs' fields in plain words. Lengths are typed in millimetres (`mm`: the API takes
// metres); a field not listed here shows the schema's own title and description.
const MM = 1000;
const SPEC_FIELDS = {
  VialSpec: {
    inner_radius: { label: "Inner radius", hint: "Half the inside diameter of the vial.", mm: true },
    wall_thickness: { label: "Glass wall thickness", hint: "", mm: true },
    height: { label: "Height", hint: "From the vial's floor to its rim.", mm: true },
    floor_thickness: { label: "Floor thickness", hint: "", mm: true },
    mass: { label: "Mass (kg)", hint: "Matters only when the vial stands free." },
    in_rack: { label: "Held in a rack", hint: "Unticked: the vial stands free on the bench and can topple." },
    segments: { label: "Wall facets in the simulation", hint: "The round wall is simulated as this many flat facets; more is rounder and slower." },
    friction: { label: "Glass friction", hint: "How much the glass grips the blade sideways (0: none)." },
  },
  ScraperSpec: {
    length: { label: "Scraper length", hint: "From where the gripper holds it to the blade's tip.", mm: true },
    blade_length: { label: "Blade length", hint: "At least 10 mm shorter than the scraper: the gripper needs room on the handle.", mm: true },
    blade_width: { label: "Blade width", hint: "", mm: true },
    blade_thickness: { label: "Blade thickness", hint: "", mm: true },
    handle_radius: { label: "Handle radius", hint: "", mm: true },
    mass: { label: "Mass (kg)", hint: "" },
  },
  PowderSpec: {
    sectors: { label: "Map columns around the wall", hint: "How finely the powder map divides the wall around the vial." },
    bands: { label: "Map rows up the wall", hint: "How finely the powder map divides the wall in height." },
    z_min: { label: "Lowest powder height", hint: "Above the vial's floor; below the highest.", mm: true },
    z_max: { label: "Highest powder height", hint: "Above the vial's floor; above the lowest.", mm: true },
    contact_threshold: { label: "Force that removes powder (N)", hint: "The blade must press at least this hard to take powder off." },
    removal_efficiency: { label: "Removed per sweep (fraction)", hint: "How much of the powder under the blade one sweep takes (0 to 1)." },
    seed: { label: "Patches seed", hint: "Only for the patches profile: another number gives other patches." },
  },
};

/** Every field of a nested spec (VialSpec, ScraperSpec, PowderSpec) under `prefix`. */
function specFields(form, prefix, componentName, skip = []) {
  return propertyNames(componentName)
    .filter((name) => !skip.includes(name))
    .map((name) => {
      const words = SPEC_FIELDS[componentName]?.[name];
      if (!words) return form.field(`${prefix}.${name}`, property(componentName, name), { label: humanise(name) });
      return form.field(`${prefix}.${name}`, property(componentName, name), {
        label: words.label,
        hint: words.hint,
        ...(words.mm ? { unit: "mm", scale: MM } : {}),
      });
    });
}

function humanise(name) {
  const text = name.replaceAll("_", " ").replace(/ n$/, " (N)").replace(/ s$/, " (s)").replace(/ deg$/, " (°)");
  return text[0].toUpperCase() + text.slice(1);
}

/** Name, sample and notes: what the run is, so that it can be found later (set on every job). */
function aboutSection(form, kind) {
  const what = { scrape: "run", train: "training", evaluate: "evaluation" }[kind] || "job";
  const limit = (name) => {
    try {
      return property(`${kind[0].toUpperCase()}${kind.slice(1)}JobCreate`, name).maxLength;
    } catch {
      return undefined; // an older service without these fields: its 422 will say so
    }
  };
  return section(
    `About this ${what}`,
    form.textField("name", { label: "Name", hint: "A few words to find it by, e.g. \"vial 12, second try\".", maxLength: limit("name") }),
    form.textField("sample", { label: "Sample / vial id", hint: "As written on the vial or in the lab notebook.", maxLength: limit("sample") }),
    form.textField("notes", { label: "Notes", hint: "Anything worth knowing later; operators can edit it afterwards.", multiline: true, maxLength: limit("notes") }),
  );
}

function policySelect(form, policies, named) {
  const byDefault = policies.shipped.find((p) => p.default);
  const shipped = [
    ["default", byDefault ? `default · ${byDefault.name}: ${byDefault.description}` : "default · the shipped policy"],
    ...policies.shipped.map((p) => [p.name, `${p.name} · ${p.description}`]),
  ];
  const choices = [...shipped, ...named.choices];
  const trained = policies.trained;
  const p = { ...property(named.component, "policy"), type: "enum", enum: [...choices, ...trained].map(([v]) => v) };
  const field = form.field("policy", p, { label: "Policy", hint: "A shipped policy, the scripted controller, or what a finished training job learnt: for an experiment, any of its seeds or its best one." });
  field.classList.add("wide");
  const labels = Object.fromEntries([...choices, ...trained]);
  for (const option of field.input.options) option.textContent = labels[option.value] || option.value;
  field.append(policyWorld(form, field.input, policies.worlds || {}, named.component === "ScrapeParams"));
  return field;
}

// What of a policy's world a scraping run takes (its scene); an evaluation takes all of it.
const SCENE = ["vial", "scraper", "powder"];

/** `{"scraper": {"blade_stiffness": 700}}` as `[["scraper.blade_stiffness", 700]]`. */
function leaves(world, prefix = "") {
  return Object.entries(world).flatMap(([key, value]) =>
    value && typeof value === "object" && !Array.isArray(value) ? leaves(value, `${prefix}${key}.`) : [[`${prefix}${key}`, value]],
  );
}

/** A note under the policy: the world it learnt in (its manifest's vial, scraper, powder, reward).
 * On a scraping form the policy's scene is filled into the fields it names, so that what is sent
 * is what the policy learnt on unless changed; a policy chosen after it gives the fields back. */
function policyWorld(form, select, worlds, fillsScene) {
  const note = h("p", { class: "note policy-world", "data-testid": "policy-world", role: "status" });
  let filled = [];
  select.addEventListener("change", () => {
    for (const [path, initial] of filled) form.setShown(path, initial);
    const learnt = leaves(worlds[select.value] || {});
    const scene = fillsScene ? learnt.filter(([path]) => SCENE.includes(path.split(".")[0]) && form.has(path)) : [];
    filled = scene.map(([path]) => [path, form.initialOf(path)]);
    for (const [path, value] of scene) form.setShown(path, value);
    const said = learnt.map(([path, value]) => `${path} ${value ?? "none"}`).join(", ");
    note.textContent = !learnt.length
      ? ""
      : fillsScene
        ? `This policy learnt with ${said}; its scene is filled in below: change it to run the policy in another.`
        : `This policy learnt with ${said}; it is evaluated so unless the task says otherwise.`;
  });
  return note;
}

function scrapeForm(form, policies, robots) {
  const P = (name) => property("ScrapeParams", name);
  const regions = form.field("regions", P("regions"), { label: "Regions around the wall", hint: "The wall is scraped in this many equal strips; the vial is turned between them." });
  const passes = form.field("passes", P("passes"), { label: "Passes per region", hint: "How many times the blade sweeps each strip." });
  const count = (field) => Number(field.input.value);

  // Regions and passes count from 1 here, as on the run's page; the API counts from 0.
  const faultRows = h("div", { class: "rows", "data-testid": "faults" });
  let faults = 0;
  const addFault = () => {
    const i = faults++;
    const row = h("div", { class: "row-fields", "data-fault": i });
    const F = (name) => property("StuckFault", name);
    const remove = h("button", { type: "button", class: "secondary small", "aria-label": `Remove stuck fault ${i + 1}` }, "Remove");
    const counted = (p) => ({ ...p, min: 1, max: p.max === undefined ? undefined : p.max + 1 });
    row.append(
      form.field(`faults.${i}.region`, counted(F("region")), { label: "Region", initial: 1, hint: "Counted from 1, as on the run's page." }),
      form.field(`faults.${i}.pass`, counted(F("pass")), { label: "Pass", initial: 1, hint: "Counted from 1." }),
      form.field(`faults.${i}.after_steps`, F("after_steps"), { label: "After control steps", hint: "How far into the pass it jams." }),
      remove,
    );
    row.querySelector("input")?.focus();
    // Each row's fields are read together below, as the list `faults`.
    for (const key of ["region", "pass", "after_steps"]) form.readers.delete(`faults.${i}.${key}`);
    const fromOne = (value) => (Number.isInteger(value) ? value - 1 : value);
    row.faultIndex = i;
    row.readFault = () => ({
      kind: "stuck",
      region: fromOne(numberOf(row, `faults.${i}.region`)),
      pass: fromOne(numberOf(row, `faults.${i}.pass`)),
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
  form.target("faults", faultsError, addButton, { label: "Simulated faults" });

  const onlyRegions = form.field("only_regions", { ...P("only_regions"), type: "string" }, { label: "Only these regions", hint: "Region numbers counted from 1, separated by spaces or commas; empty: every region." });
  form.value("only_regions", () => {
    const list = parseIntList(onlyRegions.input.value);
    return list && list.map((n) => (Number.isInteger(n) ? n - 1 : n));
  });

  // What the service checks across fields, asked here first so that it shows at the field.
  form.check(() => {
    const problems = [];
    const nRegions = count(regions);
    const nPasses = count(passes);
    const seen = new Map();
    for (const row of faultRows.children) {
      const i = row.faultIndex;
      const region = numberOf(row, `faults.${i}.region`);
      const pass = numberOf(row, `faults.${i}.pass`);
      if (region === undefined) problems.push({ path: `faults.${i}.region`, msg: "Give the region the scraper jams in." });
      else if (Number.isInteger(nRegions) && Number.isInteger(region) && (region < 1 || region > nRegions))
        problems.push({ path: `faults.${i}.region`, msg: `There is no region ${region}: this run has ${nRegions} region${nRegions === 1 ? "" : "s"} (1 to ${nRegions}).` });
      if (pass === undefined) problems.push({ path: `faults.${i}.pass`, msg: "Give the pass the scraper jams in." });
      else if (Number.isInteger(nPasses) && Number.isInteger(pass) && (pass < 1 || pass > nPasses))
        problems.push({ path: `faults.${i}.pass`, msg: `There is no pass ${pass}: each region has ${nPasses} pass${nPasses === 1 ? "" : "es"} (1 to ${nPasses}).` });
      const key = `${region}/${pass}`;
      if (region !== undefined && pass !== undefined && seen.has(key))
        problems.push({ path: `faults.${i}.region`, msg: `Region ${region}, pass ${pass} already has a stuck scraper: give each place once.` });
      seen.set(key, i);
    }
    const listed = parseIntList(onlyRegions.input.value) || [];
    const outside = listed.filter((n) => Number.isInteger(n) && Number.isInteger(nRegions) && (n < 1 || n > nRegions));
    const twice = listed.filter((n, k) => listed.indexOf(n) !== k);
    if (outside.length) problems.push({ path: "only_regions", msg: `There is no region ${outside.join(", ")}: this run has regions 1 to ${nRegions}.` });
    else if (twice.length) problems.push({ path: "only_regions", msg: `Region ${[...new Set(twice)].join(", ")} is listed twice: list each region once.` });
    return problems;
  });
  form.check(() => {
    const low = form.readers.get("powder.z_min")?.();
    const high = form.readers.get("powder.z_max")?.();
    if (Number.isFinite(low) && Number.isFinite(high) && low >= high)
      return [{ path: "powder.z_max", msg: `The highest powder height (${toMm(high)} mm) must be above the lowest (${toMm(low)} mm).` }];
    return [];
  });
  form.check(() => {
    const tool = form.readers.get("scraper.length")?.();
    const blade = form.readers.get("scraper.blade_length")?.();
    if (Number.isFinite(tool) && Number.isFinite(blade) && blade > tool - 0.01 + 1e-9)
      return [{ path: "scraper.blade_length", msg: `The blade (${toMm(blade)} mm) must be at least 10 mm shorter than the scraper (${toMm(tool)} mm): the gripper needs room on the handle.` }];
    return [];
  });
  // The same refusals, should the service give them (an older dashboard's checks, another client's rules).
  form.locate(/^fault at region/, "faults");
  form.locate(/more than one fault/, "faults");
  form.locate(/^only_regions/, "only_regions");
  form.locate(/z_min .* must be below z_max/, "powder.z_max");
  form.locate(/^blade_length/, "scraper.blade_length");

  return [
    section(
      "Run",
      robotSelect(form, robots),
      policySelect(form, policies, { component: "ScrapeParams", choices: [["scripted", "scripted · the controller without learning"]] }),
      regions,
      passes,
      form.field("force_limit_n", P("force_limit_n"), { label: "|Fz| limit, along the tool (N)", hint: "A pass stops when the force along the tool (its z: the drag of the blade sliding down the wall, as the paper's flange F/T sensor reads it) exceeds this. It is not the press into the glass: that is horizontal." }),
      form.field("total_force_limit_n", P("total_force_limit_n"), { label: "Total force limit, |F| (N)", hint: "A pass stops when the force in any direction exceeds this: it bounds the press into the glass too. Empty: no such limit." }),
      form.field("press_force_n", P("press_force_n"), { label: "Press force cap (N)", hint: "How hard the controller lets the policy press; empty: no cap." }),
      form.field("powder_target", P("powder_target"), { label: "Powder target (fraction)", hint: "The share of the powder to recover, 0 to 1 (0.95: 95 %). A run that recovers less still succeeds, marked \"target not met\"." }),
    ),
    section(
      "Which regions",
      form.field("region_selection", P("region_selection"), { label: "Region selection", hint: "all: every region; powder: only regions that still hold powder." }),
      form.field("powder_threshold", P("powder_threshold"), { label: "Clean below (fraction left)", hint: "A region counts as clean when less than this share of its powder is left (0.02: 2 %)." }),
      onlyRegions,
    ),
    section(
      "Powder",
      form.field("powder.profile", property("PowderSpec", "profile"), { label: "Powder profile", hint: "full: all round; one_side: half the wall; patches: random patches." }),
      more("More powder settings", specFields(form, "powder", "PowderSpec", ["profile"])),
    ),
    section("Vial", more("Vial size (millimetres): a 20 mL scintillation vial by default", specFields(form, "vial", "VialSpec"))),
    section("Scraper", more("Scraper size (millimetres)", specFields(form, "scraper", "ScraperSpec"))),
    h(
      "fieldset",
      {},
      h("legend", {}, "Simulated faults"),
      h("p", { class: "hint" }, "A stuck scraper jams in the vial during the given region and pass; the run then waits for an operator."),
      faultRows,
      faultsError,
      addButton,
      more(
        "Safety settings",
        form.field("stuck_timeout_s", P("stuck_timeout_s"), { label: "Stuck after (simulated s)", hint: "How long the scraper may fail to come out before the run asks for help." }),
        form.field("topple_angle_deg", P("topple_angle_deg"), { label: "Toppled beyond (°)", hint: "A vial tilted further than this counts as toppled: the run stops." }),
        form.field("seed", P("seed"), { label: "Seed", hint: "Another number gives another random start; the same number repeats a run." }),
      ),
    ),
  ];
}

function numberOf(row, path) {
  const input = row.querySelector(`[name="${path}"]`);
  const text = input.value.trim();
  if (text === "") return undefined;
  return Number.isFinite(Number(text)) ? Number(text) : text;
}

const metres = (mm) => (Number.isFinite(mm) ? Number((mm / MM).toPrecision(12)) : mm);
const toMm = (metres) => Number((metres * MM).toPrecision(10));

function trainForm(form) {
  const P = (name) => property("TrainParams", name);
  const env = form.field("env_id", P("env_id"), { label: "Task" });
  for (const option of env.input.options) option.textContent = Object.fromEntries(ENVS)[option.value] || option.value;
  env.classList.add("wide");
  const preset = form.field("preset", P("preset"), { label: "Preset", hint: "The learning settings to start from: cpu for this machine, paper for the paper's." });
  for (const option of preset.input.options) option.textContent = Object.fromEntries(PRESETS)[option.value] || option.value;
  const steps = form.field("steps", P("steps"), { label: "Steps per seed" });
  const seeds = form.field("seeds", { ...P("seeds"), type: "string" }, { label: "Seeds", initial: "0", hint: "One seed: a single run; several (e.g. 0 1 2): an experiment, its curves averaged over the seeds." });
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
  form.target("seed", seeds.querySelector(".field-error"), seeds.input, { label: "Seeds" });
  form.check(() => {
    const list = parseIntList(seeds.input.value) || [];
    const twice = [...new Set(list.filter((n, k) => list.indexOf(n) !== k))];
    return twice.length ? [{ path: "seeds", msg: `Seed ${twice.join(", ")} is given twice: list each seed once.` }] : [];
  });
  form.locate(/^seeds must be distinct/, "seeds");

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
        form.field(`curriculum.${i}.start.${key}.${a}`, { type: "number", title: `Start ${key === "low" ? "from" : "to"} ${axis}` }, { initial: values[a], hint: "", unit: "mm", scale: MM }),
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
    row.append(h("p", { class: "hint" }, "Episodes start anywhere in this box, in millimetres from the centre of the vial's floor (z: up)."), fields, startError, remove);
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
        start: { low: [0, 1, 2].map((a) => metres(get(`start.low.${a}`))), high: [0, 1, 2].map((a) => metres(get(`start.high.${a}`))) },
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
