// Unit tests of the dashboard's pure functions (no server, no browser):
//   cd tests/browser && node --test ui.test.mjs
// The URL's episode (urlstate.js), a batch result's staleness (batch.js), label placement
// (arena.js), the option a preview pick stands for (preview.js) and the arena in words
// (summary.js), and how the store completes a frame with a late suggestion (store.js), on the
// shared server fixtures where a message is needed.

import test from 'node:test';
import assert from 'node:assert/strict';
import fs from 'node:fs';
import path from 'node:path';
import { fileURLToPath } from 'node:url';
import { queryFor, requestFrom, answers } from '../../web/js/urlstate.js';
import { interventionKey, staleReasons } from '../../web/js/batch.js';
import { placeLabel } from '../../web/js/arena.js';
import { pickOption } from '../../web/js/preview.js';
import { describeFrame } from '../../web/js/summary.js';
import { overrideText, oracleText } from '../../web/js/overrides.js';
import { Store } from '../../web/js/store.js';

const root = path.resolve(path.dirname(fileURLToPath(import.meta.url)), '../..');
const fixture = (name) => JSON.parse(fs.readFileSync(path.join(root, 'tests/fixtures/protocol/server', name), 'utf8'));
const hello = fixture('hello.json');
const episode = fixture('episode.json');

test('the URL names the episode and keeps the token', () => {
  const e = { ...episode, model: 'hard-2v2', profile: 'real@1.5', severity: 1.5000000596046448, strategy_choice: 'sampled', seed: 42, seed_exact: '42' };
  const q = new URLSearchParams(queryFor('?token=abc&model=old', e));
  assert.equal(q.get('token'), 'abc');
  assert.deepEqual(Object.fromEntries([...q].filter(([k]) => k !== 'token')), { model: 'hard-2v2', profile: 'real@1.5', severity: '1.5', strategy: 'sampled', seed: '42' });
  assert.equal(new URLSearchParams(queryFor('', { ...e, seed_exact: '18446744073709551615' })).get('seed'), '18446744073709551615');
});

test('a URL asks for its episode, leaving out what the hello does not offer', () => {
  const model = hello.models[0].name;
  assert.equal(requestFrom('?token=abc', hello), null);
  assert.deepEqual(requestFrom(`?model=${model}&profile=real&severity=1.5&strategy=left&seed=7`, hello), {
    request: { model, severity: 1.5, strategy: 'left', seed: 7 },
    problems: [],
  });
  assert.deepEqual(requestFrom('?profile=real', hello).request, { profile: 'real' });
  assert.deepEqual(requestFrom('?seed=18446744073709551615', hello).request, { seed: '18446744073709551615' });
  const bad = requestFrom('?model=nope&severity=9&strategy=up&seed=-1', hello);
  assert.deepEqual(bad.request, {});
  assert.equal(bad.problems.length, 4);
  assert.equal(answers({ model, seed: 7, seed_exact: '7', strategy_choice: 'left' }, { model, seed: 7, strategy: 'left' }), true);
  assert.equal(answers({ model, seed: 8, seed_exact: '8', strategy_choice: 'left' }, { model, seed: 7 }), false);
});

test('a batch result goes stale when its episode, model, intervention or session changes', () => {
  const m = { overrides: [{ defender: 0, concept: 'range', opponent: 1, value: true, mode: 'hold' }], oracle: ['target'], oracle_mode: 'corrective' };
  const key = interventionKey(m);
  assert.equal(key, interventionKey({ ...m, oracle: ['target'] }));
  assert.notEqual(key, interventionKey({ ...m, oracle_mode: 'overwrite' }));
  assert.equal(interventionKey({ overrides: [], oracle: [], oracle_mode: 'corrective' }), interventionKey({ overrides: [], oracle: [], oracle_mode: 'overwrite' }));
  // A one-step override is not part of what a batch compares (the server leaves it out too).
  const once = { defender: 1, concept: 'strategy', value: 'left', mode: 'once' };
  assert.equal(interventionKey({ ...m, overrides: [...m.overrides, once] }), key);
  const tie = { session: 's', episode: 3, model: 'hard-2v2', key };
  assert.deepEqual(staleReasons(tie, { ...tie }), []);
  assert.match(staleReasons(tie, { ...tie, episode: 4 })[0], /episode 3/);
  assert.match(staleReasons(tie, { ...tie, model: 'soft-2v2' })[0], /model hard-2v2/);
  assert.match(staleReasons(tie, { ...tie, key: 'other' })[0], /intervention/);
  assert.deepEqual(staleReasons(tie, { ...tie, session: 't', episode: 1 }), ['it was run in an earlier session']);
});

test('the intervention reads as its chips, counting from 1', () => {
  const schema = episode.schema;
  const range = schema.groups.find((g) => g.concept === 'range' && g.opponent === 1);
  assert.ok(range, 'the episode fixture has Range of opponent 1');
  const text = overrideText(schema, { defender: 0, concept: 'range', opponent: 1, value: true, mode: 'once' });
  assert.equal(text, `D1 · ${range.label} = ${range.choices.find((c) => c.value === true).label} (once)`);
  assert.match(oracleText(schema, { oracle: ['target'], oracle_mode: 'corrective' }), /^Oracle corrects: /);
  assert.equal(oracleText(schema, { oracle: [], oracle_mode: 'corrective' }), '');
});

test('a label stays inside the field and off the agents', () => {
  const field = { x: 0, y: 30, w: 200, h: 160 };
  const me = { x: 195, y: 35, r: 5 };
  const box = placeLabel(me, 20, 13, field, [me], []);
  assert.ok(box.x >= field.x && box.x + box.w <= field.x + field.w && box.y >= field.y && box.y + box.h <= field.y + field.h, JSON.stringify(box));
  assert.equal(box.crowded, false);
  // Another agent where the first choice would go: the label goes elsewhere.
  const other = { x: 120, y: 88, r: 5 };
  const first = placeLabel({ x: 100, y: 100, r: 5 }, 20, 13, field, [{ x: 100, y: 100, r: 5 }], []);
  const moved = placeLabel({ x: 100, y: 100, r: 5 }, 20, 13, field, [{ x: 100, y: 100, r: 5 }, other], []);
  assert.notDeepEqual([moved.x, moved.y], [first.x, first.y]);
  assert.equal(moved.crowded, false);
});

test('a preview pick finds its option', () => {
  const discrete = { kind: 'discrete', choices: [{ value: false }, { value: true }] };
  const options = [
    { value: false, label: 'out', probs: [1] },
    { value: true, label: 'in', probs: [0] },
  ];
  assert.equal(pickOption(discrete, options, { k: 1 }).label, 'in');
  const continuous = { kind: 'continuous', bounds: [-1, 1] };
  const nine = Array.from({ length: 9 }, (_, i) => ({ value: -1 + i / 4, label: String(-1 + i / 4), probs: [] }));
  assert.equal(pickOption(continuous, nine, { value: 0.3 }).value, 0.25);
  assert.equal(pickOption(continuous, nine, { value: -5 }).value, -1);
});

test('the arena in words', () => {
  const frame = fixture('frame-forced.json');
  const text = describeFrame(frame, episode.schema, episode.arena);
  const alive = (t) => frame.agents.filter((a) => a.team === t && a.alive).length;
  assert.ok(text.startsWith(`step ${frame.step} of ${episode.arena.max_steps}: defenders ${alive('defender')} alive, attackers ${alive('attacker')} alive`), text);
  assert.match(text, /defender 1 targets A\d/);
});

test('a late suggestion completes its live frame, whether it comes before or after it', () => {
  const frame = fixture('frame.json');
  const update = fixture('suggestion.json');
  assert.equal(frame.suggestion.status, 'calibrating');
  const at = (f, step) => ({ ...structuredClone(f), step, episode: episode.episode, branch: 0 });
  const ready = (step) => ({ ...structuredClone(update), step, episode: episode.episode, branch: 0 });
  // After its frame: merged at once, and `frame` is emitted.
  let s = new Store();
  let frames = 0;
  s.on('frame', () => frames++);
  s.handle(episode);
  s.handle(at(frame, 3));
  s.handle(ready(3));
  assert.equal(s.state.latest.main.suggestion.status, 'ready');
  assert.equal(frames, 2);
  // Before its frame: kept, and merged when the frame arrives.
  s = new Store();
  s.handle(episode);
  s.handle(at(frame, 2));
  s.handle(ready(3));
  assert.equal(s.state.latest.main.suggestion.status, 'calibrating');
  s.handle(at(frame, 3));
  assert.equal(s.state.latest.main.suggestion.status, 'ready');
  // Overtaken by a later step: dropped.
  s = new Store();
  s.handle(episode);
  s.handle(at(frame, 4));
  s.handle(ready(3));
  s.handle(at(frame, 5));
  assert.equal(s.state.latest.main.suggestion.status, 'calibrating');
  assert.equal(s.state.pendingSuggestion, null);
});
