// What the runs and the service say, in a chemist's words. The texts come from the scraping
// procedure (workflows/scraping/procedure.py), which the command line shares ("send reset" is right
// there), and from the supervisor ("resumed: <run state>"): the dashboard words them for its buttons.

/** The run's own states (RunState), as a person says them. */
const RUN_STATES = {
  starting: "starting",
  taking_tool: "taking the scraper",
  scraping: "scraping",
  retreating: "pulling the scraper out",
  returning_tool: "putting the scraper back",
  rotating: "turning the vial",
  needs_attention: "waiting for an operator",
};

/** Event kinds (the published vocabulary's names) as a short title; an unknown kind reads as its words. */
const EVENT_TITLES = {
  tool_taken: "Scraper taken",
  tool_returned: "Scraper put back",
  vial_rotated: "Vial turned",
  region_skipped: "Region skipped",
  force_limit: "Force limit reached",
  total_force_limit: "Total force limit reached",
  stuck: "Scraper stuck",
  vial_toppled: "Vial toppled",
  fault_injected: "Simulated fault",
  reset: "Reset",
  abort: "Abort",
  retreat_skipped: "No retreat",
  command_ignored: "Command ignored",
  bad_command: "Command not understood",
  powder_target_missed: "Powder target missed",
  passes_cut: "Passes cut by a force limit",
  policy_world_differs: "Not the policy's world",
  robot_fault: "Robot stopped itself",
  robot_unreachable: "Robot unreachable",
  episode_end: "Episode ended",
  submitted: "Submitted",
  state: "State",
  worker_started: "Run started",
  worker_exited: "Run process ended",
  reattached: "Followed again after a service restart",
  signal: "Stop signal",
  abort_requested: "Abort requested",
  reset_requested: "Reset requested",
  reset_failed: "Reset failed",
  recording: "Recording",
  unreadable_message: "Message skipped",
  waiting: "Waiting for the robot",
  robot_released: "Robot free",
};

export function eventTitle(kind) {
  if (EVENT_TITLES[kind]) return EVENT_TITLES[kind];
  const words = String(kind || "").replaceAll("_", " ");
  return words ? words[0].toUpperCase() + words.slice(1) : words;
}

// Phrases that name a command or a state as code, and what the dashboard says instead.
const PHRASES = [
  [/\bthen send reset \(or abort\)/g, "then press Reset (or Abort)"],
  [/\bSend reset to\b/g, "Press Reset to"],
  [/\bsend reset\b/g, "press Reset"],
  [/\bscraper left for the operator\b/g, "scraper left in the vial for an operator to free by hand"],
  [/\bresumed: ([a-z_]+)/g, (_, state) => `resumed: ${RUN_STATES[state] || state.replaceAll("_", " ")}`],
  [/\bstate ([a-z]+_[a-z_]+)\b/g, (_, state) => `state ${RUN_STATES[state] || state.replaceAll("_", " ")}`],
];

/** A run's or the service's message in plain words (a message without code in it comes back as it was). */
export function plainWords(text) {
  let out = String(text ?? "");
  for (const [pattern, replacement] of PHRASES) out = out.replace(pattern, replacement);
  return out;
}

/** A run state (RunState or job state) in words. */
export function stateWords(state) {
  return RUN_STATES[state] || String(state || "").replaceAll("_", " ");
}
