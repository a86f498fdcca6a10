// The dashboard's wire protocol, version 1: the JavaScript side of
// server/dashboard/src/protocol.rs (the authority), docs/protocol.md and the JSON Schema generated
// from the Rust types, docs/protocol.schema.json (tests/browser/protocol.test.mjs checks this module
// against it and against the shared fixtures in tests/fixtures/protocol/).
// This is the one module that knows message shapes: every client message is built (and its shape
// checked) here, and every server message is checked here before the UI reads it.
// It knows no concept by name: which concepts, groups and values a model has is in the schema the
// server sends (web/js/schema.js reads it), and the server checks overrides against it.

export const PROTOCOL_VERSION = 1;

/** How the oracle intervenes (OracleMode): the paper's corrective protocol first, the default. */
export const ORACLE_MODES = Object.freeze(['corrective', 'overwrite']);

/** Severity range of new_episode (reality.severity): 0 = sim, 1 = real, up to MAX_SEVERITY. */
export const MAX_SEVERITY = 2;
/** The severity each built-in profile stands for. */
export const PROFILE_SEVERITY = Object.freeze({ sim: 0, real: 1 });

export const CONTROL_ACTIONS = Object.freeze(['play', 'pause', 'step']);
export const OVERRIDE_MODES = Object.freeze(['hold', 'once']);
export const PANES = Object.freeze(['main', 'twin']);
/** A frame's `suggestion.status`: `calibrating` until the model's miss rates on the game are in. */
export const SUGGESTION_STATUSES = Object.freeze(['ready', 'calibrating']);
export const OUTCOMES = Object.freeze(['fort_reached', 'all_tagged', 'time_limit']);
export const ERROR_CODES = Object.freeze(['bad_message', 'out_of_range', 'too_large', 'rate_limited', 'unsupported', 'busy']);

/** Types of the messages the server sends (ServerMessage). */
export const SERVER = Object.freeze({
  HELLO: 'hello',
  EPISODE: 'episode',
  FRAME: 'frame',
  OVERRIDES: 'overrides',
  FORKED: 'forked',
  UNFORKED: 'unforked',
  BRANCHES: 'branches',
  BLAME_RESULT: 'blame_result',
  SUGGESTION: 'suggestion',
  BATCH_PROGRESS: 'batch_progress',
  BATCH_RESULT: 'batch_result',
  PREVIEW: 'preview',
  ERROR: 'error',
});

/** Types of the messages the client sends (ClientMessage). */
export const CLIENT = Object.freeze({
  NEW_EPISODE: 'new_episode',
  CONTROL: 'control',
  OVERRIDE: 'override',
  CLEAR_OVERRIDE: 'clear_override',
  ORACLE: 'oracle',
  FORK: 'fork',
  UNFORK: 'unfork',
  SEEK: 'seek',
  BRANCH: 'branch',
  SWITCH: 'switch',
  DELETE_BRANCH: 'delete_branch',
  BLAME: 'blame',
  BATCH: 'batch',
  PREVIEW: 'preview',
});

/** Allowed fields of each client message (the server denies unknown fields). */
export const CLIENT_FIELDS = Object.freeze({
  new_episode: ['model', 'profile', 'severity', 'strategy', 'seed'],
  control: ['action', 'speed'],
  override: ['defender', 'concept', 'opponent', 'value', 'mode'],
  clear_override: ['defender', 'concept', 'opponent'],
  oracle: ['concepts', 'mode'],
  fork: [],
  unfork: [],
  seek: ['step'],
  branch: ['step', 'corrections'],
  blame: [],
  switch: ['branch', 'compare'],
  delete_branch: ['branch'],
  batch: ['episodes', 'seed'],
  preview: ['defender', 'concept', 'opponent'],
});

/** A message that does not follow the protocol. */
export class ProtocolError extends Error {
  constructor(message) {
    super(message);
    this.name = 'ProtocolError';
  }
}

function fail(message) {
  throw new ProtocolError(message);
}

const isObject = (v) => v !== null && typeof v === 'object' && !Array.isArray(v);
const isUint = (v) => Number.isSafeInteger(v) && v >= 0;
const isFiniteNumber = (v) => typeof v === 'number' && Number.isFinite(v);
const absent = (v) => v === undefined || v === null;
const isArray = Array.isArray;
const isString = (v) => typeof v === 'string';
/** A concept name (which ones a model has is the schema's business, and the server's). */
const isName = (v) => typeof v === 'string' && v.length > 0;
const isBool = (v) => typeof v === 'boolean';
const isPair = (v) => isArray(v) && v.length === 2 && v.every(isFiniteNumber);

function need(msg, field, check, what) {
  if (!check(msg[field])) fail(`${msg.type}: field ${field} must be ${what} (got ${JSON.stringify(msg[field])})`);
}

function optUint(name, v) {
  if (!absent(v) && !isUint(v)) fail(`${name} must be a non-negative integer (got ${JSON.stringify(v)})`);
}
const U64_MAX = 18446744073709551615n;
/** A u64 seed: a safe integer, or a string of digits (seeds above 2^53 do not fit a JS number). */
function isSeed(v) {
  if (isUint(v)) return true;
  return typeof v === 'string' && /^\d{1,20}$/.test(v) && BigInt(v) <= U64_MAX;
}
function optSeed(name, v) {
  if (!absent(v) && !isSeed(v)) fail(`${name} must be an integer from 0 to 2^64 - 1 (got ${JSON.stringify(v)})`);
}
function optString(name, v) {
  if (!absent(v) && typeof v !== 'string') fail(`${name} must be a string (got ${JSON.stringify(v)})`);
}
function oneOf(name, v, allowed) {
  if (!allowed.includes(v)) fail(`${name} must be one of ${allowed.join(', ')} (got ${JSON.stringify(v)})`);
}

const CORRECTION_FIELDS = ['defender', 'concept', 'opponent', 'from_step', 'to_step'];

/** A frame's (or a `suggestion` message's) suggestion: a status, and a pick or null. */
function checkSuggestion(g, where) {
  if (!isObject(g) || !SUGGESTION_STATUSES.includes(g.status)) fail(`${where}: a suggestion needs a status, ready or calibrating`);
  const p = g.pick;
  if (!absent(p) && !(isObject(p) && isUint(p.defender) && isUint(p.group) && isFiniteNumber(p.uncertainty) && isFiniteNumber(p.shift) && isFiniteNumber(p.score))) {
    fail(`${where}: a suggestion pick needs a defender, a group, an uncertainty, a shift and a score`);
  }
}

/** A blame correction: one defender's concept group corrected over from_step..=to_step. */
function checkCorrection(c, where) {
  if (!isObject(c)) fail(`${where} must be an object`);
  for (const k of Object.keys(c)) if (!CORRECTION_FIELDS.includes(k)) fail(`${where}: unknown field ${k}`);
  if (!isUint(c.defender) || !isName(c.concept) || !isUint(c.from_step) || !isUint(c.to_step)) {
    fail(`${where} needs a defender, a concept, from_step and to_step`);
  }
  optUint(`${where} opponent`, c.opponent);
}

/** Drops absent (undefined) fields, so the JSON holds only what was given. */
function compact(obj) {
  const out = {};
  for (const [k, v] of Object.entries(obj)) if (v !== undefined) out[k] = v;
  return out;
}

/**
 * Checks a client message object strictly, as the server parses it: a known type, no unknown
 * fields, fields of the right kind. Returns the message; throws ProtocolError otherwise.
 */
export function validateClient(msg) {
  if (!isObject(msg)) fail('a message must be an object');
  const fields = CLIENT_FIELDS[msg.type];
  if (!fields) fail(`unknown client message type ${JSON.stringify(msg.type)}`);
  for (const k of Object.keys(msg)) {
    if (k !== 'type' && !fields.includes(k)) fail(`${msg.type}: unknown field ${k}`);
  }
  switch (msg.type) {
    case 'new_episode':
      optString('model', msg.model);
      optString('profile', msg.profile);
      if (!absent(msg.severity) && !(isFiniteNumber(msg.severity) && msg.severity >= 0 && msg.severity <= MAX_SEVERITY)) {
        fail(`severity must be a number from 0 to ${MAX_SEVERITY} (got ${JSON.stringify(msg.severity)})`);
      }
      optString('strategy', msg.strategy);
      optSeed('seed', msg.seed);
      break;
    case 'control':
      oneOf('action', msg.action, CONTROL_ACTIONS);
      if (!absent(msg.speed) && !(isFiniteNumber(msg.speed) && msg.speed > 0)) fail('speed must be a positive number');
      break;
    case 'override':
      optUint('defender', msg.defender);
      need(msg, 'concept', isName, 'a concept name');
      optUint('opponent', msg.opponent);
      if (!absent(msg.mode)) oneOf('mode', msg.mode, OVERRIDE_MODES);
      if (msg.value === undefined) fail('override needs a value');
      if (typeof msg.value === 'number' && !isFiniteNumber(msg.value)) fail('override value must be a finite number');
      break;
    case 'clear_override':
      optUint('defender', msg.defender);
      if (!absent(msg.concept)) need(msg, 'concept', isName, 'a concept name');
      optUint('opponent', msg.opponent);
      break;
    case 'oracle':
      if (!Array.isArray(msg.concepts)) fail('oracle concepts must be a list');
      for (const c of msg.concepts) if (!isName(c)) fail(`oracle concepts must be concept names (got ${JSON.stringify(c)})`);
      if (!absent(msg.mode)) oneOf('oracle mode', msg.mode, ORACLE_MODES);
      break;
    case 'seek':
      if (!isUint(msg.step) || msg.step > 0xffffffff) fail('seek step must be a non-negative integer');
      break;
    case 'branch':
      if (!absent(msg.step) && !(isUint(msg.step) && msg.step <= 0xffffffff)) fail('branch step must be a non-negative integer');
      if (!absent(msg.corrections)) {
        if (!isArray(msg.corrections)) fail('branch corrections must be a list');
        for (const c of msg.corrections) checkCorrection(c, 'branch correction');
      }
      break;
    case 'switch':
      need(msg, 'branch', isUint, 'a branch id');
      optUint('compare', msg.compare);
      break;
    case 'delete_branch':
      need(msg, 'branch', isUint, 'a branch id');
      break;
    case 'batch':
      if (!isUint(msg.episodes)) fail('batch episodes must be a non-negative integer');
      optSeed('seed', msg.seed);
      break;
    case 'preview':
      need(msg, 'defender', isUint, 'a defender index (0-based)');
      need(msg, 'concept', isName, 'a concept name');
      optUint('opponent', msg.opponent);
      break;
    default:
      break;
  }
  return msg;
}

// ---- Client message constructors (each returns a checked plain object) ----

/**
 * Start a new episode; every field optional (the current choice is kept, a random seed when absent).
 * `severity` (0 = sim, 1 = real, up to 2) wins over the profile's.
 */
export function newEpisode({ model, profile, severity, strategy, seed } = {}) {
  return validateClient(compact({ type: CLIENT.NEW_EPISODE, model, profile, severity, strategy, seed }));
}

/** Playback: `play`, `pause` or `step`, with an optional speed in steps per second. */
export function control(action, speed) {
  return validateClient(compact({ type: CLIENT.CONTROL, action, speed }));
}

/**
 * Force a concept from the next step. `defender` null (or absent): every defender; `opponent` for
 * a concept with one group per opponent; `value` one of the group's `choices[].value` (discrete)
 * or a number within its `bounds` (continuous); `mode` `hold` (the server's default) or `once`.
 * Fields left undefined are left out.
 */
export function override({ defender, concept, opponent, value, mode } = {}) {
  return validateClient(compact({ type: CLIENT.OVERRIDE, defender, concept, opponent, value, mode }));
}

/** Clear matching overrides (absent fields match all). */
export function clearOverride({ defender, concept, opponent } = {}) {
  return validateClient(compact({ type: CLIENT.CLEAR_OVERRIDE, defender, concept, opponent }));
}

/**
 * Let the oracle watch these concept groups (empty: off): `corrective` (the server's default when
 * absent) sets a group to the truth where it is mispredicted, `overwrite` at every step.
 */
export function oracle(concepts, mode) {
  return validateClient(compact({ type: CLIENT.ORACLE, concepts: [...concepts], mode }));
}

export function fork() {
  return validateClient({ type: CLIENT.FORK });
}

export function unfork() {
  return validateClient({ type: CLIENT.UNFORK });
}

/** Pause and show recorded step `step` of the current episode. */
export function seek(step) {
  return validateClient({ type: CLIENT.SEEK, step });
}

/**
 * Start a branch of the shown branch at recorded step `step` (undefined: the step on screen), with
 * the overrides and oracle now in force; it becomes the main pane, the one it came from the twin.
 */
export function branch(step, corrections) {
  return validateClient(compact({ type: CLIENT.BRANCH, step, corrections }));
}

/** "Why did it lose?": blame the ended, lost episode; answered with `blame_result`. */
export function blame() {
  return validateClient({ type: CLIENT.BLAME });
}

/** Show branch `id` in the main pane and `compare` (a branch id, or null) beside it. */
export function switchBranch(id, compare = null) {
  return validateClient({ type: CLIENT.SWITCH, branch: id, compare });
}

/** Delete branch `id` and the branches started from it (not branch 0, the episode itself). */
export function deleteBranch(id) {
  return validateClient({ type: CLIENT.DELETE_BRANCH, branch: id });
}

/** Compare `episodes` episodes with and without the current intervention (same seeds). */
export function batch(episodes, seed) {
  return validateClient(compact({ type: CLIENT.BATCH, episodes, seed }));
}

/**
 * Ask what the policy would do if one concept group of defender `defender` were forced now: the
 * server answers a `preview` message with the action distribution for each option of the group
 * (each choice of a discrete group, nine values over a continuous group's bounds). `opponent` only
 * for a concept with one group per opponent. Counts against the rate limit like any message.
 */
export function preview({ defender, concept, opponent } = {}) {
  return validateClient(compact({ type: CLIENT.PREVIEW, defender, concept, opponent }));
}

/**
 * Serialises a client message, refusing one over the server's size limit. A seed given as a
 * string of digits is written as a JSON number, exactly.
 */
export function encodeClient(msg, maxBytes = Infinity) {
  let text = JSON.stringify(validateClient(msg));
  if (typeof msg.seed === 'string') text = text.replace(`"seed":"${msg.seed}"`, `"seed":${msg.seed}`);
  const bytes = new TextEncoder().encode(text).length;
  if (bytes > maxBytes) fail(`message of ${bytes} bytes exceeds the limit of ${maxBytes}`);
  return text;
}

// ---- Server messages ----

const isNullOr = (check) => (v) => v === null || check(v);

/** Checks the shape of a concept schema: the group fields the concept panels are built from. */
function checkSchema(s, where) {
  if (!isObject(s)) fail(`${where}: schema must be an object`);
  if (!isUint(s.n_opponents)) fail(`${where}: schema.n_opponents must be an integer`);
  if (!isArray(s.concepts) || !isArray(s.groups) || !isArray(s.node_labels)) fail(`${where}: schema lists missing`);
  if (!s.concepts.every(isName)) fail(`${where}: schema.concepts must be names`);
  for (const g of s.groups) {
    const bad = (what) => fail(`${where}: schema group ${JSON.stringify(g && g.label)}: ${what}`);
    if (!isObject(g)) bad('not an object');
    if (!isName(g.concept) || !s.concepts.includes(g.concept)) bad('concept must be one of schema.concepts');
    if (!['discrete', 'continuous'].includes(g.kind)) bad('kind must be discrete or continuous');
    if (!isUint(g.offset) || !isUint(g.len) || g.len < 1) bad('offset and len must be integers, len at least 1');
    if (g.offset + g.len > s.node_labels.length) bad('exceeds the nodes');
    if (!isNullOr(isUint)(g.opponent)) bad('opponent must be an integer or null');
    if (!isString(g.label) || !isString(g.title)) bad('label and title must be strings');
    if (!isNullOr(isString)(g.part)) bad('part must be a string or null');
    if (!isArray(g.choices)) bad('choices must be a list');
    if (g.kind === 'discrete') {
      if (g.choices.length !== g.len) bad(`needs one choice per node (${g.len}), has ${g.choices.length}`);
      for (const c of g.choices) {
        if (!isObject(c) || c.value === undefined || !isString(c.label) || !isString(c.key)) bad('every choice needs a value, a label and a key');
      }
      if (g.bounds !== null || g.unit !== null) bad('a discrete group has null bounds and unit');
    } else {
      if (g.choices.length !== 0) bad('a continuous group has no choices');
      if (!isPair(g.bounds) || !(g.bounds[0] < g.bounds[1])) bad('bounds must be [lo, hi] with lo < hi');
      if (!isNullOr(isString)(g.unit)) bad('unit must be a string or null');
    }
  }
}

function checkProportion(p, where) {
  if (!isObject(p) || !['successes', 'trials', 'rate', 'low', 'high'].every((k) => isFiniteNumber(p[k]))) {
    fail(`${where} must be a proportion {successes, trials, rate, low, high}`);
  }
}

const SERVER_CHECKS = {
  hello(m) {
    need(m, 'protocol', isUint, 'an integer');
    if (m.protocol !== PROTOCOL_VERSION) fail(`the server speaks protocol ${m.protocol}, this page speaks ${PROTOCOL_VERSION}`);
    need(m, 'session', isString, 'a string');
    need(m, 'models', isArray, 'a list');
    for (const model of m.models) {
      if (!isObject(model) || !isString(model.name)) fail('hello: every model needs a name');
      checkSchema(model.schema, `hello model ${model.name}`);
    }
    need(m, 'profiles', isArray, 'a list');
    if (!absent(m.max_severity)) need(m, 'max_severity', isFiniteNumber, 'a number');
    need(m, 'strategies', isArray, 'a list');
    need(m, 'actions', isArray, 'a list');
    need(m, 'limits', isObject, 'an object');
  },
  episode(m) {
    need(m, 'episode', isUint, 'an integer');
    need(m, 'model', isString, 'a string');
    need(m, 'teams', isString, 'a string');
    if (!absent(m.severity)) need(m, 'severity', isFiniteNumber, 'a number');
    checkSchema(m.schema, 'episode');
    need(m, 'arena', isObject, 'an object');
    const a = m.arena;
    if (!isPair(a.x_bounds) || !isPair(a.y_bounds) || !isPair(a.fort_center)) fail('episode: arena bounds and fort_center must be pairs');
    for (const k of ['fort_radius', 'agent_radius', 'tag_range', 'tag_half_angle']) {
      if (!isFiniteNumber(a[k])) fail(`episode: arena.${k} must be a number`);
    }
  },
  frame(m) {
    if (!PANES.includes(m.pane)) fail(`frame: pane must be main or twin (got ${JSON.stringify(m.pane)})`);
    need(m, 'branch', isUint, 'a branch id');
    need(m, 'episode', isUint, 'an integer');
    need(m, 'step', isUint, 'an integer');
    need(m, 'live', isBool, 'a boolean');
    need(m, 'playing', isBool, 'a boolean');
    need(m, 'agents', isArray, 'a list');
    for (const a of m.agents) {
      if (!isObject(a) || !['defender', 'attacker'].includes(a.team) || !isPair(a.pos) || !isFiniteNumber(a.heading)) {
        fail(`frame: bad agent ${JSON.stringify(a)}`);
      }
    }
    need(m, 'defenders', isArray, 'a list');
    for (const d of m.defenders) {
      if (!isObject(d) || !isArray(d.probs) || !isArray(d.predicted) || !isArray(d.applied) || !isArray(d.oracle) || !isArray(d.overridden)) {
        fail('frame: every defender needs probs, predicted, applied, oracle and overridden');
      }
      if (!absent(d.probs_plain) && !(isArray(d.probs_plain) && d.probs_plain.every(isFiniteNumber))) {
        fail('frame: a defender\'s probs_plain must be a list of numbers or null');
      }
    }
    if (!absent(m.concept_errors) && !isObject(m.concept_errors)) fail('frame: concept_errors must be an object');
    if (!absent(m.outcome) && !(isObject(m.outcome) && OUTCOMES.includes(m.outcome.outcome))) fail('frame: bad outcome');
    if (!absent(m.twin) && !(isObject(m.twin) && isUint(m.twin.forked_at) && isUint(m.twin.branch))) fail('frame: bad twin');
    if (!absent(m.suggestion)) checkSuggestion(m.suggestion, 'frame');
  },
  suggestion(m) {
    need(m, 'episode', isUint, 'an integer');
    need(m, 'branch', isUint, 'a branch id');
    need(m, 'step', isUint, 'an integer');
    checkSuggestion(m.suggestion, 'suggestion');
  },
  overrides(m) {
    need(m, 'overrides', isArray, 'a list');
    need(m, 'oracle', isArray, 'a list');
    if (!absent(m.oracle_mode)) oneOf('overrides.oracle_mode', m.oracle_mode, ORACLE_MODES);
  },
  forked(m) {
    need(m, 'step', isUint, 'an integer');
  },
  unforked() {},
  branches(m) {
    need(m, 'episode', isUint, 'an integer');
    need(m, 'active', isUint, 'a branch id');
    if (!absent(m.compare)) need(m, 'compare', isUint, 'a branch id or null');
    need(m, 'cap', isUint, 'an integer');
    need(m, 'branches', isArray, 'a list');
    for (const b of m.branches) {
      if (!isObject(b) || !isUint(b.id) || !isUint(b.start) || !isUint(b.step) || !isString(b.intervention) || !isNullOr(isUint)(b.parent)) {
        fail('branches: every branch needs an id, a parent (or null), a start, a step and an intervention');
      }
      if (!absent(b.outcome) && !(isObject(b.outcome) && OUTCOMES.includes(b.outcome.outcome))) fail('branches: bad outcome');
      if (!absent(b.fork) && !isBool(b.fork)) fail('branches: a branch\'s fork flag must be a boolean');
    }
  },
  batch_progress(m) {
    need(m, 'done', isUint, 'an integer');
    need(m, 'total', isUint, 'an integer');
  },
  batch_result(m) {
    if (!absent(m.episode)) need(m, 'episode', isUint, 'an integer');
    if (!absent(m.model)) need(m, 'model', isString, 'a string');
    need(m, 'intervention', isString, 'a string');
    checkProportion(m.intervened, 'batch_result.intervened');
    checkProportion(m.predicted, 'batch_result.predicted');
    need(m, 'fisher_p', isFiniteNumber, 'a number');
    need(m, 'mcnemar_p', isFiniteNumber, 'a number');
  },
  preview(m) {
    need(m, 'episode', isUint, 'an integer');
    need(m, 'step', isUint, 'an integer');
    need(m, 'defender', isUint, 'an integer');
    need(m, 'concept', isName, 'a concept name');
    if (!absent(m.opponent)) need(m, 'opponent', isUint, 'an integer or null');
    need(m, 'options', isArray, 'a list');
    for (const o of m.options) {
      if (!isObject(o) || o.value === undefined || !isString(o.label) || !isArray(o.probs) || !o.probs.every(isFiniteNumber)) {
        fail('preview: every option needs a value, a label and probs (a list of numbers)');
      }
    }
  },
  blame_result(m) {
    need(m, 'episode', isUint, 'an integer');
    need(m, 'length', isUint, 'an integer');
    need(m, 'rescues', isArray, 'a list');
    const tries = [...m.rescues, ...[m.longest, m.best_pair].filter((t) => !absent(t))];
    for (const t of tries) {
      if (!isObject(t) || !isArray(t.corrections) || !isString(t.correct) || !isUint(t.length)) {
        fail('blame_result: every try needs corrections, correct and a length');
      }
      for (const c of t.corrections) checkCorrection(c, 'blame_result correction');
      if (!(isObject(t.outcome) && OUTCOMES.includes(t.outcome.outcome))) fail('blame_result: bad outcome');
    }
  },
  error(m) {
    need(m, 'code', isString, 'a string');
    need(m, 'message', isString, 'a string');
  },
};

/**
 * Parses and checks one server text frame. Throws ProtocolError on anything unexpected.
 * `episode` and `batch_result` also get `seed_exact`: the seed's digits as sent (a u64 seed above
 * 2^53 loses precision as a JS number).
 */
export function parseServer(text) {
  let msg;
  try {
    msg = JSON.parse(text);
  } catch (e) {
    fail(`not JSON: ${e.message}`);
  }
  if (!isObject(msg)) fail('a server message must be an object');
  const check = SERVER_CHECKS[msg.type];
  if (!check) fail(`unknown server message type ${JSON.stringify(msg.type)}`);
  check(msg);
  if (msg.type === SERVER.EPISODE || msg.type === SERVER.BATCH_RESULT || msg.type === SERVER.BLAME_RESULT) {
    const m = /"seed"\s*:\s*(\d+)/.exec(text);
    msg.seed_exact = m ? m[1] : String(msg.seed);
  }
  return msg;
}

// ---- Helpers on shapes ----

/** Defender and attacker counts from a teams string such as "2v3". */
export function parseTeams(teams) {
  const m = /^(\d+)v(\d+)$/.exec(teams || '');
  return m ? { defenders: Number(m[1]), attackers: Number(m[2]) } : null;
}
