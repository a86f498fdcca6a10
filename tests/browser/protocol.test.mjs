// Unit tests of web/js/protocol.js (no server, no browser): `node --test tests/browser/`.
// Checks that the JS mirror agrees with server/dashboard/src/protocol.rs, the authority, and that
// the constructors build exactly the messages of docs/protocol.md and refuse malformed ones.

import test from 'node:test';
import assert from 'node:assert/strict';
import fs from 'node:fs';
import path from 'node:path';
import { fileURLToPath } from 'node:url';
import * as P from '../../web/js/protocol.js';

const root = path.resolve(path.dirname(fileURLToPath(import.meta.url)), '../..');
const rust = fs.readFileSync(path.join(root, 'server/dashboard/src/protocol.rs'), 'utf8');

const snake = (s) => s.replace(/([a-z0-9])([A-Z])/g, '$1_$2').toLowerCase();

/** The body of `pub enum NAME { ... }` in protocol.rs (up to the first closing brace at column 0). */
function enumBody(name) {
  const start = rust.indexOf(`pub enum ${name} {`);
  assert.ok(start >= 0, `protocol.rs has enum ${name}`);
  const end = rust.indexOf('\n}\n', start);
  return rust.slice(start, end);
}

/** Variant name -> its field names, from an enum body with struct-like variants. */
function variants(body) {
  const out = {};
  let current = null;
  for (const line of body.split('\n').slice(1)) {
    const v = /^ {4}([A-Z][A-Za-z]*)\s*(\{|\(|,)/.exec(line);
    if (v) {
      current = snake(v[1]);
      out[current] = [];
      continue;
    }
    const f = /^ {8}([a-z_]+):/.exec(line);
    if (f && current) out[current].push(f[1]);
  }
  return out;
}

test('PROTOCOL_VERSION matches protocol.rs', () => {
  const m = /pub const PROTOCOL_VERSION: u32 = (\d+);/.exec(rust);
  assert.equal(P.PROTOCOL_VERSION, Number(m[1]));
});

test('client message types and fields match ClientMessage', () => {
  const rs = variants(enumBody('ClientMessage'));
  assert.deepEqual(Object.keys(rs).sort(), Object.keys(P.CLIENT_FIELDS).sort());
  for (const [type, fields] of Object.entries(rs)) assert.deepEqual([...P.CLIENT_FIELDS[type]].sort(), fields.sort(), type);
  assert.deepEqual(Object.values(P.CLIENT).sort(), Object.keys(rs).sort());
});

test('server message types match ServerMessage', () => {
  assert.deepEqual(Object.values(P.SERVER).sort(), Object.keys(variants(enumBody('ServerMessage'))).sort());
});

test('enums match ErrorCode, ControlAction, OverrideMode and Pane', () => {
  assert.deepEqual([...P.ERROR_CODES].sort(), Object.keys(variants(enumBody('ErrorCode'))).sort());
  assert.deepEqual([...P.CONTROL_ACTIONS].sort(), Object.keys(variants(enumBody('ControlAction'))).sort());
  assert.deepEqual([...P.OVERRIDE_MODES].sort(), Object.keys(variants(enumBody('OverrideMode'))).sort());
  assert.deepEqual([...P.PANES].sort(), Object.keys(variants(enumBody('Pane'))).sort());
});

test('constructors build the documented messages', () => {
  const cases = [
    [P.newEpisode({ model: 'hard-2v2', profile: 'real', strategy: 'left', seed: 3 }), { type: 'new_episode', model: 'hard-2v2', profile: 'real', strategy: 'left', seed: 3 }],
    [P.newEpisode(), { type: 'new_episode' }],
    [P.newEpisode({ severity: 1.5 }), { type: 'new_episode', severity: 1.5 }],
    [P.control('play', 10), { type: 'control', action: 'play', speed: 10 }],
    [P.control('step'), { type: 'control', action: 'step' }],
    [P.override({ defender: 0, concept: 'strategy', value: 'left' }), { type: 'override', defender: 0, concept: 'strategy', value: 'left', mode: 'hold' }],
    [P.override({ concept: 'range', opponent: 1, value: true, mode: 'once' }), { type: 'override', defender: null, concept: 'range', opponent: 1, value: true, mode: 'once' }],
    [P.override({ defender: 1, concept: 'target', value: 0 }), { type: 'override', defender: 1, concept: 'target', value: 0, mode: 'hold' }],
    [P.clearOverride({ defender: 0, concept: 'strategy' }), { type: 'clear_override', defender: 0, concept: 'strategy' }],
    [P.clearOverride(), { type: 'clear_override' }],
    [P.oracle(['range', 'target']), { type: 'oracle', concepts: ['range', 'target'] }],
    [P.oracle(['range'], 'overwrite'), { type: 'oracle', concepts: ['range'], mode: 'overwrite' }],
    [P.fork(), { type: 'fork' }],
    [P.unfork(), { type: 'unfork' }],
    [P.seek(3), { type: 'seek', step: 3 }],
    [P.batch(100, 7), { type: 'batch', episodes: 100, seed: 7 }],
  ];
  for (const [got, want] of cases) assert.deepEqual(got, want);
  assert.equal(P.encodeClient(P.newEpisode({ seed: '18446744073709551615' })), '{"type":"new_episode","seed":18446744073709551615}');
});

test('malformed client messages are refused before sending', () => {
  const bad = [
    () => P.seek(-1),
    () => P.validateClient({ type: 'seek', step: 1, extra: 2 }),
    () => P.validateClient({ type: 'explode' }),
    () => P.override({ concept: 'mood', value: 1 }),
    () => P.override({ concept: 'range', value: true }),
    () => P.override({ concept: 'strategy', opponent: 0, value: 'left' }),
    () => P.override({ concept: 'strategy', value: 'up' }),
    () => P.override({ concept: 'target', value: -1 }),
    () => P.override({ concept: 'position', opponent: 0, value: NaN }),
    () => P.control('rewind'),
    () => P.control('play', 0),
    () => P.newEpisode({ seed: '18446744073709551616' }),
    () => P.newEpisode({ severity: 3 }),
    () => P.newEpisode({ severity: -1 }),
    () => P.newEpisode({ severity: NaN }),
    () => P.newEpisode({ severity: '1' }),
    () => P.oracle(['range'], 'sometimes'),
    () => P.encodeClient(P.fork(), 5),
  ];
  for (const f of bad) assert.throws(f, P.ProtocolError, f.toString());
});

test('server messages are checked', () => {
  assert.deepEqual(P.parseServer('{"type":"forked","step":12}'), { type: 'forked', step: 12 });
  assert.throws(() => P.parseServer('not json'), P.ProtocolError);
  assert.throws(() => P.parseServer('{"type":"explode"}'), P.ProtocolError);
  assert.throws(() => P.parseServer('{"type":"hello","protocol":2,"session":"x","models":[],"profiles":[],"strategies":[],"actions":[],"limits":{}}'), /protocol 2/);
  const ep = P.parseServer(
    '{"type":"episode","episode":1,"model":"m","teams":"2v2","profile":"sim","strategy_choice":"sampled","strategy":"left","seed":12345678901234567890,' +
      '"schema":{"n_opponents":2,"concepts":[],"groups":[],"node_labels":[],"full_index":[]},' +
      '"arena":{"x_bounds":[-1,1],"y_bounds":[-0.8,0.8],"fort_center":[0,0.8],"fort_radius":0.15,"agent_radius":0.05,"tag_range":0.8,"tag_half_angle":0.628,"max_steps":100}}',
  );
  assert.equal(ep.seed_exact, '12345678901234567890');
});

test('discrete node values follow the schema layout', () => {
  const strategy = { concept: 'strategy', kind: 'discrete', offset: 4, len: 3, opponent: null, label: 'Strategy' };
  assert.deepEqual([0, 1, 2].map((k) => P.discreteNodeValue(strategy, k)), ['left', 'right', 'random']);
  const range = { concept: 'range', kind: 'discrete', offset: 0, len: 2, opponent: 0, label: 'Range: opponent 1' };
  assert.deepEqual([0, 1].map((k) => P.discreteNodeValue(range, k)), [false, true]);
  assert.equal(P.discreteValueNode('range', true), 1);
  assert.equal(P.discreteValueNode('target', 1), 1);
  assert.deepEqual(P.parseTeams('2v3'), { defenders: 2, attackers: 3 });
});
