// Unit tests of web/js/protocol.js (no server, no browser):
//   cd tests/browser && npm ci && node --test protocol.test.mjs
//
// The Rust types in server/dashboard/src/protocol.rs are the authority. Two artifacts made from
// them stand for them here, so that no test reads Rust source:
//   docs/protocol.schema.json      the JSON Schema generated from the types (schemars, draft 2020-12);
//                                  $defs.ClientMessage and $defs.ServerMessage are the entry points
//   tests/fixtures/protocol/       client/*.json messages the server accepts, client-invalid/*.json
//                                  messages it refuses as malformed, server/*.json messages
//                                  serialized by the Rust types
// PROTOCOL_SCHEMA names another schema file (a stand-in while the generated one is being made).

import test from 'node:test';
import assert from 'node:assert/strict';
import fs from 'node:fs';
import path from 'node:path';
import { fileURLToPath } from 'node:url';
import Ajv2020 from 'ajv/dist/2020.js';
import * as P from '../../web/js/protocol.js';

const root = path.resolve(path.dirname(fileURLToPath(import.meta.url)), '../..');
const schemaPath = path.resolve(root, process.env.PROTOCOL_SCHEMA || 'docs/protocol.schema.json');
const fixtureDir = path.join(root, 'tests/fixtures/protocol');

/** The fixtures of one folder, as [file name, text, parsed message]. */
function fixtures(kind) {
  const dir = path.join(fixtureDir, kind);
  const names = fs.readdirSync(dir).filter((f) => f.endsWith('.json')).sort();
  assert.ok(names.length > 0, `no fixtures in ${dir}`);
  return names.map((name) => {
    const text = fs.readFileSync(path.join(dir, name), 'utf8');
    return [name, text, JSON.parse(text)];
  });
}

/**
 * Invalid client fixtures that protocol.js lets through, since what is wrong is a value the
 * schema's enums know and the server checks, not the message's shape (the UI only offers the
 * values of the model's concept schema).
 */
const REFUSED_BY_THE_SERVER_ONLY = new Set(['override-unknown-concept.json']);

// ---- the schema ----

let schemaCache;
function loadSchema() {
  if (schemaCache) return schemaCache;
  assert.ok(
    fs.existsSync(schemaPath),
    `${path.relative(root, schemaPath)} is missing: it is generated from the Rust protocol types`,
  );
  const schema = JSON.parse(fs.readFileSync(schemaPath, 'utf8'));
  assert.ok(schema.$defs && schema.$defs.ClientMessage && schema.$defs.ServerMessage, 'the schema has $defs.ClientMessage and $defs.ServerMessage');
  const ajv = new Ajv2020({ allErrors: true, allowUnionTypes: true });
  // The numeric formats schemars writes for Rust's integer and float types.
  const ints = { int8: 2 ** 7, int16: 2 ** 15, int32: 2 ** 31, int64: 2 ** 63, int: 2 ** 63 };
  for (const [name, half] of Object.entries(ints)) {
    ajv.addFormat(name, { type: 'number', validate: (v) => Number.isInteger(v) && v >= -half && v < half });
    ajv.addFormat(`u${name}`, { type: 'number', validate: (v) => Number.isInteger(v) && v >= 0 && v < 2 * half });
  }
  for (const name of ['float', 'double']) ajv.addFormat(name, { type: 'number', validate: Number.isFinite });
  const entry = (name) => ajv.compile({ $schema: schema.$schema, $defs: schema.$defs, $ref: `#/$defs/${name}` });
  schemaCache = { schema, client: entry('ClientMessage'), server: entry('ServerMessage') };
  return schemaCache;
}

/** Follows a local `$ref`. */
function deref(schema, s) {
  while (s && s.$ref) {
    assert.match(s.$ref, /^#\/\$defs\//, `only local references (${s.$ref})`);
    s = schema.$defs[s.$ref.slice('#/$defs/'.length)];
  }
  return s;
}

/** The string values of an enum, however schemars writes it (`enum`, `const`, `oneOf`/`anyOf` of those). */
function enumValues(schema, s) {
  s = deref(schema, s);
  if (Array.isArray(s.enum)) return s.enum.filter((v) => v !== null);
  if (s.const !== undefined) return [s.const];
  const alts = s.oneOf || s.anyOf;
  assert.ok(alts, `not an enum: ${JSON.stringify(s).slice(0, 200)}`);
  return alts.flatMap((a) => (deref(schema, a).type === 'null' ? [] : enumValues(schema, a)));
}

/** The properties of an object schema, merged over `$ref` and `allOf`. */
function propertiesOf(schema, s) {
  const out = {};
  const visit = (x) => {
    if (!x) return;
    if (x.$ref) visit(deref(schema, { $ref: x.$ref }));
    for (const a of x.allOf || []) visit(a);
    Object.assign(out, x.properties || {});
  };
  visit(s);
  return out;
}

/** A tagged union's variants: tag -> its field names (the tag left out). */
function variants(schema, name) {
  const union = schema.$defs[name];
  const alts = union.oneOf || union.anyOf;
  assert.ok(Array.isArray(alts), `$defs.${name} is a oneOf of variants`);
  const out = {};
  for (const v of alts) {
    const props = propertiesOf(schema, v);
    assert.ok(props.type, `every variant of ${name} has a type property: ${JSON.stringify(v).slice(0, 200)}`);
    const [tag] = enumValues(schema, props.type);
    out[tag] = Object.keys(props).filter((k) => k !== 'type');
  }
  return out;
}

const sorted = (xs) => [...xs].sort();

test('client message types and fields equal the schema’s ClientMessage', () => {
  const { schema } = loadSchema();
  const rs = variants(schema, 'ClientMessage');
  assert.deepEqual(sorted(Object.values(P.CLIENT)), sorted(Object.keys(rs)));
  assert.deepEqual(sorted(Object.keys(P.CLIENT_FIELDS)), sorted(Object.keys(rs)));
  for (const [type, fields] of Object.entries(rs)) assert.deepEqual(sorted(P.CLIENT_FIELDS[type]), sorted(fields), type);
});

test('server message types equal the schema’s ServerMessage', () => {
  const { schema } = loadSchema();
  assert.deepEqual(sorted(Object.values(P.SERVER)), sorted(Object.keys(variants(schema, 'ServerMessage'))));
});

test('error codes and the other enums equal the schema’s', () => {
  const { schema } = loadSchema();
  for (const [name, mine] of [
    ['ErrorCode', P.ERROR_CODES],
    ['ControlAction', P.CONTROL_ACTIONS],
    ['OverrideMode', P.OVERRIDE_MODES],
    ['OracleMode', P.ORACLE_MODES],
    ['Pane', P.PANES],
  ]) {
    assert.ok(schema.$defs[name], `the schema has $defs.${name}`);
    assert.deepEqual(sorted(mine), sorted(enumValues(schema, schema.$defs[name])), name);
  }
});

// ---- client fixtures ----

const withoutType = ({ type: _type, ...fields }) => fields;

/** Builds a message of each type with protocol.js's constructor, from a message's fields. */
const BUILD = {
  new_episode: (m) => P.newEpisode(withoutType(m)),
  control: (m) => P.control(m.action, m.speed),
  override: (m) => P.override(withoutType(m)),
  clear_override: (m) => P.clearOverride(withoutType(m)),
  oracle: (m) => P.oracle(m.concepts, m.mode),
  fork: () => P.fork(),
  unfork: () => P.unfork(),
  seek: (m) => P.seek(m.step),
  branch: (m) => P.branch(m.step, m.corrections),
  blame: () => P.blame(),
  switch: (m) => P.switchBranch(m.branch, m.compare),
  delete_branch: (m) => P.deleteBranch(m.branch),
  batch: (m) => P.batch(m.episodes, m.seed),
  preview: (m) => P.preview(withoutType(m)),
};

test('every client message type has a constructor and a fixture', () => {
  const types = new Set(fixtures('client').map(([, , m]) => m.type));
  assert.deepEqual(sorted(Object.keys(BUILD)), sorted(Object.values(P.CLIENT)));
  for (const t of Object.values(P.CLIENT)) assert.ok(types.has(t), `a fixture in client/ of type ${t}`);
});

test('every client fixture is valid under the schema', () => {
  const { client } = loadSchema();
  for (const [name, , m] of fixtures('client')) assert.ok(client(m), `${name}: ${JSON.stringify(client.errors)}`);
});

test('protocol.js’s constructors build exactly the client fixtures', () => {
  for (const [name, text, m] of fixtures('client')) {
    const build = BUILD[m.type];
    assert.ok(build, `${name}: no constructor for type ${m.type}`);
    const built = build(m);
    assert.deepEqual(built, m, name);
    assert.deepEqual(JSON.parse(P.encodeClient(built)), JSON.parse(text), `${name}, encoded`);
  }
});

test('invalid client fixtures are refused by the schema and by protocol.js', () => {
  const { client } = loadSchema();
  const names = new Set();
  for (const [name, , m] of fixtures('client-invalid')) {
    names.add(name);
    assert.equal(client(m), false, `${name}: the schema accepts it`);
    if (REFUSED_BY_THE_SERVER_ONLY.has(name)) assert.doesNotThrow(() => P.validateClient(m), `${name} is a value for the server to refuse`);
    else assert.throws(() => P.validateClient(m), P.ProtocolError, `${name}: protocol.js accepts it`);
  }
  for (const name of REFUSED_BY_THE_SERVER_ONLY) assert.ok(names.has(name), `client-invalid/${name} exists`);
});

// ---- server fixtures ----

test('every server message type has a fixture', () => {
  const types = new Set(fixtures('server').map(([, , m]) => m.type));
  for (const t of Object.values(P.SERVER)) assert.ok(types.has(t), `a fixture in server/ of type ${t}`);
});

test('every server fixture is valid under the schema', () => {
  const { server } = loadSchema();
  for (const [name, , m] of fixtures('server')) assert.ok(server(m), `${name}: ${JSON.stringify(server.errors)}`);
});

test('protocol.js accepts every server fixture', () => {
  for (const [name, text, m] of fixtures('server')) {
    let got;
    assert.doesNotThrow(() => (got = P.parseServer(text)), name);
    const { seed_exact: _seedExact, ...rest } = got;
    assert.deepEqual(rest, m, name);
  }
});

test('server fixtures carry the concept schema the panels are built from', () => {
  const schemas = fixtures('server').flatMap(([name, , m]) =>
    m.type === 'hello' ? m.models.map((x) => [`${name} ${x.name}`, x.schema]) : m.type === 'episode' ? [[name, m.schema]] : [],
  );
  assert.ok(schemas.some(([, s]) => s.groups.length > 0), 'a fixture with concept groups');
  for (const [name, s] of schemas) {
    for (const g of s.groups) {
      const where = `${name}: ${g.label}`;
      assert.equal(typeof g.title, 'string', where);
      if (g.kind === 'discrete') {
        assert.equal(g.choices.length, g.len, `${where}: one choice per node`);
        const keys = g.choices.map((c) => c.key);
        assert.equal(new Set(keys).size, keys.length, `${where}: distinct keys`);
      } else {
        assert.equal(g.bounds.length, 2, `${where}: bounds`);
      }
    }
  }
});

// ---- protocol.js on its own ----

test('constructors leave out what is not given', () => {
  assert.deepEqual(P.newEpisode(), { type: 'new_episode' });
  assert.deepEqual(P.override({ concept: 'strategy', value: 'left' }), { type: 'override', concept: 'strategy', value: 'left' });
  assert.deepEqual(P.override({ defender: null, concept: 'range', opponent: 1, value: true, mode: 'once' }), {
    type: 'override',
    defender: null,
    concept: 'range',
    opponent: 1,
    value: true,
    mode: 'once',
  });
  assert.deepEqual(P.clearOverride(), { type: 'clear_override' });
  assert.equal(P.encodeClient(P.newEpisode({ seed: '18446744073709551615' })), '{"type":"new_episode","seed":18446744073709551615}');
});

test('messages of the wrong shape are refused before sending', () => {
  const bad = [
    () => P.seek(-1),
    () => P.seek(2 ** 32),
    () => P.override({ concept: '', value: 1 }),
    () => P.override({ concept: 'range', opponent: 0 }),
    () => P.override({ concept: 'position', opponent: 0, value: NaN }),
    () => P.override({ concept: 'position', opponent: -1, value: 0 }),
    () => P.clearOverride({ concept: 3 }),
    () => P.oracle([1]),
    () => P.oracle(['range'], 'sometimes'),
    () => P.control('play', 0),
    () => P.newEpisode({ seed: '18446744073709551616' }),
    () => P.newEpisode({ severity: 3 }),
    () => P.newEpisode({ severity: -1 }),
    () => P.newEpisode({ severity: NaN }),
    () => P.newEpisode({ severity: '1' }),
    () => P.batch(1.5),
    () => P.preview({ concept: 'range', opponent: 0 }),
    () => P.preview({ defender: -1, concept: 'strategy' }),
    () => P.preview({ defender: 0, concept: '' }),
    () => P.preview({ defender: 0, concept: 'range', opponent: 0.5 }),
    () => P.validateClient({ type: 'preview', defender: 0, concept: 'strategy', value: 'left' }),
    () => P.encodeClient(P.fork(), 5),
  ];
  for (const f of bad) assert.throws(f, P.ProtocolError, f.toString());
});

test('concept names and values are the server’s to check', () => {
  // protocol.js knows no concept: the UI offers the schema's, and the server answers anything else.
  assert.doesNotThrow(() => P.override({ concept: 'mood', value: 'up' }));
  assert.doesNotThrow(() => P.oracle(['mood']));
});

/** An episode fixture with discrete and continuous groups, its groups changed by `change`. */
function episodeWithGroup(change) {
  const kinds = (m) => new Set(m.schema.groups.map((g) => g.kind));
  const found = fixtures('server').find(([, , m]) => m.type === 'episode' && kinds(m).has('discrete') && kinds(m).has('continuous'));
  assert.ok(found, 'an episode fixture with discrete and continuous groups');
  const m = JSON.parse(found[1]);
  change(m.schema.groups);
  return JSON.stringify(m);
}

test('server messages are checked', () => {
  assert.deepEqual(P.parseServer('{"type":"forked","step":12}'), { type: 'forked', step: 12 });
  assert.throws(() => P.parseServer('not json'), P.ProtocolError);
  assert.throws(() => P.parseServer('{"type":"explode"}'), P.ProtocolError);
  assert.throws(
    () => P.parseServer('{"type":"hello","protocol":2,"session":"x","models":[],"profiles":[],"strategies":[],"actions":[],"limits":{}}'),
    /protocol 2/,
  );
  const ep = P.parseServer(
    '{"type":"episode","episode":1,"model":"m","teams":"2v2","profile":"sim","strategy_choice":"sampled","strategy":"left","seed":12345678901234567890,' +
      '"schema":{"n_opponents":2,"concepts":[],"groups":[],"node_labels":[],"full_index":[]},' +
      '"arena":{"x_bounds":[-1,1],"y_bounds":[-0.8,0.8],"fort_center":[0,0.8],"fort_radius":0.15,"agent_radius":0.05,"tag_range":0.8,"tag_half_angle":0.628,"max_steps":100}}',
  );
  assert.equal(ep.seed_exact, '12345678901234567890');
});

/** A server fixture of this type, parsed, with `change` applied, as text. */
function serverFixture(type, change = () => {}) {
  const found = fixtures('server').find(([, , m]) => m.type === type);
  assert.ok(found, `a server fixture of type ${type}`);
  const m = JSON.parse(found[1]);
  change(m);
  return JSON.stringify(m);
}

test('a frame’s probs_plain is a list of numbers or null', () => {
  const withPlain = (v) => serverFixture('frame', (m) => (m.defenders[0].probs_plain = v));
  assert.equal(P.parseServer(withPlain(null)).defenders[0].probs_plain, null);
  assert.deepEqual(P.parseServer(withPlain([0.5, 0.5, 0, 0, 0, 0])).defenders[0].probs_plain, [0.5, 0.5, 0, 0, 0, 0]);
  assert.throws(() => P.parseServer(withPlain('none')), /probs_plain/);
  assert.throws(() => P.parseServer(withPlain([0.5, 'x'])), /probs_plain/);
});

test('a frame’s suggestion has a status, and its pick a defender, a group and its figures', () => {
  const withSuggestion = (v) => serverFixture('frame', (m) => (m.suggestion = v));
  const pick = { defender: 1, group: 3, concept: 'orientation', opponent: 0, label: 'Orientation: opponent 1', uncertainty: 0.2, shift: 0.5, score: 0.1 };
  assert.equal(P.parseServer(withSuggestion(null)).suggestion, null);
  assert.equal(P.parseServer(withSuggestion({ status: 'calibrating', pick: null })).suggestion.status, 'calibrating');
  assert.equal(P.parseServer(withSuggestion({ status: 'ready', pick })).suggestion.pick.group, 3);
  assert.throws(() => P.parseServer(withSuggestion({ status: 'thinking', pick: null })), /status/);
  assert.throws(() => P.parseServer(withSuggestion({ status: 'ready', pick: { ...pick, defender: -1 } })), /pick/);
  assert.throws(() => P.parseServer(withSuggestion({ status: 'ready', pick: { ...pick, score: 'high' } })), /pick/);
});

test('a batch result names its episode and model', () => {
  const r = P.parseServer(serverFixture('batch_result', (m) => Object.assign(m, { episode: 3, model: 'hard-2v2' })));
  assert.equal(r.episode, 3);
  assert.equal(r.model, 'hard-2v2');
  assert.throws(() => P.parseServer(serverFixture('batch_result', (m) => (m.model = 2))), /model/);
  assert.throws(() => P.parseServer(serverFixture('batch_result', (m) => (m.episode = -1))), /episode/);
});

test('a preview answer is checked', () => {
  const probs = [0.1, 0.2, 0.3, 0.2, 0.1, 0.1];
  const answer = {
    type: 'preview',
    episode: 2,
    step: 7,
    defender: 0,
    concept: 'range',
    opponent: 1,
    options: [
      { value: false, label: 'out of range', probs },
      { value: true, label: 'in range', probs },
    ],
  };
  assert.deepEqual(P.parseServer(JSON.stringify(answer)), answer);
  const strategy = { ...answer, concept: 'strategy', opponent: null, options: [{ value: 'left', label: 'left', probs }] };
  assert.deepEqual(P.parseServer(JSON.stringify(strategy)), strategy);
  const bad = [
    { ...answer, options: undefined },
    { ...answer, options: [{ value: true, label: 'in range' }] },
    { ...answer, options: [{ value: true, probs }] },
    { ...answer, options: [{ label: 'in range', probs }] },
    { ...answer, step: 'now' },
    { ...answer, opponent: -1 },
  ];
  for (const m of bad) assert.throws(() => P.parseServer(JSON.stringify(m)), P.ProtocolError, JSON.stringify(m));
});

test('a schema group without what the panels need is refused', () => {
  const discrete = (gs) => gs.find((g) => g.kind === 'discrete');
  const continuous = (gs) => gs.find((g) => g.kind === 'continuous');
  const cases = [
    [(gs) => delete discrete(gs).title, /title/],
    [(gs) => delete discrete(gs).part, /part/],
    [(gs) => discrete(gs).choices.pop(), /one choice per node/],
    [(gs) => delete discrete(gs).choices[0].key, /a label and a key/],
    [(gs) => (continuous(gs).bounds = null), /bounds/],
    [(gs) => (continuous(gs).bounds = [1, -1]), /bounds/],
  ];
  for (const [change, why] of cases) assert.throws(() => P.parseServer(episodeWithGroup(change)), why, change.toString());
});

test('parseTeams reads the team sizes', () => {
  assert.deepEqual(P.parseTeams('2v3'), { defenders: 2, attackers: 3 });
  assert.equal(P.parseTeams('two'), null);
});
